"""The batch estimator of ``evproc run`` (``estimator: batch``): merged per-window results -> poses.

Builds the flight's problem (:mod:`evproc.pipelines.batch`), cuts it into overlapping segments
(core ``segment_s``, halo ``halo_s`` on each side), solves the segments as independent items
(:func:`evproc.cluster.segments.map_items`: dask workers when there are several) and keeps each
segment's core. Returns the rows of poses.parquet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evproc.cluster.schedule import ScheduleSettings
from evproc.cluster.segments import map_items
from evproc.kernels.batch_pose import State
from evproc.kernels.camera import Camera
from evproc.pipelines import batch, batch_merged
from evproc.pipelines.settings import PoseSettings


@dataclass(frozen=True)
class SegmentTask:
    """Solve one segment (picklable: module-level class, numpy arrays)."""

    camera: Camera
    points_m: np.ndarray
    settings: batch.BatchEstimatorSettings

    def __call__(self, item: tuple) -> dict[str, np.ndarray]:
        t_us, uv, sigma, along, mask, init, merged = item
        return batch.solve_segment(self.camera, self.points_m, t_us, uv, sigma, along, mask, State(*init),
                                   self.settings, **merged)


def solve_flight(prob: batch.FlightProblem, *, camera: Camera, points_m: np.ndarray, step_us: int,
                 settings: batch.BatchEstimatorSettings, schedule: ScheduleSettings | None = None
                 ) -> tuple[dict[str, np.ndarray], int]:
    """(stitched per-window solution, number of segments) of a flight problem."""
    per_s = 1e6 / step_us
    core = max(int(round(settings.segment_s * per_s)), 1)
    halo = int(np.ceil(settings.halo_s * per_s))
    bounds = batch.segments(len(prob.t_us), core, halo)
    # A last core shorter than 2 windows is folded into its predecessor (a segment needs 2).
    if len(bounds) > 1 and bounds[-1][1] - bounds[-1][0] < 2:
        lo, _, c0, _ = bounds[-2]
        bounds = bounds[:-2] + [(lo, len(prob.t_us), c0, len(prob.t_us))]
    items = [(prob.t_us[lo:hi], prob.uv[lo:hi], prob.sigma_px[lo:hi], prob.along_px[lo:hi], prob.mask[lo:hi],
              tuple(np.asarray(a)[lo:hi] for a in prob.init),
              {} if prob.partner is None else {"partner": prob.partner[lo:hi], "share": prob.share[lo:hi],
                                               "merge_px": prob.merge_px[lo:hi]})
             for lo, hi, _, _ in bounds]
    task = SegmentTask(camera, np.asarray(points_m, np.float64), settings)
    parts = map_items(task, items, schedule, key="evproc-segment")
    return batch.stitch(parts, bounds), len(bounds)


def estimate_batch(poses: dict[str, np.ndarray], blobs: dict[str, np.ndarray], *, model, step_us: int,
                   settings: batch.BatchEstimatorSettings, schedule: ScheduleSettings | None = None,
                   pose: PoseSettings | None = None) -> dict[str, np.ndarray]:
    """poses.parquet rows (without ``valid``) of the batch estimate; per-window columns and
    ``model`` (a ConstellationModel) as the constellation pipeline produces them, ``pose`` its
    per-window solver's settings (None: the defaults)."""
    prob = batch.build_problem(poses, blobs, model.led_ids, model.led_freqs_hz, settings, model=model, pose=pose)
    keep_cols = ("t_us", "window_t0_us", "window_t1_us", "roll_rad", "pitch_rad")
    if prob is None:  # no per-window pose to start from, or no LED at all: nothing to estimate
        rows = {k: v[:0] for k, v in poses.items() if k != "valid"}
        rows.update({c: np.zeros(0) for c in batch.SIGMA_COLUMNS})
        return rows
    sol, _ = solve_flight(prob, camera=model.camera, points_m=model.led_positions_m, step_us=step_us,
                          settings=settings, schedule=schedule)
    if settings.merged_blobs:
        predicted = batch_merged.predicted_images(model.camera, model.led_positions_m, sol)
        again = batch_merged.with_merged_blobs(prob, poses, blobs, model.led_ids, model.led_freqs_hz, predicted,
                                               settings)
        if again is not None:  # blobs of two LEDs found: solve again with them explained
            prob = again
            sol, _ = solve_flight(prob, camera=model.camera, points_m=model.led_positions_m, step_us=step_us,
                                  settings=settings, schedule=schedule)
    est = batch.pose_rows(prob, sol, np.asarray(model.led_ids), settings)
    keep = est.pop("keep")
    rows = {k: np.asarray(poses[k])[keep] for k in keep_cols}
    rows.update(est)
    return rows
