"""Fuzz the EVT 3.0 decoder (``evproc.io.evt3.Evt3Reader``); see ``bench/fuzz_common.py``.

Usage: python bench/fuzz_evt3.py [--minutes 10] [--timeout-s 10] [--memory-mb 3072] [--engine auto]
"""

from fuzz_common import HEADERS, main, raw_seeds, raw_target

from evproc.io.evt3 import Evt3Reader
from evproc.io.evt3_writer import Evt3Writer

if __name__ == "__main__":
    main("evt3", raw_target(Evt3Reader, HEADERS["evt3"]), raw_seeds(Evt3Writer, "evt3"))
