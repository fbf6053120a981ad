"""``evaluate``: accuracy of estimated poses against ground truth (evo's ``ape`` as a library call).

Steps: read poses and ground truth; bring the ground truth into the camera frame (GNSS via ENU
and camera_pose.yaml); find the clock offset (PPS, given, or cross-correlated range); interpolate
the ground truth to pose times (no extrapolation, no bridging of gaps); optionally align
(Umeyama SE(3)/Sim(3)); compute the statistics of :mod:`evproc.eval.stats`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from evproc.errors import EvaluationError, GroundTruthError
from evproc.eval import stats as st
from evproc.eval.align import Alignment, umeyama
from evproc.eval.names import ALIGN_MODES, GT_FORMATS, XCORR_SIGNALS
from evproc.eval.offset import OffsetCheckSettings, refine_offset
from evproc.eval.poses import Poses, read_poses
from evproc.eval.stats import StatsSettings
from evproc.eval.visibility import read_visibility
from evproc.gt.detect import guess_gt_format as detect_format
from evproc.gt.euroc import read_euroc
from evproc.gt.geodesy import (GeodeticOrigin, enu_to_camera, geodetic_to_enu, load_camera_pose, relative_positions,
                               track_distances)
from evproc.gt.gnss_csv import read_gnss_csv
from evproc.gt.nmea import NmeaSettings, read_nmea
from evproc.gt.timealign import (OffsetEstimate, XcorrSettings, estimate_offset_xcorr, interpolate,
                                 offset_from_pps, speed)
from evproc.gt.trajectory import GeodeticTrack, Trajectory
from evproc.gt.tum import read_tum

GtFormat = Literal["nmea", "csv", "bag", "tum", "euroc"]
AlignMode = Literal["none", "se3", "sim3"]


@dataclass(frozen=True)
class EvalSettings:
    """How ground truth is matched to poses and summarised."""

    max_gap_s: float = 0.5
    """Ground truth is not interpolated across gaps longer than this, s."""
    sample_match_s: float = 1e-6
    """A pose this close to a ground-truth sample takes that sample as it is, whatever the gaps around it, s."""
    exclude_flagged: bool = True
    """Drop poses flagged as gated outliers (flags bit 0) before matching."""
    min_visible_leds: int = 1
    """A visibility sample counts as 'marker visible' with at least this many LEDs."""
    pps_channel: int | None = None
    """Trigger channel carrying the PPS (None: every rising edge)."""
    xcorr_signal: Literal["range", "speed"] = "range"
    """Motion signal cross-correlated to estimate the clock offset."""
    speed_span_s: float = 0.5
    """Displacement span of the 'speed' signal, s (longer averages more pose noise)."""
    nmea: NmeaSettings = field(default_factory=NmeaSettings)
    """NMEA parsing (fix qualities kept, date of logs without RMC/ZDA)."""
    xcorr: XcorrSettings = field(default_factory=XcorrSettings)
    """Cross-correlation clock-offset search."""
    offset_check: OffsetCheckSettings = field(default_factory=OffsetCheckSettings)
    """3-D residual refinement of an estimated clock offset and the thresholds that refuse it."""
    stats: StatsSettings = field(default_factory=StatsSettings)
    """Statistics thresholds and bins."""


@dataclass(frozen=True)
class EvalResult:
    """One flight's evaluation: matched arrays ``(M,)``/``(M, 3)`` and JSON-able ``metrics``."""

    name: str
    """Flight name."""
    t_s: np.ndarray
    """Matched pose times, s, camera clock."""
    est: np.ndarray
    """Estimated positions after alignment, m, camera frame."""
    gt: np.ndarray
    """Ground-truth positions at the same times, m, camera frame."""
    errors_m: np.ndarray
    """Position errors, m."""
    ranges_m: np.ndarray
    """Ground-truth range from the camera, m."""
    offset: OffsetEstimate
    """Clock offset used (t_gt = t_cam + offset)."""
    alignment: Alignment
    """Alignment applied to the estimate."""
    metrics: dict
    """Everything written to metrics.json."""
    gt_path_t_s: np.ndarray | None = None
    """Times of every ground-truth sample in the evaluated span, s, camera clock (for the report's figures)."""
    gt_path: np.ndarray | None = None
    """Those samples' positions, m, camera frame, with the estimate's alignment undone nowhere (GT as is)."""


