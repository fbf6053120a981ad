"""Ground-truth side throughput: the NMEA parser against pynmea2, FFT cross-correlation against direct.

1. A GGA+RMC log of ``--fixes`` epochs (with a few bad checksums) is parsed by evproc's vectorized
   reader and, line by line, by pynmea2 (the reference, measured in the same run).
2. The clock-offset search of ``--seconds`` of range signal at 20 ms steps over every lag, by the
   FFT masked correlation evproc uses against the direct O(N * lags) Pearson sums.

Usage: python bench/evaluation.py [--fixes N] [--seconds S]
"""

from __future__ import annotations

import argparse
import datetime as dt
import tempfile
import time
from pathlib import Path

import numpy as np
import pynmea2

from evproc.gt.nmea import read_nmea
from evproc.gt.timealign import _masked_corr


def _log(path: Path, n: int, rng: np.random.Generator) -> None:
    t0 = dt.datetime(2025, 6, 1, 23, 0, tzinfo=dt.timezone.utc)
    lines = []
    for k in range(n):
        t = t0 + dt.timedelta(seconds=0.1 * k)
        tod = t.strftime("%H%M%S.") + f"{t.microsecond // 10000:02d}"
        lat, lon = f"4807.{rng.integers(0, 10**7):07d}", f"01131.{rng.integers(0, 10**7):07d}"
        lines.append(str(pynmea2.RMC("GP", "RMC", (tod, "A", lat, "N", lon, "E", "0.5", "10.0",
                                                   t.strftime("%d%m%y"), "", ""))))
        lines.append(str(pynmea2.GGA("GP", "GGA", (tod, lat, "N", lon, "E", "4", "12", "0.7", "500.1", "M", "47.0",
                                                   "M", "", ""))))
    for k in rng.integers(0, len(lines), max(1, n // 1000)):
        lines[k] = lines[k][:-2] + "00"
    path.write_text("\r\n".join(lines) + "\r\n")


def _pynmea2(path: Path) -> int:
    kept = 0
    with open(path) as fh:
        for line in fh:
            try:
                msg = pynmea2.parse(line.strip(), check=True)
            except (pynmea2.ParseError, pynmea2.ChecksumError):
                continue
            if msg.sentence_type == "GGA" and msg.gps_qual == 4:
                _ = (msg.latitude, msg.longitude, float(msg.altitude) + float(msg.geo_sep), msg.timestamp)
                kept += 1
    return kept


def _direct_corr(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = a.size
    out = np.full(b.size - n + 1, np.nan)
    for k in range(out.size):
        w = b[k:k + n]
        m = np.isfinite(a) & np.isfinite(w)
        if m.sum() > 2:
            out[k] = np.corrcoef(a[m], w[m])[0, 1]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fixes", type=int, default=50_000, help="GNSS epochs in the log (GGA + RMC each)")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the range signal, s")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.nmea"
        _log(path, args.fixes, rng)
        read_nmea(path)  # first call pays pyarrow's lazy imports; time the warm run
        t = time.perf_counter()
        track, stats = read_nmea(path)
        t_ev = time.perf_counter() - t
        t = time.perf_counter()
        kept = _pynmea2(path)
        t_ref = time.perf_counter() - t
        mb = path.stat().st_size / 1e6
    assert kept == stats.kept == len(track), (kept, stats.kept)
    print(f"NMEA {2 * args.fixes} sentences (~{mb:.1f} MB): evproc {t_ev:.3f} s, pynmea2 {t_ref:.3f} s, "
          f"ratio {t_ref / t_ev:.1f}x faster")

    n = int(args.seconds / 0.02)
    a = np.sin(np.arange(n) * 0.02 * 0.7) + rng.normal(0, 0.05, n)
    b = np.concatenate([np.full(n // 2, np.nan), np.sin(np.arange(2 * n) * 0.02 * 0.7), np.full(n // 2, np.nan)])
    a[rng.random(n) < 0.1] = np.nan
    t = time.perf_counter()
    r_fft, _ = _masked_corr(a, b)
    t_fft = time.perf_counter() - t
    t = time.perf_counter()
    r_dir = _direct_corr(a, b)
    t_dir = time.perf_counter() - t
    ok = np.isfinite(r_dir)
    print(f"xcorr {n} samples x {r_fft.size} lags: FFT {t_fft:.4f} s, direct {t_dir:.3f} s, ratio "
          f"{t_dir / t_fft:.0f}x faster, max |diff| {np.max(np.abs(r_fft[ok] - r_dir[ok])):.1e}")


if __name__ == "__main__":
    main()
