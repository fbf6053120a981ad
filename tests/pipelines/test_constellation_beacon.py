"""A static beacon blinking within freq_tolerance of an LED must not take that LED's identity (issue 16)."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.pipelines.settings import ConstellationSettings

from test_constellation import FREQS, _run_window, _separated_pose
from evproc.kernels.camera import Camera


@pytest.mark.parametrize("trial", range(3))
def test_beacon_near_an_led_frequency_does_not_take_its_identity(rng, trial):
    camera = Camera.pinhole_from_fov(640, 480, 70.0, 55.0)
    _, _, uv = _separated_pose(rng, camera)
    led = int(rng.integers(4))
    tol = ConstellationSettings().freq_tolerance
    beacon_hz = FREQS[led] * (1 + rng.choice([-1, 1]) * rng.uniform(0.4, 0.9) * tol)
    beacon = (int(rng.integers(40, 600)), int(rng.integers(40, 440)))
    while min(np.hypot(*(np.array(beacon) - u)) for u in uv) < 40:
        beacon = (int(rng.integers(40, 600)), int(rng.integers(40, 440)))
    blobs = [(int(u), int(v), f) for (u, v), f in zip(uv, FREQS)] + [(*beacon, beacon_hz)]
    _, poses, dets = _run_window(rng, blobs)
    at_beacon = np.hypot(dets["x_px"] - beacon[0], dets["y_px"] - beacon[1]) < 3
    assert at_beacon.any()
    assert np.all(dets["led_id"][at_beacon] != led), (beacon_hz, FREQS[led])
