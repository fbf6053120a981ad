"""``evproc demo``: the whole product on a simulated flight, end to end.

Simulate a short ``uvdar`` flight (written as EVT 3.0, so the real decoder path is exercised),
ingest the RAW file into an event store, run the LED-constellation pipeline on it, evaluate the
poses against the simulated NMEA RTK log with an *estimated* camera-to-GNSS clock offset, write
the HTML report, and return a summary (including how far the estimated offset is from the truth
that only the simulator knows).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from evproc.errors import GroundTruthError, OutputError
from evproc.yamlsafe import load_yaml


@dataclass(frozen=True)
class DemoSettings:
    """What the demo simulates and how it runs."""

    duration_s: float = 4.0
    """Length of the simulated flight, s."""
    seed: int = 7
    """Simulator seed (the whole demo is a function of it)."""
    trajectory: str = "circle"
    """Flight path of the simulated UAV (see ``evproc simulate --help``)."""
    n_workers: int | None = None
    """Dask workers for the pipeline (None: the run's default for this machine)."""
    estimator: str | None = None
    """Pose estimator of the run, 'window' or 'batch' (None: the run's default, RunConfig.estimator)."""


@dataclass(frozen=True)
class DemoResult:
    """Where everything went and the headline numbers."""

    out_dir: Path
    """The demo folder."""
    report: Path
    """The flight's HTML report."""
    stage_seconds: dict[str, float] = field(default_factory=dict)
    """Wall time per stage, s."""
    n_events: int = 0
    """Events ingested from the RAW file."""
    n_poses: int = 0
    """Poses the pipeline produced."""
    metrics: dict = field(default_factory=dict)
    """The evaluation's metrics (as in metrics.json)."""
    clock_offset_true_s: float = float("nan")
    """The simulator's hidden camera-to-GNSS clock offset, s."""
    summary: list[str] = field(default_factory=list)
    """Printable summary table lines."""


def demo(*, out_dir: str | Path, settings: DemoSettings | None = None, overwrite: bool = False,
         progress: bool = True, log: Callable[[str], None] | None = None) -> DemoResult:
    """Run the demo into ``out_dir`` (refuses a non-empty folder unless ``overwrite``)."""
    from evproc.cli.evaluate_parser import summary_lines
    from evproc.config import RunConfig, ScheduleSettings
    from evproc.eval.report import write_flight_report
    from evproc.evaluate import evaluate
    from evproc.ingest import ingest
    from evproc.run import run
    from evproc.sim.run import simulate
    from evproc.sim.scenes import make_scene

    settings = settings or DemoSettings()
    log = log or (lambda msg: None)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise OutputError(f"{out}: exists and is not empty (use --overwrite to replace the demo there)")
    out.mkdir(parents=True, exist_ok=True)
    sim_dir, store, run_dir, report_dir = out / "flight", out / "flight.zarr", out / "run", out / "report"
    seconds: dict[str, float] = {}

    def stage(name: str, fn):
        log(f"[{len(seconds) + 1}/5] {name} ...")
        t0 = time.perf_counter()
        value = fn()
        seconds[name] = time.perf_counter() - t0
        log(f"      {name}: {seconds[name]:.1f} s")
        return value

    base = make_scene("uvdar")
    scene = make_scene("uvdar", duration_s=settings.duration_s, seed=settings.seed,
                       trajectory=dataclasses.replace(base.trajectory, kind=settings.trajectory))
    stage("simulate", lambda: simulate(scene, sim_dir, raw=True, overwrite=True, progress=progress))
    ingested = stage("ingest", lambda: ingest([sim_dir / "recording.raw"], store, overwrite=True,
                                              progress=progress))
    schedule = ScheduleSettings() if settings.n_workers is None else ScheduleSettings(n_workers=settings.n_workers)
    config = RunConfig(output=run_dir, camera=sim_dir / "camchain.yaml", pipeline="constellation",
                       recording=store, marker=sim_dir / "marker.yaml", overwrite=True, schedule=schedule,
                       **({} if settings.estimator is None else {"estimator": settings.estimator}))
    ran = stage("localize", lambda: run(config=config, log=log))
    result = stage("evaluate", lambda: evaluate(
        poses=run_dir / "poses.parquet", ground_truth=sim_dir / "gnss.nmea", gt_format="nmea",
        camera_pose=sim_dir / "camera_pose.yaml", clock_offset="estimate",
        visibility=sim_dir / "visibility.csv", name="demo-uvdar"))
    report = stage("report", lambda: write_flight_report(result, report_dir))
    truth = load_yaml(sim_dir / "truth.yaml", GroundTruthError)
    true_offset = float(truth["clock_offset_s"])
    lines = summary_lines(result)
    cov = result.metrics.get("coverage_2_leds")
    if cov:
        lines.append(f"coverage: {100 * cov['rate']:.1f} % of the {cov['n_visible']} windows with >= 2 LEDs visible "
                     f"have a pose ({config.estimator} estimator)")
    lines.append(f"clock offset: estimated {result.offset.offset_s:.4f} s, true {true_offset:.4f} s "
                 f"(error {abs(result.offset.offset_s - true_offset) * 1e3:.1f} ms)")
    lines.append("stages: " + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items()))
    lines.append(f"report: {report}")
    return DemoResult(out_dir=out, report=Path(report), stage_seconds=seconds, n_events=ingested.events,
                      n_poses=ran.n_poses, metrics=result.metrics, clock_offset_true_s=true_offset,
                      summary=lines)
