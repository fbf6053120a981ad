#!/usr/bin/env bash
# One call on a GPU machine: bench/kernels.py with JAX on CUDA (the numpy/scipy reference still runs
# on the host CPU in the same run), then the LED-constellation pipeline end to end on a scale flight
# (bench/scale.py: simulate and ingest on the CPU, `evproc run` on CUDA in-process and with one dask
# worker), then bench/pipeline.py on the noise-dense and LED-dense cases, each printing the same
# table as on CPU.
#
#   bash bench/gpu.sh [extra bench/kernels.py flags]
#   EVPROC_GPU_FLIGHT_S=2 EVPROC_GPU_BATCH=8 bash bench/gpu.sh      # flight length, s; windows per call
#
# Finds a Python whose jax has a CUDA backend: $EVPROC_PYTHON, then the active/system python, then
# a venv at $EVPROC_GPU_VENV (default /tmp/evproc-gpu-venv) created with "jax[cuda12]" from PyPI or,
# offline, from a wheel directory $EVPROC_WHEELS. Without any CUDA jax it says so and exits 3.
set -euo pipefail
cd "$(dirname "$0")/.."
export XLA_PYTHON_CLIENT_PREALLOCATE=false
VENV="${EVPROC_GPU_VENV:-/tmp/evproc-gpu-venv}"

has_cuda() {
  "$1" - <<'EOF' >/dev/null 2>&1
import jax
assert any(d.platform == "gpu" for d in jax.devices())
EOF
}

pick_python() {
  for py in "${EVPROC_PYTHON:-}" python3 python "$VENV/bin/python"; do
    [ -n "$py" ] && command -v "$py" >/dev/null 2>&1 && has_cuda "$py" && { echo "$py"; return 0; }
  done
  return 1
}

command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true

if ! PY="$(pick_python)"; then
  echo "no jax with CUDA found; building $VENV" >&2
  python3 -m venv --system-site-packages "$VENV"
  PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
  if [ -n "${EVPROC_WHEELS:-}" ]; then
    "${PIP[@]}" --no-index --find-links "$EVPROC_WHEELS" "jax[cuda12]" || true
  else
    timeout 300 "${PIP[@]}" --upgrade "jax[cuda12]" || true
  fi
  if ! has_cuda "$VENV/bin/python"; then
    echo "bench/gpu.sh: could not get a CUDA-enabled jax (no network? set EVPROC_WHEELS to a wheel dir)" >&2
    exit 3
  fi
  PY="$VENV/bin/python"
fi

# evproc.kernels is mapped by package-dir: make sure this checkout is importable from that python.
if ! "$PY" -c "import evproc.kernels.counting" >/dev/null 2>&1; then
  "$PY" -m pip install --quiet --no-deps --no-build-isolation -e . >/dev/null
fi
"$PY" -c "import scipy" >/dev/null 2>&1 || "$PY" -m pip install --quiet scipy

echo "python: $PY  jax: $("$PY" -c 'import jax; print(jax.__version__, jax.devices())')"
# Larger default chunk than on CPU: a GPU needs millions of events per call to be busy.
JAX_PLATFORMS=cuda timeout 240 "$PY" bench/kernels.py --duration-ms 1000 --window-ms 20 --leds 16 \
  --max-pixels 1048576 --repeat 5 "$@" || echo "bench/kernels.py on CUDA failed or timed out (exit $?)" >&2

# The pipeline: a thesis-rate (~19 M ev/s) flight; the table goes to stdout and bench/RESULTS.md.
timeout 330 "$PY" bench/scale.py --durations "${EVPROC_GPU_FLIGHT_S:-1}" --rate-scale 35 --workers 0,1 \
  --platform cuda --batch-windows "${EVPROC_GPU_BATCH:-8}" --work "${EVPROC_GPU_WORK:-/tmp/evproc-gpu-scale}"

# Per-window stages, noise-dense and LED-dense cases (bench/pipeline.py), timed by the wall clock
# since the work runs on the device; the real-time line is the same 20 ms window step.
JAX_PLATFORMS=cuda timeout 300 "$PY" bench/pipeline.py --cases noise,led --windows 40 --clock wall --no-pin \
  --work "${EVPROC_GPU_WORK:-/tmp/evproc-gpu-scale}/pipeline" || echo "bench/pipeline.py on CUDA failed or timed out (exit $?)" >&2
