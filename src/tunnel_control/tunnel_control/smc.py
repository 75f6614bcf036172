"""The sliding-mode trajectory-tracking controller of Section 5.2, eq. (15)-(24), and the velocity
mode (28). Frames: ``map`` ENU, ``base_link`` FLU (e3 = z up), as in :mod:`quadrotor_model`.

Per control cycle, for a reference r(t) = [c_r, psi_r] with its first two derivatives:

  e_c = c_r - c,  e_V = dc_r/dt - V                                              (15)
  sigma = e_V + K1 tanh(mu e_c)                                                  (16)
  a_cmd = d2c_r/dt2 + g e3 + mu K1 (e_V o sech^2(mu e_c)) + K2 tanh(mu sigma)     (18)
  z_B,des = a_cmd / ||a_cmd||                                                    (20)
  y_B,des = (z_B,des x x_C) / ||z_B,des x x_C||,  x_C = [cos psi_r, sin psi_r, 0] (21), (24)
  x_B,des = y_B,des x z_B,des                                                    (22)
  T = a_cmd . R e3   (R: the current attitude)                                   (23)

and in velocity mode  a_cmd = K3 tanh(mu (V_cmd - V)) + g e3                     (28).

T is mass-normalised (m/s^2); PX4 wants ``hover_thrust T / g`` in [0, 1], which is capped at
``max_thrust`` (the paper's 0.75 safety limit). ``hover_thrust`` is the attribute of that name:
the parameter, or the online estimate of :mod:`tunnel_control.hover_thrust`; the cap is absolute.
Two guards the paper does not need in its lab but a real vehicle does: a_cmd's tilt from
vertical is limited to ``max_tilt`` (horizontal part scaled down), and its vertical part is kept
>= ``min_vertical_accel`` so that (20) always points up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_common.geometry import matrix_to_quat, quat_to_matrix
from tunnel_common.params import Param, ParamSet, require
from tunnel_control.quadrotor_model import normalised_thrust

E3 = np.array([0.0, 0.0, 1.0])

CONTROLLER_PARAMS = ParamSet(
    "sliding-mode controller",
    (
        Param("k1", [1.0, 1.0, 1.2], "diagonal of K1 in the sliding variable (16) (x, y, z)", "1/s", length=3,
              greater_than=0.0),
        Param("k2", [2.5, 2.5, 3.0], "diagonal of K2, the reaching gain of (18)", "m/s^2", length=3,
              greater_than=0.0),
        Param("k3", [2.0, 2.0, 2.5], "diagonal of K3 of the velocity mode (28)", "m/s^2", length=3,
              greater_than=0.0),
        Param("mu", 1.5, "mu of tanh(mu .) in (16), (18) and (28)", "1/m", greater_than=0.0),
        Param("hover_thrust", 0.5, "normalised thrust that hovers the vehicle (PX4 MPC_THR_HOVER): "
              "T_norm = hover_thrust T / g; the start of the online estimate (estimate_hover_thrust)",
              greater_than=0.05, less_than=1.0),
        Param("max_thrust", 0.75, "cap of the normalised thrust sent to PX4 (the paper's safety limit)",
              greater_than=0.0, at_most=1.0),
        Param("min_thrust", 0.0, "floor of the normalised thrust while flying", at_least=0.0, less_than=1.0),
        Param("max_tilt", 0.6, "largest tilt of the commanded thrust axis from vertical", "rad", greater_than=0.0,
              less_than=math.pi / 2),
        Param("min_vertical_accel", 2.0, "smallest vertical component of a_cmd (keeps z_B,des up)", "m/s^2",
              greater_than=0.0),
        Param("g", 9.81, "gravitational acceleration", "m/s^2", greater_than=0.0),
    ),
    relations=(
        lambda p: require(p["max_thrust"] > p["hover_thrust"],
                          f"parameter 'max_thrust' = {p['max_thrust']:g} must exceed hover_thrust = "
                          f"{p['hover_thrust']:g} (the vehicle could not climb)"),
        lambda p: require(p["min_thrust"] < p["hover_thrust"],
                          f"parameter 'min_thrust' = {p['min_thrust']:g} must be below hover_thrust = "
                          f"{p['hover_thrust']:g} (the vehicle could not descend)"),
        lambda p: require(p["min_vertical_accel"] < p["g"],
                          f"parameter 'min_vertical_accel' = {p['min_vertical_accel']:g} must be below g"),
    ),
)


@dataclass(frozen=True)
class Reference:
    """A point of the reference trajectory r(t) = [x_r, y_r, z_r, psi_r] (map frame) and derivatives."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float = 0.0

    @classmethod
    def still(cls, position: Any, yaw: float) -> Reference:
        return cls(np.asarray(position, dtype=float).copy(), np.zeros(3), np.zeros(3), float(yaw), 0.0)


@dataclass(frozen=True)
class AttitudeThrust:
    """One controller output: what goes into ``/control/setpoint``, plus diagnostics."""

    attitude_xyzw: np.ndarray  # R_des of (20)-(22) as a quaternion (base_link FLU in map ENU)
    thrust_normalised: float  # PX4's [0, 1], capped at max_thrust
    yaw_rate_ff: float  # body yaw-rate feed-forward, rad/s
    thrust: float  # mass-normalised T of (23), m/s^2, before the cap
    a_cmd: np.ndarray  # (18) or (28) after the tilt / vertical guards, m/s^2
    sigma: np.ndarray  # (16); zeros in velocity mode
    saturated: bool  # the thrust cap, the tilt limit or the vertical guard was active


