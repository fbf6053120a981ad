"""The LED dots' image radius on a ring's band: at each tip by the half-thickness walk
(:func:`tip_dot_radius`), across the band from its shortest pixel runs (:func:`band_dot_radius`).

Both serve the tips' correction of ring_pose (ring-marker-localization-and-attitude.txt eq. (1)-(7)
take X_L, X_R on the LED circle, one dot radius inside the extreme pixels)."""

from __future__ import annotations

import numpy as np


def tip_dot_radius(xy: np.ndarray, side: str, tip_radius_px: float = 0.0) -> float:
    """Image radius (px) of the LED dot that makes the ring's extreme pixel on ``side`` (left/right).

    A bright dot fires pixels out to a radius r beyond its centre, so the extreme pixel lies r
    outside the ring's centre line. r is read from the band's own profile at that end: walking
    inwards column by column from the extreme pixel's outer edge, a disc's half-thickness across
    the column, sqrt(s (2 r - s)) at distance s, exceeds s until s = r, its centre. r is where the
    distance s first reaches the largest half-thickness seen so far (the running maximum bridges
    columns a sparse dot left empty), interpolated between columns. A thin ellipse tip without
    dots gives r ~ 0 (its half-thickness b sqrt(2 s / a) meets s at 2 b^2 / a). Columns are
    counted from the extreme pixel's centre plus half a pixel (its outer edge).

    Past s = r the half-thickness of a dot-dilated curve whose own tip has radius of curvature rho
    (``tip_radius_px``) grows as r + sqrt(2 rho (s - r)), which meets s at s = r + 2 rho, not at r:
    a ring seen less edge-on (rho = B^2 / A of 1-2 px from 6 m on) would be corrected by up to 2 rho
    too much per end, so 2 rho is taken off the crossing.
    """
    x = xy[:, 0] if side == "left" else -xy[:, 0]
    col = np.rint(x - x.min()).astype(np.int64)
    n_col = int(col.max()) + 1
    lo, hi = np.full(n_col, np.inf), np.full(n_col, -np.inf)
    np.minimum.at(lo, col, xy[:, 1])
    np.maximum.at(hi, col, xy[:, 1])
    thick = np.where(np.isfinite(lo), 0.5 * (hi - lo + 1.0), 0.0)
    half = np.maximum.accumulate(thick)
    s = np.arange(n_col) + 0.5
    d = half - s
    k = int(np.argmax(d < 0)) if np.any(d < 0) else n_col - 1
    r = float(s[k]) if d[k] >= 0 else float(s[k - 1] + (s[k] - s[k - 1]) * d[k - 1] / (d[k - 1] - d[k]))
    # A band dilated by the dot is at least 2 r thick in every column; scattered pixels (a far,
    # sparse ring) are not a band: r is at most the median half-thickness over the whole span.
    return max(min(r, float(np.median(thick))) - 2.0 * tip_radius_px, 0.0)


