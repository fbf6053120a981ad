"""The four layers import one way (STYLE.md): kernels know nothing of dask/zarr/I-O, pipelines
nothing of dask, cluster nothing of geometry."""

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

FORBIDDEN = {
    "evproc.kernels": ["dask", "distributed", "zarr", "h5py", "cv2", "scipy", "numba", "evproc.store", "evproc.io"],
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


def _imported_names(path: pathlib.Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)  # relative imports stay inside the layer's own package
    return names


def test_cluster_source_has_no_geometry_imports():
    """cluster/ schedules pipelines; it must not reach into kernels (geometry) itself."""
    for path in sorted((ROOT / "cluster").glob("*.py")):
        bad = {n for n in _imported_names(path) if n.startswith("evproc.kernels") or n == "cv2"}
        assert not bad, f"{path.name} imports {bad}"


def test_kernels_source_imports_only_jax_numpy_stdlib():
    allowed_roots = {"jax", "jaxlib", "numpy", "evproc"} | set(sys.stdlib_module_names)
    for path in sorted((ROOT / "kernels").glob("*.py")):
        for name in _imported_names(path):
            root = name.split(".")[0]
            assert root in allowed_roots, f"{path.name} imports {name}"
            if root == "evproc":
                assert name.startswith("evproc.kernels"), f"{path.name} imports {name}"
