"""The LED-dense 'octo' scene (issue 18): 8 LED groups whose events, not noise, dominate the stream."""

import csv
import dataclasses

import numpy as np

from evproc.pipelines import constellation as pipe
from evproc.pipelines.settings import ConstellationSettings
from evproc.sim.marker import load_marker
from evproc.sim.run import simulate
from evproc.sim.scenes import OCTO_FREQS_HZ, make_scene


def test_octo_marker_is_a_valid_constellation(tmp_path):
    scene = make_scene("octo", duration_s=0.04, seed=3, slice_us=20_000)
    res = simulate(scene, tmp_path / "led")
    marker = load_marker(tmp_path / "led" / "marker.yaml")
    assert len(marker.leds) == 8 and sorted(led.freq_hz for led in marker.leds) == sorted(OCTO_FREQS_HZ)
    # Pipeline defaults accept it: frequencies far enough apart, every LED's periods fit a window.
    pipe.validate(ConstellationSettings(), pipe.model_from_marker(scene.camera.camera(), marker))
    with open(tmp_path / "led" / "visibility.csv") as f:
        visible = [row["visible_leds"].split(",") for row in csv.DictReader(f)]
    assert min(len(v) for v in visible) >= 4
    # The same flight with LEDs too dim to fire: what is left is noise, a small part of the events.
    dark = dataclasses.replace(scene, optics=dataclasses.replace(scene.optics, flux_1m=1e-6))
    noise = simulate(dark, tmp_path / "dark")
    assert sum(res.n_events) > 5 * sum(noise.n_events)
    assert np.isclose(res.duration_s, 0.04)
