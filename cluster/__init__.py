"""Dask scheduling of pipelines over chunked stores; knows nothing of geometry.

Installed as ``evproc.cluster``.
"""
