"""EuRoC MAV ground-truth CSV (Vicon/Leica ``data.csv`` and ``state_groundtruth_estimate0``).

Columns: ``#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [],
q_RS_y [], q_RS_z []`` followed, in the state estimate, by velocities and biases (ignored).
Note the quaternion order w x y z; :class:`Trajectory` stores x y z w.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.textrows import first_of_repeats, numeric, read_rows
from evproc.gt.trajectory import Trajectory

HEADER = ("#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],"
          "q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []")


def read_euroc(path: str | Path, *, frame: str = "mocap", clock: str = "") -> Trajectory:
    """Read the pose columns of a EuRoC CSV (8: position and attitude; 4, Leica: position only); times become s.

    Repeated times keep their first row (counted in ``Trajectory.repeated_times``); a decreasing
    time is an error naming its line.
    """
    path = Path(path)
    rows = read_rows(path)
    if not rows.fields:
        raise GroundTruthError(f"{path}: EuRoC CSV has no rows")
    n_cols = min(len(f) for f in rows.fields)
    with_q = n_cols >= 8
    vals = numeric(rows, path, "EuRoC", range(1, 8 if with_q else 4), min_columns=8 if with_q else 4)
    stamps = [f[0] for f in rows.fields]
    bad = next((i for i, v in enumerate(stamps) if not v.isdigit()), None)
    if bad is not None:
        raise GroundTruthError(f"{path}: line {rows.line_no[bad]}: timestamp {stamps[bad][:24]!r} is not "
                               "integer nanoseconds")
    # Nanosecond stamps exceed float64's 53-bit mantissa; read them as integers.
    t_ns = np.array(stamps).astype(np.int64)
    keep, repeated = first_of_repeats(t_ns, rows.line_no, path)  # on the integers: exact
    t_ns, vals = t_ns[keep], vals[keep]
    t_s = (t_ns // 1_000_000_000).astype(np.float64) + (t_ns % 1_000_000_000).astype(np.float64) * 1e-9
    q_xyzw = vals[:, [4, 5, 6, 3]] if with_q else None
    try:
        return Trajectory(t_s, vals[:, 0:3], q_xyzw, frame=frame, clock=clock, repeated_times=repeated)
    except GroundTruthError as exc:
        raise GroundTruthError(f"{path}: {exc}") from None


def write_euroc(path: str | Path, trajectory: Trajectory) -> None:
    """Write a EuRoC mocap CSV (identity attitude where the trajectory has none)."""
    q = trajectory.quaternions_or_identity()
    t_ns = np.round(trajectory.t_s * 1e9).astype(np.int64)
    vals = np.column_stack([trajectory.positions, q[:, [3, 0, 1, 2]]])
    with open(path, "w", encoding="ascii") as fh:
        fh.write(HEADER + "\n")
        fh.writelines(f"{t}," + ",".join(f"{v:.9f}" for v in row) + "\n" for t, row in zip(t_ns, vals))
