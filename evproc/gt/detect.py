"""Ground-truth format from a file's content, not its name or first line.

In order: ROS bags (a folder, ``.bag``/``.mcap``/``.db3``, or their magic bytes); NMEA (a GGA
sentence with a valid checksum anywhere in the first ``HEAD_BYTES``, binary bytes around it
allowed); then text: comment and blank lines are read past, header lines are matched against
the spellings the benchmarks write, and the first data lines are scored (column count,
separator, integer-nanosecond or decimal-second stamps). Headers seen in the wild:

- TUM (evo, TUM RGB-D): ``# timestamp tx ty tz qx qy qz qw``, ``#timestamp tx ty tz qx qy qz qw``,
  ``# timestamp(s) tx ty tz qx qy qz qw``; rpg_trajectory_evaluation: ``# time x y z qx qy qz qw``;
  evproc's own ``# t_s tx ty tz qx qy qz qw``;
- EuRoC: ``#timestamp [ns],p_RS_R_x [m],...`` (vicon0, leica0), ``#timestamp, p_RS_R_x [m], ...``
  (state_groundtruth_estimate0);
- GNSS CSV: a header naming latitude and longitude columns.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from evproc.errors import GroundTruthError
from evproc.gt.nmea_scan import find_sentences

HEAD_BYTES = 64 * 1024
"""Bytes of a file looked at to tell its format, B."""
DATA_LINES = 20
"""Data lines scored at most."""
_BAG_SUFFIXES = (".bag", ".mcap", ".db3")
_BAG_MAGIC = (b"#ROSBAG V2.0", b"\x89MCAP0\r\n", b"SQLite format 3\x00")
_TUM_HEADER = re.compile(r"^(timestamp|time|t|stamp)(_s|\s*\[s\]|\s*\(s\))?\s*,?\s*(t?x|p_?x)\b", re.I)
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_LAT_LON = re.compile(r"\blat(itude|_deg)?\b.*\blon(gitude|_deg)?\b", re.I)


def _header_format(line: str) -> str | None:
    """Format named by one header or comment line (without its '#'), or None."""
    s = line.strip()
    if "p_RS_R_x" in s or re.match(r"^timestamp\s*\[ns\]", s, re.I):
        return "euroc"
    if _TUM_HEADER.match(s) and re.search(r"\bqw\b", s, re.I):
        return "tum"
    if "," in s and _LAT_LON.search(s.replace(",", " , ")):
        return "csv"
    return None


def _score_data(rows: list[list[str]]) -> str | None:
    """Format the first data rows look like, or None."""
    if not rows or not all(_NUMBER.match(v) for r in rows for v in r):
        return None
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        return None
    width = widths.pop()
    stamps_int_ns = all(r[0].isdigit() and len(r[0]) >= 16 for r in rows)
    if stamps_int_ns and width in (4, 8, 17):
        return "euroc"
    if width == 8:
        return "tum"
    return None


def _describe(rows: list[list[str]]) -> str:
    if not rows:
        return "no data lines"
    widths = sorted({len(r) for r in rows})
    if widths == [12]:
        return "12 numbers per line (a KITTI pose file: no times, not ground truth evproc can align)"
    if widths == [1]:
        return "1 number per line (a list of times, no poses)"
    return f"data lines with {'/'.join(map(str, widths))} columns"


def guess_gt_format(path: str | Path) -> str:
    """'nmea', 'csv', 'bag', 'tum' or 'euroc' from the content of ``path``; GroundTruthError if none fits."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in _BAG_SUFFIXES:
        return "bag"
    try:
        with open(path, "rb") as fh:
            head = fh.read(HEAD_BYTES)
    except OSError as exc:
        raise GroundTruthError(f"{path}: cannot read ({exc.strerror})") from None
    if head.startswith(_BAG_MAGIC):
        return "bag"
    buf = np.frombuffer(head, np.uint8)
    s = find_sentences(buf, max_sentence_bytes=256)
    kinds = {bytes(head[a + 3:a + 6]) for a in s.start[s.valid].tolist()}
    if b"GGA" in kinds:
        return "nmea"
    binary = int(np.count_nonzero((buf < 9) | ((buf > 13) & (buf < 32)))) if buf.size else 0
    lines = head.decode("utf-8", "replace").splitlines()
    if len(head) == HEAD_BYTES and lines:
        lines = lines[:-1]  # the last line may be cut
    rows: list[list[str]] = []
    for line in lines:
        t = line.strip()
        if not t:
            continue
        if t.startswith("#") or t.startswith("%"):
            if not rows and (fmt := _header_format(t.lstrip("#% "))):
                return fmt
            continue
        if not rows and not _NUMBER.match(re.split(r"[,\s]+", t)[0]) and (fmt := _header_format(t)):
            return fmt  # a header line without '#'
        rows.append([v for v in re.split(r"[,\s]+", t) if v])
        if len(rows) >= DATA_LINES:
            break
    fmt = _score_data(rows)
    if fmt:
        return fmt
    what = (f"{binary} binary bytes and no NMEA GGA sentence with a valid checksum" if binary
            else f"no NMEA GGA sentence, no TUM/rpg/EuRoC/GNSS-CSV header, {_describe(rows)}")
    raise GroundTruthError(f"{path}: cannot tell the ground-truth format (looked at the first {len(head)} B: "
                           f"{what}; TUM needs 8 columns t x y z qx qy qz qw, EuRoC integer-ns stamps); pass "
                           "--gt-format")
