"""marker.yaml round trip and the errors it reports."""

import numpy as np
import pytest
import yaml

from evproc.errors import ConfigError
from evproc.sim.marker import Led, Marker, load_marker, save_marker
from evproc.sim.scenes import ring_marker, x500_marker


def test_round_trip_leds(tmp_path, rng):
    leds = tuple(Led(id=i, name=f"l{i}", position_m=rng.normal(size=3), normal=rng.normal(size=3),
                     freq_hz=float(rng.uniform(100, 5000)), duty=float(rng.uniform(0.2, 0.8)),
                     phase=float(rng.uniform(0, 1))) for i in range(5))
    m = Marker(type="leds", name="random", leds=leds)
    back = load_marker(save_marker(m, tmp_path / "marker.yaml"))
    assert back.type == "leds" and back.name == "random" and back.ring is None
    for a, b in zip(m.leds, back.leds):
        assert a.id == b.id and a.name == b.name
        np.testing.assert_allclose(a.position_m, b.position_m, rtol=1e-15)
        np.testing.assert_allclose(b.normal, a.normal / np.linalg.norm(a.normal), rtol=1e-12)
        assert (a.freq_hz, a.duty, a.phase) == (b.freq_hz, b.duty, b.phase)
    doc = yaml.safe_load((tmp_path / "marker.yaml").read_text())
    assert doc["format"] == "evproc-marker/1" and len(doc["leds"]) == 5


def test_round_trip_ring_and_presets(tmp_path):
    ring = load_marker(save_marker(ring_marker(), tmp_path / "r.yaml"))
    assert ring.type == "ring" and ring.ring.diameter_m == 0.61 and ring.ring.freq_hz == 40.0
    pos = ring.ring.led_positions_m()
    np.testing.assert_allclose(np.linalg.norm(pos, axis=1), 0.305)
    x500 = x500_marker()
    assert [led.freq_hz for led in x500.leds] == pytest.approx([4000, 2000, 1333.333, 1000], rel=1e-6)
    np.testing.assert_allclose([np.linalg.norm(led.position_m[:2]) for led in x500.leds], 0.25)


@pytest.mark.parametrize("text, what", [
    ("format: other/1\ntype: leds\nleds: []\n", "format"),
    ("type: blob\n", "type"),
    ("type: leds\nleds:\n- {id: 0, position_m: [0, 0], normal: [1, 0, 0], freq_hz: 10}\n", "position_m"),
    ("type: leds\nleds:\n- {id: 0, position_m: [0, 0, 0], normal: [0, 0, 0], freq_hz: 10}\n", "normal"),
    ("type: leds\nleds:\n- {id: 0, position_m: [0, 0, 0], normal: [1, 0, 0]}\n", "freq_hz"),
    ("type: leds\nleds:\n- {id: 0, position_m: [0, 0, 0], normal: [1, 0, 0], freq_hz: 10, duty: 1.5}\n", "duty"),
    ("type: leds\nleds:\n- {id: 1, position_m: [0, 0, 0], normal: [1, 0, 0], freq_hz: 10}\n"
     "- {id: 1, position_m: [1, 0, 0], normal: [1, 0, 0], freq_hz: 20}\n", "unique"),
    ("type: ring\nring: {freq_hz: 40}\n", "diameter_m"),
    ("type: leds\nleds: [\n", "YAML"),
])
def test_bad_marker_files(tmp_path, text, what):
    p = tmp_path / "marker.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=what) as info:
        load_marker(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_marker(tmp_path / "nope.yaml")
