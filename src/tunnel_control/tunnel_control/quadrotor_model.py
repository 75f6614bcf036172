"""The quadrotor of Section 5.1, eq. (11)-(14), with an inner attitude loop standing in for PX4's.

World frame ``map`` ENU, body ``base_link`` FLU, so that eq. (12) reads as printed:
``dV/dt = -g e3 + T R e3`` with e3 = z up and the thrust along the body +z axis.

Inputs are what PX4 accepts in offboard attitude mode (``SET_ATTITUDE_TARGET``): a desired
attitude, a collective thrust normalised to [0, 1], and an optional body yaw-rate feed-forward.
The normalised thrust maps to the mass-normalised thrust T of (12) linearly through the hover
thrust (PX4's ``MPC_THR_HOVER``): ``T = g u / hover_thrust``, so u = hover_thrust hovers.

Inner loop (the stand-in for PX4's ``mc_att_control`` + ``mc_rate_control``), a cascade:

- attitude P loop on the quaternion error ``q_e = q^-1 q_sp`` (body frame), PX4's law:
  ``Omega_sp = 2 sign(q_e.w) K q_e.xyz + [0, 0, yaw_rate_ff]`` with
  ``K = diag(1/tau_att, 1/tau_att, 1/tau_yaw)``, clipped to the maximum body rates;
- rate loop: the torque ``tau = J (Omega_sp - Omega) / tau_rate + Omega x J Omega`` fed to (14).

For small errors each tilt axis is ``tau_rate tau_att s^2 + tau_att s + 1`` from setpoint to
angle. With the defaults (tau_att = 0.15 s, tau_rate = 0.03 s, PX4's MC_ROLL_P ~ 6.5) the poles
are at -9.2 and -24 rad/s: an over-damped loop of about 1.3 Hz (-3 dB) bandwidth
(``QuadrotorParams.attitude_bandwidth_hz``), much faster than the sliding-mode outer loop
(K2 mu = 3 rad/s), as the paper's time-scale separation assumes.
The rotors lag the thrust command by a first-order ``thrust_time_constant``.

Ground contact: with ``ground_z`` set, the body origin cannot sink below it. The vehicle is
``landed`` while it rests there with less vertical thrust than its weight: it then sits level
(at its yaw), with zero velocity and body rates; it lifts off as soon as T R e3 . e3 > g.

Used by the closed-loop simulator (``tunnelnav sim --model quadrotor``) and the simulated
flight controller of tunnel_sim; keep this API stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tunnel_common.geometry import quat_from_yaw, quat_to_matrix, yaw_from_quat
from tunnel_common.params import Param, ParamSet

E3 = np.array([0.0, 0.0, 1.0])


def mass_normalised_thrust(u: float, hover_thrust: float, g: float = 9.81) -> float:
    """Normalised thrust u in [0, 1] (PX4) -> mass-normalised thrust T (m/s^2) of eq. (12)."""
    return g * u / hover_thrust


def normalised_thrust(T: float, hover_thrust: float, g: float = 9.81) -> float:
    """Mass-normalised thrust T (m/s^2) -> PX4's normalised thrust ``hover_thrust T / g`` (uncapped)."""
    return hover_thrust * T / g


