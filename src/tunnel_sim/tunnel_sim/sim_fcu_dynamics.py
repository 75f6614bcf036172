"""Vehicle dynamics behind the simulated flight controller: a pluggable model with one interface.

``step(attitude_setpoint_xyzw, thrust_normalised_0_1, dt, yaw_rate_ff) -> state`` where the state
has ``position``, ``velocity`` (map ENU), ``attitude_xyzw`` (base_link FLU in map), ``body_rates``
(FLU) and ``landed``. That is the API of
``tunnel_control.quadrotor_model.QuadrotorModel`` (eq. (11)-(14) of the paper with an inner
attitude loop standing in for PX4's), which is used when it is installed (``dynamics=auto``).
:class:`PointMassModel` is the fallback: a point mass under thrust and gravity whose attitude
follows the setpoint through a first-order lag, with the same ground contact rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_from_yaw, quat_multiply, quat_to_matrix, yaw_from_quat

DYNAMICS = ("auto", "quadrotor", "point_mass")
G = 9.81


class Dynamics(Protocol):
    @property
    def state(self) -> Any: ...

    def step(self, attitude_setpoint_xyzw: Any, thrust_normalised_0_1: float, dt: float,
             yaw_rate_ff: float = 0.0) -> Any: ...

    def set_ground(self, ground_z: float | None) -> None: ...


@dataclass
class BodyState:
    """Rigid-body state in the convention of tunnel_control's QuadrotorState."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    attitude_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    body_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    landed: bool = False


class PointMassModel:
    """Point mass + first-order attitude: ``dv/dt = T R e3 - g e3``, ``T = g u / hover_thrust``;
    the attitude moves toward the setpoint along the shortest arc with time constant
    ``attitude_time_constant``, the yaw-rate feed-forward adds a turn about body z. On the ground
    (``ground_z``) it rests level while the vertical thrust is below its weight."""

    def __init__(self, hover_thrust: float, position: Any, yaw: float = 0.0, ground_z: float | None = None,
                 attitude_time_constant: float = 0.15, g: float = G):
        self.hover_thrust = hover_thrust
        self.attitude_time_constant = attitude_time_constant
        self.g = g
        self.ground_z = ground_z
        p = np.asarray(position, dtype=float).reshape(3).copy()
        landed = ground_z is not None and p[2] <= ground_z + 1e-9
        if landed:
            p[2] = ground_z
        self._state = BodyState(p, attitude_xyzw=quat_from_yaw(yaw), landed=landed)

    @property
    def state(self) -> BodyState:
        return self._state

    @property
    def landed(self) -> bool:
        return self._state.landed

    def set_ground(self, ground_z: float | None) -> None:
        """Move the ground (the floor height under the vehicle in a simulated world)."""
        self.ground_z = ground_z

    def step(self, attitude_setpoint_xyzw: Any, thrust_normalised_0_1: float, dt: float,
             yaw_rate_ff: float = 0.0) -> BodyState:
        s = self._state
        q_sp = np.asarray(attitude_setpoint_xyzw, dtype=float).reshape(4)
        q_sp = q_sp / np.linalg.norm(q_sp)
        u = min(max(float(thrust_normalised_0_1), 0.0), 1.0)
        thrust = self.g * u / self.hover_thrust
        q_prev = s.attitude_xyzw
        q = _slerp(q_prev, q_sp, 1.0 - math.exp(-dt / self.attitude_time_constant))
        if yaw_rate_ff:
            q = quat_multiply(q, quat_from_yaw(yaw_rate_ff * dt))
        q = q / np.linalg.norm(q)
        acc = thrust * quat_to_matrix(q)[:, 2] - np.array([0.0, 0.0, self.g])
        if s.landed and acc[2] <= 0.0:
            s.velocity[:] = 0.0
            s.body_rates[:] = 0.0
            s.attitude_xyzw = quat_from_yaw(yaw_from_quat(q))
            return s
        s.landed = False
        s.body_rates = _body_rates(q_prev, q, dt)
        s.attitude_xyzw = q
        s.velocity = s.velocity + acc * dt
        s.position = s.position + s.velocity * dt
        if self.ground_z is not None and s.position[2] < self.ground_z:
            s.position[2] = self.ground_z
            s.velocity[:] = 0.0
            s.body_rates[:] = 0.0
            s.attitude_xyzw = quat_from_yaw(yaw_from_quat(q))
            s.landed = True
        return s


def _slerp(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    if float(np.dot(a, b)) < 0.0:
        b = -b
    d = min(1.0, float(np.dot(a, b)))
    theta = math.acos(d)
    if theta < 1e-9:
        return b.copy()
    return (math.sin((1 - f) * theta) * a + math.sin(f * theta) * b) / math.sin(theta)


def _body_rates(q0: np.ndarray, q1: np.ndarray, dt: float) -> np.ndarray:
    """Body rates that turn q0 into q1 in dt (axis-angle of q0^-1 q1)."""
    dq = quat_multiply(np.array([-q0[0], -q0[1], -q0[2], q0[3]]), q1)
    if dq[3] < 0:
        dq = -dq
    s = float(np.linalg.norm(dq[:3]))
    if s < 1e-12 or dt <= 0:
        return np.zeros(3)
    return dq[:3] / s * (2.0 * math.atan2(s, dq[3]) / dt)


def make_dynamics(kind: str, hover_thrust: float, position: Any, yaw: float, ground_z: float | None,
                  attitude_lag: float = 0.15) -> Dynamics:
    """The model named ``kind`` (auto: tunnel_control's quadrotor if installed, else the point mass);
    ``attitude_lag`` is the roll/pitch attitude-loop time constant (s) of either."""
    if kind not in DYNAMICS:
        raise InputError(f"dynamics '{kind}' must be one of {', '.join(DYNAMICS)}")
    if kind in ("auto", "quadrotor"):
        try:
            from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState
        except ImportError:
            if kind == "quadrotor":
                raise InputError("dynamics 'quadrotor' needs tunnel_control.quadrotor_model, which is not "
                                 "installed") from None
        else:
            params = QuadrotorParams.from_params({"hover_thrust": hover_thrust, "attitude_time_constant": attitude_lag},
                                                 ground_z=ground_z)
            landed = ground_z is not None and float(np.asarray(position)[2]) <= ground_z + 1e-9
            return QuadrotorModel(params, QuadrotorState.at_rest(position, yaw, landed=landed))
    return PointMassModel(hover_thrust, position, yaw, ground_z, attitude_time_constant=attitude_lag)
