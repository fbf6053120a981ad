"""EVT 3.0: the compiled decoder against the literal reference decoder, the writer, bad input.

Random word streams cover every word type (vectors, triggers, OTHERS/CONTINUED, TIME_HIGH repeats
and 24-bit wraps, words before the first TIME_HIGH), and are read with chunk sizes that put a chunk
boundary at every byte position.
"""

from __future__ import annotations

from pathlib import Path

import evt3_reference as ref
import numpy as np
import pytest
from conformance import ReaderConformance, canonical, random_events, random_triggers

from evproc.errors import DecodeError, OutputError
from evproc.events import Events, Triggers
from evproc.io.base import ReaderSettings
from evproc.io.evt3 import Evt3Reader
from evproc.io.evt3_writer import Evt3Writer
from evproc.io.raw_header import parse_header

HEADER = b"% camera_integrator_name Prophesee\n% evt 3.0\n% format EVT3;height=720;width=1280\n% geometry 1280x720\n"


def random_words(rng: np.random.Generator, n: int, width: int = 1280, height: int = 720) -> np.ndarray:
    """A valid EVT 3.0 word stream of ``n`` words with every word type, time monotonic with wraps."""
    words = []
    high, low = 0, 0
    base_room = 0  # vector words the current VECT_BASE_X still has room for
    # A few words before any TIME_HIGH: they must be dropped, not mis-timed.
    for _ in range(int(rng.integers(0, 4))):
        words.append(0x2000 | int(rng.integers(0, width)))
    while len(words) < n:
        r = rng.random()
        if r < 0.05:  # TIME_HIGH: forward (may wrap), sometimes repeated
            step = int(rng.choice([0, 1, 1, 2, 7, 300, 1500]))
            high = (high + step) % 4096
            words.append(0x8000 | high)
            if step:
                low = 0
        elif r < 0.15:
            low = int(rng.integers(low, 4096))
            words.append(0x6000 | low)
        elif r < 0.25:
            words.append(0x0000 | int(rng.integers(0, height)) | (int(rng.integers(0, 2)) << 11))
        elif r < 0.40:
            words.append(0x2000 | int(rng.integers(0, width)) | (int(rng.integers(0, 2)) << 11))
        elif r < 0.50:
            k = int(rng.integers(1, 6))
            words.append(0x3000 | int(rng.integers(0, width - 12 * k + 1)) | (int(rng.integers(0, 2)) << 11))
            base_room = k
        elif r < 0.75:
            if base_room > 0:
                words.append(0x4000 | int(rng.integers(0, 4096)))
                base_room -= 1
        elif r < 0.82:
            if base_room > 0:
                words.append(0x5000 | int(rng.integers(0, 256)))
                base_room -= 1
        elif r < 0.87:
            words.append(0xA000 | (int(rng.integers(0, 16)) << 8) | int(rng.integers(0, 2)))
        else:
            kind = int(rng.choice([0x7, 0xE, 0xF]))
            words.append((kind << 12) | int(rng.integers(0, 4096)))
    return np.array(words[:n], dtype="<u2")


def write_payload(path: Path, payload: bytes, header: bytes = HEADER) -> Path:
    path.write_bytes(header + payload)
    return path


def fast(path: Path, **settings):
    reader = Evt3Reader(path, ReaderSettings(**settings))
    with reader:
        chunks = list(reader.chunks())
    events = Events.concatenate([c[0] for c in chunks])
    triggers = Triggers.concatenate([c[1] for c in chunks])
    return events, triggers, reader.stats


def as_tables(events: Events, triggers: Triggers):
    ev = list(zip(events.t.tolist(), events.x.tolist(), events.y.tolist(), events.p.tolist()))
    tr = list(zip(triggers.t.tolist(), triggers.id.tolist(), triggers.value.tolist()))
    return ev, tr


# -- fast decoder == reference decoder ---------------------------------------------------------------


@pytest.mark.parametrize("n_words", [50, 4000])
def test_random_streams_match_reference(tmp_path, rng, n_words):
    for trial in range(6):
        payload = random_words(rng, n_words).tobytes()
        path = write_payload(tmp_path / f"r{trial}.raw", payload)
        want_ev, want_tr, skipped, dropped = ref.decode(payload, 1280, 720)
        events, triggers, stats = fast(path)
        got_ev, got_tr = as_tables(events, triggers)
        assert got_ev == want_ev
        assert got_tr == want_tr
        assert stats.skipped_words == skipped == 0
        assert stats.skipped_events == dropped
        assert np.all(np.diff(events.t) >= 0)


