"""``evproc demo``: simulate, ingest, localize, evaluate and report one flight end to end."""

from __future__ import annotations

import argparse
import sys

COMMAND = "demo"
HELP = "run the whole pipeline on a simulated LED-marked UAV flight and print the accuracy"
DESCRIPTION = (
    "Simulate a short uvdar flight (EVT 3.0), ingest it, run the LED-constellation pipeline, evaluate "
    "it against the simulated NMEA RTK log with an estimated clock offset, and write an HTML report."
)
ORDER = 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", default="evproc-demo", help="demo folder (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="flight length, s")
    parser.add_argument("--seed", type=int, default=None, help="simulator seed")
    parser.add_argument("--workers", type=int, default=None, help="dask workers for the pipeline")
    parser.add_argument("--estimator", choices=["window", "batch"], default=None,
                        help="pose estimator of the run (default: the run's)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing demo folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    from evproc.demo import DemoSettings, demo

    over = {k: v for k, v in (("duration_s", args.duration), ("seed", args.seed), ("n_workers", args.workers),
                              ("estimator", args.estimator))
            if v is not None}
    result = demo(out_dir=args.output, settings=DemoSettings(**over), overwrite=args.overwrite,
                  progress=not args.no_progress, log=lambda m: print(m, file=sys.stderr, flush=True))
    print("\n".join(result.summary))
    return 0
