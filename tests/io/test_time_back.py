"""Time that goes back in real cameras' RAW/DAT streams: kept, sorted into place, counted; only
jumps no camera makes (more than ReaderSettings.max_time_jump_us) and steps past the look-back are
refused, with the byte offset. Checked against the literal decoders on crafted and random words,
through every path: chunked reads of any size, the two-thread decode, in-place ingest."""

from __future__ import annotations

import evt3_reference as ref
import numpy as np
import pytest
from raw_references import evt2_decode
from test_evt3 import HEADER, as_tables, fast, random_words, write_payload

from evproc.errors import DecodeError
from evproc.info import info
from evproc.ingest import ingest
from evproc.io import _raw_reader
from evproc.store import StoreSettings, open_store

TIME_HIGH, TIME_LOW, ADDR_Y, ADDR_X, TRIGGER = 0x8000, 0x6000, 0x0000, 0x2000, 0xA000


def words(*values: int) -> bytes:
    return np.array(values, "<u2").tobytes()


def test_time_low_back_without_an_event_between_is_not_corruption(tmp_path):
    """What a real Gen4.1 EVK3 wrote: TIME_HIGH 0xB2D, TIME_LOW 0x32B, TIME_LOW 0x320, then events."""
    payload = words(TIME_HIGH | 0xB2D, TIME_LOW | 0x32B, TIME_LOW | 0x320, ADDR_Y | 7, ADDR_X | 5,
                    ADDR_X | 6 | 0x800, TIME_LOW | 0x321, ADDR_X | 9)
    events, triggers, stats = fast(write_payload(tmp_path / "g41.raw", payload))
    t0 = 0xB2D << 12
    assert as_tables(events, triggers)[0] == [(t0 | 0x320, 5, 7, 0), (t0 | 0x320, 6, 7, 1), (t0 | 0x321, 9, 7, 0)]
    assert stats.reordered_events == 0 and stats.skipped == 0


def test_events_a_few_us_back_are_sorted_stably_and_counted(tmp_path):
    payload = words(TIME_HIGH | 0x100, TIME_LOW | 0x20, ADDR_Y | 3, ADDR_X | 1, ADDR_X | 2,
                    TIME_LOW | 0x1A, ADDR_X | 3,  # 6 us behind the latest event
                    TRIGGER | 0x101,  # a trigger behind too
                    TIME_LOW | 0x20, ADDR_X | 4,  # back at the latest time: after the earlier ones of it
                    TIME_HIGH | 0x101, ADDR_X | 5)
    events, triggers, stats = fast(write_payload(tmp_path / "b.raw", payload))
    t = 0x100 << 12
    assert as_tables(events, triggers) == (
        [(t | 0x1A, 3, 3, 0), (t | 0x20, 1, 3, 0), (t | 0x20, 2, 3, 0), (t | 0x20, 4, 3, 0), (0x101 << 12, 5, 3, 0)],
        [(t | 0x1A, 1, 1)])
    assert (stats.reordered_events, stats.max_back_step_us) == (2, 6)
    want = ref.decode_with_stats(payload, 2048, 2048)
    assert as_tables(events, triggers) == (want[0], want[1]) and want[4:] == (2, 6)


def test_a_jump_back_of_more_than_a_second_is_refused_with_its_byte_offset(tmp_path):
    # 0x400 -> 0x300 is 256 TIME_HIGH periods (1.05 s) back, not a wrap (>= 2048 periods).
    payload = words(TIME_HIGH | 0x400, ADDR_Y | 3, ADDR_X | 1, TIME_HIGH | 0x300, ADDR_X | 2)
    path = write_payload(tmp_path / "j.raw", payload)
    with pytest.raises(DecodeError, match=rf"j.raw: time jumps 1048576 us back .*more than the 1000000 us.* "
                                          rf"byte offset {len(HEADER) + 6}$"):
        fast(path)
    events, _, stats = fast(path, on_corrupt="skip")  # the word is skipped: time stays
    assert events.t.tolist() == [0x400 << 12] * 2 and stats.skipped_words == 1
    # A smaller step back (0.5 s) with no event behind is fine: nothing needs sorting.
    ok = words(TIME_HIGH | 0x400, ADDR_Y | 3, ADDR_X | 1, TIME_HIGH | 0x380, TIME_HIGH | 0x401, ADDR_X | 2)
    events, _, stats = fast(write_payload(tmp_path / "ok.raw", ok))
    assert events.t.tolist() == [0x400 << 12, 0x401 << 12] and stats.reordered_events == 0


def test_events_past_the_look_back_are_refused_or_dropped(tmp_path):
    payload = words(TIME_HIGH | 0x400, ADDR_Y | 3, ADDR_X | 1, TIME_HIGH | 0x3FF, ADDR_X | 2, ADDR_X | 3,
                    TIME_HIGH | 0x400, ADDR_X | 4)
    path = write_payload(tmp_path / "w.raw", payload)
    with pytest.raises(DecodeError, match=rf"time goes 4096 us back behind the latest event, more than the 1000 us "
                                          rf"look-back.* byte offset {len(HEADER) + 8}$"):
        fast(path)
    events, _, stats = fast(path, on_corrupt="skip")
    assert events.x.tolist() == [1, 4] and stats.skipped_events == 2
    events, _, stats = fast(path, reorder_window_us=5000)  # a longer look-back sorts them in
    assert events.x.tolist() == [2, 3, 1, 4] and stats.max_back_step_us == 4096


