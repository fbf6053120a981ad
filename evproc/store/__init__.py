"""The chunked zarr v3 event store (see docs/store.md)."""

from evproc.store.reader import EventStore, Window, open_store
from evproc.store.settings import STORE_VERSION, StoreSettings
from evproc.store.writer import StoreWriter

__all__ = ["STORE_VERSION", "EventStore", "StoreSettings", "StoreWriter", "Window", "open_store"]
