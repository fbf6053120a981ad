"""HDF5 event files: DSEC (``/events/{x,y,t,p}``, ``/ms_to_idx``, ``/t_offset``) and Prophesee
(``/CD/events`` compound, ``/EXT_TRIGGER/events``).

DSEC stores ``t`` relative to ``/t_offset`` (us), so absolute ``t = t + t_offset``. Blosc and the
other hdf5plugin filters are registered by importing ``hdf5plugin``. Prophesee writes
``/CD/events`` with its ECF codec (HDF5 filter 0x8ECF = 36559), which hdf5plugin does not ship:
a dataset whose only filter is ECF is read chunk by chunk, raw, and decoded by
:mod:`evproc.io.ecf` (no plugin needed); ECF behind other filters needs Prophesee's plugin, and
the reader says so when it is not registered instead of failing inside HDF5.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (registers blosc/zstd/... HDF5 filters on import)
import numpy as np

from evproc.errors import DecodeError
from evproc.events import Events, Triggers
from evproc.io import ecf
from evproc.io.base import EventReader, ReaderSettings

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
ECF_FILTER_ID = ecf.ECF_FILTER_ID
ECF_EVENT_DTYPE = np.dtype({"names": ["x", "y", "p", "t"], "formats": ["<u2", "<u2", "<i2", "<i8"],
                            "offsets": [0, 2, 4, 8], "itemsize": 16})
"""The ``EventCD`` record ECF decodes to (ecf_codec.h), which the dataset's type must be."""
ECF_HINT = ("ECF codec not available, install Prophesee's HDF5 ECF plugin "
            "(https://github.com/prophesee-ai/hdf5_ecf, also shipped with the Metavision SDK) "
            "and point HDF5_PLUGIN_PATH at it")


def _check_filters(path: Path, dset: h5py.Dataset) -> None:
    """Raise DecodeError naming the first filter of ``dset`` that this HDF5 library cannot run."""
    plist = dset.id.get_create_plist()
    for i in range(plist.get_nfilters()):
        code, _flags, _values, name = plist.get_filter(i)
        if h5py.h5z.filter_avail(code):
            continue
        if code == ECF_FILTER_ID:
            raise DecodeError(f"{path}: {dset.name} is ECF-compressed: {ECF_HINT}")
        label = name.decode(errors="replace") if isinstance(name, bytes) else name
        raise DecodeError(f"{path}: {dset.name} needs HDF5 filter {code} ({label}), which is not available")


def _ecf_only(dset: h5py.Dataset) -> bool:
    """Whether ECF is the dataset's one and only filter (what Metavision writes)."""
    plist = dset.id.get_create_plist()
    return plist.get_nfilters() == 1 and plist.get_filter(0)[0] == ECF_FILTER_ID


def _layout(path: Path) -> str | None:
    """'dsec', 'prophesee' or None for an HDF5 file (None if it cannot be opened)."""
    try:
        with h5py.File(path, "r") as f:
            if isinstance(f.get("events"), h5py.Group) and all(k in f["events"] for k in "txyp"):
                return "dsec"
            if isinstance(f.get("CD/events"), h5py.Dataset):
                return "prophesee"
    except (OSError, ValueError):
        return None
    return None


class _Hdf5Reader(EventReader):
    """Shared opening, error wording and monotonic-time checks of the HDF5 readers."""

    layout: str

    def __init__(self, path: str | Path, settings: ReaderSettings | None = None) -> None:
        super().__init__(path, settings)
        if self.path.stat().st_size == 0:
            raise DecodeError(f"{self.path}: file is empty (0 bytes)")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise DecodeError(f"{self.path}: not a readable HDF5 file, truncated or corrupt ({exc})") from exc

    @classmethod
    def sniff(cls, path: Path, head: bytes) -> bool:
        return head.startswith(HDF5_SIGNATURE) and _layout(path) == cls.layout

    def _dataset(self, name: str) -> h5py.Dataset:
        dset = self._file.get(name)
        if not isinstance(dset, h5py.Dataset):
            raise DecodeError(f"{self.path}: no dataset {name}")
        _check_filters(self.path, dset)
        return dset

    def _read(self, dset: h5py.Dataset, i0: int, i1: int) -> np.ndarray:
        try:
            return dset[i0:i1]
        except OSError as exc:
            raise DecodeError(f"{self.path}: cannot decode {dset.name}[{i0}:{i1}] ({exc})") from exc

    def _check_monotonic(self, t: np.ndarray, t_prev: int | None, i0: int) -> None:
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size or (t_prev is not None and t.size and t[0] < t_prev):
            k = i0 + (int(back[0]) + 1 if back.size else 0)
            raise DecodeError(f"{self.path}: t decreases at event {k}")

    def close(self) -> None:
        self._file.close()


