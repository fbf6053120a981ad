"""TUM RGB-D trajectory files: ``t tx ty tz qx qy qz qw`` per line (s, m, Hamilton x y z w).

The format evo, ORB-SLAM3 and the simulator's ``gt_*.tum`` use; ``#`` starts a comment. Every
TUM file evproc writes (ground truth, the simulator's, the pipelines' ``poses.tum``) is formatted
by :func:`format_tum`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.textrows import first_of_repeats, numeric, read_rows
from evproc.gt.trajectory import Trajectory


def read_tum(path: str | Path, *, frame: str = "", clock: str = "") -> Trajectory:
    """Read a TUM file (blank and '#' lines skipped anywhere; columns split at spaces or commas).

    Rows repeating the time of the row before are dropped, the first kept, and counted in
    ``Trajectory.repeated_times`` (as evo reads them); a decreasing time is an error naming its line.
    """
    path = Path(path)
    rows = read_rows(path)
    if not rows.fields:
        raise GroundTruthError(f"{path}: TUM trajectory has no poses")
    counts = {len(f) for f in rows.fields}
    if counts != {8}:
        i = next(i for i, f in enumerate(rows.fields) if len(f) != 8)
        raise GroundTruthError(f"{path}: line {rows.line_no[i]}: {len(rows.fields[i])} columns, "
                               "expected 8 (t x y z qx qy qz qw)")
    data = numeric(rows, path, "TUM", range(8), min_columns=8)
    keep, repeated = first_of_repeats(data[:, 0], rows.line_no, path)
    data = data[keep]
    try:
        return Trajectory(data[:, 0], data[:, 1:4], data[:, 4:8], frame=frame, clock=clock, repeated_times=repeated)
    except GroundTruthError as exc:
        raise GroundTruthError(f"{path}: {exc}") from None


def format_tum(t: np.ndarray, positions: np.ndarray, quaternions: np.ndarray, *, time_decimals: int = 9,
               position_decimals: int = 9, quaternion_decimals: int = 9, header: str = "") -> str:
    """TUM text of times ``(N,)``, positions ``(N, 3)`` m and quaternions ``(N, 4)`` x y z w.

    Float ``t`` is seconds, written with ``time_decimals``; integer ``t`` is microseconds, written
    exactly as seconds with 6 decimals (a float conversion can round the last digit of epoch-sized
    times). The decimals are per column group; ``header`` becomes one ``# `` comment line.
    """
    for name, d in (("time", time_decimals), ("position", position_decimals), ("quaternion", quaternion_decimals)):
        if not (isinstance(d, int) and 0 <= d <= 17):
            raise GroundTruthError(f"format_tum: {name}_decimals {d!r} must be an int in [0, 17]")
    t = np.asarray(t)
    if t.dtype.kind in "iu":
        t_us = t.astype(np.int64)
        whole, frac = np.divmod(np.abs(t_us), 1_000_000)
        times = [f"{'-' if v < 0 else ''}{w}.{f:06d}" for v, w, f in zip(t_us.tolist(), whole.tolist(), frac.tolist())]
    else:
        times = [f"{v:.{time_decimals}f}" for v in t.astype(np.float64).tolist()]
    row_fmt = " ".join([f"%.{position_decimals}f"] * 3 + [f"%.{quaternion_decimals}f"] * 4)
    values = np.column_stack([np.asarray(positions, np.float64), np.asarray(quaternions, np.float64)]).tolist()
    lines = [f"# {header}"] if header else []
    lines += [f"{ts} " + row_fmt % tuple(row) for ts, row in zip(times, values)]
    return "".join(line + "\n" for line in lines)


def write_tum(path: str | Path, trajectory: Trajectory, *, time_decimals: int = 9, position_decimals: int = 9,
              quaternion_decimals: int = 9, header: str = "") -> None:
    """Write a TUM file (:func:`format_tum`); a trajectory without attitude gets identity quaternions."""
    text = format_tum(trajectory.t_s, trajectory.positions, trajectory.quaternions_or_identity(),
                      time_decimals=time_decimals, position_decimals=position_decimals,
                      quaternion_decimals=quaternion_decimals, header=header)
    Path(path).write_text(text, encoding="ascii")
