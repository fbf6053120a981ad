"""Fuzz the NMEA GGA/RMC reader (``evproc.gt.nmea.read_nmea``); see ``bench/fuzz_common.py``.

Usage: python bench/fuzz_nmea.py [--minutes 10] [--timeout-s 10] [--memory-mb 3072] [--engine auto]
"""

from fuzz_common import main, nmea_seeds, nmea_target

if __name__ == "__main__":
    main("nmea", nmea_target, nmea_seeds())
