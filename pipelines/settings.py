"""Settings of every pipeline, in one place (frozen dataclasses; each field's docstring gives its unit).

The run configuration (:mod:`evproc.config`) is built from these; kernels' own settings are
derived from them inside the pipelines, so no default is repeated anywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass(frozen=True)
class PoseSettings:
    """Pose from LED bearings (P3P with 3 LEDs, PnP with 4+)."""

    max_residual_px: float = 4.0
    """Largest RMS reprojection residual of an accepted pose, px."""
    pnp_iterations: int = 10
    """Gauss-Newton/LM iterations of the PnP refinement, iterations."""
    min_facing_cos: float = -0.75
    """Least cosine between an LED's emission axis and its direction to the camera in a plausible pose
    (the X500 arm groups emit in two lobes about the arm axis, so slightly negative), 1."""
    ambiguity_ratio: float = 2.0
    """A second solution whose score is within this factor of the best flags the pose ambiguous, 1."""


PAPER_WINDOW_FRAMES = 20
"""The ring papers' FIFO buffer: 20 frames (ring-marker-localization.txt Sec. III-A)."""


@dataclass(frozen=True)
class RingSettings:
    """Ring-marker pipeline (ring-marker papers: band-pass -> clean-up -> largest ring -> pose)."""

    output_hz: float = 10.0
    """Output windows per second (the papers report 10 Hz), Hz."""
    frame_us: int = 4_000
    """Binary event-frame time, us (papers: Celex frame time 4 ms)."""
    window_frames: int = PAPER_WINDOW_FRAMES
    """Frames summed per band-pass window (papers' W), frames."""
    f_lo_hz: float = 30.0
    """Lowest blink rate passed, Hz (papers' lower threshold around the 40 Hz ring)."""
    f_hi_hz: float = 55.0
    """Highest blink rate passed, Hz."""
    frame_runs: bool = False
    """Band-pass count n: the runs of consecutive binary frames with events (the times the pixel
    changed, ring-marker-localization.txt Sec. IV-A) instead of the frames. A bright ring's edge lasts
    2.5-4 ms and straddles a 4 ms frame boundary in about half the edges; counted twice, a far ring's
    pixels measure 60-90 Hz, out of the band (the steep view at 20-23 m: 43-47 % of windows with a pose
    by frames, 80-100 % by runs). Hot pixels then pass too; ``ring_candidates.on_ellipse`` keeps them out
    of the ring's group. Off by default: the fuller band moves the shallow view's 24 m windows that take
    the band's ellipse (``papers_key_points``/``conic_scale: auto``), median 3.8 -> 5.0 % (bench/RESULTS.md,
    2026-12-18)."""
    median_px: int = 0
    """Median filter side, px (0 skips; papers: median then dilation, 3). Off by default: it erases the
    1-2 px wide image of a far ring, and the candidates' event-time frequency rejects what it removed."""
    erosion_px: int = 0
    """Erosion side, px (0 skips)."""
    dilation_px: int = 5
    """Dilation side, px (0 skips); closes the gaps between the ring's LEDs."""
    min_area_px: int = 20
    """Smallest ring component kept, px."""
    midline_angles: int = 64
    """Conic method: fit the ellipse to the ring band's mid-line sampled in this many angular sectors
    (0: to all ring pixels, which biases the range on thick ring images), sectors."""
    method: Literal["conic", "papers"] = "conic"
    """Position from the exact conic (ellipse -> circle pose) or the papers' eq. (1)-(8)."""
    dot_radius: bool = True
    """Papers' method: move the extreme pixels X_L, X_R inwards by the LED dot's image radius measured
    at each end of the band (``ring_dot.tip_dot_radius``) before eq. (1)-(7); the extreme pixels of a
    nearly edge-on ring lie a dot radius beyond its LED circle (range 10-15 % short without it)."""
    dot_radius_band: bool = True
    """Both methods, with ``dot_radius``: at each tip the larger of the tip walk's dot radius and the
    band's (``ring_dot.band_dot_radius``: the smaller of half the shortest pixel runs across it and its
    thickness profile less the branches' separation), for the tips and for the ``auto`` switches: the far
    ring's sparse tips leave the walk at 0-1.9 px where the dot is ~2.2 px (steep view, 20 m: range 5-17 %
    short without it)."""
    motion_compensation: bool = True
    """Both methods: key points and conic from the ring's events moved to the window's mid time along its
    image velocity (burst centroids over the window, ``pipelines.ring_motion``), not from the union of its
    positions over the window (~20 px wider along the motion at 3.8 m and 1.5 m/s)."""
    min_compensated_edges: float = 1.0
    """A pixel of the motion-compensated ring image needs at least this many moved events per blink edge
    of the window (2 f x window edges; a pixel the ring covers fires at each), events per edge."""
    papers_bearing: bool = True
    """Papers' method: the ring centre on the camera model's ray through the key points' mid-point
    (X_O, Y_O) at the eq. (7) range, instead of eq. (5), (6), (8) (whose y = rho sin(phi) sin(theta)
    vanishes on the image's vertical centre line)."""
    papers_key_points: Literal["auto", "tips"] = "auto"
    """Papers' method: ``tips``, the extreme pixels (dot-corrected with ``dot_radius``); ``auto``, per
    window as ``conic_scale: auto``: those, unless the ring's own tip radius of curvature exceeds the
    dot radius the tip walk leaves, then the major-axis terminals of the ellipse through the
    band-passed pixels' mid-line (``midline_angles``; ``ring_pose.band_key_points``), eq. (7) on their
    distance."""
    conic_scale: Literal["auto", "tips", "plane"] = "auto"
    """Conic method's scale: ``tips``, the dot-corrected X_L, X_R rays cut by the ring plane (the
    diameter across the line of sight); ``plane``, the circle fitted to all ring rays cut by the plane
    (ill-conditioned for a ring seen nearly edge-on: its normal comes from a minor axis of a few px);
    ``auto``, per window: ``tips`` unless the ring's own tip radius of curvature exceeds the dot radius
    the tip walk leaves (the ring shows its hole, the walk no longer measures the dot), then ``plane``
    on the band-passed pixels before motion compensation."""
    max_size_disagreement: float = 0.35
    """Conic method: no pose when the two scales disagree by more than this fraction (0 disables):
    with ``conic_scale: tips`` the circle of all rays on the plane against the tips' diameter (a wrong
    normal); with ``plane`` its range against the papers' eq. (7) range from the dot-corrected key
    points, 1."""
    max_pixels: int = 65_536
    """Active pixels per window (capacity), px."""
    max_components: int = 64
    """Components per window (capacity), components."""
    min_bucket_events: int = 65_536
    """Smallest padded window length, events (small windows share one compiled program)."""
    prior_normal_cam: tuple[float, float, float] = (0.0, -1.0, 0.0)
    """Expected ring normal in the camera frame (conic method's two-fold choice; default: ring level,
    camera upright), unit vector."""
    track_gate_px: float = 40.0
    """A valid candidate whose centroid lies within this of the previous window's ring is the ring even
    when another valid one has more events (0: always the one with most events); a window without a
    ring resets it, px."""
    freq_tolerance: float = 0.04
    """Candidate frequency from event times: relative distance from the ring's still accepted, 1
    (a 43 Hz beacon is 7.5 % from 40 Hz)."""
    min_periods: int = 3
    """Agreeing burst-to-burst periods a candidate needs to get a frequency, periods."""
    min_coherence: float = 0.1
    """Least |S(f)|^2 / n^2 of a candidate's signed events at the ring frequency (1 = square wave), 1."""
    burst_us: int = 1_000
    """Half-width of the time window that gathers one edge's events of a candidate, us."""
    min_burst_events: int = 3
    """Events of one candidate and polarity within +-burst_us for an event to count (not noise), events."""
    burst_false_alarm: float = 1e-3
    """Chance that a candidate's background events (its median events per 2 burst_us, Poisson) reach the
    burst floor, which is at least ``min_burst_events`` (``ring_candidates.burst_floor``), 1."""
    min_freq_events: int = 4_096
    """Smallest padded length of the candidates' events in the frequency stage, events."""
    max_dot_events: int = 64
    """A component too sparse for a frequency joins a ring candidate (a dot of a far ring) only with at
    most this many events; a larger one that blinks at no steady rate is rejected, events."""
    min_centre_veto_px: int = 1
    """A ring whose ellipse centre has at least this many vetoed pixels in its 3 x 3 neighbourhood (a
    beacon behind the ring) gives no ring, px. 2 lets a ring whose centre pixel alone measures a rate
    just off its own (41.8 Hz, the steep 10 m scene with ``frame_runs``) give its pose, but by frames a
    sparse far ring over the beacon (20 m) then gave a wrong one."""
    group_gap_px: float = 16.0
    """Components at the ring frequency whose boxes are this close form one candidate (dots of a far ring), px."""
    max_fit_residual: float = 0.3
    """Largest RMS Sampson distance of a candidate's pixels to its ellipse over the major semi-axis, 1."""
    fit_blur_px: float = 2.0
    """Pixel quantisation and blur allowed on top of max_fit_residual (residual <= max_fit_residual +
    fit_blur_px / semi-major axis: a far ring of 20 pixels fits no better), px."""
    hollow_radius: float = 0.4
    """Hollow test: the ellipse shrunk to this fraction of its size is the ring's hole (less where the
    band's thickness leaves a smaller one: half of that), 1."""
    max_hollow_fill: float = 0.25
    """Largest fraction of band-passed pixels in the hole (a solid blob fills ~all of it), 1."""
    min_hollow_px: float = 4.0
    """The hollow test applies when the ellipse's minor semi-axis is at least this (a thin ring shows no hole), px."""
    min_hollow_aspect: float = 0.2
    """... and its minor / major axis ratio at least this (a ring seen nearly edge-on hides its hole
    behind its own band; a solid blob is round), 1."""
    shape_sectors: int = 16
    """Angular sectors of the fill test, sectors."""
    min_sector_fill: float = 0.6
    """Least fraction of angular sectors holding a candidate pixel, 1."""
    min_radius_px: float = 3.0
    """Smallest semi-major axis of a ring candidate, px."""
    min_range_m: float = 0.5
    """Nearest range the candidate's size may imply (known diameter), m."""
    max_range_m: float = 100.0
    """Farthest range the candidate's size may imply, m."""