def test_stream_crosses_several_wraps(tmp_path, rng):
    # TIME_HIGH steps of 1500 wrap every ~3 steps: many 16.78 s wraps in one short stream.
    words = []
    high = 0
    for _ in range(40):
        high = (high + 1500) % 4096
        words += [0x8000 | high, 0x6000 | 7, 0x0000 | 3, 0x2000 | 5]
    payload = np.array(words, "<u2").tobytes()
    events, _, _ = fast(write_payload(tmp_path / "w.raw", payload))
    want, _, _, _ = ref.decode(payload, 1280, 720)
    assert as_tables(events, Triggers.empty())[0] == want
    assert int(events.t[-1]) == 40 * 1500 * 4096 + 7  # absolute time, all wraps counted


def test_chunk_boundary_at_every_position(tmp_path, rng):
    payload = random_words(rng, 600).tobytes()
    path = write_payload(tmp_path / "c.raw", payload)
    want_ev, want_tr, _, _ = ref.decode(payload, 1280, 720)
    for chunk_bytes in list(range(1, 34)) + [97, 1000]:
        events, triggers, _ = fast(path, chunk_bytes=chunk_bytes)
        got_ev, got_tr = as_tables(events, triggers)
        assert got_ev == want_ev, f"chunk_bytes={chunk_bytes}"
        assert got_tr == want_tr, f"chunk_bytes={chunk_bytes}"


def corrupt(rng: np.random.Generator, words: np.ndarray, n_bad: int) -> np.ndarray:
    """Insert undefined word types and backwards time words at random places."""
    words = words.copy()
    where = rng.choice(np.arange(10, words.size), n_bad, replace=False)
    for k, pos in enumerate(where):
        if k % 3 == 2:
            words[pos] = 0x8000 | int(rng.integers(0, 4096))  # arbitrary TIME_HIGH: often backwards
        else:
            words[pos] = (int(rng.choice([0x1, 0x9, 0xB, 0xC, 0xD])) << 12) | int(rng.integers(0, 4096))
    return words


def test_corrupt_streams_skip_matches_reference(tmp_path, rng):
    for trial in range(4):
        payload = corrupt(rng, random_words(rng, 3000), 12).tobytes()
        path = write_payload(tmp_path / f"k{trial}.raw", payload)
        want_ev, want_tr, skipped, dropped = ref.decode(payload, 1280, 720, skip=True)
        for chunk_bytes in (7, 64 * 1024):
            events, triggers, stats = fast(path, chunk_bytes=chunk_bytes, on_corrupt="skip")
            assert as_tables(events, triggers) == (want_ev, want_tr)
            assert stats.skipped_words == skipped > 0
            assert stats.skipped_events == dropped
            assert stats.notes and "byte offset" in stats.notes[0]


def test_corrupt_streams_error_names_offset(tmp_path, rng):
    for trial in range(4):
        payload = corrupt(rng, random_words(rng, 2000), 5).tobytes()
        path = write_payload(tmp_path / f"e{trial}.raw", payload)
        with pytest.raises(ref.Corrupt) as want:
            ref.decode(payload, 1280, 720)
        with pytest.raises(DecodeError) as got:
            fast(path, chunk_bytes=101)
        assert f"byte offset {len(HEADER) + want.value.byte_offset}" in str(got.value)
        assert path.name in str(got.value)


