"""Vehicle poses over time: a short history interpolated at any stamp inside it.

Perception registers each camera frame with the pose at the frame's stamp, navigation places each
axis estimate with the pose at its cloud's stamp: a late cloud must not be misplaced by the motion
since. Both read the same :class:`PoseHistory`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from tunnel_common.geometry import unit


@dataclass(frozen=True)
class Pose:
    t: float
    position: np.ndarray  # map
    orientation: np.ndarray  # xyzw, base_link in map


def slerp(q0: np.ndarray, q1: np.ndarray, f: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions, f in [0, 1]."""
    q0, q1 = unit(q0), unit(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        return unit(q0 + f * (q1 - q0))
    th = math.acos(d)
    return (math.sin((1 - f) * th) * q0 + math.sin(f * th) * q1) / math.sin(th)


class PoseHistory:
    """The last ``window`` seconds of vehicle poses, interpolated at any time inside them."""

    def __init__(self, window: float = 2.0, max_extrapolation: float = 0.1):
        self.window = window
        self.max_extrapolation = max_extrapolation
        self._t: list[float] = []
        self._poses: list[Pose] = []

    def add(self, pose: Pose) -> None:
        if self._t and pose.t < self._t[-1]:  # out of order: keep the list sorted
            i = bisect.bisect(self._t, pose.t)
            self._t.insert(i, pose.t)
            self._poses.insert(i, pose)
        else:
            self._t.append(pose.t)
            self._poses.append(pose)
        while self._t and self._t[0] < self._t[-1] - self.window:
            del self._t[0]
            del self._poses[0]

    @property
    def latest(self) -> Pose | None:
        return self._poses[-1] if self._poses else None

    def at(self, t: float) -> Pose | None:
        """The pose at time t (linear position, slerp orientation); None when t lies outside the
        history (older than the window, or newer than the latest pose by more than
        max_extrapolation, when the latest pose is used)."""
        if not self._t or t < self._t[0] - 1e-9:
            return None
        if t >= self._t[-1]:
            return self._poses[-1] if t - self._t[-1] <= self.max_extrapolation else None
        i = bisect.bisect_right(self._t, t)
        a, b = self._poses[i - 1], self._poses[i]
        f = 0.0 if b.t == a.t else (t - a.t) / (b.t - a.t)
        return Pose(t, (1 - f) * a.position + f * b.position, slerp(a.orientation, b.orientation, f))
