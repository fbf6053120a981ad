"""Partitioning: chunk cores tile the window grid; chunked results equal one brute-force pass."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.cluster.partition import PartitionSettings, derive_halo_us, partition, window_grid
from evproc.errors import ClusterError

from chunkfns import synthetic_times, window_counts


def brute_force_counts(t, t_first_us, t_last_us, window_us, step_us):
    origin = (t_first_us // step_us) * step_us
    t0 = np.arange(origin, t_last_us + 1, step_us)
    inside = (t[None, :] >= t0[:, None]) & (t[None, :] < t0[:, None] + window_us)
    return t0, inside.sum(axis=1)


@pytest.mark.parametrize("trial", range(6))
def test_chunked_counts_equal_single_pass(rng, trial):
    t_first = int(rng.integers(-10**6, 10**7))
    t_last = t_first + int(rng.integers(1, 3 * 10**5))
    window = int(rng.integers(1, 40_000))
    step = int(rng.integers(1, 2 * window + 2))
    t = synthetic_times(int(rng.integers(2**31)), t_first, t_last, int(rng.integers(2, 3000)))
    ref_t0, ref_n = brute_force_counts(t, t_first, t_last, window, step)
    for settings in (PartitionSettings(n_chunks=1), PartitionSettings(n_chunks=int(rng.integers(2, 9))),
                     PartitionSettings(chunk_s=float(rng.uniform(1e-5, 0.05))),
                     PartitionSettings(events_per_task=int(rng.integers(1, 500)))):
        chunks = partition(t_first_us=t_first, t_last_us=t_last, n_events=len(t),
                           window_us=window, step_us=step, settings=settings)
        assert [c.index for c in chunks] == list(range(len(chunks)))
        assert all(a.t1_us == b.t0_us for a, b in zip(chunks, chunks[1:]))
        tables = [window_counts(c, t=t, window_us=window, step_us=step) for c in chunks]
        np.testing.assert_array_equal(np.concatenate([x["t0_us"] for x in tables]), ref_t0)
        np.testing.assert_array_equal(np.concatenate([x["n"] for x in tables]), ref_n)


def test_halo_is_derived_from_window():
    assert derive_halo_us(window_us=100_000, step_us=100_000) == (0, 0)
    assert derive_halo_us(window_us=80_000, step_us=10_000) == (0, 70_000)
    assert derive_halo_us(window_us=5_000, step_us=10_000) == (0, 0)
    chunks = partition(t_first_us=0, t_last_us=999_999, n_events=10, window_us=80_000, step_us=10_000,
                       settings=PartitionSettings(n_chunks=4))
    assert len(chunks) == 4 and all(c.halo_us == (0, 70_000) for c in chunks)


def test_auto_chunk_size_targets_events_per_task():
    # 1 s at 10 M events/s, window = step: 2 M events per task -> 5 chunks of 0.2 s.
    chunks = partition(t_first_us=0, t_last_us=999_999, n_events=10_000_000, window_us=1000, step_us=1000,
                       settings=PartitionSettings(events_per_task=2_000_000))
    assert len(chunks) == 5 and chunks[0].t1_us - chunks[0].t0_us == 200_000


def test_grid_origin_depends_only_on_step():
    assert window_grid(t_first_us=12_345, t_last_us=50_000, window_us=10, step_us=10_000) == (10_000, 5)
    assert window_grid(t_first_us=-5, t_last_us=0, window_us=10, step_us=10) == (-10, 2)


@pytest.mark.parametrize("kwargs, word", [
    (dict(window_us=0, step_us=10), "window_us"),
    (dict(window_us=10, step_us=-1), "step_us"),
    (dict(window_us=10.5, step_us=10), "window_us"),
])
def test_bad_window_parameters_are_named(kwargs, word):
    with pytest.raises(ClusterError, match=word):
        partition(t_first_us=0, t_last_us=100, n_events=1, **kwargs)


@pytest.mark.parametrize("settings, word", [
    (PartitionSettings(n_chunks=0), "n_chunks"), (PartitionSettings(chunk_s=0.0), "chunk_s"),
    (PartitionSettings(events_per_task=0), "events_per_task"),
])
def test_bad_settings_are_named(settings, word):
    with pytest.raises(ClusterError, match=word):
        partition(t_first_us=0, t_last_us=100, n_events=1, window_us=10, step_us=10, settings=settings)
