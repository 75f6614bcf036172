"""The reference trajectory r(t) = [c_r(t), psi_r(t)] the sliding-mode controller tracks (Section 5.3).

A :class:`ReferenceGenerator` keeps a time-ordered chain of pieces (minimum-jerk segments (26),
straight trapezoidal segments, constant-velocity descents, holds) and a yaw ramp. Every plan
ends in a hold, so the reference is defined for all future times and never runs on blind:

- ``to_goal`` (on every new axis estimate, modes minjerk | trapezoid): the initial state is the
  reference being executed, sampled ``latency`` seconds ahead (the new segment starts then);
  the final state is G1 with velocity (27) v_avg (G2 - G1)/||G2 - G1|| and zero acceleration
  (minjerk), or G1 at rest along the straight line (trapezoid). **Segment duration:**
  ``||G1 - c_r(t0)|| / v_avg``, clipped to [segment_min_duration, segment_max_duration] -- the
  time to reach G1 at the average speed, so the speed stays close to v_avg. A minimum-jerk
  segment is followed by a braking segment to rest (used only if no new estimate arrives) and a
  hold. If the vehicle is more than ``replan_error`` from the reference, the segment starts from
  the vehicle's measured state instead. Yaw turns toward the direction G1 -> G2 at the constant
  rate that completes the turn in the segment's duration (at most ``yaw_rate``).
- ``brake`` (hold position): a minimum-jerk stop from the current reference state, then a hold.
- ``takeoff`` / ``descend``: vertical minimum-jerk climb to the takeoff altitude; a descent at
  ``land_speed`` reached smoothly, continued below the floor until the vehicle reports landed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from tunnel_common.params import Param, ParamSet, require
from tunnel_control.minimum_jerk import MinJerkSegment
from tunnel_control.smc import Reference
from tunnel_control.trapezoid import StraightSegment, YawRamp

TRAJECTORY_MODES = ("minjerk", "trapezoid", "velocity")
HISTORY_S = 2.0  # how long finished pieces stay sampleable

TRAJECTORY_PARAMS = ParamSet(
    "trajectory",
    (
        Param("trajectory", "minjerk", "reference in autonomous flight: minjerk (26)-(27), trapezoid (straight "
              "lines, experiments 2-3) or velocity (mode (28) on a filtered law (6))", choices=TRAJECTORY_MODES),
        Param("v_avg", 0.4, "average speed v_avg of (27) / cruise speed of the trapezoid", "m/s", greater_than=0.0),
        Param("latency", 0.05, "latency allowance: a new segment starts this long after the estimate arrives", "s",
              at_least=0.0, at_most=1.0),
        Param("segment_min_duration", 1.0, "shortest minimum-jerk segment", "s", greater_than=0.0),
        Param("segment_max_duration", 8.0, "longest minimum-jerk segment", "s", greater_than=0.0),
        Param("accel_max", 0.5, "acceleration of the trapezoid", "m/s^2", greater_than=0.0),
        Param("brake_accel", 1.0, "mean deceleration of a braking segment (stop, hold, end of a plan)", "m/s^2",
              greater_than=0.0),
        Param("yaw_rate", 0.6, "largest yaw rate of the yaw ramps toward G2", "rad/s", greater_than=0.0),
        Param("replan_error", 0.6, "start a new segment from the measured state when the vehicle is further "
              "than this from the reference", "m", greater_than=0.0),
        Param("takeoff_speed", 0.3, "average climb speed of the takeoff", "m/s", greater_than=0.0),
        Param("land_speed", 0.3, "descent speed of the landing", "m/s", greater_than=0.0),
    ),
    relations=(
        lambda p: require(p["segment_max_duration"] >= p["segment_min_duration"],
                          f"parameter 'segment_max_duration' = {p['segment_max_duration']:g} must be >= "
                          f"segment_min_duration = {p['segment_min_duration']:g}"),
    ),
)


class Piece(Protocol):
    duration: float

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class Hold:
    """Stay at ``position`` (forever)."""

    position: np.ndarray
    duration: float = math.inf

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.position.copy(), np.zeros(3), np.zeros(3)


@dataclass(frozen=True)
class ConstantVelocity:
    """c_r(t) = p0 + v t (the landing descent)."""

    p0: np.ndarray
    velocity: np.ndarray
    duration: float = math.inf

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = max(float(t), 0.0)
        return self.p0 + self.velocity * t, self.velocity.copy(), np.zeros(3)


@dataclass(frozen=True)
class Plan:
    """What ``to_goal`` planned (for logs and tests)."""

    t0: float
    duration: float
    start: Reference
    goal: np.ndarray
    final_velocity: np.ndarray
    from_measured_state: bool


class ReferenceGenerator:
    """The chain of reference pieces and the yaw ramp (module docstring)."""

    def __init__(self, params: dict[str, Any] | None = None):
        self.p = TRAJECTORY_PARAMS.validate(params or {}, allow_unknown=True)
        self._pieces: list[tuple[float, Piece]] = []
        self._yaw: tuple[float, YawRamp] = (0.0, YawRamp(0.0, 0.0, 1.0))
        self.last_plan: Plan | None = None

    # --- sampling ----------------------------------------------------------------------------

    def sample(self, t: float) -> Reference:
        """r(t) and its derivatives. Before :meth:`reset` this raises RuntimeError."""
        if not self._pieces:
            raise RuntimeError("reference generator used before reset()")
        t0, piece = self._pieces[0]
        for start, pc in self._pieces:
            if start <= t:
                t0, piece = start, pc
            else:
                break
        p, v, a = piece.state(t - t0)
        yt0, ramp = self._yaw
        yaw, yaw_rate = ramp.state(t - yt0)
        return Reference(p, v, a, yaw, yaw_rate)

    @property
    def settled_time(self) -> float:
        """When the current chain reaches its final hold (inf for a descent)."""
        t0, piece = self._pieces[-1]
        return t0 if isinstance(piece, Hold) else math.inf

    @property
    def yaw_settled_time(self) -> float:
        t0, ramp = self._yaw
        return t0 + ramp.duration

    # --- planning ----------------------------------------------------------------------------

    def reset(self, t: float, position: Any, yaw: float) -> None:
        """Hold at ``position`` with heading ``yaw`` from time t on (drops every plan)."""
        self._pieces = [(float(t), Hold(np.asarray(position, dtype=float).copy()))]
        self._yaw = (float(t), YawRamp(float(yaw), 0.0, 1.0))

    def _replace_from(self, t0: float, pieces: list[Piece]) -> None:
        kept = [(s, pc) for s, pc in self._pieces if s < t0]
        if not kept:  # keep the piece in force at t0 so that earlier samples stay defined
            kept = self._pieces[:1]
        while len(kept) > 1 and kept[1][0] <= t0 - HISTORY_S:  # forget pieces long finished
            kept.pop(0)
        start = t0
        for pc in pieces:
            kept.append((start, pc))
            start += pc.duration
        self._pieces = kept

    def set_yaw(self, t: float, ramp: YawRamp) -> None:
        self._yaw = (float(t), ramp)

    def yaw_to(self, t: float, yaw: float, rate: float | None = None) -> None:
        """Turn from the current reference yaw toward ``yaw`` at ``rate`` (default yaw_rate)."""
        self.set_yaw(t, YawRamp.plan(self.sample(t).yaw, yaw, rate or self.p["yaw_rate"]))

    def _brake_pieces(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> list[Piece]:
        speed = float(np.linalg.norm(v))
        T = max(0.8, 2.0 * speed / self.p["brake_accel"], math.sqrt(float(np.linalg.norm(a)) / 0.5))
        pf = p + v * (T / 2)
        return [MinJerkSegment.solve(p, v, a, pf, np.zeros(3), np.zeros(3), T), Hold(pf)]

    def brake(self, t: float) -> np.ndarray:
        """Stop smoothly from the reference state at t, then hold; returns the hold position."""
        ref = self.sample(t)
        pieces = self._brake_pieces(ref.position, ref.velocity, ref.acceleration)
        self._replace_from(t, pieces)
        self.set_yaw(t, YawRamp(ref.yaw, 0.0, 1.0))
        return pieces[-1].position

    def brake_from_state(self, t: float, position: Any, velocity: Any, yaw: float) -> np.ndarray:
        """Stop smoothly from a measured state (after velocity mode, where no position reference exists)."""
        p = np.asarray(position, dtype=float)
        pieces = self._brake_pieces(p, np.asarray(velocity, dtype=float), np.zeros(3))
        self._pieces = [(float(t), pieces[0]), (float(t) + pieces[0].duration, pieces[1])]
        self.set_yaw(t, YawRamp(float(yaw), 0.0, 1.0))
        return pieces[-1].position

    def _start_state(self, t0: float, position: np.ndarray | None, velocity: np.ndarray | None,
                     now: float) -> tuple[Reference, bool]:
        ref = self.sample(t0)
        if position is not None:
            here = self.sample(now).position
            if float(np.linalg.norm(here - position)) > self.p["replan_error"]:
                v = np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float)
                return Reference(position + v * (t0 - now), v, np.zeros(3), ref.yaw, 0.0), True
        return ref, False

    def to_goal(self, t: float, g1: Any, direction: Any, position: Any = None, velocity: Any = None,
                mode: str | None = None) -> Plan:
        """Plan toward G1 with final direction ``direction`` (unit G1 -> G2), eq. (26)-(27) or the
        trapezoid; ``position``/``velocity`` (measured) enable the replan_error rule."""
        mode = mode or self.p["trajectory"]
        g1 = np.asarray(g1, dtype=float)
        d = np.asarray(direction, dtype=float)
        d = d / max(float(np.linalg.norm(d)), 1e-12)
        t0 = float(t) + self.p["latency"]
        pos = None if position is None else np.asarray(position, dtype=float)
        start, measured = self._start_state(t0, pos, None if velocity is None else np.asarray(velocity), float(t))
        dist = float(np.linalg.norm(g1 - start.position))
        v_avg = self.p["v_avg"]
        if mode == "trapezoid":
            seg = StraightSegment.plan(start.position, g1, start.velocity, v_avg, self.p["accel_max"], 0.0)
            pieces: list[Piece] = [seg, Hold(g1.copy())] if seg.duration > 0 else [Hold(g1.copy())]
            vf = np.zeros(3)
            T = seg.duration
        else:
            T = min(max(dist / v_avg, self.p["segment_min_duration"]), self.p["segment_max_duration"])
            vf = v_avg * d  # (27)
            seg = MinJerkSegment.solve(start.position, start.velocity, start.acceleration, g1, vf, np.zeros(3), T)
            pieces = [seg, *self._brake_pieces(g1, vf, np.zeros(3))]
        self._replace_from(t0, pieces)
        if math.hypot(d[0], d[1]) > 0.2:  # yaw toward G2 unless the axis is near vertical
            target = math.atan2(d[1], d[0])
            turn = abs(math.remainder(target - start.yaw, 2 * math.pi))
            rate = min(self.p["yaw_rate"], max(turn / max(T, 1e-3), 0.05))
            self.set_yaw(t0, YawRamp.plan(start.yaw, target, rate))
        self.last_plan = Plan(t0, T, start, g1.copy(), vf, measured)
        return self.last_plan

    def takeoff(self, t: float, position: Any, yaw: float, altitude: float) -> np.ndarray:
        """Vertical minimum-jerk climb from ``position`` (on the floor) by ``altitude``; returns the target."""
        p0 = np.asarray(position, dtype=float)
        target = p0 + np.array([0.0, 0.0, float(altitude)])
        T = max(float(altitude) / self.p["takeoff_speed"], 1.0)
        seg = MinJerkSegment.solve(p0, np.zeros(3), np.zeros(3), target, np.zeros(3), np.zeros(3), T)
        self._pieces = [(float(t), seg), (float(t) + T, Hold(target))]
        self.set_yaw(t, YawRamp(float(yaw), 0.0, 1.0))
        return target

    def descend(self, t: float, position: Any | None = None, depth: float = 50.0) -> None:
        """Descend at land_speed (reached in a smooth 1 s segment) from the reference at t, or from
        ``position`` when given (e.g. the measured position after velocity mode), for up to
        ``depth`` metres: the vehicle reports landed long before."""
        ref = self.sample(t)
        p = ref.position if position is None else np.asarray(position, dtype=float)
        v0 = ref.velocity if position is None else np.zeros(3)
        a0 = ref.acceleration if position is None else np.zeros(3)
        vd = np.array([0.0, 0.0, -self.p["land_speed"]])
        T = 1.0
        p1 = p + (v0 + vd) * T / 2  # horizontal speed braked to 0, vertical brought to -land_speed
        seg = MinJerkSegment.solve(p, v0, a0, p1, vd, np.zeros(3), T)
        self._replace_from(float(t), [seg, ConstantVelocity(p1, vd, depth / self.p["land_speed"]),
                                      Hold(p1 + vd * depth / self.p["land_speed"])])
        self.set_yaw(t, YawRamp(ref.yaw, 0.0, 1.0))
