"""evproc: batch processing of event-camera recordings of LED-marked UAVs.

Layers (imports point one way, see docs/architecture.md):
``evproc`` (model, store, readers, config, CLI) -> ``evproc.cluster`` (dask)
-> ``evproc.pipelines`` (per-chunk localization) -> ``evproc.kernels`` (pure jax/numpy).
"""

from evproc.errors import EvprocError

__all__ = ["EvprocError", "__version__"]
__version__ = "0.1.0"
