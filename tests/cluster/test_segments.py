"""map_items: results in item order from dask workers, in-process for one item, one-line failures."""

import math

import pytest

from evproc.cluster.schedule import ScheduleSettings
from evproc.cluster.segments import map_items
from evproc.errors import ClusterError


def test_in_process_and_on_workers_give_the_same_ordered_results():
    items = [-5, 3, -1, 8, -2]
    assert map_items(abs, items, ScheduleSettings(n_workers=0)) == [5, 3, 1, 8, 2]
    assert map_items(abs, items, ScheduleSettings(n_workers=2, retries=0)) == [5, 3, 1, 8, 2]


def test_a_failing_item_raises_a_cluster_error():
    with pytest.raises(ClusterError, match="ValueError"):
        map_items(math.sqrt, [4.0, -1.0], ScheduleSettings(n_workers=1, retries=0))