class DsecHdf5Reader(_Hdf5Reader):
    """DSEC ``events.h5`` (t relative to ``/t_offset``)."""

    format_name = "hdf5-dsec"
    layout = "dsec"

    def __init__(self, path: str | Path, settings: ReaderSettings | None = None) -> None:
        super().__init__(path, settings)
        self._cols = {k: self._dataset(f"events/{k}") for k in "txyp"}
        sizes = {k: d.shape for k, d in self._cols.items()}
        if len(set(sizes.values())) != 1 or len(sizes["t"]) != 1:
            raise DecodeError(f"{self.path}: /events arrays differ in shape {sizes}")
        self._t_offset = int(self._file["t_offset"][()]) if "t_offset" in self._file else 0

    def chunks(self) -> Iterator[tuple[Events, Triggers]]:
        n = self._cols["t"].shape[0]
        step = max(1, self.settings.chunk_bytes // 13)  # t + x + y + p as DSEC stores them at most
        t_prev = None
        for i0 in range(0, n, step):
            i1 = min(n, i0 + step)
            t = self._read(self._cols["t"], i0, i1).astype(np.int64) + self._t_offset
            self._check_monotonic(t, t_prev, i0)
            t_prev = int(t[-1])
            x, y, p = (self._read(self._cols[k], i0, i1) for k in "xyp")
            yield Events.from_arrays(t, x, y, p > 0), Triggers.empty()


class PropheseeHdf5Reader(_Hdf5Reader):
    """Metavision ``.hdf5`` (``/CD/events`` compound x, y, p, t; ``/EXT_TRIGGER/events`` p, id, t)."""

    format_name = "hdf5-prophesee"
    layout = "prophesee"
    supports_triggers = True
    supports_geometry = True

    def __init__(self, path: str | Path, settings: ReaderSettings | None = None) -> None:
        super().__init__(path, settings)
        cd = self._file.get("CD/events")
        self._ecf = isinstance(cd, h5py.Dataset) and _ecf_only(cd)
        self._cd = cd if self._ecf else self._dataset("CD/events")
        names = self._cd.dtype.names or ()
        if not set("xypt") <= set(names):
            raise DecodeError(f"{self.path}: /CD/events has fields {names}, expected x, y, p, t")
        if self._ecf and (self._cd.dtype != ECF_EVENT_DTYPE or self._cd.chunks is None):
            raise DecodeError(f"{self.path}: /CD/events is ECF-compressed but its record type {self._cd.dtype} "
                              f"is not ECF's EventCD {ECF_EVENT_DTYPE}")
        self._trig = self._dataset("EXT_TRIGGER/events") if "EXT_TRIGGER/events" in self._file else None
        self._width, self._height = self._geometry()

    def _geometry(self) -> tuple[int | None, int | None]:
        attrs = self._file.attrs
        if "width" in attrs and "height" in attrs:
            return int(attrs["width"]), int(attrs["height"])
        geo = attrs.get("geometry")
        if geo is None:
            return None, None
        geo = geo.decode() if isinstance(geo, bytes) else str(geo)
        try:
            w, h = (int(v) for v in geo.lower().split("x"))
        except ValueError as exc:
            raise DecodeError(f"{self.path}: root attribute geometry={geo!r} is not 'WIDTHxHEIGHT'") from exc
        return w, h

    def _triggers(self) -> Triggers:
        # Triggers are sparse (PPS, camera sync): the whole table is small next to the events.
        if self._trig is None or self._trig.shape[0] == 0:
            return Triggers.empty()
        rec = self._read(self._trig, 0, self._trig.shape[0])
        t = rec["t"].astype(np.int64)
        if np.any(np.diff(t) < 0):
            raise DecodeError(f"{self.path}: /EXT_TRIGGER/events t decreases")
        return Triggers.from_arrays(t, rec["id"], rec["p"] > 0)

    def _records(self) -> Iterator[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """``(i0, i1, t, x, y, p)`` of consecutive runs of /CD/events."""
        n = self._cd.shape[0]
        if self._ecf:
            yield from self._ecf_records(n)
            return
        step = max(1, self.settings.chunk_bytes // self._cd.dtype.itemsize)
        for i0 in range(0, n, step):
            i1 = min(n, i0 + step)
            rec = self._read(self._cd, i0, i1)
            yield i0, i1, rec["t"].astype(np.int64), rec["x"], rec["y"], rec["p"]

    def _ecf_records(self, n: int):
        """The ECF chunks of /CD/events, read raw in order and decoded by :func:`evproc.io.ecf.decode_chunk`."""
        size = self._cd.chunks[0]
        for k, i0 in enumerate(range(0, n, size)):
            i1 = min(n, i0 + size)
            where = f"{self.path}: /CD/events chunk {k} (events {i0}..{i1 - 1})"
            try:
                mask, data = self._cd.id.read_direct_chunk((i0,))
            except (OSError, KeyError, ValueError) as exc:
                raise DecodeError(f"{where} cannot be read ({exc})") from None
            if mask & 1:  # the filter was skipped for this chunk: plain records
                rec = np.frombuffer(data, ECF_EVENT_DTYPE, count=i1 - i0)
                yield i0, i1, rec["t"].astype(np.int64), rec["x"], rec["y"], rec["p"]
                continue
            t, x, y, p, got, err, offset = ecf.decode_chunk(np.frombuffer(data, np.uint8))
            if err:
                raise DecodeError(f"{where}: the ECF buffer {ecf.describe(int(err))} at byte {int(offset)}")
            if got < i1 - i0:
                raise DecodeError(f"{where}: the ECF buffer holds {int(got)} events, the dataset {i1 - i0}")
            m = i1 - i0
            yield i0, i1, t[:m], x[:m], y[:m], p[:m]

    def chunks(self) -> Iterator[tuple[Events, Triggers]]:
        triggers = self._triggers()
        n = self._cd.shape[0]
        t_prev, k_trig = None, 0
        for i0, i1, t, x, y, p in self._records():
            self._check_monotonic(t, t_prev, i0)
            t_prev = int(t[-1])
            # Hand out the triggers up to this chunk's last event with it, the rest at the end.
            k_end = len(triggers) if i1 == n else int(np.searchsorted(triggers.t, t_prev, side="right"))
            tr = Triggers(triggers.t[k_trig:k_end], triggers.id[k_trig:k_end], triggers.value[k_trig:k_end])
            k_trig = k_end
            yield Events.from_arrays(t, x, y, p > 0), tr
        if n == 0 and len(triggers):
            yield Events.empty(), triggers
