"""``evproc ingest SRC [SRC ...] -o STORE.zarr``: decode recordings into a chunked zarr event store."""

from __future__ import annotations

import argparse
from pathlib import Path

from evproc.errors import ConfigError, EvprocError

COMMAND = "ingest"
HELP = "decode one or more recordings (any supported format) into a zarr event store"
ORDER = 10


def _geometry(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 640x480, got {text!r}") from None
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sources", nargs="+", metavar="SRC", help="recordings, concatenated in time order")
    parser.add_argument("-o", "--output", required=True, metavar="STORE.zarr", help="store to write")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing store")
    parser.add_argument("--on-corrupt", choices=("error", "skip"), default="error",
                        help="stop at the first corrupt word/line (default) or skip and count it")
    parser.add_argument("--chunk-events", type=int, default=None, metavar="N",
                        help="events per zarr chunk (default: StoreSettings.chunk_events)")
    parser.add_argument("--geometry", type=_geometry, default=None, metavar="WxH",
                        help="sensor size for formats that do not state it (text, npy, DSEC HDF5)")
    parser.add_argument("--topic", default=None, metavar="T",
                        help="ROS bags: the event topic to ingest (needed when the bag has several)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _import_quietly(sources: list[Path]) -> None:
    """Import what an ingest needs with the cyclic garbage collector off, then freeze what exists.

    Start-up is a large part of a whole-process ingest (1.1 CPU-s, 1.7 before these two measures,
    against 2.1 CPU-s for 100 M events past it): the imports create ~200 000 long-lived objects, and every full collection walks all
    of them, during the imports and after (numba's cache load, the store's creation): 0.3 CPU-s
    measured; frozen (``gc.freeze``), collections skip them. Numba probes SciPy's BLAS when
    its array maths first loads (``numba.np.arraymath``: ``import scipy.linalg``, 0.2-0.4 CPU-s);
    the ingest process never runs numba linear algebra, so the probe is answered with "no SciPy"
    (SciPy itself stays importable for anything else)."""
    import gc
    import sys

    gc.disable()
    try:
        if "scipy" not in sys.modules and "numba.np.arraymath" not in sys.modules:
            sys.modules["scipy"] = None  # makes `import scipy...` raise ImportError
            try:
                import numba.np.arraymath  # noqa: F401
            except ImportError:  # a numba without this module: nothing to skip
                pass
            finally:
                del sys.modules["scipy"]
        from evproc.io.detect import detect_reader

        for source in sources:  # only the readers these files need (h5py etc. stay unloaded)
            try:
                detect_reader(source)
            except (EvprocError, OSError):  # the ingest itself reports it, with the same message
                pass
        import evproc.ingest  # noqa: F401
    finally:
        gc.freeze()
        gc.enable()


def run(args: argparse.Namespace) -> int:
    _import_quietly([Path(s) for s in args.sources])
    from evproc.ingest import ingest
    from evproc.store import StoreSettings

    if args.chunk_events is not None and args.chunk_events < 1:
        raise ConfigError(f"--chunk-events must be >= 1, got {args.chunk_events}")
    settings = StoreSettings(chunk_events=args.chunk_events) if args.chunk_events else None
    result = ingest([Path(s) for s in args.sources], Path(args.output), overwrite=args.overwrite,
                    on_corrupt=args.on_corrupt, progress=not args.no_progress, store_settings=settings,
                    geometry=args.geometry, topic=args.topic)
    print(f"{result.path}: {result.events:,} events, {result.triggers:,} triggers, {result.skipped:,} skipped, "
          f"{result.seconds:.2f} s ({result.rate / 1e6:.1f} M events/s)")
    return 0
