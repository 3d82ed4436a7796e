"""onboard.thrust_map: validated, resolved into the onboard params header."""
import copy

import pytest

from tavn_gen import codegen
from tavn_gen.config import ConfigError, default_dict, from_dict


def _with(tm):
    d = copy.deepcopy(default_dict())
    d["onboard"]["thrust_map"] = tm
    return d


def test_hover_throttle_and_coefficients():
    cfg = from_dict(_with({"hover_throttle": 0.5}))
    assert cfg.onboard.thrust_map.coefficients(9.81) == (0.0, 0.5 / 9.81)
    cfg = from_dict(_with({"c0": 0.05, "c1": 0.04}))
    assert cfg.onboard.thrust_map.coefficients(9.81) == (0.05, 0.04)
    header = codegen.render(cfg)["tavn_onboard_params.h"]
    assert "#define TAVN_ONBOARD_THRUST_C0 0.05\n" in header
    assert "#define TAVN_ONBOARD_THRUST_C1 0.04\n" in header


@pytest.mark.parametrize("tm, words", [
    ({}, "either hover_throttle, or c0 and c1"),
    ({"hover_throttle": 0.5, "c0": 0.0, "c1": 0.05}, "either hover_throttle"),
    ({"c0": 0.1}, "thrust_map.c1: missing key"),
    ({"hover_throttle": 1.0}, "hover_throttle = 1.0 is out of range"),
    ({"hover_throttle": 0.0}, "hover_throttle = 0.0 is out of range"),
    ({"c0": 0.0, "c1": 0.2}, "hover throttle c0 + c1·g = 1.962 is out of range"),
    ({"c0": -0.5, "c1": 0.06}, "throttle at the least thrust"),
    ({"c0": 0.0, "c1": -0.01}, "c1 = -0.01 is out of range"),
    ({"hover_throttle": "half"}, "expected a number"),
    ({"gain": 1.0}, "unknown key"),
])
def test_bad_thrust_maps_name_the_field(tm, words):
    with pytest.raises(ConfigError) as e:
        from_dict(_with(tm))
    assert words in str(e.value) and "thrust_map" in str(e.value)
