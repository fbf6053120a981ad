"""Per-chunk localization pipelines composed from kernels; knows nothing of dask.

Installed as ``evproc.pipelines``.
"""
