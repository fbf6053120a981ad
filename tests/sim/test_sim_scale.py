"""Memory stays bounded as recordings grow (streaming generation); opt-in: pytest -m slow."""

import json
import subprocess
import sys

import pytest

CHILD = """
import json, resource, sys
from evproc.sim.run import simulate
from evproc.sim.scenes import make_scene
res = simulate(make_scene("uvdar", duration_s=float(sys.argv[2]), rate_scale=20.0), sys.argv[1])
print(json.dumps({"rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "n": sum(res.n_events)}))
"""


def _run(tmp_path, duration_s):
    out = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / f"d{duration_s}"), str(duration_s)],
                         check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_peak_memory_does_not_grow_with_duration(tmp_path):
    short, long = _run(tmp_path, 0.5), _run(tmp_path, 4.0)
    assert long["n"] > 7 * short["n"] > 0
    # 8x the events (~40 M, ~0.5 GB as raw arrays) may add at most 150 MiB of peak RSS.
    assert long["rss_kib"] - short["rss_kib"] < 150 * 1024, (short, long)
