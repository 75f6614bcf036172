"""The straight-line trajectory with a trapezoidal velocity profile that the paper's experiments
2-3 used instead of (26) in the narrow part of the lab tunnel (Section 6.1: "slower straight
motion trajectories based on trapezoidal velocity profile"), and the constant-rate yaw ramp
of Section 5.3.

Along the segment from p0 to p1 the path coordinate s goes 0 -> L: from the start speed v0
it accelerates (or decelerates) at ``accel`` to the peak speed, cruises, and decelerates at
``accel`` to the final speed vf. When there is no room for the cruise the profile is a
triangle; when v0 is too fast to reach vf within L at ``accel``, it decelerates uniformly over L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import wrap_angle


@dataclass(frozen=True)
class TrapezoidProfile:
    """s(t) on [0, duration] (1-D): phases (accelerate, cruise, decelerate)."""

    length: float
    v0: float
    v_peak: float
    vf: float
    a1: float  # signed acceleration of phase 1
    a3: float  # signed acceleration of phase 3 (<= 0)
    t1: float  # end of phase 1
    t2: float  # end of the cruise
    duration: float

    @classmethod
    def plan(cls, length: float, v0: float, v_cruise: float, accel: float, vf: float = 0.0) -> TrapezoidProfile:
        """Profile over ``length`` >= 0 from v0 >= 0 to vf >= 0 with peak <= max(v_cruise, v0 while braking)."""
        L = max(float(length), 0.0)
        v0, vf = max(float(v0), 0.0), max(float(vf), 0.0)
        vmax, a = float(v_cruise), float(accel)
        if L < 1e-12:
            return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        vf = min(vf, vmax)
        vp = min(vmax, math.sqrt((2 * a * L + v0 * v0 + vf * vf) / 2))
        d1 = abs(vp * vp - v0 * v0) / (2 * a)
        d3 = (vp * vp - vf * vf) / (2 * a)
        if d1 + d3 > L + 1e-12:  # v0 too fast: uniform deceleration to vf over L
            a_dec = (v0 * v0 - vf * vf) / (2 * L)
            T = 2 * L / (v0 + vf)
            return cls(L, v0, v0, vf, -a_dec, -a_dec, T, T, T)
        a1 = math.copysign(a, vp - v0) if vp != v0 else 0.0
        t1 = abs(vp - v0) / a
        t_cruise = (L - d1 - d3) / vp if vp > 0 else 0.0
        t3 = (vp - vf) / a
        return cls(L, v0, vp, vf, a1, -a if t3 > 0 else 0.0, t1, t1 + t_cruise, t1 + t_cruise + t3)

    def state(self, t: float) -> tuple[float, float, float]:
        """(s, ds/dt, d2s/dt2) at t (clipped to [0, duration])."""
        t = min(max(float(t), 0.0), self.duration)
        if t <= self.t1:
            return self.v0 * t + 0.5 * self.a1 * t * t, self.v0 + self.a1 * t, self.a1
        s1 = self.v0 * self.t1 + 0.5 * self.a1 * self.t1 ** 2
        v1 = self.v0 + self.a1 * self.t1
        if t <= self.t2:
            return s1 + v1 * (t - self.t1), v1, 0.0
        s2 = s1 + v1 * (self.t2 - self.t1)
        dt = t - self.t2
        return s2 + v1 * dt + 0.5 * self.a3 * dt * dt, v1 + self.a3 * dt, self.a3


@dataclass(frozen=True)
class StraightSegment:
    """The trapezoidal profile along the straight line p0 -> p1 (3-D)."""

    p0: np.ndarray
    direction: np.ndarray
    profile: TrapezoidProfile

    @classmethod
    def plan(cls, p0: Any, p1: Any, v0: Any, v_cruise: float, accel: float, vf: float = 0.0) -> StraightSegment:
        """From p0 to p1; the start speed is the part of velocity v0 along the line (never negative)."""
        p0 = np.asarray(p0, dtype=float)
        d = np.asarray(p1, dtype=float) - p0
        L = float(np.linalg.norm(d))
        u = d / L if L > 1e-9 else np.zeros(3)
        s0 = max(float(np.dot(np.asarray(v0, dtype=float), u)), 0.0)
        return cls(p0.copy(), u, TrapezoidProfile.plan(L, s0, v_cruise, accel, vf))

    @property
    def duration(self) -> float:
        return self.profile.duration

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = self.profile.state(t)
        return self.p0 + s * self.direction, ds * self.direction, dds * self.direction


@dataclass(frozen=True)
class YawRamp:
    """psi(t) from yaw0 to yaw1 (the short way round) at a constant rate, then held (Section 5.3)."""

    yaw0: float
    delta: float  # signed change, |delta| <= pi
    rate: float  # > 0

    @classmethod
    def plan(cls, yaw0: float, yaw1: float, rate: float) -> YawRamp:
        return cls(float(yaw0), wrap_angle(float(yaw1) - float(yaw0)), abs(float(rate)))

    @classmethod
    def turn(cls, yaw0: float, delta: float, rate: float) -> YawRamp:
        """A signed turn of ``delta`` radians (may exceed pi: a search rotation)."""
        return cls(float(yaw0), float(delta), abs(float(rate)))

    @property
    def duration(self) -> float:
        return abs(self.delta) / self.rate if self.rate > 0 else 0.0

    def state(self, t: float) -> tuple[float, float]:
        """(psi, dpsi/dt) at local time t."""
        T = self.duration
        if t >= T or T == 0.0:
            return wrap_angle(self.yaw0 + self.delta), 0.0
        t = max(float(t), 0.0)
        r = math.copysign(self.rate, self.delta)
        return wrap_angle(self.yaw0 + r * t), r
