"""Layout settings of the zarr event store; the numbers behind the defaults are in docs/store.md."""

from __future__ import annotations

from dataclasses import dataclass

from evproc.errors import StoreError

STORE_VERSION = 1
"""Value of the ``evproc_store_version`` attribute written by this code."""


@dataclass(frozen=True)
class StoreSettings:
    """How events are chunked and compressed in a store (docs/store.md: why; bench/RESULTS.md: the measurements)."""

    chunk_events: int = 2**20
    """Events per zarr chunk (1 Mi: 8 MiB of t, ~62 ms at the EVK4's 17 M events/s), events."""
    shard_chunks: int = 1
    """Chunks per shard file; 1 (default, sharding measured slower to scan) writes one file per chunk."""
    cname: str = "lz4"
    """Blosc codec: 'lz4' (store writes 1.4x faster than zstd level 1, 4 % more bytes) or 'zstd'."""
    clevel: int = 5
    """Blosc compression level (lz4: 5; for zstd use 1, level 3 saves only 1-15 % per column), 1-9."""
    ms_index_chunk: int = 2**16
    """Entries per chunk of ``index/ms_to_idx`` (65 s of recording), entries."""
    trigger_chunk: int = 2**16
    """Triggers per chunk of ``triggers/*``, triggers."""
    in_flight_chunks: int = 2
    """Write units (chunks or shards) queued per column while the writer threads compress, units."""
    chunk_writes: str = "direct"
    """'zarr': chunks go through zarr's array writes; 'direct': unsharded chunks are blosc-encoded
    by the writer and saved under their zarr chunk keys (same content, ~30 % less write CPU)."""
    checksums: bool = True
    """Append zarr v3's ``crc32c`` codec after blosc to every array, so every read verifies each
    chunk file (False writes the layout of stores before checksums, readable but unverified)."""

    def __post_init__(self) -> None:
        for name in ("chunk_events", "shard_chunks", "ms_index_chunk", "trigger_chunk", "in_flight_chunks"):
            if int(getattr(self, name)) < 1:
                raise StoreError(f"StoreSettings.{name} must be >= 1, got {getattr(self, name)}")
        if self.cname not in ("lz4", "zstd"):
            raise StoreError(f"StoreSettings.cname must be 'lz4' or 'zstd', got {self.cname!r}")
        if self.chunk_writes not in ("zarr", "direct"):
            raise StoreError(f"StoreSettings.chunk_writes must be 'zarr' or 'direct', got {self.chunk_writes!r}")
        if not 1 <= self.clevel <= 9:
            raise StoreError(f"StoreSettings.clevel must be in 1..9, got {self.clevel}")
