"""The ring pipeline on short simulated ring scenes (lamps, beacon, strobe in view)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from evproc.calib import load_camchain
from evproc.gt.geodesy import load_camera_pose
from evproc.pipelines import ring as ring_pipe
from evproc.pipelines.ring_pose import ring_pose
from evproc.pipelines.settings import RingSettings
from evproc.sim.marker import load_marker
from evproc.store import open_store

from simdata import gt_positions, simulated


def _setup(sim):
    cam = next(iter(load_camchain(sim / "camchain.yaml").values()))[0]
    up = load_camera_pose(sim / "camera_pose.yaml").rotation_enu_cam().inv().apply([0.0, 0.0, 1.0])
    settings = replace(RingSettings(), prior_normal_cam=tuple(float(v) for v in up))
    store = open_store(sim / "recording.zarr")
    return settings, ring_pipe.model_from_marker(cam, load_marker(sim / "marker.yaml")), \
        store.read_range(0, store.n_events)


def test_ring_crossing_the_beacon_gives_its_pose(tmp_path):
    """At 3 m the ring's image passes over the static 43 Hz beacon in the first window (seed 7): the
    pixels where both fire gave the ring's component no frequency, so the window had no pose."""
    sim = simulated(tmp_path, "ring", 0.1, range_m=3.0, altitude_m=0.5 + 0.35 * 3.0, seed=7)
    settings, model, ev = _setup(sim)
    window_us, _ = ring_pipe.window_us_step(settings)
    w = ev.slice(0, int(np.searchsorted(ev.t, window_us)))
    found = ring_pipe.find_ring(w, 0, settings, model)
    assert found.ring is not None
    row = ring_pose(found.ring, settings, model)
    truth = gt_positions(sim, np.array([window_us // 2]))[0]
    assert np.linalg.norm([row["x_m"] - truth[0], row["y_m"] - truth[1], row["z_m"] - truth[2]]) \
        < 0.25 * np.linalg.norm(truth)


def test_far_edge_on_ring_gives_no_confident_wrong_conic_pose(tmp_path):
    """At 24 m the first window's ring (30 pixels, nearly edge-on) cut by a slightly wrong plane put
    the conic pose 37 % off; the extreme pixels' range disagrees, so the window gives no conic pose,
    and the papers' pose stays."""
    r = 24.0
    sim = simulated(tmp_path, "ring", 0.1, range_m=r, altitude_m=0.5 + 0.35 * r, seed=7)
    settings, model, ev = _setup(sim)
    window_us, _ = ring_pipe.window_us_step(settings)
    found = ring_pipe.find_ring(ev.slice(0, int(np.searchsorted(ev.t, window_us))), 0, settings, model)
    assert found.ring is not None
    truth = gt_positions(sim, np.array([window_us // 2]))[0]
    for method in ("conic", "papers"):
        row = ring_pose(found.ring, replace(settings, method=method), model)
        if method == "papers":
            assert row is not None
        if row is not None:
            err = np.linalg.norm([row["x_m"] - truth[0], row["y_m"] - truth[1], row["z_m"] - truth[2]])
            assert err < 0.25 * np.linalg.norm(truth), (method, err)
