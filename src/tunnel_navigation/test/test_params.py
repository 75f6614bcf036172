import math

import pytest

from tunnel_common.errors import ParameterError
from tunnel_common.params import Param, ParamSet, parse_assignments
from tunnel_navigation.law import NAVIGATION_PARAMS


def test_defaults_validate():
    p = NAVIGATION_PARAMS.validate()
    assert p["v"] == 1.0 and p["d2"] > p["d1"]


def test_strings_are_coerced_and_pi_fractions_accepted():
    p = NAVIGATION_PARAMS.validate({"v": "2", "beta0": "pi/5", "k_terminate": "4"})
    assert p["v"] == 2.0 and isinstance(p["v"], float)
    assert p["beta0"] == pytest.approx(math.pi / 5)
    assert p["k_terminate"] == 4


@pytest.mark.parametrize(
    ("values", "fragment"),
    [
        ({"d2": 0.5, "d1": 1.0}, "'d2' = 0.5 must be greater than d1 = 1"),
        ({"beta0": 1.3, "alpha": 1.2}, "'beta0' = 1.3 must be less than alpha"),
        ({"beta0": 1.6}, "'beta0' = 1.6 must be > 0, < 1.5708"),
        ({"v": 0}, "'v' = 0 must be > 0"),
        ({"v": "fast"}, "parameter 'v': expected a number"),
        ({"delta": float("nan")}, "must be finite"),
        ({"r": 0.1, "v": 1.0, "delta": 0.1}, "must exceed 2 v delta"),
        ({"nonsense": 1}, "unknown parameter 'nonsense'"),
        ({"k_terminate": 2.5}, "expected an integer"),
    ],
)
def test_impossible_parameters_give_one_clear_line(values, fragment):
    with pytest.raises(ParameterError) as exc:
        NAVIGATION_PARAMS.validate(values)
    msg = str(exc.value)
    assert fragment in msg
    assert "\n" not in msg


def test_with_defaults_and_merge():
    extra = ParamSet("extra", (Param("mode", "a", "a mode", choices=("a", "b")),))
    merged = NAVIGATION_PARAMS.merged(extra).with_defaults(v=3.0)
    p = merged.validate({"mode": "b"})
    assert p["v"] == 3.0 and p["mode"] == "b"
    with pytest.raises(ParameterError, match="must be one of a, b"):
        merged.validate({"mode": "c"})


def test_lists_and_bools():
    ps = ParamSet("x", (Param("xyz", [0.0, 0.0, 0.0], "t", length=3), Param("on", False, "flag")))
    p = ps.validate({"xyz": "[1, 2, 3]", "on": "true"})
    assert p == {"xyz": [1.0, 2.0, 3.0], "on": True}
    with pytest.raises(ParameterError, match="needs 3 values"):
        ps.validate({"xyz": [1.0, 2.0]})


def test_parse_assignments():
    assert parse_assignments(["v=1.5", " d1 = 2 "]) == {"v": "1.5", "d1": "2"}
    with pytest.raises(ParameterError, match="NAME=VALUE"):
        parse_assignments(["v"])
