"""Ingest of EVT 3.0 decodes in place into the store's chunk buffers (``decode_into``); the store
must hold exactly what the literal reference decoder reads, with one or two decode threads and
chunks small enough that nearly every kernel call ends in a chunk's slack."""

from __future__ import annotations

import evt3_reference as ref
import pytest
from test_evt3 import as_tables, corrupt, random_words, write_payload

from evproc.errors import DecodeError
from evproc.ingest import ingest
from evproc.io import _raw_reader
from evproc.store import StoreSettings, StoreWriter, open_store


@pytest.fixture
def commits(monkeypatch):
    """Counts in-place commits, so a test knows the in-place path really ran."""
    count = [0]
    original = StoreWriter.commit

    def spy(self, n, **kw):
        count[0] += 1
        return original(self, n, **kw)

    monkeypatch.setattr(StoreWriter, "commit", spy)
    return count


def _stored(path):
    store = open_store(path)
    return as_tables(store.read_range(0, store.n_events), store.triggers()), store


@pytest.mark.parametrize("split_words", [0, 64])
def test_in_place_ingest_matches_reference(tmp_path, rng, monkeypatch, commits, split_words):
    monkeypatch.setattr(_raw_reader, "SPLIT_WORDS", split_words)
    for trial in range(3):
        payload = random_words(rng, 5000).tobytes()
        path = write_payload(tmp_path / f"r{trial}.raw", payload)
        want_ev, want_tr, _, dropped = ref.decode(payload, 1280, 720)
        settings = StoreSettings(chunk_events=int(rng.integers(20, 400)), trigger_chunk=16)
        result = ingest([path], tmp_path / "s.zarr", overwrite=True, progress=False, store_settings=settings)
        (got_ev, got_tr), store = _stored(tmp_path / "s.zarr")
        assert got_ev == want_ev
        assert got_tr == want_tr
        assert result.skipped == dropped
        assert store.t_last_us == want_ev[-1][0]
    assert commits[0] > 0


def test_in_place_ingest_skip_and_error(tmp_path, rng, commits):
    payload = corrupt(rng, random_words(rng, 3000), 20).tobytes()
    path = write_payload(tmp_path / "c.raw", payload)
    want_ev, want_tr, skipped, dropped = ref.decode(payload, 1280, 720, skip=True)
    result = ingest([path], tmp_path / "s.zarr", on_corrupt="skip", progress=False,
                    store_settings=StoreSettings(chunk_events=100))
    (got_ev, got_tr), _ = _stored(tmp_path / "s.zarr")
    assert (got_ev, got_tr) == (want_ev, want_tr)
    assert result.skipped == skipped + dropped
    with pytest.raises(DecodeError, match="byte offset"):
        ingest([path], tmp_path / "e.zarr", progress=False)
    assert not (tmp_path / "e.zarr").exists()
    assert commits[0] > 0
