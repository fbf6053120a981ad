"""``evproc evaluate``: accuracy of poses against GNSS/RTK or motion-capture ground truth (evo_ape style)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from evproc.errors import ConfigError

COMMAND = "evaluate"
HELP = "compare poses with ground truth: ATE, range error, error vs range, CDF, detection rate"
ORDER = 60


def _offset(text: str):
    if text in ("auto", "estimate"):
        return "estimate"
    if text == "pps":
        return "pps"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--clock-offset must be auto, pps or seconds, not {text!r}") from None


def _qualities(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--gnss-quality must be integers like 4 or 4,5, not {text!r}") from None


def _settings(args: argparse.Namespace):
    """EvalSettings with only the options the user gave replaced (defaults live in the dataclass)."""
    from evproc.evaluate import EvalSettings

    s = EvalSettings()
    if args.gnss_quality is not None:
        s = dataclasses.replace(s, nmea=dataclasses.replace(s.nmea, qualities=args.gnss_quality))
    if args.max_gap_s is not None:
        s = dataclasses.replace(s, max_gap_s=args.max_gap_s)
    if args.xcorr_signal is not None:
        s = dataclasses.replace(s, xcorr_signal=args.xcorr_signal)
    if args.date is not None:
        s = dataclasses.replace(s, nmea=dataclasses.replace(s.nmea, date=args.date))
    return s


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Inputs shared by ``evaluate`` and ``report``."""
    from evproc.eval.names import ALIGN_MODES, GT_FORMATS, XCORR_SIGNALS

    parser.add_argument("poses", nargs="?", help="poses.parquet or poses.tum (omit with --manifest)")
    parser.add_argument("--gt", help="ground-truth file (NMEA, GNSS CSV, ROS bag, TUM, EuRoC CSV)")
    parser.add_argument("--gt-format", choices=GT_FORMATS, help="ground-truth format (default: from content)")
    parser.add_argument("--gt-topic", help="bag topic to read (default: the only usable one)")
    parser.add_argument("--camera-pose", help="camera_pose.yaml (needed for GNSS ground truth)")
    parser.add_argument("--clock-offset", type=_offset, default="estimate",
                        help="auto (cross-correlate range), pps (trigger edges of --store) or SECONDS "
                             "(t_gt = t_cam + offset)")
    parser.add_argument("--store", help="event store with PPS trigger events (for --clock-offset pps)")
    parser.add_argument("--visibility", help="visibility.csv for the detection rate")
    parser.add_argument("--align", choices=ALIGN_MODES, default="none", help="Umeyama alignment before errors")
    parser.add_argument("--camera", help="camera entry of camera_pose.yaml's 'cameras' (stereo: cam1)")
    parser.add_argument("--gnss-quality", type=_qualities, metavar="Q[,Q...]",
                        help="GGA fix qualities kept (default: the best present, 4 = RTK fixed when any)")
    parser.add_argument("--date", metavar="YYYY-MM-DD",
                        help="UTC date of the first fix, for NMEA logs without RMC or ZDA sentences")
    parser.add_argument("--max-gap-s", type=float, metavar="S",
                        help="do not interpolate ground truth across gaps longer than S seconds")
    parser.add_argument("--xcorr-signal", choices=XCORR_SIGNALS,
                        help="motion signal cross-correlated by --clock-offset auto (default: range)")
    parser.add_argument("--name", help="flight name in the report (default: the poses' folder)")
    parser.add_argument("--manifest", help="dataset.yaml: evaluate many flights and pool their statistics")


def run_evaluation(args: argparse.Namespace):
    """The library call the arguments describe: a flight (EvalResult) or a dataset (DatasetResult)."""
    from evproc.eval.dataset import evaluate_dataset
    from evproc.evaluate import evaluate, guess_gt_format

    if args.manifest:
        if args.poses or args.gt:
            raise ConfigError("give either --manifest or POSES --gt, not both")
        return evaluate_dataset(manifest=args.manifest, settings=_settings(args))
    if not args.poses or not args.gt:
        raise ConfigError("need POSES and --gt FILE (or --manifest dataset.yaml)")
    return evaluate(poses=args.poses, ground_truth=args.gt, gt_format=args.gt_format or guess_gt_format(args.gt),
                    camera_pose=args.camera_pose, clock_offset=args.clock_offset, align=args.align,
                    visibility=args.visibility, store=args.store, gt_topic=args.gt_topic, camera=args.camera,
                    name=args.name, settings=_settings(args))


def _rate(v: float) -> str:
    return "-" if v != v else f"{v:.3f}"


def _sigma(v: float) -> str:
    return "" if v != v else f" +- {v * 1e3:.2f} ms"


def summary_lines(result) -> list[str]:
    """A short plain-text table of a flight or dataset result."""
    from evproc.eval.dataset import DatasetResult, flight_row

    rows = result.table if isinstance(result, DatasetResult) else [flight_row(result)]
    lines = [f"{'flight':<16} {'n':>6} {'ATE rmse':>9} {'mean':>8} {'median':>8} {'max':>8} "
             f"{'range MAE':>9} {'rel %':>6} {'detect':>6}  clock offset"]
    for r in rows:
        lines.append(f"{r['name'][:16]:<16} {r['n']:>6d} {r['ate_rmse_m']:>9.4f} {r['ate_mean_m']:>8.4f} "
                     f"{r['ate_median_m']:>8.4f} {r['ate_max_m']:>8.4f} {r['range_mae_m']:>9.4f} "
                     f"{r['range_relative_pct']:>6.2f} {_rate(r['detection_rate']):>6}  "
                     f"{r['clock_offset_s']:.4f} s{_sigma(r['clock_sigma_s'])} ({r['clock_method']})")
    if isinstance(result, DatasetResult):
        p = result.pooled
        lines.append(f"{'POOLED':<16} {p['ate_m']['n']:>6d} {p['ate_m']['rmse']:>9.4f} {p['ate_m']['mean']:>8.4f} "
                     f"{p['ate_m']['median']:>8.4f} {p['ate_m']['max']:>8.4f} {p['range']['mae_m']:>9.4f} "
                     f"{p['range']['relative_mean_pct']:>6.2f}")
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("--report", metavar="DIR", help="also write the HTML report and metrics.json here")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    from evproc.eval.dataset import DatasetResult
    from evproc.eval.report import json_safe, write_dataset_report, write_flight_report

    result = run_evaluation(args)
    is_dataset = isinstance(result, DatasetResult)
    if args.report:
        page = (write_dataset_report if is_dataset else write_flight_report)(result, args.report)
        print(f"report: {page}", file=sys.stderr)
    if args.json:
        print(json.dumps(json_safe(result.to_dict() if is_dataset else result.metrics), indent=2))
    else:
        if not is_dataset:
            print(result.metrics["clock_offset"]["description"])
        print("\n".join(summary_lines(result)))
    return 0
