"""The report's error-by-LEDs-seen table against a plain loop over poses."""

import numpy as np

from evproc.eval.stats import by_leds_seen


def test_by_leds_seen_matches_a_plain_loop(rng):
    n = rng.integers(0, 5, 200)
    err = rng.gamma(2.0, 0.02, 200)
    rerr = rng.normal(0, 0.03, 200)
    sig = np.where(n > 1, rng.uniform(0.01, 0.05, 200), np.nan)
    rows = by_leds_seen(n, err, rerr, sig)
    assert [r["n_leds"] for r in rows] == sorted(set(n.tolist()))
    for r in rows:
        sel = [i for i in range(200) if n[i] == r["n_leds"]]
        assert r["n"] == len(sel)
        assert np.isclose(r["median_m"], np.median([err[i] for i in sel]))
        assert np.isclose(r["range_mae_m"], sum(abs(rerr[i]) for i in sel) / len(sel))
        if r["n_leds"] > 1:
            assert np.isclose(r["within_1sigma"], np.mean([abs(rerr[i]) <= sig[i] for i in sel]))
        else:
            assert "within_1sigma" not in r
