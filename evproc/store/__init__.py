"""The chunked zarr v3 event store (see docs/store.md)."""
