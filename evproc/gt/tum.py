"""TUM RGB-D trajectory files: ``t tx ty tz qx qy qz qw`` per line (s, m, Hamilton x y z w).

The format evo, ORB-SLAM3 and the simulator's ``gt_*.tum`` use; ``#`` starts a comment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.trajectory import Trajectory


def read_tum(path: str | Path, *, frame: str = "", clock: str = "") -> Trajectory:
    """Read a TUM file; identity-quaternion-free files are kept as read (quaternions always present)."""
    path = Path(path)
    try:
        data = np.loadtxt(path, comments="#", dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise GroundTruthError(f"{path}: not a TUM trajectory ({str(exc).splitlines()[0]})") from None
    if data.size == 0:
        raise GroundTruthError(f"{path}: TUM trajectory has no poses")
    if data.shape[1] != 8:
        raise GroundTruthError(f"{path}: TUM lines have {data.shape[1]} columns, expected 8 (t x y z qx qy qz qw)")
    try:
        return Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8], frame=frame, clock=clock)
    except GroundTruthError as exc:
        raise GroundTruthError(f"{path}: {exc}") from None


def write_tum(path: str | Path, trajectory: Trajectory) -> None:
    """Write a TUM file; a trajectory without attitude gets identity quaternions."""
    q = trajectory.quaternions
    if q is None:
        q = np.tile([0.0, 0.0, 0.0, 1.0], (len(trajectory), 1))
    rows = np.column_stack([trajectory.t_s, trajectory.positions, q])
    np.savetxt(path, rows, fmt=["%.9f"] + ["%.9f"] * 7, delimiter=" ")
