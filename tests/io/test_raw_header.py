"""The ``% key value`` header of RAW and DAT files: keys, geometry sources, where the payload starts."""

from __future__ import annotations

import pytest

from evproc.errors import DecodeError, OutputError
from evproc.io.raw_header import format_header, parse_header, read_header

EVK4 = (
    b"% camera_integrator_name Prophesee\n% date 2023-03-29 16:37:46\n% evt 3.0\n"
    b"% format EVT3;height=720;width=1280\n% generation 4.2\n% geometry 1280x720\n"
    b"% integrator_name Prophesee\n% plugin_name hal_plugin_imx636_evk4\n% serial_number 00050423\n% end\n"
)


def test_metavision_header_with_end():
    h = parse_header(EVK4 + b"\x25\x80rest")  # payload may start with a '%' byte after "% end"
    assert h.data_offset == len(EVK4)
    assert (h.width, h.height, h.encoding) == (1280, 720, "evt3")
    assert h.entries["date"] == "2023-03-29 16:37:46"
    assert h.entries["plugin_name"] == "hal_plugin_imx636_evk4"


def test_header_without_end_stops_at_binary():
    head = b"% evt 2.0\n% geometry 640x480\n"
    h = parse_header(head + b"\x00\x00\x00\x80" + b"\x01" * 10)
    assert h.data_offset == len(head) and h.encoding == "evt2" and (h.width, h.height) == (640, 480)
    # A '%' byte that starts binary data (no newline soon, or not text) is not a header line.
    h = parse_header(head + b"%\x00\x81\x02\x00\x80")
    assert h.data_offset == len(head)


def test_dat_header_width_height_and_no_encoding():
    head = b"% Data file containing Event2D events.\n% Version 2\n% Height 240\n% Width 304\n"
    h = parse_header(head + b"\x0c\x08")
    assert (h.width, h.height, h.encoding) == (304, 240, None)
    assert h.entries["Version"] == "2" and h.data_offset == len(head)


def test_format_key_wins_and_encodings():
    h = parse_header(b"% format EVT21;width=320;height=320\n% geometry 1x1\n")
    assert (h.width, h.height, h.encoding) == (320, 320, "evt21")
    assert parse_header(b"% evt 2.1\n").encoding == "evt21"
    assert parse_header(b"no header").entries == {}


def test_format_header_round_trip_and_rejects_newlines(tmp_path):
    data = format_header({"evt": "3.0", "serial_number": "42"})
    assert data == b"% evt 3.0\n% serial_number 42\n% end\n"
    assert parse_header(data).entries == {"evt": "3.0", "serial_number": "42"}
    with pytest.raises(OutputError):
        format_header({"bad": "two\nlines"})
    with pytest.raises(OutputError):
        format_header({"two words": "x"})


def test_read_header_errors(tmp_path):
    empty = tmp_path / "empty.raw"
    empty.write_bytes(b"")
    with pytest.raises(DecodeError, match="empty"):
        read_header(empty)
    with pytest.raises(DecodeError, match="no such file"):
        read_header(tmp_path / "missing.raw")
    with pytest.raises(DecodeError, match="directory"):
        read_header(tmp_path)