def pair_words(rng: np.random.Generator, n: int, width: int = 1280, height: int = 720) -> np.ndarray:
    """Scattered events as most of a real recording carries them: EVT_ADDR_Y, EVT_ADDR_X pairs
    (sometimes several X per row), a TIME_LOW every ~20 words, and ~2 % of the coordinates just
    outside the geometry, so that the row-and-column run in the kernel meets every way out."""
    words = [0x8000 | 5]
    low = 0
    while len(words) < n:
        r = rng.random()
        if r < 0.05:
            low = int(rng.integers(low, 4096))
            words.append(0x6000 | low)
        elif r < 0.07:
            words.append(0x0000 | int(rng.integers(height, 2048)))  # row outside: its X words are out
        elif r < 0.09:
            words.append(0x2000 | int(rng.integers(width, 2048)))  # column outside
        elif r < 0.10:
            words.append(0x3000 | int(rng.integers(0, width - 12)))  # a vector ends a run too
            words.append(0x4000 | int(rng.integers(0, 4096)))
        else:
            words.append(0x0000 | int(rng.integers(0, height)) | (int(rng.integers(0, 2)) << 11))
            for _ in range(int(rng.choice([1, 1, 1, 2, 3]))):
                words.append(0x2000 | int(rng.integers(0, width)) | (int(rng.integers(0, 2)) << 11))
    return np.array(words[:n], dtype="<u2")


def test_row_column_pairs_match_reference_with_coordinates_outside(tmp_path, rng):
    for trial in range(4):
        payload = pair_words(rng, 5000).tobytes()
        path = write_payload(tmp_path / f"p{trial}.raw", payload)
        want_ev, want_tr, skipped, dropped = ref.decode(payload, 1280, 720, skip=True)
        assert dropped > 0
        for chunk_bytes in (9, 64 * 1024):
            events, triggers, stats = fast(path, chunk_bytes=chunk_bytes, on_corrupt="skip")
            assert as_tables(events, triggers) == (want_ev, want_tr)
            assert (stats.skipped_words, stats.skipped_events) == (skipped, dropped)
        with pytest.raises(ref.Corrupt) as want:
            ref.decode(payload, 1280, 720)
        with pytest.raises(DecodeError) as got:
            fast(path, chunk_bytes=101)
        assert f"byte offset {len(HEADER) + want.value.byte_offset}" in str(got.value)


# -- writer ------------------------------------------------------------------------------------------


def payload_of(path: Path) -> bytes:
    data = path.read_bytes()
    return data[parse_header(data).data_offset :]


def test_writer_decodes_with_reference(tmp_path, rng):
    events = random_events(rng, 5000, 1280, 720, t0_us=40_000_000)  # starts after two wraps
    triggers = random_triggers(rng, events, 30)
    path = tmp_path / "w.raw"
    with Evt3Writer(path, width=1280, height=720, header={"serial_number": "00050423"}) as w:
        for lo in range(0, 5000, 1300):
            # All triggers with the first batch: the writer holds back those past the batch.
            w.write(events.slice(lo, lo + 1300), triggers if lo == 0 else None)
    got_ev, got_tr, skipped, dropped = ref.decode(payload_of(path), 1280, 720)
    assert skipped == dropped == 0
    np.testing.assert_array_equal(canonical(Events.from_arrays(*np.array(got_ev).T)), canonical(events))
    assert got_tr == list(zip(triggers.t.tolist(), triggers.id.tolist(), triggers.value.tolist()))
    assert parse_header(path.read_bytes()).entries["serial_number"] == "00050423"


def test_writer_uses_vectors_for_runs(tmp_path):
    # One timestamp, one row, x 100..130 in order, plus a lone event: VECT_BASE_X + VECT_12 x2 + VECT_8.
    x = np.r_[np.arange(100, 131), 500]
    events = Events.from_arrays(np.full(x.size, 5000), x, np.full(x.size, 9), np.ones(x.size))
    path = tmp_path / "v.raw"
    with Evt3Writer(path, width=640, height=480) as w:
        w.write(events)
    kinds = [int(w) >> 12 for w in np.frombuffer(payload_of(path), "<u2")]
    assert kinds.count(0x3) == 1 and kinds.count(0x4) == 2 and kinds.count(0x5) == 1 and kinds.count(0x2) == 1
    got, _, _ = fast(path)
    np.testing.assert_array_equal(canonical(got), canonical(events))


def test_writer_long_gap_keeps_absolute_time(tmp_path):
    t = np.array([3, 3, 100_000_000, 100_000_001, 250_000_000])  # gaps of many wraps
    events = Events.from_arrays(t, [1, 2, 3, 4, 5], [0, 0, 1, 1, 2], [0, 1, 1, 0, 1])
    path = tmp_path / "g.raw"
    with Evt3Writer(path, width=64, height=64) as w:
        w.write(events, Triggers.from_arrays([99_999_999, 300_000_000], [1, 2], [1, 0]))
    got, tr, _ = fast(path)
    np.testing.assert_array_equal(got.t, t)
    np.testing.assert_array_equal(tr.t, [99_999_999, 300_000_000])