def _load_ground_truth(path: Path, gt_format: str, settings: EvalSettings, topic: str | None):
    """The ground truth and its notes (JSON-able counts, and ``lines``: what a reader should know)."""
    if gt_format == "nmea":
        track, nstats = read_nmea(path, settings.nmea)
        return track, {"parser": nstats.summary(), "lines": [f"NMEA: {nstats.summary()}"],
                       "fates": nstats.fates(), "sentences": nstats.sentences,
                       "skipped_bytes": nstats.skipped_bytes, "qualities_kept": list(nstats.qualities_kept),
                       "date_source": nstats.date_source, "checksum_errors": nstats.checksum_errors,
                       "no_fix": nstats.no_fix, "other_quality": nstats.other_quality, "kept": nstats.kept,
                       "quality_counts": {str(k): v for k, v in nstats.quality_counts.items()}}
    if gt_format == "csv":
        gt = read_gnss_csv(path, qualities=settings.nmea.qualities)
    elif gt_format == "bag":
        from evproc.gt.rosbag import read_bag  # rosbags is only needed for bags

        gt = read_bag(path, topic=topic)
    elif gt_format == "tum":
        gt = read_tum(path)
    elif gt_format == "euroc":
        gt = read_euroc(path)
    else:
        raise EvaluationError(f"gt_format {gt_format!r} is not one of {', '.join(GT_FORMATS)}")
    repeated = getattr(gt, "repeated_times", 0)
    lines = [f"ground truth: {repeated} rows repeat the time of the row before; the first of each is kept"
             ] if repeated else []
    return gt, {"repeated_times": repeated, "lines": lines}