@dataclass(frozen=True)
class ConstellationSettings:
    """LED-constellation pipeline (thesis / UVDAR: frequency identity -> P3P / PnP)."""

    output_hz: float = 50.0
    """Output windows per second, Hz."""
    window_us: int = 20_000
    """Events per output window, us (>= min_periods + 1 periods of the slowest LED)."""
    band_tolerance: float = 0.3
    """Pixel band-pass: relative distance of a pixel's frequency from some LED frequency, 1."""
    freq_tolerance: float = 0.08
    """Blob identity: relative distance of the blob's dominant frequency from its LED's, 1."""
    min_periods: int = 3
    """Agreeing inter-burst periods a pixel needs to get a frequency, periods."""
    min_coherence: float = 0.15
    """Least |S(f)|^2 / n^2 at the assigned LED frequency (1 = perfect square wave), 1."""
    merge_radius_px: float = 8.0
    """Blobs of one LED closer than this to its strongest blob are merged (split LED images), px."""
    min_blob_events: int = 8
    """Events a blob needs in the window, events."""
    max_pixels: int = 2_048
    """Smallest pixel capacity of a window, px: a window whose candidate pixels (those that can pass
    the interval test; 500-1000 at EVK4 rates, ~19 M ev/s) exceed it runs in the next larger
    layout, so the pixel list never overflows (bench/scale.py, docs/cluster.md)."""
    min_bucket_events: int = 16_384
    """Smallest padded window length after the pixel pre-filter, events (small windows share one
    compiled program)."""
    max_blobs: int = 64
    """Blobs per window (capacity), blobs; more set flag bit 3 (EVK4-rate windows hold ~30)."""
    batch_windows: int = 1
    """Windows of one layout detected in one batched call; 1 on CPUs (padding rows cost as much as
    real ones), more pays on GPUs, windows."""
    spectrum_bin_us: int = 10
    """Bin width of the blob spectrum, us (Nyquist 50 kHz)."""
    pose: PoseSettings = field(default_factory=PoseSettings)
    """Pose solver settings."""


@dataclass(frozen=True)
class StereoSettings:
    """Stereo pipeline: per-camera detections -> triangulation."""

    source: Literal["constellation", "ring", "csv"] = "constellation"
    """Where per-camera detections come from: a pipeline run on each camera, or a CSV file."""
    detections_csv: str | None = None
    """CSV of external detections (t_us,cam,x_px,y_px[,led_id]) when source is 'csv'."""
    max_dt_us: int = 0
    """Largest time difference of two CSV detections paired across cameras, us."""
    method: Literal["dlt", "midpoint"] = "dlt"
    """Triangulation method."""
    max_residual_px: float = 3.0
    """Largest RMS reprojection residual of an accepted point, px."""