def back_words(rng: np.random.Generator, n: int) -> np.ndarray:
    """``random_words`` with TIME_LOW and TIME_HIGH steps back put in, as real cameras write them
    (a few us, sometimes a time-high period), and now and then one past the look-back."""
    w = random_words(rng, n).astype(np.int64)
    high = low = 0
    for i in range(w.size):
        kind = w[i] >> 12
        if kind == 0x8:
            high, low = w[i] & 0xFFF, 0
        elif kind == 0x6:
            r = rng.random()
            if r < 0.3:
                w[i] = TIME_LOW | max(0, low - int(rng.integers(1, 40)))
            elif r < 0.32 and high > 0:
                w[i] = TIME_HIGH | (high - 1)  # one period (4096 us) back: past a 1000 us look-back
                high -= 1
            else:
                low = w[i] & 0xFFF
    return w.astype("<u2")


@pytest.mark.parametrize("window_us", [1000, 10_000])
def test_random_back_steps_match_the_literal_decoder_at_any_chunk_size(tmp_path, rng, window_us):
    for trial in range(4):
        payload = back_words(rng, 3000).tobytes()
        path = write_payload(tmp_path / f"r{trial}.raw", payload)
        want = ref.decode_with_stats(payload, 1280, 720, skip=True, window_us=window_us)
        assert want[4] > 0
        for chunk_bytes in (5, 333, 1 << 16):
            events, triggers, stats = fast(path, chunk_bytes=chunk_bytes, on_corrupt="skip",
                                           reorder_window_us=window_us)
            assert as_tables(events, triggers) == (want[0], want[1]), chunk_bytes
            assert (stats.skipped_words, stats.skipped_events) == (want[2], want[3])
            assert (stats.reordered_events, stats.max_back_step_us) == (want[4], want[5])


def test_random_back_steps_two_threads_and_in_place(tmp_path, rng, monkeypatch):
    monkeypatch.setattr(_raw_reader, "SPLIT_WORDS", 64)
    for trial in range(3):
        payload = back_words(rng, 4000).tobytes()
        path = write_payload(tmp_path / f"t{trial}.raw", payload)
        want = ref.decode_with_stats(payload, 1280, 720, skip=True)
        events, triggers, stats = fast(path, chunk_bytes=999, on_corrupt="skip")
        assert as_tables(events, triggers) == (want[0], want[1])
        assert stats.reordered_events == want[4]
        settings = StoreSettings(chunk_events=int(rng.integers(20, 300)), trigger_chunk=16)
        ingest([path], tmp_path / "s.zarr", overwrite=True, progress=False, on_corrupt="skip",
               store_settings=settings)
        store = open_store(tmp_path / "s.zarr")
        assert as_tables(store.read_range(0, store.n_events), store.triggers()) == (want[0], want[1])
        assert (store.attrs["reordered_events"], store.attrs["max_back_step_us"]) == (want[4], want[5])
        shown = [line for line in info(tmp_path / "s.zarr").lines() if line.startswith("reordered:")]
        assert shown == [f"reordered:  {want[4]:,} events sorted into place (at most {want[5]} us back)"]


def test_evt2_events_behind_and_time_high_back(tmp_path, rng):
    """EVT 2.0: events a few us behind (kept, sorted), a TIME_HIGH a little back (fine), one more
    than a second back (refused at its offset)."""
    def cd(t_low, x, y, p=0):
        return p << 28 | t_low << 22 | x << 11 | y

    good = [0x8 << 28 | 1000, cd(40, 1, 1), cd(30, 2, 1), 0x8 << 28 | 999, cd(63, 3, 1), 0x8 << 28 | 1001, cd(0, 4, 1)]
    payload = np.array(good, "<u4").tobytes()
    path = tmp_path / "e2.raw"
    path.write_bytes(b"% evt 2.0\n% format EVT2;height=720;width=1280\n% end\n" + payload)
    from test_evt2 import fast as fast2

    got_ev, _, stats = fast2(path)
    want = evt2_decode(payload)
    assert got_ev == want[0] == [(999 * 64 + 63, 3, 1, 0), (64000 + 30, 2, 1, 0), (64000 + 40, 1, 1, 0),
                                 (1001 * 64, 4, 1, 0)]
    assert (stats.reordered_events, stats.max_back_step_us) == (want[4], want[5]) == (2, 41)
    jump = np.array([0x8 << 28 | 100_000, cd(1, 1, 1), 0x8 << 28 | 50_000, cd(2, 2, 1)], "<u4").tobytes()
    path.write_bytes(b"% evt 2.0\n% format EVT2;height=720;width=1280\n% end\n" + jump)
    with pytest.raises(DecodeError, match=r"time jumps 3200000 us back .* byte offset \d+$") as err:
        fast2(path)
    assert str(err.value).endswith(f"byte offset {len(path.read_bytes()) - 8}")