QUADROTOR_PARAMS = ParamSet(
    "quadrotor model",
    (
        Param("hover_thrust", 0.5, "normalised thrust that holds the vehicle in hover (PX4 MPC_THR_HOVER)",
              greater_than=0.05, less_than=1.0),
        Param("attitude_time_constant", 0.15, "roll/pitch attitude loop time constant (1 / PX4 MC_ROLL_P)", "s",
              greater_than=0.0),
        Param("yaw_time_constant", 0.35, "yaw attitude loop time constant (1 / PX4 MC_YAW_P)", "s",
              greater_than=0.0),
        Param("rate_time_constant", 0.03, "body-rate loop time constant", "s", greater_than=0.0),
        Param("thrust_time_constant", 0.03, "rotor thrust lag behind the command (0 = none)", "s", at_least=0.0),
        Param("max_body_rate", 3.8, "roll/pitch rate limit (PX4 MC_ROLLRATE_MAX 220 deg/s)", "rad/s",
              greater_than=0.0),
        Param("max_yaw_rate", 3.5, "yaw rate limit (PX4 MC_YAWRATE_MAX 200 deg/s)", "rad/s", greater_than=0.0),
        Param("max_thrust_physical", 1.0, "largest normalised thrust the rotors produce", greater_than=0.0,
              at_most=1.0),
        Param("drag", 0.0, "linear aerodynamic drag per unit mass (the paper neglects it)", "1/s", at_least=0.0),
        Param("inertia", [0.012, 0.012, 0.022], "diagonal of the inertia matrix J", "kg m^2", length=3,
              greater_than=0.0),
        Param("g", 9.81, "gravitational acceleration", "m/s^2", greater_than=0.0),
        Param("integration_step", 0.002, "largest integration sub-step of (11)-(14)", "s", greater_than=0.0,
              at_most=0.02),
    ),
)


@dataclass
class QuadrotorState:
    """Rigid-body state: position and velocity in ``map`` (ENU), attitude of ``base_link`` (FLU) in
    ``map`` as a ROS quaternion [x, y, z, w], body rates in ``base_link``."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    body_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    landed: bool = False

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=float).reshape(3).copy()
        self.velocity = np.asarray(self.velocity, dtype=float).reshape(3).copy()
        q = np.asarray(self.attitude_xyzw, dtype=float).reshape(4)
        self.attitude_xyzw = q / np.linalg.norm(q)
        self.body_rates = np.asarray(self.body_rates, dtype=float).reshape(3).copy()

    @classmethod
    def at_rest(cls, position: Any, yaw: float = 0.0, landed: bool = False) -> QuadrotorState:
        """Level and still at ``position`` with heading ``yaw`` (rad, from map x toward y)."""
        return cls(np.asarray(position, dtype=float), attitude_xyzw=quat_from_yaw(yaw), landed=landed)

    @property
    def rotation(self) -> np.ndarray:
        """R of eq. (13): base_link vectors -> map."""
        return quat_to_matrix(self.attitude_xyzw)

    @property
    def yaw(self) -> float:
        return yaw_from_quat(self.attitude_xyzw)

    def copy(self) -> QuadrotorState:
        return replace(self)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical and inner-loop parameters (see the module docstring; defaults = QUADROTOR_PARAMS)."""

    hover_thrust: float = 0.5
    attitude_time_constant: float = 0.15
    yaw_time_constant: float = 0.35
    rate_time_constant: float = 0.03
    thrust_time_constant: float = 0.03
    max_body_rate: float = 3.8
    max_yaw_rate: float = 3.5
    max_thrust_physical: float = 1.0
    drag: float = 0.0
    inertia: tuple[float, float, float] = (0.012, 0.012, 0.022)
    g: float = 9.81
    integration_step: float = 0.002
    ground_z: float | None = None  # lowest height of the body origin (floor + landing gear); None = no ground

    @classmethod
    def from_params(cls, values: dict[str, Any] | None = None, ground_z: float | None = None) -> QuadrotorParams:
        """Validated through :data:`QUADROTOR_PARAMS` (unknown names ignored); raises ParameterError."""
        p = QUADROTOR_PARAMS.validate(values or {}, allow_unknown=True)
        p["inertia"] = tuple(p["inertia"])
        return cls(**p, ground_z=ground_z)

    @property
    def attitude_bandwidth_hz(self) -> float:
        """-3 dB bandwidth of the small-angle tilt response (the inner loop's documented bandwidth)."""
        ta, tr = self.attitude_time_constant, self.rate_time_constant
        w = np.logspace(-2, 3, 4000)
        mag = 1.0 / np.abs(-tr * ta * w**2 + 1j * ta * w + 1.0)
        return float(w[np.argmax(mag < 1 / math.sqrt(2))] / (2 * math.pi))