def _at_samples(gt: Trajectory, t_q: np.ndarray, tol_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the ground-truth sample nearest each query ``(M,)`` and whether it lies within ``tol_s``."""
    j = np.clip(np.searchsorted(gt.t_s, t_q), 1, max(len(gt) - 1, 1))
    left = np.abs(t_q - gt.t_s[j - 1]) <= np.abs(gt.t_s[np.minimum(j, len(gt) - 1)] - t_q)
    idx = np.where(left, j - 1, np.minimum(j, len(gt) - 1))
    return idx, np.abs(gt.t_s[idx] - t_q) <= tol_s


def _match(gt: Trajectory, t_q: np.ndarray, settings: EvalSettings):
    """Ground truth at pose times: a pose at a sample takes it; others are interpolated (no gap bridged).

    Returns positions ``(M, 3)``, quaternions ``(M, 4)`` or None, valid ``(M,)``, and the outside/gap counts.
    """
    interp = interpolate(gt, t_q, max_gap_s=settings.max_gap_s)
    idx, hit = _at_samples(gt, t_q, settings.sample_match_s)
    pos = np.where(hit[:, None], gt.positions[idx], interp.positions)
    quat = None if interp.quaternions is None else np.where(hit[:, None], gt.quaternions[idx], interp.quaternions)
    newly = hit & ~interp.valid
    outside = (t_q < gt.t_s[0]) | (t_q > gt.t_s[-1])
    return (pos, quat, interp.valid | hit, interp.n_outside - int(np.count_nonzero(newly & outside)),
            interp.n_in_gap - int(np.count_nonzero(newly & ~outside)))


def _gt_in_camera(gt, camera_pose: Path | None, camera: str | None) -> tuple[Trajectory, str]:
    """Ground truth in the camera frame and the name of its clock."""
    if isinstance(gt, GeodeticTrack):
        if camera_pose is None:
            raise EvaluationError("GNSS ground truth needs camera_pose (camera_pose.yaml) to reach the camera frame")
        pose = load_camera_pose(camera_pose, camera=camera)
        return enu_to_camera(geodetic_to_enu(gt, pose.origin), pose), "utc"
    if camera_pose is not None:
        # With a camera pose, trajectory files are read as T_enu_body (e.g. the simulator's gt_world.tum).
        pose = load_camera_pose(camera_pose, camera=camera)
        return enu_to_camera(Trajectory(gt.t_s, gt.positions, gt.quaternions, "enu"), pose), "gt"
    return gt, "gt"


def _relative_gt(target, observer, camera_pose: Path | None, T_body_cam: np.ndarray | None,
                 settings: EvalSettings) -> tuple[Trajectory, str, bool]:
    """Target in the camera frame of a moving observer; range-only (0, 0, d) when its attitude is unknown."""
    geodetic = [g for g in (target, observer) if isinstance(g, GeodeticTrack)]
    origin = None
    if camera_pose is not None:
        origin = load_camera_pose(camera_pose).origin
    elif geodetic:
        # Any nearby origin works: only differences of the two tracks are used.
        first = geodetic[0]
        origin = GeodeticOrigin(float(first.lat_deg[0]), float(first.lon_deg[0]), float(first.h_m[0]))
    tgt, obs = (geodetic_to_enu(g, origin) if isinstance(g, GeodeticTrack) else g for g in (target, observer))
    oi = interpolate(obs, tgt.t_s, max_gap_s=settings.max_gap_s)
    if oi.valid.sum() < 3:
        raise EvaluationError("observer and target ground truth do not overlap in time")
    tgt_v = tgt.take(oi.valid)
    obs_v = Trajectory(tgt_v.t_s, oi.positions[oi.valid], None if oi.quaternions is None else oi.quaternions[oi.valid],
                       "enu")
    clock = "utc" if geodetic else "gt"
    if obs_v.quaternions is not None:
        return relative_positions(obs_v, tgt_v, T_body_cam=T_body_cam), clock, False
    d = track_distances(obs_v, tgt_v)
    return Trajectory(tgt_v.t_s, np.column_stack([np.zeros_like(d), np.zeros_like(d), d]), None, "camera"), clock, True


def _offset(clock_offset, t_s: np.ndarray, positions: np.ndarray, gt: Trajectory, store: Path | None,
            settings: EvalSettings, *, align: str, range_only: bool) -> OffsetEstimate:
    if isinstance(clock_offset, (int, float)) and not isinstance(clock_offset, bool):
        return OffsetEstimate(float(clock_offset), "given")
    if clock_offset not in ("estimate", "auto", "pps"):
        raise EvaluationError(f"clock_offset {clock_offset!r} must be 'estimate' (or 'auto'), 'pps' or seconds")
    if settings.xcorr_signal == "range":
        t_c, v_c, t_g, v_g = t_s, np.linalg.norm(positions, axis=1), gt.t_s, np.linalg.norm(gt.positions, axis=1)
    elif settings.xcorr_signal == "speed":
        (t_c, v_c), (t_g, v_g) = (speed(t, p, span_s=settings.speed_span_s)
                                  for t, p in ((t_s, positions), (gt.t_s, gt.positions)))
    else:
        raise EvaluationError(f"EvalSettings.xcorr_signal {settings.xcorr_signal!r} is not one of {XCORR_SIGNALS}")
    est = estimate_offset_xcorr(t_c, v_c, t_g, v_g, name=settings.xcorr_signal, settings=settings.xcorr)
    # The scalar signal's peak can be sharp and wrong (sideways motion); the full 3-D residual decides.
    est = refine_offset(est, t_s=t_s, positions=positions, gt=gt, align=align, range_only=range_only,
                        max_gap_s=settings.max_gap_s, settings=settings.offset_check)
    if clock_offset != "pps":
        return est
    if store is None:
        raise EvaluationError("clock_offset='pps' needs the event store holding the trigger events")
    from evproc.store import open_store

    trig = open_store(store).triggers()
    rising = trig.value == 1
    if settings.pps_channel is not None:
        rising &= trig.id == settings.pps_channel
    return offset_from_pps(trig.t[rising], coarse_offset_s=est.offset_s)


def evaluate(*, poses: str | Path, ground_truth: str | Path, gt_format: GtFormat,
             camera_pose: str | Path | None = None,
             clock_offset: Literal["estimate", "auto", "pps"] | float = "estimate",
             align: AlignMode = "none", visibility: str | Path | None = None, store: str | Path | None = None,
             gt_topic: str | None = None, camera: str | None = None, observer: str | Path | None = None,
             observer_format: GtFormat | None = None, observer_topic: str | None = None,
             T_body_cam: np.ndarray | None = None, name: str | None = None, date: str | None = None,
             settings: EvalSettings | None = None) -> EvalResult:
    """Evaluate one flight; see the module docstring for the steps.

    With ``observer`` (the ground truth of a camera-carrying UAV, thesis Sec. 4.3) the target's
    ground truth is taken relative to it: full camera-frame positions when the observer's
    attitude is known (``T_body_cam`` the camera mount), otherwise range only, where each
    estimate is compared with the GNSS distance along its own bearing (error = range error).
    ``date`` ('YYYY-MM-DD') dates an NMEA log that has no RMC or ZDA sentence.

    Association: the ground truth is interpolated at each pose time (linear, slerp) and never
    across a gap longer than ``max_gap_s``; a pose within ``sample_match_s`` of a sample takes it
    as is. evo pairs nearest stamps instead; event-camera poses fall between ground-truth
    samples, where a nearest stamp would add up to half a sample period of motion to the error.
    """
    settings = settings or EvalSettings()
    if date is not None:
        settings = dataclasses.replace(settings, nmea=dataclasses.replace(settings.nmea, date=date))
    if align not in ALIGN_MODES:
        raise EvaluationError(f"align {align!r} is not one of {', '.join(ALIGN_MODES)}")
    poses_path, gt_path = Path(poses), Path(ground_truth)
    p = read_poses(poses_path)
    n_total = len(p)
    flagged = (p.flags & 1) != 0 if settings.exclude_flagged else np.zeros(n_total, bool)
    finite = np.all(np.isfinite(p.positions), axis=1)
    keep = ~flagged & finite
    raw_gt, gt_notes = _load_ground_truth(gt_path, gt_format, settings, gt_topic)
    cam_pose = None if camera_pose is None else Path(camera_pose)
    range_only = False
    if observer is not None:
        obs_path = Path(observer)
        obs_format = observer_format or guess_gt_format(obs_path)
        obs_raw = _load_ground_truth(obs_path, obs_format, settings, observer_topic)[0]
        gt_cam, gt_clock, range_only = _relative_gt(raw_gt, obs_raw, cam_pose, T_body_cam, settings)
        if range_only and align != "none":
            raise EvaluationError("range-only evaluation (observer attitude unknown) cannot be aligned; "
                                  "use align='none'")
    else:
        gt_cam, gt_clock = _gt_in_camera(raw_gt, cam_pose, camera)
    offset = _offset(clock_offset, p.t_s[keep], p.positions[keep], gt_cam, None if store is None else Path(store),
                     settings, align=align, range_only=range_only)
    gt_on_cam = gt_cam.shifted(-offset.offset_s, clock="camera")
    gt_at, q_at, valid, n_outside, n_in_gap = _match(gt_on_cam, p.t_s, settings)
    m = valid & keep
    if m.sum() < 3:
        spacing = float(np.median(np.diff(gt_on_cam.t_s)))
        hint = (f"; the ground truth is sampled every {spacing:.3g} s, more than max_gap_s {settings.max_gap_s:g} s "
                "(raise --max-gap-s)" if spacing > settings.max_gap_s else "")
        raise EvaluationError(f"{poses_path}: only {int(m.sum())} poses overlap the ground truth in time "
                              f"(offset {offset.offset_s:.3f} s{hint}); check clock_offset and the files")
    est_raw, gt_pos = p.positions[m], gt_at[m]
    if range_only:
        gt_pos = est_raw / np.linalg.norm(est_raw, axis=1, keepdims=True) * gt_pos[:, 2:3]
    alignment = Alignment.identity() if align == "none" else umeyama(est_raw, gt_pos, with_scale=align == "sim3")
    est = alignment.apply(est_raw)
    errors = st.position_errors(est, gt_pos)
    ranges = np.linalg.norm(gt_pos, axis=1)
    s = settings.stats
    metrics = {
        "name": name or poses_path.parent.name or poses_path.stem,
        "poses": str(poses_path), "ground_truth": str(gt_path), "gt_format": gt_format, "gt_clock": gt_clock,
        "gt_notes": gt_notes, "mode": "range-only" if range_only else "position",
        "notes": gt_notes["lines"] + ([f"poses: {p.repeated_times} rows repeat the time of the row before; the "
                                       "first of each is kept"] if p.repeated_times else []),
        "association": (f"ground truth interpolated at pose times (linear, slerp), no gap over "
                        f"{settings.max_gap_s:g} s bridged; a pose within {settings.sample_match_s:g} s of a "
                        "sample takes it"),
        "counts": {"poses": n_total, "flagged_excluded": int(flagged.sum()),
                   "non_finite_excluded": int((~finite & ~flagged).sum()), "matched": int(m.sum()),
                   "outside_gt": n_outside, "in_gt_gap": n_in_gap, "repeated_pose_times": p.repeated_times},
        "clock_offset": {"offset_s": offset.offset_s, "method": offset.method, "description": offset.describe(),
                         "peak_corr": offset.peak_corr, "sharpness": offset.sharpness,
                         "residual_std_s": offset.residual_std_s, "drift_ppm": offset.drift_ppm,
                         "refined": offset.refined, "sigma_s": offset.sigma_s, "fit_corr": offset.fit_corr,
                         "contrast": offset.contrast, "residual_rms_m": offset.residual_rms_m,
                         "xcorr_offset_s": offset.coarse_offset_s},
        "alignment": {"mode": align, "rotation": alignment.rotation.tolist(),
                      "translation_m": alignment.translation.tolist(), "scale": alignment.scale},
        "ate_m": st.error_stats(errors),
        "percentiles_m": st.percentiles(errors, s.percentiles),
        "axis_relative_pct": None if range_only else st.relative_axis_errors_pct(est, gt_pos,
                                                                                 min_abs_m=s.min_axis_abs_m),
        "radial_relative_pct": st.error_stats(errors / np.maximum(ranges, 1e-12) * 100.0),
        "range": st.range_stats(est, gt_pos),
        "error_vs_range": st.error_vs_range(errors, ranges, bin_m=s.range_bin_m, min_count=s.min_bin_count),
    }
    metrics["attitude_deg"] = None if range_only else _attitude(p, q_at, m, alignment)
    if p.n_leds is not None:
        range_err = np.linalg.norm(est, axis=1) - ranges
        metrics["by_leds_seen"] = st.by_leds_seen(p.n_leds[m], errors, range_err,
                                                  None if p.sigma_distance_m is None else p.sigma_distance_m[m])
    if visibility is not None:
        metrics["detection"] = _detection(p, Path(visibility), settings)
        if settings.min_visible_leds != 2:
            # Coverage where a batch estimate is possible (>= 2 LEDs), beside the per-window rate.
            metrics["coverage_2_leds"] = _detection(p, Path(visibility), replace(settings, min_visible_leds=2))
    t_m = p.t_s[m]
    span = (gt_on_cam.t_s >= t_m[0]) & (gt_on_cam.t_s <= t_m[-1])
    path_t, path = (None, None) if range_only else (gt_on_cam.t_s[span], gt_on_cam.positions[span])
    return EvalResult(metrics["name"], t_m, est, gt_pos, errors, ranges, offset, alignment, metrics, path_t, path)


def _attitude(p: Poses, q_gt: np.ndarray | None, m: np.ndarray, alignment: Alignment) -> dict | None:
    if q_gt is None or (p.quaternions is None and p.roll_rad is None):
        return None
    gt = q_gt[m]
    out = {}
    if p.quaternions is not None:
        q = p.quaternions[m]
        ok = np.all(np.isfinite(q), axis=1)
        q_al = np.full_like(q, np.nan)
        if ok.any():
            q_al[ok] = (Rotation.from_matrix(alignment.rotation) * Rotation.from_quat(q[ok])).as_quat()
        err = st.attitude_errors_deg(q_al, gt)
        if np.isfinite(err["angle"]).any():
            out["rotation"] = st.error_stats(err["angle"])
            out["roll_abs"] = st.error_stats(np.abs(err["roll"]))
            out["pitch_abs"] = st.error_stats(np.abs(err["pitch"]))
    if "roll_abs" not in out and p.roll_rad is not None and p.pitch_rad is not None:
        g_roll, g_pitch = st.roll_pitch_rad(gt)
        d_roll = np.degrees(st.wrap_angle(p.roll_rad[m] - g_roll))
        d_pitch = np.degrees(st.wrap_angle(p.pitch_rad[m] - g_pitch))
        if np.isfinite(d_roll).any():
            out["roll_abs"] = st.error_stats(np.abs(d_roll))
            out["pitch_abs"] = st.error_stats(np.abs(d_pitch))
    return out or None


def _detection(p: Poses, path: Path, settings: EvalSettings) -> dict:
    t_vis, visible = read_visibility(path, min_visible=settings.min_visible_leds)
    if p.window_t0_s is not None and p.window_t1_s is not None:
        return st.detection_rate_windows(t_vis, visible, p.window_t0_s, p.window_t1_s)
    # TUM poses carry no windows: a pose covers half the median spacing either side.
    half = 0.5 * float(np.median(np.diff(p.t_s))) if len(p) > 1 else 0.0
    return st.detection_rate(t_vis, visible, p.t_s - half, p.t_s + half)


def load_trajectory(path: str | Path, gt_format: GtFormat) -> Trajectory | GeodeticTrack:
    """Read a ground-truth file of any supported format (for reports and other tools)."""
    if gt_format not in GT_FORMATS:
        raise GroundTruthError(f"gt_format {gt_format!r} is not one of {', '.join(GT_FORMATS)}")
    return _load_ground_truth(Path(path), gt_format, EvalSettings(), None)[0]


def guess_gt_format(path: str | Path) -> GtFormat:
    """Ground-truth format from the file's content (:func:`evproc.gt.detect.guess_gt_format`)."""
    return detect_format(path)
