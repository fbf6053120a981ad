"""A marker with two LEDs at one position is refused (P3P/PnP would be degenerate), naming both."""

import pytest

from evproc.errors import ConfigError
from evproc.sim.marker import marker_from_dict


def _leds(p1):
    return {"type": "leds", "name": "m", "leds": [
        {"id": i, "position_m": p, "normal": [0, 0, 1], "freq_hz": f}
        for i, (p, f) in enumerate([([0.2, 0, 0], 1000), ([0, 0.2, 0], 1500), ([-0.2, 0, 0], 2200), (p1, 3100)])]}


def test_two_leds_at_one_position_are_refused():
    with pytest.raises(ConfigError, match=r"LEDs 1 and 3 are at one position"):
        marker_from_dict(_leds([0, 0.2, 0.0004]), where="marker.yaml")
    assert len(marker_from_dict(_leds([0, -0.2, 0])).leds) == 4
