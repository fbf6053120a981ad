"""The four layers import one way: kernels know nothing of dask/zarr, pipelines nothing of dask."""

import subprocess
import sys

import pytest

FORBIDDEN = {
    "evproc.kernels": ["dask", "distributed", "zarr", "h5py", "cv2", "scipy", "evproc.store", "evproc.io"],
    "evproc.pipelines": ["dask", "distributed", "zarr", "h5py"],
}


def _loaded_after_import(module: str) -> set[str]:
    code = (
        "import importlib, pkgutil, sys\n"
        f"pkg = importlib.import_module({module!r})\n"
        "for m in pkgutil.iter_modules(pkg.__path__):\n"
        f"    importlib.import_module({module!r} + '.' + m.name)\n"
        "print('\\n'.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("module", sorted(FORBIDDEN))
def test_layer_does_not_import_upper_layers(module):
    loaded = _loaded_after_import(module)
    for bad in FORBIDDEN[module]:
        hits = [m for m in loaded if m == bad or m.startswith(bad + ".")]
        assert not hits, f"{module} pulls in {bad}: {hits[:3]}"


def test_cluster_does_not_import_geometry():
    loaded = _loaded_after_import("evproc.cluster")
    for geometry in ("evproc.kernels.p3p", "evproc.kernels.pnp", "evproc.kernels.ring_conic"):
        assert geometry not in loaded