class QuadrotorModel:
    """Eq. (11)-(14) driven by attitude + normalised thrust setpoints through the inner loop."""

    def __init__(self, params: QuadrotorParams | None = None, state: QuadrotorState | None = None):
        self.params = params or QuadrotorParams()
        p = self.params
        self._J = np.asarray(p.inertia, dtype=float)
        self._k_att = np.array([1 / p.attitude_time_constant, 1 / p.attitude_time_constant, 1 / p.yaw_time_constant])
        self._rate_max = np.array([p.max_body_rate, p.max_body_rate, p.max_yaw_rate])
        self.state = QuadrotorState(np.zeros(3))
        self.thrust = 0.0  # current mass-normalised thrust T of (12), m/s^2 (after the rotor lag)
        self.acceleration = np.zeros(3)  # last dV/dt, map frame
        self.touchdown_speed = 0.0  # vertical speed at the last touchdown, m/s
        self.reset(state if state is not None else QuadrotorState(np.zeros(3)))

    @property
    def landed(self) -> bool:
        return self.state.landed

    @property
    def specific_force_body(self) -> np.ndarray:
        """What an accelerometer reads (m/s^2, base_link): the acceleration minus gravity, in the body frame."""
        return self.state.rotation.T @ (self.acceleration + self.params.g * E3)

    def set_ground(self, ground_z: float | None) -> None:
        """Move the ground (e.g. the floor height under the vehicle in a simulated world)."""
        self.params = replace(self.params, ground_z=ground_z)

    def reset(self, state: QuadrotorState) -> None:
        """Restart from ``state`` (rotor thrust back to zero)."""
        self.state = state.copy()
        self.thrust = 0.0
        self.acceleration = np.zeros(3)
        self.touchdown_speed = 0.0
        gz = self.params.ground_z
        if gz is not None and self.state.position[2] <= gz + 1e-9:
            self.state.position[2] = gz
            self.state.landed = True

    def step(self, attitude_setpoint_xyzw: Any, thrust_normalised_0_1: float, dt: float,
             yaw_rate_ff: float = 0.0) -> QuadrotorState:
        """Hold the setpoint for ``dt`` seconds (integrated in sub-steps of at most
        ``integration_step``) and return the new state (also ``self.state``)."""
        if not dt > 0:
            return self.state
        p = self.params
        q_sp = np.asarray(attitude_setpoint_xyzw, dtype=float).reshape(4)
        n = float(np.linalg.norm(q_sp))
        q_sp = q_sp / n if math.isfinite(n) and n > 1e-9 else self.state.attitude_xyzw.copy()
        u = float(thrust_normalised_0_1) if math.isfinite(float(thrust_normalised_0_1)) else 0.0
        u = min(max(u, 0.0), p.max_thrust_physical)
        T_cmd = mass_normalised_thrust(u, p.hover_thrust, p.g)
        ff = float(yaw_rate_ff) if math.isfinite(float(yaw_rate_ff)) else 0.0
        n_sub = max(1, int(math.ceil(dt / p.integration_step - 1e-9)))
        h = dt / n_sub
        lag = 1.0 - math.exp(-h / p.thrust_time_constant) if p.thrust_time_constant > 0 else 1.0
        st = self.state
        x = [*st.position, *st.velocity, *st.attitude_xyzw, *st.body_rates]
        landed = st.landed
        acc = (0.0, 0.0, 0.0)
        for _ in range(n_sub):
            self.thrust += (T_cmd - self.thrust) * lag
            landed, acc = self._substep(x, landed, q_sp, ff, h)
        st.position = np.array(x[0:3])
        st.velocity = np.array(x[3:6])
        st.attitude_xyzw = np.array(x[6:10])
        st.body_rates = np.array(x[10:13])
        st.landed = landed
        self.acceleration = np.array(acc)
        return st

    # --- one integration sub-step (scalar arithmetic: ~10x cheaper than numpy on 3-vectors) -----

    def _substep(self, x: list[float], landed: bool, q_sp: np.ndarray, yaw_rate_ff: float, h: float
                 ) -> tuple[bool, tuple[float, float, float]]:
        """Advance x = [position, velocity, quaternion xyzw, body rates] in place by h."""
        p = self.params
        qx, qy, qz, qw = x[6], x[7], x[8], x[9]
        T = self.thrust
        # R e3 (third column of the rotation matrix) and eq. (12)
        zx = 2 * (qx * qz + qy * qw)
        zy = 2 * (qy * qz - qx * qw)
        zz = 1 - 2 * (qx * qx + qy * qy)
        ax = T * zx - p.drag * x[3]
        ay = T * zy - p.drag * x[4]
        az = T * zz - p.g - p.drag * x[5]
        if landed:
            if az <= 0.0:  # the ground carries the rest of the weight: level, still
                self._level(x)
                return True, (0.0, 0.0, 0.0)
            landed = False
        # inner loop: attitude P on q_e = q^-1 q_sp -> rate setpoint -> rate-loop torque -> (14)
        sx, sy, sz, sw = q_sp
        ew = qw * sw + qx * sx + qy * sy + qz * sz
        ex = qw * sx - qx * sw - qy * sz + qz * sy
        ey = qw * sy + qx * sz - qy * sw - qz * sx
        ez = qw * sz - qx * sy + qy * sx - qz * sw
        sgn = 2.0 if ew >= 0 else -2.0
        k = self._k_att
        lim = self._rate_max
        r_sp = (min(max(sgn * k[0] * ex, -lim[0]), lim[0]), min(max(sgn * k[1] * ey, -lim[1]), lim[1]),
                min(max(sgn * k[2] * ez + yaw_rate_ff, -lim[2]), lim[2]))
        wx, wy, wz = x[10], x[11], x[12]
        Jx, Jy, Jz = self._J
        gx, gy, gz = (wy * Jz * wz - wz * Jy * wy, wz * Jx * wx - wx * Jz * wz, wx * Jy * wy - wy * Jx * wx)  # w x Jw
        tr = p.rate_time_constant
        tau = (Jx * (r_sp[0] - wx) / tr + gx, Jy * (r_sp[1] - wy) / tr + gy, Jz * (r_sp[2] - wz) / tr + gz)
        wdx, wdy, wdz = (tau[0] - gx) / Jx, (tau[1] - gy) / Jy, (tau[2] - gz) / Jz  # (14)
        # semi-implicit Euler for (11)-(12), exponential map for (13)
        x[3] += ax * h
        x[4] += ay * h
        x[5] += az * h
        x[0] += x[3] * h
        x[1] += x[4] * h
        x[2] += x[5] * h
        wx, wy, wz = wx + wdx * h, wy + wdy * h, wz + wdz * h
        x[10], x[11], x[12] = wx, wy, wz
        n = math.sqrt(wx * wx + wy * wy + wz * wz)
        if n * h > 1e-12:
            half = 0.5 * n * h
            s_ = math.sin(half) / n
            dx, dy, dz, dw = wx * s_, wy * s_, wz * s_, math.cos(half)
            nx = qw * dx + qx * dw + qy * dz - qz * dy
            ny = qw * dy - qx * dz + qy * dw + qz * dx
            nz = qw * dz + qx * dy - qy * dx + qz * dw
            nw = qw * dw - qx * dx - qy * dy - qz * dz
            m = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
            x[6], x[7], x[8], x[9] = nx / m, ny / m, nz / m, nw / m
        if p.ground_z is not None and x[2] < p.ground_z:
            self.touchdown_speed = -x[5]
            x[2] = p.ground_z
            self._level(x)
            return True, (0.0, 0.0, 0.0)
        return landed, (ax, ay, az)

    @staticmethod
    def _level(x: list[float]) -> None:
        """Resting on the floor: zero velocity and rates, roll = pitch = 0 at the current yaw."""
        qx, qy, qz, qw = x[6], x[7], x[8], x[9]
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        x[3] = x[4] = x[5] = 0.0
        x[10] = x[11] = x[12] = 0.0
        x[6], x[7], x[8], x[9] = 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)