def test_writer_rejects_bad_batches(tmp_path):
    with Evt3Writer(tmp_path / "b.raw", width=64, height=64) as w:
        w.write(Events.from_arrays([10, 20], [1, 2], [1, 2], [0, 1]))
        with pytest.raises(OutputError, match="non-decreasing"):
            w.write(Events.from_arrays([5], [1], [1], [0]))
        with pytest.raises(OutputError, match="geometry"):
            w.write(Events.from_arrays([30], [64], [1], [0]))
        with pytest.raises(OutputError, match="trigger id"):
            w.write(Events.empty(), Triggers.from_arrays([40], [16], [1]))
    with pytest.raises(OutputError, match="geometry"):
        Evt3Writer(tmp_path / "c.raw", width=4096, height=64)


# -- against a maintained package --------------------------------------------------------------------


def _time_low_decreases_before(words: np.ndarray) -> np.ndarray:
    """For each event (in file order), how many TIME_LOW words lower than the previous TIME_LOW
    came before it: expelliarmus adds 4096 us for each (its ``time_low_ovfs``)."""
    kinds = words >> 12
    low_pos = np.flatnonzero(kinds == 0x6)
    lows = (words[low_pos] & 0xFFF).astype(np.int64)
    drops = np.zeros(words.size, np.int64)
    drops[low_pos[1:][lows[1:] < lows[:-1]]] = 1
    before = np.cumsum(drops)
    counts = np.where(kinds == 0x2, 1, 0)
    for kind, span in ((0x4, 12), (0x5, 8)):
        sel = kinds == kind
        masks = (words[sel] & ((1 << span) - 1)).astype(np.int64)
        counts[sel] = [bin(m).count("1") for m in masks]
    return np.repeat(before, counts)


def test_expelliarmus_mis_times_after_time_high(tmp_path, rng):
    """expelliarmus (C, evt3.c) decodes the same x, y, p in the same order, but adds 4096 us each time
    a TIME_LOW is lower than the previous TIME_LOW, although the TIME_HIGH that preceded it already
    advanced the time: the spec's time is (time_high << 12) | time_low with the CURRENT time_high,
    so its times drift by one TIME_HIGH period per period change. Ours match the reference decoder."""
    expelliarmus = pytest.importorskip("expelliarmus")
    events = random_events(rng, 5000, 1280, 720, t0_us=1_000_000)
    path = tmp_path / "x.raw"
    with Evt3Writer(path, width=1280, height=720) as w:
        w.write(events)
    ours, _, _ = fast(path)
    want, _, _, _ = ref.decode(payload_of(path), 1280, 720)
    assert ours.t.tolist() == [e[0] for e in want]
    arr = expelliarmus.Wizard(encoding="evt3").read(path)
    for name, theirs in (("x", arr["x"]), ("y", arr["y"]), ("p", arr["p"])):
        np.testing.assert_array_equal(theirs.astype(np.int64), getattr(ours, name).astype(np.int64), err_msg=name)
    drift = arr["t"].astype(np.int64) - ours.t
    np.testing.assert_array_equal(drift, 4096 * _time_low_decreases_before(np.frombuffer(payload_of(path), "<u2")))
    assert drift[-1] > 0


def test_evlib_drops_the_wrap_count(tmp_path, rng):
    """evlib decodes the same events in the same order but its times are modulo 2**24 us: it does not
    count 24-bit wraps (this recording starts after two)."""
    evlib = pytest.importorskip("evlib")
    events = random_events(rng, 3000, 1280, 720, t0_us=40_000_000)
    path = tmp_path / "l.raw"
    with Evt3Writer(path, width=1280, height=720) as w:
        w.write(events)
    ours, _, _ = fast(path)
    df = evlib.load_events(str(path)).collect()
    np.testing.assert_array_equal(df["x"].to_numpy(), ours.x)
    np.testing.assert_array_equal(df["y"].to_numpy(), ours.y)
    np.testing.assert_array_equal(df["polarity"].to_numpy() > 0, ours.p == 1)
    np.testing.assert_array_equal(df["t"].cast(int).to_numpy(), ours.t % (1 << 24))


