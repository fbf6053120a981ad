"""The ``evproc`` command line: a thin layer that unpacks arguments into typed library calls.

Each command lives in ``evproc/cli/<name>_parser.py`` and defines ``COMMAND`` (its name),
``HELP`` (one line), ``ORDER`` (position in ``--help``), ``add_arguments(parser)`` and
``run(args) -> int``. Parser modules import only argparse-level things at module import time;
``run`` imports the library lazily so ``evproc --help`` stays fast.
"""
