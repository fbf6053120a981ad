"""Fuzz the DAT (Event2d) decoder (``evproc.io.dat.DatReader``); see ``bench/fuzz_common.py``.

Usage: python bench/fuzz_dat.py [--minutes 10] [--timeout-s 10] [--memory-mb 3072] [--engine auto]
"""

from fuzz_common import HEADERS, main, raw_seeds, raw_target

from evproc.io.dat import DatReader
from evproc.io.dat_writer import DatWriter

if __name__ == "__main__":
    main("dat", raw_target(DatReader, HEADERS["dat"]), raw_seeds(DatWriter, "dat"))
