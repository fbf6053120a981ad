"""Fuzz the EVT 2.0 decoder (``evproc.io.evt2.Evt2Reader``); see ``bench/fuzz_common.py``.

Usage: python bench/fuzz_evt2.py [--minutes 10] [--timeout-s 10] [--memory-mb 3072] [--engine auto]
"""

from fuzz_common import HEADERS, main, raw_seeds, raw_target

from evproc.io.evt2 import Evt2Reader
from evproc.io.evt2_writer import Evt2Writer

if __name__ == "__main__":
    main("evt2", raw_target(Evt2Reader, HEADERS["evt2"]), raw_seeds(Evt2Writer, "evt2"))
