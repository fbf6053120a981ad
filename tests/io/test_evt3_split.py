"""The two-thread EVT 3.0 decode (a second thread starts from a predicted state) equals the
literal reference decoder, whatever the split sizes, corrupt words and read-chunk sizes."""

from __future__ import annotations

import evt3_reference as ref
import numpy as np
import pytest
from test_evt3 import HEADER, as_tables, corrupt, fast, random_words, write_payload

from evproc.errors import DecodeError
from evproc.io import _raw_reader


@pytest.fixture
def accepted(monkeypatch):
    """Counts the second-thread parts whose predicted start state proved right."""
    count = {"accepted": 0, "parts": 0}
    original = _raw_reader.RawWordReader._join_ahead

    def spy(self, ahead, state, *args):
        count["parts"] += 1
        result = original(self, ahead, state, *args)
        count["accepted"] += result[1] is not None  # None: the part is decoded again
        return result

    monkeypatch.setattr(_raw_reader.RawWordReader, "_join_ahead", spy)
    return count


@pytest.mark.parametrize("split_words, split_events", [(16, 1 << 22), (64, 40), (300, 1 << 22)])
def test_split_decode_matches_reference(tmp_path, rng, monkeypatch, accepted, split_words, split_events):
    monkeypatch.setattr(_raw_reader, "SPLIT_WORDS", split_words)
    monkeypatch.setattr(_raw_reader, "SPLIT_EVENTS", split_events)
    for trial in range(4):
        payload = random_words(rng, 4000).tobytes()
        path = write_payload(tmp_path / f"s{trial}.raw", payload)
        want_ev, want_tr, _, dropped = ref.decode(payload, 1280, 720)
        for chunk_bytes in (333, 64 * 1024):
            events, triggers, stats = fast(path, chunk_bytes=chunk_bytes)
            assert as_tables(events, triggers) == (want_ev, want_tr), (split_words, chunk_bytes)
            assert stats.skipped_events == dropped
    assert accepted["accepted"] > 0


def test_split_decode_with_corrupt_words_skip(tmp_path, rng, monkeypatch, accepted):
    monkeypatch.setattr(_raw_reader, "SPLIT_WORDS", 40)
    for trial in range(4):
        payload = corrupt(rng, random_words(rng, 3000), 12).tobytes()
        path = write_payload(tmp_path / f"k{trial}.raw", payload)
        want_ev, want_tr, skipped, dropped = ref.decode(payload, 1280, 720, skip=True)
        events, triggers, stats = fast(path, on_corrupt="skip")
        assert as_tables(events, triggers) == (want_ev, want_tr)
        assert (stats.skipped_words, stats.skipped_events) == (skipped, dropped)
    assert accepted["parts"] > 0


def test_split_decode_error_names_offset(tmp_path, rng, monkeypatch):
    monkeypatch.setattr(_raw_reader, "SPLIT_WORDS", 30)
    for trial in range(6):
        payload = corrupt(rng, random_words(rng, 2000), 3).tobytes()
        path = write_payload(tmp_path / f"e{trial}.raw", payload)
        with pytest.raises(ref.Corrupt) as want:
            ref.decode(payload, 1280, 720)
        with pytest.raises(DecodeError) as got:
            fast(path)
        assert f"byte offset {len(HEADER) + want.value.byte_offset}" in str(got.value)


def test_split_point_predicts_the_decoded_state(rng):
    """The predicted state at the split equals the state the decoder reaches there."""
    from evproc.io import _evt3_kernel as k

    for _ in range(20):
        words = random_words(rng, 3000)
        limits = {"window_us": 1000, "max_jump_us": 1_000_000}
        q, guess = k.split_point(words, int(rng.integers(0, 2500)), k.new_state(**limits))
        if q < 0:
            continue
        state = k.new_state(**limits)
        cap = 12 * q + 12
        out = (np.empty(cap, np.int64), np.empty(cap, np.uint16), np.empty(cap, np.uint16), np.empty(cap, np.uint8))
        tr = (np.empty(q + 1, np.int64), np.empty(q + 1, np.uint8), np.empty(q + 1, np.uint8))
        pos, _, _, err = k.decode_words(words[:q], 0, state, 1280, 720, False, *out, *tr, k.new_counters())
        assert (pos, err) == (q, 0)
        # All but the latest emitted time, which the prediction leaves unknown (-1): the join
        # checks the second part against it instead.
        np.testing.assert_array_equal(np.delete(guess, k.S_T_EMITTED), np.delete(state, k.S_T_EMITTED))
        assert guess[k.S_T_EMITTED] == -1


def test_two_decode_threads_at_the_real_part_size_equal_one(tmp_path, rng, accepted):
    """ReaderSettings(decode_threads=2) with its own part size (TWO_THREAD_WORDS, several parts per
    64 MiB read) gives exactly the one-thread result on a multi-megabyte LED-like file."""
    from evproc.events import Events
    from evproc.io.base import ReaderSettings
    from evproc.io.evt3 import Evt3Reader
    from evproc.io.evt3_writer import Evt3Writer

    n = 3_000_000
    t = np.sort(rng.integers(0, 40_000_000, n))  # spans two 24-bit time wraps
    x, y = rng.integers(0, 1280, n), rng.integers(0, 720, n)
    path = tmp_path / "big.raw"
    with Evt3Writer(path, width=1280, height=720) as w:
        w.write(Events.from_arrays(t, x, y, rng.integers(0, 2, n)))
    assert path.stat().st_size // 2 > 4 * _raw_reader.TWO_THREAD_WORDS

    def read(threads, chunk_bytes):
        with Evt3Reader(path, ReaderSettings(decode_threads=threads, chunk_bytes=chunk_bytes)) as r:
            parts = [ev for ev, _ in r.chunks()]
        return [np.concatenate([getattr(ev, c) for ev in parts]) for c in "txyp"]

    one = read(1, 64 * 1024 * 1024)
    for chunk_bytes in (64 * 1024 * 1024, 5 * 1024 * 1024 + 3):
        two = read(2, chunk_bytes)
        assert all(np.array_equal(a, b) for a, b in zip(one, two))
    assert np.array_equal(one[0], t) and accepted["accepted"] > 0
    with pytest.raises(ValueError, match="decode_threads"):
        Evt3Reader(path, ReaderSettings(decode_threads=3))
