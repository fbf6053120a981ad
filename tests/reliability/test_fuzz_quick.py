"""A few hundred fuzz inputs per decoder in the default run (the long runs are bench/fuzz_*.py).

The targets and seeds are the bench harnesses' own (``bench/fuzz_common.py``): anything but an
EvprocError fails, and so does a broken output invariant or a decode that depends on the read
size. Below them, minimal reproducers of what the long runs found.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

import evproc
from evproc.errors import DecodeError
from evproc.io.dat import DatReader
from evproc.io.dat_writer import DatWriter
from evproc.io.evt2 import Evt2Reader
from evproc.io.evt2_writer import Evt2Writer
from evproc.io.evt3 import Evt3Reader
from evproc.io.evt3_writer import Evt3Writer

sys.path.insert(0, str(Path(evproc.__file__).resolve().parent.parent / "bench"))
import fuzz_common as fc  # noqa: E402

QUICK = settings(max_examples=150, deadline=2000, database=None, derandomize=False,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

RAW = {"evt3": (Evt3Reader, Evt3Writer), "evt2": (Evt2Reader, Evt2Writer), "dat": (DatReader, DatWriter)}


@pytest.mark.parametrize("fmt", sorted(RAW))
def test_raw_decoders_survive_fuzzing(fmt):
    reader_cls, writer_cls = RAW[fmt]
    target = fc.raw_target(reader_cls, fc.HEADERS[fmt])
    seeds = fc.raw_seeds(writer_cls, fmt)
    for seed in seeds:
        target(seed)  # seeds decode (and compile the kernels outside the deadline)

    @QUICK
    @given(fc.fuzz_inputs(seeds, 2048))
    def one(data: bytes) -> None:
        target(data)

    one()


def test_nmea_reader_survives_fuzzing():
    seeds = fc.nmea_seeds()
    for seed in seeds:
        fc.nmea_target(seed)  # first calls (imports, caches) outside the deadline: 2.6 s on a loaded machine

    @settings(QUICK, max_examples=100)
    @given(fc.fuzz_inputs(seeds, 2048))
    def one(data: bytes) -> None:
        fc.nmea_target(data)

    one()


def test_the_target_catches_a_broken_invariant(monkeypatch):
    """The harness is not vacuous: a decoder that loses an event at a chunk edge is caught."""
    target = fc.raw_target(Evt3Reader, fc.HEADERS["evt3"])
    seed = fc.raw_seeds(Evt3Writer, "evt3")[4]  # 8 events behind control byte 0: read 2 B at a time
    real_chunks = Evt3Reader.chunks

    def lossy(self):
        for k, (events, triggers) in enumerate(real_chunks(self)):
            yield (events.slice(1, len(events)) if k == 1 and self.settings.chunk_bytes < 100 else events), triggers

    monkeypatch.setattr(Evt3Reader, "chunks", lossy)
    with pytest.raises(fc.InvariantError):
        target(seed)


HUGE_HEADER_GEOMETRY = {
    "evt3": b"% evt 3.0\n% format EVT3;height=99999999999999999999;width=96\n% end\n" + b"\x00\x80",
    "evt2": b"% evt 2.0\n% format EVT2;height=99999999999999999999;width=96\n% end\n" + b"\x00\x00\x00\x80",
    "dat": b"% Version 2\n% Width 96\n% Height 99999999999999999999\n\x00\x08" + bytes(8),
}
"""Found by bench/fuzz_evt2.py in 6 k inputs: a header geometry beyond int64."""


@pytest.mark.parametrize("fmt", sorted(RAW))
def test_huge_header_geometry_is_a_decode_error(tmp_path, fmt):
    path = tmp_path / f"huge.{fmt}"
    path.write_bytes(HUGE_HEADER_GEOMETRY[fmt])
    with pytest.raises(DecodeError):
        with RAW[fmt][0](path) as reader:
            list(reader.chunks())
