"""Map one function over independent work items (e.g. overlapping trajectory segments) with dask.

Unlike :mod:`evproc.cluster.schedule` (chunk tables written to files so a run resumes), the items
here are small and fast: results come back in memory, in item order, so what the caller stitches
does not depend on completion order or worker count. One item, or ``n_workers == 0`` without a
scheduler, runs in this process (starting a cluster costs seconds, more than a short flight's solve).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from evproc.cluster.schedule import ScheduleSettings
from evproc.cluster.workers import check_start_method, dask_config, worker_environment
from evproc.errors import ClusterError


def map_items(fn: Callable[[Any], Any], items: Sequence[Any], settings: ScheduleSettings | None = None,
              *, key: str = "evproc-item") -> list[Any]:
    """[fn(item) for item in items], run on dask workers when there are several items."""
    s = settings or ScheduleSettings()
    if len(items) <= 1 or (s.scheduler is None and s.n_workers == 0):
        return [fn(item) for item in items]
    import dask
    from distributed import Client, LocalCluster

    check_start_method()
    cluster = None
    if s.scheduler is None:
        n = min(s.n_workers if s.n_workers is not None else (os.cpu_count() or 1), len(items))
        with dask.config.set(dask_config(s.worker)):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=s.host,
                                   dashboard_address=None, env=worker_environment(s.worker), silence_logs=40)
    try:
        try:
            client = Client(cluster if cluster is not None else s.scheduler, timeout=s.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"segments: cannot reach scheduler {s.scheduler}: {exc}") from exc
        with client:
            futures = [client.submit(fn, item, key=f"{key}-{i:06d}", retries=s.retries, pure=False)
                       for i, item in enumerate(items)]
            try:
                return client.gather(futures)
            except Exception as exc:  # a task failure of any kind, after dask's retries
                raise ClusterError(f"segments: an item failed after {s.retries + 1} tries: "
                                   f"{type(exc).__name__}: {exc}") from exc
    finally:
        if cluster is not None:
            cluster.close()