def band_dot_radius(xy: np.ndarray, quantile: float = 0.1) -> float:
    """Image radius (px) of the LED dots from the band's thickness across its flattest part.

    The ring's image is its LED curve dilated by the dot (the Minkowski sum of the curve and a disc of
    radius r): a column crosses each branch of the curve in a run of pixels 2 r / cos(slope) long, where
    the curve's radius of curvature is much larger than r (at the minor axis's ends, A^2 / B). Where a
    branch shows alone (the hole open, or the airframe hiding the other branch behind the centre) the
    run is 2 r; where the two branches of a nearly edge-on ring merge into one run it is 2 (r + s(x)),
    s(x) the half-separation of the branches at column x. Two estimates, over the columns at least the
    median half-thickness inside either extreme pixel (the dot's own cap at the tips, whose chords are
    shorter, is left out), a run of n pixels counted as 2 r = n:

    - the ``quantile`` of each column's shortest run / 2: right where some columns show a branch
      alone, too large where the branches merge in every column (8.5 px for a 6 px dot on the
      synthetic near ring of tests/pipelines/test_ring_dot_radius.py);
    - the thickness profile with the branches' separation taken off: the vertical chords of any
      ellipse (turned or not) are 2 s(x) = 2 S sqrt(1 - (x - x_c)^2 / X^2), X its half-width in x, so
      each column's longest run is fitted as r + S w(x) by least squares (w that square root; x_c and X
      from the band's extreme columns, X less the first estimate's r), and as r (w = 0) where a second
      run is at least half as long (the hole open: each run a branch alone; a shorter one is a stray
      pixel). S < 0 (the centre's columns thinner than the rest, where the airframe hides a branch
      there) is clamped to 0: r the runs' mean. Right where the branches merge everywhere (6.5 px for
      the 6 px dot, 4.3 for 4: the +0.5 of a run through a dot's centre), too large where the centre
      shows a branch alone (S ~ 0 there: 2.0-2.4 px against the quantile's 2.0 at 20 m).

    Each errs only high, and each where the other is right: r is the smaller of the two.
    0 where no inner column is left. A low quantile: where the branches merge in most columns the
    quantile errs high, as the 25 % quantile did in 3 of the shallow 24 m windows (2.75-3 px against
    ~1.9). Rows are not read: a nearly edge-on band's rows run along its length.

    Unlike the tip walk (:func:`tip_dot_radius`), it reads no single column: a far ring's tips (20 m,
    a dot of ~2.2 px on a 20 x 3 px band) leave the walk's crossing at 0-1.9 px in most windows."""
    col = np.rint(xy[:, 0] - xy[:, 0].min()).astype(np.int64)
    row = np.rint(xy[:, 1]).astype(np.int64)
    order = np.lexsort((row, col))
    col, row = col[order], row[order]
    # Runs: a new run starts at each column change or gap in the row.
    start = np.ones(col.size, bool)
    start[1:] = (col[1:] != col[:-1]) | (row[1:] != row[:-1] + 1)
    run_id = np.cumsum(start) - 1
    length = np.bincount(run_id)
    run_col = col[start]
    n_col = int(col.max()) + 1
    shortest = np.full(n_col, np.inf)
    np.minimum.at(shortest, run_col, length)
    longest = np.zeros(n_col)
    np.maximum.at(longest, run_col, length)
    # Hole open: a second run at least half the longest (a stray pixel below the band is not a branch).
    n_runs = np.bincount(run_col, length >= 0.5 * longest[run_col], minlength=n_col)
    lo, hi = np.full(n_col, np.inf), np.full(n_col, -np.inf)
    np.minimum.at(lo, col, row)
    np.maximum.at(hi, col, row)
    thick = np.where(np.isfinite(lo), 0.5 * (hi - lo + 1.0), 0.0)
    cap = int(np.ceil(np.median(thick)))
    cols = np.arange(cap, n_col - cap)
    cols = cols[np.isfinite(shortest[cols])]
    if not cols.size:
        return 0.0
    r_quantile = 0.5 * float(np.quantile(shortest[cols], quantile))
    half = 0.5 * longest[cols]
    # The LED ellipse's x-extent: the extreme columns' outer edges less the dot at each end.
    x_half = max(0.5 * n_col - r_quantile, 1.0)
    w = np.sqrt(np.clip(1.0 - ((cols - 0.5 * (n_col - 1)) / x_half) ** 2, 0.0, None))
    w = np.where(n_runs[cols] == 1, w, 0.0)
    design = np.stack([np.ones_like(w), w], axis=1)
    coef = np.linalg.lstsq(design, half, rcond=None)[0] if np.ptp(w) > 0 else np.array([half.mean(), 0.0])
    r_profile = float(coef[0]) if coef[1] >= 0 else float(half.mean())
    return max(min(r_quantile, r_profile), 0.0)
