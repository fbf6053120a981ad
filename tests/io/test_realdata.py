"""Real Prophesee recordings (../shared/realdata/events): each ingests with no flags, with the sensor
size OpenEB reports, bit-exact against evlib (RAW) or expelliarmus and a literal decoder (DAT, which
evlib 0.13 does not read: it takes ``.dat`` for text)."""

from __future__ import annotations

import numpy as np
import pytest
from realdata import realdata

from evproc.ingest import ingest
from evproc.store import open_store

FILES = [
    # (file, events in the README, geometry OpenEB reports, where evproc finds it)
    ("evt3_gen41_pedestrians.raw", 5_000, (1280, 720), "inferred from system_ID 48 (SYSTEM_EVK3_GEN41)"),
    ("evt2_gen3_sparklers.raw", 521_252, (640, 480), "inferred from system_ID 21 (SYSTEM_CCAM3_GEN3)"),
    ("dat_atis_ncars.dat", 4_407, (304, 240), "inferred from DAT event type N9Chronocam7Event2dE (ATIS)"),
]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    out = {}
    for name, *_ in FILES:
        src = realdata(f"events/{name}")
        dst = tmp_path_factory.mktemp("real") / f"{name}.zarr"
        ingest([src], dst, progress=False)
        out[name] = (src, open_store(dst))
    return out


def _columns(store):
    ev = store.read_range(0, store.n_events)
    return [np.asarray(a, np.int64) for a in (ev.t, ev.x, ev.y, ev.p)]


@pytest.mark.parametrize("name, n_events, size, source", FILES)
def test_ingests_with_no_flags_and_openeb_s_geometry(stores, name, n_events, size, source):
    _, store = stores[name]
    assert store.n_events == n_events
    assert (store.width, store.height) == size
    assert store.attrs["geometry_source"] == source
    assert store.attrs["skipped"] == 0


@pytest.mark.parametrize("name", [f for f, *_ in FILES if f.endswith(".raw")])
def test_raw_bit_exact_against_evlib(stores, name):
    evlib = pytest.importorskip("evlib")
    src, store = stores[name]
    frame = evlib.formats.load_events(str(src), sort=False).collect()  # the file's own order
    t, x, y, p = _columns(store)
    np.testing.assert_array_equal(t, frame["t"].dt.total_microseconds().to_numpy())
    np.testing.assert_array_equal(x, frame["x"].to_numpy())
    np.testing.assert_array_equal(y, frame["y"].to_numpy())
    np.testing.assert_array_equal(p, (frame["polarity"].to_numpy() > 0).astype(np.uint8))


@pytest.mark.parametrize("name", [f for f, *_ in FILES if f.endswith(".raw")])
def test_raw_bit_exact_against_the_literal_decoder(stores, name):
    """The literal word-by-word decoders (with evproc's time policy) on the real payloads, and the
    store's count of events sorted into place (none: these cameras' times never go back here)."""
    import evt3_reference
    from raw_references import evt2_decode

    from evproc.io.raw_header import parse_header

    src, store = stores[name]
    data = src.read_bytes()
    payload = data[parse_header(data).data_offset :]
    decode = evt3_reference.decode_with_stats if "evt3" in name else evt2_decode
    events, triggers, skipped, dropped, reordered, max_back_us = decode(payload, store.width, store.height)
    got = np.stack(_columns(store), axis=1)
    np.testing.assert_array_equal(got, np.array(events, dtype=np.int64).reshape(-1, 4))
    assert (len(triggers), skipped, dropped) == (store.attrs["n_triggers"], 0, 0)
    assert (store.attrs["reordered_events"], store.attrs["max_back_step_us"]) == (reordered, max_back_us)


def test_dat_bit_exact_against_expelliarmus_and_the_literal_decoder(stores):
    from raw_references import dat_decode

    src, store = stores["dat_atis_ncars.dat"]
    t, x, y, p = _columns(store)
    payload = src.read_bytes()
    start = payload.index(b"\n% Date") + 1
    start = payload.index(b"\n", start) + 1 + 2  # the last header line, then event type and size bytes
    want = np.array(dat_decode(payload[start:], 304, 240)[0], dtype=np.int64).reshape(-1, 4)
    np.testing.assert_array_equal(np.stack([t, x, y, p], axis=1), want)
    expelliarmus = pytest.importorskip("expelliarmus")
    arr = expelliarmus.Wizard(encoding="dat").read(src)
    for col, ours in zip("txyp", (t, x, y, p)):
        np.testing.assert_array_equal(ours, arr[col])
