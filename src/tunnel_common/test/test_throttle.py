"""WarningThrottle on a simulated clock."""

from __future__ import annotations

import math

import pytest

from tunnel_common.throttle import WarningThrottle


def test_each_kind_at_most_once_per_period():
    t = {"now": 0.0}
    out: list[str] = []
    w = WarningThrottle(out.append, 5.0, clock=lambda: t["now"])
    assert w.warn("frame", "a") and not w.warn("frame", "b")
    assert w.warn("pose", "c")  # another kind is not held back
    t["now"] = 4.9
    assert not w.warn("frame", "d")
    t["now"] = 5.0
    assert w.warn("frame", "e")
    assert out == ["a", "c", "e"] and w.suppressed == 2


def test_an_infinite_period_warns_once_per_kind():
    out: list[str] = []
    w = WarningThrottle(out.append, math.inf)
    for _ in range(3):
        w.warn("x", "once")
    assert out == ["once"]


def test_a_period_must_be_positive():
    with pytest.raises(ValueError, match="period"):
        WarningThrottle(print, 0.0)
