"""Short simulator recordings shared by the pipeline tests (generated once per test session)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.sim.run import simulate
from evproc.sim.scenes import make_scene


def simulated(root: Path, scene: str, duration_s: float, **overrides) -> Path:
    out = root / f"{scene}-{duration_s}"
    if not (out / "truth.yaml").exists():
        simulate(make_scene(scene, duration_s=duration_s, **overrides), out, overwrite=True)
    return out


def gt_positions(sim_dir: Path, t_us: np.ndarray) -> np.ndarray:
    """Body origin in the camera frame at t_us, linearly interpolated from gt_camera.tum, (N, 3) m."""
    gt = np.loadtxt(sim_dir / "gt_camera.tum")
    t_s = np.asarray(t_us) * 1e-6
    return np.stack([np.interp(t_s, gt[:, 0], gt[:, k]) for k in (1, 2, 3)], axis=1)
