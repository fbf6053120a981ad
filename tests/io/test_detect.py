"""Format detection: by content, never by extension; clear errors naming the file."""

from __future__ import annotations

import numpy as np
import pytest

from evproc.errors import DecodeError, FormatNotRecognizedError
from evproc.io.detect import open_reader, reader_classes, sniff_format


def test_registry_has_every_reader():
    names = {cls.format_name for cls in reader_classes()}
    assert {"hdf5-dsec", "hdf5-prophesee", "aedat4", "text", "npy"} <= names
    assert len(names) == len(reader_classes())


def test_extension_is_ignored(tmp_path):
    path = tmp_path / "looks_like.raw"
    path.write_text("640 480\n0.000001 1 2 0\n0.000002 3 4 1\n")
    assert sniff_format(path) == "text"
    np.save(tmp_path / "arr.npy", np.zeros(3, [("t", "i8"), ("x", "u2"), ("y", "u2"), ("p", "u1")]))
    (tmp_path / "arr.npy").rename(tmp_path / "arr.txt")
    assert sniff_format(tmp_path / "arr.txt") == "npy"


@pytest.mark.parametrize("content,needle", [
    (b"", "empty"),
    (bytes(np.random.default_rng(3).integers(128, 256, 4096, dtype=np.uint8)), "not a recognised event file"),
    (b"name,age\nbob,3\n", "not a recognised event file"),
])
def test_unrecognised_content(tmp_path, content, needle):
    path = tmp_path / "mystery.bin"
    path.write_bytes(content)
    with pytest.raises(FormatNotRecognizedError, match=needle) as info:
        open_reader(path)
    assert "mystery.bin" in str(info.value)


def test_missing_and_directory(tmp_path):
    with pytest.raises(DecodeError, match="no such file"):
        open_reader(tmp_path / "nope.raw")
    with pytest.raises(FormatNotRecognizedError, match="is a directory"):
        open_reader(tmp_path)
