"""Reading one store array by whole chunk files, every chunk checked before its values are used.

A chunk of a plain ``bytes`` + ``blosc`` (+ ``crc32c``) array (the store's layout, docs/store.md)
is one file holding one blosc frame and, in stores written since checksums, the frame's CRC-32C
as 4 little-endian bytes after it (zarr v3's ``crc32c`` codec). Reading the file and decompressing
it with numcodecs (straight into the output where a whole chunk is wanted) costs ~2/3 of the CPU
of zarr's async codec pipeline for the same bytes (docs/store.md "How evproc reads it"). Any other
layout (sharding, other codecs or key encoding, big-endian) reads through zarr.

Every read refuses, with a :class:`StoreError` naming the chunk file: a chunk file missing inside
the array's extent (zarr would read the fill value), a checksum mismatch, a blosc header that
does not describe one whole chunk, and values outside the column's cheap invariants (an upper
bound such as x < width, or non-decreasing t).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import google_crc32c
import numpy as np
import zarr
from numcodecs import blosc
from zarr.codecs import BloscCodec, BytesCodec, Crc32cCodec, ShardingCodec
from zarr.core.chunk_key_encodings import DefaultChunkKeyEncoding

from evproc.errors import StoreError

BLOSC_HEADER_BYTES = 16
"""A blosc frame starts with 16 header bytes: version, versionlz, flags, typesize, then nbytes,
blocksize and cbytes as little-endian uint32 (c-blosc README_HEADER.rst)."""
CRC_BYTES = 4
"""Bytes the zarr v3 ``crc32c`` codec appends to its input (little-endian CRC-32C)."""

_DAMAGED = "the store is damaged; re-ingest it from its source"


def _has_crc32c(codecs) -> bool:
    return any(isinstance(c, Crc32cCodec) or (isinstance(c, ShardingCodec) and _has_crc32c(c.codecs))
               for c in codecs)


class ChunkColumn:
    """One 1-D store array ``name`` (e.g. ``events/x``), read by slices with every chunk checked.

    ``max_value``: values above it are refused (x: width - 1); ``non_decreasing``: a read whose
    values decrease is refused (t, ms_to_idx). Each costs one vectorized pass over what is read:
    ~0.04 ms per 1 Mi uint16 for the bound, ~0.5 ms per 1 Mi int64 for the order (a third of
    decompressing them), ~0.08 ms per 1.4 MB for the crc32c.
    """

    def __init__(self, arr: zarr.Array, folder: Path, name: str, *, max_value: int | None = None,
                 non_decreasing: bool = False) -> None:
        self.arr, self.folder, self.name = arr, folder, name
        self.shape, self.chunks, self.dtype = arr.shape, arr.chunks, np.dtype(arr.dtype)
        self.max_value, self.non_decreasing = max_value, non_decreasing
        meta = arr.metadata
        codecs = tuple(getattr(meta, "codecs", ()))
        self.checksummed = _has_crc32c(codecs)
        """Whether every chunk carries a CRC-32C (stores written before checksums: False)."""
        self.direct = (len(self.shape) == 1 and len(codecs) in (2, 3) and isinstance(codecs[0], BytesCodec)
                       and isinstance(codecs[1], BloscCodec) and codecs[2:] in ((), (Crc32cCodec(),))
                       and sys.byteorder == "little"
                       and (codecs[0].endian is None or codecs[0].endian.value == "little")
                       and isinstance(meta.chunk_key_encoding, DefaultChunkKeyEncoding))
        # Files are per shard where the array is sharded: the outer grid names them.
        self._file_events = int((getattr(arr, "shards", None) or arr.chunks)[0])
        self._meta = meta

    def chunk_file(self, ci: int) -> Path:
        """Path of the file holding (outer) chunk ``ci``."""
        return self.folder / self._meta.encode_chunk_key((ci,))

    @property
    def n_files(self) -> int:
        """Chunk (or shard) files the array's extent needs."""
        return -(-self.shape[0] // self._file_events) if self.shape else 0

    def missing_file(self) -> Path | None:
        """The first chunk file inside the extent that is absent (one directory listing per folder;
        ~2 us per chunk file: strings, not paths)."""
        listed: dict[str, set[str]] = {}
        for ci in range(self.n_files):
            parent, _, name = self._meta.encode_chunk_key((ci,)).rpartition("/")
            names = listed.get(parent)
            if names is None:
                try:
                    names = listed[parent] = set(os.listdir(self.folder / parent))
                except FileNotFoundError:
                    names = listed[parent] = set()
            if name not in names:
                return self.chunk_file(ci)
        return None

    def check_files(self) -> None:
        """StoreError naming the first chunk file missing inside the extent."""
        missing = self.missing_file()
        if missing is not None:
            raise StoreError(f"{missing}: chunk file of {self.name} is missing inside the store's "
                             f"{self.shape[0]} entries; {_DAMAGED}")

    def __getitem__(self, sl: slice) -> np.ndarray:
        i0, i1, _ = sl.indices(self.shape[0])
        if i1 <= i0:
            return np.empty(0, self.dtype)
        out = self._read_direct(i0, i1) if self.direct else self._read_zarr(i0, i1)
        self._check_values(out, i0)
        return out

    def read_into(self, out: np.ndarray, i0: int) -> None:
        """Entries ``[i0, i0 + out.size)`` into ``out`` (a contiguous 1-D array of the column's
        dtype), checked as ``__getitem__`` checks them. A direct column decompresses whole chunks
        straight into ``out``: no new array of that size is filled and copied (a reader that
        assembles one array from cached and decoded parts saves a full copy of the decoded part)."""
        i1 = i0 + out.size
        if out.ndim != 1 or out.dtype != self.dtype or not out.flags.c_contiguous or not 0 <= i0 <= i1 <= self.shape[0]:
            raise ValueError(f"{self.name}: read_into needs a contiguous 1-D {self.dtype} array inside the "
                             f"{self.shape[0]} entries, got {out.dtype} {out.shape} at {i0}")
        if i1 == i0:
            return
        if self.direct:
            self._read_direct(i0, i1, out)
        else:
            out[:] = self._read_zarr(i0, i1)
        self._check_values(out, i0)

    def _frame(self, ci: int) -> memoryview:
        """The blosc frame of chunk ``ci``, its checksum and header checked."""
        path = self.chunk_file(ci)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise StoreError(f"{path}: chunk file of {self.name} is missing inside the store's "
                             f"{self.shape[0]} entries; {_DAMAGED}") from None
        frame = memoryview(data)
        if self.checksummed:
            frame = frame[:-CRC_BYTES]
            if len(data) < CRC_BYTES or google_crc32c.value(frame) != int.from_bytes(data[-CRC_BYTES:], "little"):
                raise StoreError(f"{path}: crc32c checksum mismatch in a chunk of {self.name}; {_DAMAGED}")
        # The last chunk is stored padded like every other, so a frame always holds one whole chunk;
        # checking the header's sizes first keeps blosc from reading a damaged frame out of bounds.
        want = self.chunks[0] * self.dtype.itemsize
        if len(frame) < BLOSC_HEADER_BYTES:
            raise StoreError(f"{path}: corrupt chunk of {self.name} ({len(frame)} bytes, shorter than a blosc "
                             f"header); {_DAMAGED}")
        nbytes = int.from_bytes(frame[4:8], "little")
        cbytes = int.from_bytes(frame[12:16], "little")
        if nbytes != want or cbytes != len(frame):
            raise StoreError(f"{path}: corrupt chunk of {self.name} (blosc header says {nbytes} bytes from "
                             f"{cbytes}, the file holds a chunk of {want} bytes from {len(frame)}); {_DAMAGED}")
        return frame

    def _read_direct(self, i0: int, i1: int, out: np.ndarray | None = None) -> np.ndarray:
        out = np.empty(i1 - i0, self.dtype) if out is None else out
        c = self.chunks[0]
        scratch = None
        for ci in range(i0 // c, (i1 - 1) // c + 1):
            a, b = max(i0, ci * c), min(i1, (ci + 1) * c)
            frame = self._frame(ci)
            if b - a == c:
                dst = out[a - i0 : b - i0]
            else:
                scratch = np.empty(c, self.dtype) if scratch is None else scratch
                dst = scratch
            try:
                blosc.decompress(frame, dst)
            except (RuntimeError, ValueError, SystemError, OverflowError) as exc:
                raise StoreError(f"{self.chunk_file(ci)}: corrupt chunk of {self.name} (blosc: {exc}); "
                                 f"{_DAMAGED}") from None
            if dst is scratch:
                out[a - i0 : b - i0] = scratch[a - ci * c : b - ci * c]
        return out

    def _read_zarr(self, i0: int, i1: int) -> np.ndarray:
        f = self._file_events
        for ci in range(i0 // f, (i1 - 1) // f + 1):
            if not self.chunk_file(ci).is_file():
                raise StoreError(f"{self.chunk_file(ci)}: chunk file of {self.name} is missing inside the "
                                 f"store's {self.shape[0]} entries; {_DAMAGED}")
        try:
            return np.asarray(self.arr[i0:i1])
        except (RuntimeError, ValueError, SystemError, OverflowError) as exc:
            raise StoreError(f"{self.folder}: corrupt chunk of {self.name} among entries {i0}..{i1} "
                             f"({exc}); {_DAMAGED}") from None

    def _check_values(self, values: np.ndarray, i0: int) -> None:
        bad = None
        if self.max_value is not None and values.max() > self.max_value:
            bad = int(np.argmax(values > self.max_value))
            what = f"{values[bad]} > {self.max_value}"
        elif self.non_decreasing and values.size > 1 and np.any(values[1:] < values[:-1]):
            bad = int(np.argmax(values[1:] < values[:-1])) + 1
            what = f"{values[bad]} after {values[bad - 1]} (values must not decrease)"
        if bad is not None:
            i = i0 + bad
            unverified = "" if self.checksummed else " (the store has no checksums)"
            raise StoreError(f"{self.chunk_file(i // self._file_events)}: {self.name}[{i}] holds {what}{unverified}; "
                             f"{_DAMAGED}")
