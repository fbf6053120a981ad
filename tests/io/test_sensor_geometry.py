"""Sensor geometry of headers that state none: OpenEB's system-ID table, the sensor and plugin named,
DAT's ATIS type; the flag wins; nothing known or fields that disagree are refused naming --geometry."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.errors import DecodeError
from evproc.events import Events
from evproc.info import info
from evproc.ingest import ingest
from evproc.io.evt3 import Evt3Reader
from evproc.io.evt3_writer import Evt3Writer
from evproc.io.raw_header import parse_header
from evproc.io.sensor_geometry import SYSTEM_ID_GEOMETRY, infer_geometry
from evproc.store import open_store


def entries(text: str) -> dict[str, str]:
    return parse_header(text.encode()).entries


@pytest.mark.parametrize("header, size, why", [
    ("% integrator_name Prophesee\n% plugin_name hal_plugin_gen41_evk3\n% system_ID 48\n% evt 3.0\n",
     (1280, 720), "system_ID 48 (SYSTEM_EVK3_GEN41)"),
    ("% integrator_name Prophesee\n% plugin_name hal_plugin_gen3_fx3\n% system_ID 21\n% evt 2.0\n",
     (640, 480), "system_ID 21 (SYSTEM_CCAM3_GEN3)"),
    ("% system_ID 40\n% evt 3.0\n", (640, 480), "SYSTEM_EVK3_GEN31_EVT3"),  # no integrator: an old file
    ("% system_ID 49\n", (1280, 720), "SYSTEM_EVK3_IMX636"),
    ("% sensor_generation 4.2\n% evt 3.0\n", (1280, 720), "sensor_generation 4.2"),
    ("% sensor_name IMX646\n", (1280, 720), "sensor_name IMX646"),
    ("% sensor_name GenX320\n", (320, 320), "sensor_name GenX320"),
    ("% sensor_generation 3.1\n", (640, 480), "sensor_generation 3.1"),
    ("% plugin_name hal_plugin_gen4_evk2\n", (1280, 720), "plugin_name hal_plugin_gen4_evk2"),
    ("% Data file containing N9Chronocam7Event2dE events.\n% Version 2\n", (304, 240), "ATIS"),
])
def test_inferred_from_the_header(header, size, why):
    width, height, source = infer_geometry(entries(header))
    assert (width, height) == size
    assert source.startswith("inferred from") and why in source


def test_system_id_table_is_openeb_s():
    """A few entries checked by hand against device_system_id.h / psee_raw_file_header.cpp."""
    assert SYSTEM_ID_GEOMETRY[0x30] == ("SYSTEM_EVK3_GEN41", (1280, 720))
    assert SYSTEM_ID_GEOMETRY[0x1E] == ("SYSTEM_CCAM5_GEN4", (1280, 720))
    assert SYSTEM_ID_GEOMETRY[0x97] == ("SYSTEM_CCAM4_GEN3_EVK", (640, 480))  # 0x80 | 0x17
    assert 0x40 not in SYSTEM_ID_GEOMETRY  # GenX320: OpenEB's RAW header needs the format line


@pytest.mark.parametrize("header", [
    "% evt 3.0\n",  # nothing names a camera
    "% integrator_name Acme\n% system_ID 48\n",  # another integrator's IDs mean other cameras (OpenEB too)
    "% system_ID 4242\n% sensor_generation 9.9\n% plugin_name hal_plugin_unknown\n",
    "% Data file containing Event2D events.\n% Version 2\n",  # Metavision DAT without Width/Height
])
def test_nothing_known_infers_nothing(header):
    assert infer_geometry(entries(header)) is None


def test_fields_that_disagree_are_refused():
    with pytest.raises(DecodeError, match="disagree.*system_ID 21.*640x480.*plugin_name.*1280x720.*--geometry"):
        infer_geometry(entries("% system_ID 21\n% plugin_name hal_plugin_gen41_evk3\n"))


def _raw(tmp_path, header: bytes, x_max: int, name="r.raw"):
    """An EVT 3.0 file with the given header lines (no geometry) and events up to x = x_max."""
    body = tmp_path / "body.raw"
    t = np.arange(0, 4000, 10, dtype=np.int64)
    x = np.linspace(0, x_max, t.size).astype(np.int64)
    with Evt3Writer(body, width=2048, height=2048) as w:
        w.write(Events.from_arrays(t, x, np.full(t.size, 5), np.zeros(t.size, np.int64)))
    payload = body.read_bytes()[Evt3Reader(body).data_offset:]
    path = tmp_path / name
    path.write_bytes(header + payload)
    return path


def test_ingest_records_where_the_geometry_came_from(tmp_path):
    path = _raw(tmp_path, b"% integrator_name Prophesee\n% system_ID 48\n% evt 3.0\n", 1279)
    ingest([path], tmp_path / "s.zarr", progress=False)
    store = open_store(tmp_path / "s.zarr")
    assert (store.width, store.height) == (1280, 720)
    assert store.attrs["geometry_source"] == "inferred from system_ID 48 (SYSTEM_EVK3_GEN41)"
    shown = [line for line in info(tmp_path / "s.zarr").lines() if line.startswith("geometry:")]
    assert shown == ["geometry:   1280x720 px (inferred from system_ID 48 (SYSTEM_EVK3_GEN41))"]
    assert info(path).geometry_source == store.attrs["geometry_source"]  # the raw file, read directly


def test_a_coordinate_outside_the_inferred_geometry_stays_an_error(tmp_path):
    path = _raw(tmp_path, b"% system_ID 21\n% evt 3.0\n", 700)
    with pytest.raises(DecodeError, match=r"x=\d+ outside the 640x480 geometry \(inferred from system_ID 21"):
        ingest([path], tmp_path / "s.zarr", progress=False)
    assert not (tmp_path / "s.zarr").exists()


def test_the_flag_wins_over_an_inferred_geometry(tmp_path):
    path = _raw(tmp_path, b"% system_ID 21\n% evt 3.0\n", 700)
    ingest([path], tmp_path / "s.zarr", progress=False, geometry=(1280, 720))
    store = open_store(tmp_path / "s.zarr")
    assert (store.width, store.height, store.attrs["geometry_source"]) == (1280, 720, "flag --geometry")
    assert store.n_events == 400


def test_no_camera_named_asks_for_the_flag(tmp_path):
    path = _raw(tmp_path, b"% evt 3.0\n", 100)
    with pytest.raises(DecodeError, match="does not state the sensor geometry.*--geometry WxH"):
        ingest([path], tmp_path / "s.zarr", progress=False)
