"""``evproc report``: evaluate and write the self-contained HTML report plus ``metrics.json``."""

from __future__ import annotations

import argparse

from evproc.cli.evaluate_parser import add_common_arguments, run_evaluation, summary_lines

COMMAND = "report"
HELP = "write the HTML accuracy report (one page per flight, one per dataset) and metrics.json"
ORDER = 61


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="report folder (index.html)")


def run(args: argparse.Namespace) -> int:
    from evproc.eval.dataset import DatasetResult
    from evproc.eval.report import write_dataset_report, write_flight_report

    result = run_evaluation(args)
    writer = write_dataset_report if isinstance(result, DatasetResult) else write_flight_report
    page = writer(result, args.output)
    print("\n".join(summary_lines(result)))
    print(f"report: {page}")
    return 0
