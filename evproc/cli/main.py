"""Entry point: discovers ``*_parser.py`` command modules and maps known errors to one line."""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
from types import ModuleType

import evproc.cli as cli_pkg
from evproc import __version__
from evproc.errors import EvprocError


def _command_modules() -> list[ModuleType]:
    mods = []
    for info in pkgutil.iter_modules(cli_pkg.__path__):
        if info.name.endswith("_parser"):
            mods.append(importlib.import_module(f"evproc.cli.{info.name}"))
    return sorted(mods, key=lambda m: (getattr(m, "ORDER", 100), m.COMMAND))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="evproc",
        description="Find blinking LEDs in event-camera recordings, solve UAV poses, "
        "and measure their accuracy against GNSS/RTK or motion-capture ground truth.",
    )
    parser.add_argument("--version", action="version", version=f"evproc {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.COMMAND, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show full tracebacks on errors")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Before numpy loads (the parsers import it): numpy maths in the CLI process is element-wise
    # or 3x3 (norms, rotations), and evproc parallelizes with processes and writer threads, so
    # OpenBLAS's thread pool only spins while the process starts: 0.25 of the 3.4 CPU-s of a
    # whole-process ingest of 100 M events; the demo's wall time is unchanged. Dask workers get
    # the same setting from cluster.workers. A value the user set wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help(sys.stderr)
        return 2
    debug = bool(getattr(args, "debug", False))
    try:
        return int(args._run(args) or 0)
    except EvprocError as exc:
        if debug:
            raise
        print(f"evproc {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"evproc {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        # Unwritable directories, disk full, missing files: one line, not a traceback.
        if debug:
            raise
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"evproc {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
