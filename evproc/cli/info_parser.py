"""``evproc info PATH``: events, duration, rates, geometry, header and triggers of a store or raw file."""

from __future__ import annotations

import argparse
import json

COMMAND = "info"
HELP = "summarize an event store or a raw recording (events, duration, rates, geometry, header)"
ORDER = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="a STORE.zarr directory or a recording (EVT3/EVT2/DAT/HDF5/AEDAT4/text/npy)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    parser.add_argument("--verify", action="store_true",
                        help="stores: read every chunk and check its crc32c, value ranges and the ms index")
    parser.add_argument("--on-corrupt", choices=("error", "skip"), default=None,
                        help="raw files: stop at corrupt data (default) or skip and count it")


def run(args: argparse.Namespace) -> int:
    from evproc.info import info
    from evproc.io.base import ReaderSettings

    settings = ReaderSettings(on_corrupt=args.on_corrupt) if args.on_corrupt else None
    result = info(args.path, settings=settings, verify=args.verify)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print("\n".join(result.lines()))
    return 0