def desired_rotation(a_cmd: np.ndarray, yaw: float) -> np.ndarray:
    """R_des = [x_B,des, y_B,des, z_B,des] of (20)-(22) with x_C from psi_r (24)."""
    z_b = a_cmd / np.linalg.norm(a_cmd)  # (20)
    x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # (24)
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b)  # (21); never singular since the tilt is < pi/2
    x_b = np.cross(y_b, z_b)  # (22)
    return np.column_stack([x_b, y_b, z_b])


class SlidingModeController:
    """Eq. (15)-(24) (``track``) and (28) (``track_velocity``); stateless apart from its gains."""

    def __init__(self, params: dict[str, Any] | None = None):
        self.p = CONTROLLER_PARAMS.validate(params or {}, allow_unknown=True)
        self.K1 = np.asarray(self.p["k1"], dtype=float)
        self.K2 = np.asarray(self.p["k2"], dtype=float)
        self.K3 = np.asarray(self.p["k3"], dtype=float)
        self.mu = float(self.p["mu"])
        self.g = float(self.p["g"])
        #: the hover thrust of the T -> [0, 1] mapping: the parameter, or the online estimate that
        #: ControlCore sets every cycle (tunnel_control.hover_thrust); always inside (min_thrust, max_thrust)
        self.hover_thrust = float(self.p["hover_thrust"])

    def sliding_variable(self, ref: Reference, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """sigma of (16) with the errors of (15)."""
        e_c = ref.position - position
        e_v = ref.velocity - velocity
        return e_v + self.K1 * np.tanh(self.mu * e_c)

    def command_acceleration(self, ref: Reference, position: np.ndarray, velocity: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
        """(a_cmd of (18), sigma of (16))."""
        e_c = ref.position - np.asarray(position, dtype=float)  # (15)
        e_v = ref.velocity - np.asarray(velocity, dtype=float)
        sigma = e_v + self.K1 * np.tanh(self.mu * e_c)  # (16)
        sech2 = 1.0 / np.cosh(self.mu * e_c) ** 2
        a_cmd = ref.acceleration + self.g * E3 + self.mu * self.K1 * (e_v * sech2) + self.K2 * np.tanh(self.mu * sigma)
        return a_cmd, sigma

    def track(self, ref: Reference, position: Any, velocity: Any, attitude_xyzw: Any) -> AttitudeThrust:
        """Attitude + thrust that make the vehicle track ``ref`` (15)-(24)."""
        a_cmd, sigma = self.command_acceleration(ref, position, velocity)
        return self.attitude_thrust(a_cmd, ref.yaw, attitude_xyzw, ref.yaw_rate, sigma)

    def track_velocity(self, V_cmd: Any, velocity: Any, attitude_xyzw: Any, yaw: float,
                       yaw_rate: float = 0.0) -> AttitudeThrust:
        """Velocity mode (28): a_cmd = K3 tanh(mu (V_cmd - V)) + g e3, yaw psi_r = ``yaw``."""
        a_cmd = self.K3 * np.tanh(self.mu * (np.asarray(V_cmd, dtype=float) - np.asarray(velocity, dtype=float)))
        a_cmd = a_cmd + self.g * E3
        return self.attitude_thrust(a_cmd, yaw, attitude_xyzw, yaw_rate, np.zeros(3))

    def attitude_thrust(self, a_cmd: np.ndarray, yaw: float, attitude_xyzw: Any, yaw_rate: float = 0.0,
                        sigma: np.ndarray | None = None) -> AttitudeThrust:
        """(20)-(24) and the [0, 1] thrust mapping for a commanded acceleration."""
        a, guarded = self.guard(a_cmd)
        R_des = desired_rotation(a, yaw)
        R = quat_to_matrix(attitude_xyzw)
        T = float(a @ R[:, 2])  # (23)
        u = normalised_thrust(T, self.hover_thrust, self.g)
        u_capped = min(max(u, self.p["min_thrust"]), self.p["max_thrust"])
        return AttitudeThrust(
            attitude_xyzw=matrix_to_quat(R_des), thrust_normalised=float(u_capped), yaw_rate_ff=float(yaw_rate),
            thrust=T, a_cmd=a, sigma=np.zeros(3) if sigma is None else sigma,
            saturated=guarded or u_capped != u,
        )

    def guard(self, a_cmd: np.ndarray) -> tuple[np.ndarray, bool]:
        """a_cmd with a vertical part >= min_vertical_accel and a tilt <= max_tilt (and whether it changed)."""
        a = np.asarray(a_cmd, dtype=float).copy()
        changed = False
        if a[2] < self.p["min_vertical_accel"]:
            a[2] = self.p["min_vertical_accel"]
            changed = True
        horiz = math.hypot(a[0], a[1])
        limit = a[2] * math.tan(self.p["max_tilt"])
        if horiz > limit:
            a[:2] *= limit / horiz
            changed = True
        return a, changed
