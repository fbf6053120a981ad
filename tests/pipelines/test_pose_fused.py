"""The fused pose solver (one program per window) against the solver it replaced (pose_oracle.py)
on fresh random constellations of 3-8 LEDs, with pixel noise, outliers and poses facing away."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from evproc.kernels.camera import Camera, project
from evproc.pipelines.pose import solve_constellation
from evproc.pipelines.settings import PoseSettings
from evproc.sim.scenes import octo_marker
from tests.pipelines.pose_oracle import solve_constellation as solve_oracle

CAMERA = Camera("pinhole-radtan", 1280, 720, np.array([914.0, 914.0, 639.5, 359.5, -0.05, 0.01, 1e-4, -2e-4, 0.0]))


def _case(rng, n):
    leds = rng.choice(8, size=n, replace=False)
    marker = octo_marker()
    pts = np.array([marker.leds[i].position_m for i in leds])
    nrm = np.array([marker.leds[i].normal for i in leds])
    R = Rotation.random(random_state=int(rng.integers(2**31))).as_matrix()
    t = np.array([rng.uniform(-1, 1), rng.uniform(-0.5, 0.5), rng.uniform(3, 15)])
    uv, _ = project(CAMERA, pts @ R.T + t)
    uv = np.asarray(uv) + rng.normal(scale=rng.choice([0.0, 0.3, 3.0]), size=(n, 2))
    if rng.random() < 0.2:  # a misidentified blob
        uv[rng.integers(n)] += rng.normal(scale=40.0, size=2)
    return uv, pts, nrm


@pytest.mark.parametrize("n", [3, 4, 7])
def test_fused_solver_matches_the_old_one(rng, n):
    settings = PoseSettings()
    found = 0
    for _ in range(15):
        uv, pts, nrm = _case(rng, n)
        new = solve_constellation(CAMERA, uv, pts, nrm, settings, pad_to=8)
        old = solve_oracle(CAMERA, uv, pts, nrm, settings)
        assert (new is None) == (old is None)
        if old is None:
            continue
        found += 1
        np.testing.assert_allclose(new.R_cam_body, old.R_cam_body, rtol=0, atol=1e-9)
        np.testing.assert_allclose(new.t_cam_body, old.t_cam_body, rtol=1e-9, atol=1e-9)
        assert new.residual_px == pytest.approx(old.residual_px, rel=1e-7, abs=1e-9)
        assert (new.n_leds, new.ambiguous) == (old.n_leds, old.ambiguous)
        new_row, old_row = new.as_row(), old.as_row()
        np.testing.assert_allclose([new_row[k] for k in "qx qy qz qw".split()],
                                   [old_row[k] for k in "qx qy qz qw".split()], atol=1e-9)
    assert found >= 5  # the comparison is not vacuous