def test_time_high_without_time_low(tmp_path):
    """An event after a TIME_HIGH advance but before the next TIME_LOW. By the spec the TIME_HIGH
    starts a new 4096 us period (time low 0), so the event is at 2*4096 = 8192 us."""
    words = [0x8001, 0x6F00, 0x0005, 0x2003, 0x8002, 0x2004, 0x6010, 0x2006]
    payload = np.array(words, "<u2").tobytes()
    ours, _, _ = fast(write_payload(tmp_path / "d.raw", payload))
    want, _, _, _ = ref.decode(payload, 1280, 720)
    assert ours.t.tolist() == [e[0] for e in want] == [4096 + 0xF00, 8192, 8192 + 0x10]


# -- bad input ---------------------------------------------------------------------------------------


def test_unknown_word_types(tmp_path):
    for kind in (0x1, 0x9, 0xB, 0xC, 0xD):
        payload = np.array([0x8000, 0x6001, 0x0002, 0x2003, kind << 12, 0x2004], "<u2").tobytes()
        path = write_payload(tmp_path / f"u{kind}.raw", payload)
        with pytest.raises(DecodeError, match=f"0x{kind:X}.*byte offset {len(HEADER) + 8}"):
            fast(path)
        events, _, stats = fast(path, on_corrupt="skip")
        assert events.x.tolist() == [3, 4] and stats.skipped_words == 1


def test_garbage_bytes_and_non_event_file(tmp_path, rng):
    path = write_payload(tmp_path / "g.raw", rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(DecodeError, match="byte offset"):
        fast(path)
    text = tmp_path / "notes.raw"
    text.write_bytes(b"this is not an event file at all, just some text\n" * 20)
    with pytest.raises(DecodeError, match="notes.raw"):
        fast(text)
    assert not Evt3Reader.sniff(text, text.read_bytes())


def test_header_lying_about_geometry(tmp_path):
    small = b"% evt 3.0\n% format EVT3;height=100;width=100\n% end\n"
    x_out = np.array([0x8000, 0x0005, 0x2063, 0x20C8], "<u2").tobytes()  # x=99 fine, x=200 outside
    path = write_payload(tmp_path / "x.raw", x_out, small)
    with pytest.raises(DecodeError, match=f"x=200 outside the 100x100 geometry.*byte offset {len(small) + 6}"):
        fast(path)
    y_out = np.array([0x8000, 0x0065, 0x3000, 0x4FFF], "<u2").tobytes()  # y=101 outside
    with pytest.raises(DecodeError, match="y=101"):
        fast(write_payload(tmp_path / "y.raw", y_out, small))
    events, _, stats = fast(tmp_path / "x.raw", on_corrupt="skip")
    assert events.x.tolist() == [99] and stats.skipped_events == 1


def test_header_of_another_format(tmp_path):
    path = write_payload(tmp_path / "e2.raw", b"\x00" * 8, b"% evt 2.0\n% format EVT2;height=720;width=1280\n")
    with pytest.raises(DecodeError, match="not EVT 3.0"):
        Evt3Reader(path)


def test_header_without_end_and_geometry_key(tmp_path):
    head = b"% date 2023-03-29 16:37:46\n% evt 3.0\n% geometry 1280x720\n% serial_number 00050423\n"
    payload = np.array([0x8000, 0x6002, 0x0001, 0x2002], "<u2").tobytes()
    path = write_payload(tmp_path / "h.raw", payload, head)
    with Evt3Reader(path) as reader:
        assert (reader.width, reader.height) == (1280, 720)
        assert reader.header["serial_number"] == "00050423"
        assert reader.header["date"] == "2023-03-29 16:37:46"
    events, _, _ = fast(path)
    assert events.t.tolist() == [2] and events.x.tolist() == [2]


class TestEvt3Conformance(ReaderConformance):
    reader_cls = Evt3Reader

    def write_file(self, tmp_path, events, triggers, width, height):
        path = tmp_path / "rec.raw"
        with Evt3Writer(path, width=width, height=height) as w:
            w.write(events, triggers)
        return path
