"""Online hover-thrust estimate: the normalised thrust that holds the vehicle, learned in flight so
that the thrust mapping ``u = hover_thrust T / g`` of :mod:`smc` works on an unknown airframe.

The filter is PX4's ``mc_hover_thrust_estimator`` (``ZeroOrderHoverThrustEkf``, M. Bresciani,
PX4-Autopilot ``src/modules/mc_hover_thrust_estimator/zero_order_hover_thrust_ekf.cpp``): one state,
the hover thrust ``h``, a random walk; the measurement is the vertical acceleration (map z up)

  a_z = g u_z / h - g,         u_z = u cos(tilt)  (the vertical part of the normalised thrust)
  H   = d a_z / d h = -g u_z / h^2                (linearised at the estimate)

with PX4's innovation test (normalised innovation squared ``innov^2 / (gate^2 S)`` < 1, else the
sample is rejected), its recovery (while the low-passed signed test ratio exceeds 0.2 the rejected
samples bump the variance, so a real change of the hover thrust is re-learned), its adaptive
measurement noise (``R = (1 - a) R + a (residual^2 + H P H)`` on the de-biased residual, S. Akhlaghi
et al. 2017) and its bounds. Two deliberate differences: the process noise is a random walk in
``hover_thrust_process_noise`` thrust/sqrt(s) (``P += q^2 dt``; PX4 adds ``(q dt)^2``, which depends
on the sample rate), and the bounds are also kept ``hover_thrust_margin`` inside (min_thrust,
max_thrust) so the controller always has authority to climb and to descend.

Signals (we only get pose and velocity from the FCU, ~50 Hz, not its accelerometer):

- **Acceleration** = the filtered difference of the vertical velocity: ``(v_k - v_{k-1}) / dt_k``
  through a first-order low-pass of ``hover_thrust_accel_tau``. The difference is the mean
  acceleration over the sample interval, i.e. delayed by dt/2 (10 ms at 50 Hz); the low-pass adds
  about ``hover_thrust_accel_tau`` (50 ms) of group delay at low frequencies.
- **Thrust**, matched to it: the commanded normalised thrust *after* the caps, times cos(tilt) of
  the measured attitude, recorded every control cycle and passed through the rotor lag
  (``hover_thrust_motor_lag``, first order). Each velocity sample is paired with the **mean** of
  that thrust over the same interval ``[t_{k-1}, t_k)``, shifted back by the velocity's latency
  ``hover_thrust_delay``, and then through the **same** low-pass. Since ``a_z`` is linear in ``u_z``
  for a constant ``h``, identical filters on both sides keep the measurement model exact: the
  difference's dt/2 and the low-pass's lag appear on both inputs and cancel.

Updates run only when the caller says the vehicle is airborne (ControlCore: armed, offboard, not
landed, above the take-off height by ``hover_thrust_min_height``, not landing) and the thrust is
ours (not the FCU's own landing), at least ``hover_thrust_min_command`` and tilted less than
``hover_thrust_max_tilt``. ``converged`` once the standard deviation stays below
``hover_thrust_converged_std`` with passing test ratios for ``hover_thrust_converged_time``; it
falls back when the variance grows again. No rclpy: ControlCore feeds it, control_node logs it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from tunnel_common.params import Param, ParamSet, require
from tunnel_control.smc import CONTROLLER_PARAMS

HOVER_THRUST_PARAMS = ParamSet(
    "hover-thrust estimator",
    (
        Param("estimate_hover_thrust", True, "estimate the hover thrust online, starting from hover_thrust "
              "(PX4's mc_hover_thrust_estimator); false = use hover_thrust as it is"),
        Param("hover_thrust_min", 0.1, "lower bound of the hover-thrust estimate", greater_than=0.0, less_than=1.0),
        Param("hover_thrust_max", 0.9, "upper bound of the hover-thrust estimate", greater_than=0.0, less_than=1.0),
        Param("takeoff_spool_delay", 1.5, "a take-off still on the ground this long after it began raises the "
              "hover-thrust estimate ...", "s", at_least=0.0),
        Param("takeoff_spool_rate", 0.05, "... by this much per second until the vehicle leaves the ground (PX4's "
              "integrator spooling up on the ground; 0 = off)", "1/s", at_least=0.0),
        Param("hover_thrust_margin", 0.05, "the estimate also stays this far inside (min_thrust, max_thrust): "
              "authority left to climb and to descend", at_least=0.0, less_than=0.5),
        Param("hover_thrust_std_init", 0.1, "1-sigma uncertainty of hover_thrust at the start (PX4 HTE_HT_ERR_INIT)",
              greater_than=0.0, at_most=1.0),
        Param("hover_thrust_process_noise", 0.0036, "random walk of the hover thrust (PX4 HTE_HT_NOISE)",
              "1/sqrt(s)", greater_than=0.0, at_most=1.0),
        Param("hover_thrust_accel_noise", 2.0, "initial 1-sigma noise of the measured vertical acceleration "
              "(then learned from the residuals)", "m/s^2", greater_than=0.0),
        Param("hover_thrust_accel_noise_min", 0.5, "floor of the learned acceleration noise (PX4: 1)", "m/s^2",
              greater_than=0.0),
        Param("hover_thrust_gate", 3.0, "innovation gate in standard deviations (PX4 HTE_ACC_GATE)", "SD",
              at_least=1.0, at_most=10.0),
        Param("hover_thrust_accel_tau", 0.05, "low-pass on the velocity difference (and on the matched thrust); "
              "0 = raw difference", "s", at_least=0.0, at_most=1.0),
        Param("hover_thrust_delay", 0.0, "latency of /vehicle/velocity behind the thrust commands (the thrust "
              "window is shifted back by it)", "s", at_least=0.0, at_most=0.5),
        Param("hover_thrust_motor_lag", 0.03, "first-order rotor lag applied to the commanded thrust", "s",
              at_least=0.0, at_most=0.5),
        Param("hover_thrust_min_height", 0.1, "estimate only this far above the height where the vehicle was last "
              "landed (no ground contact)", "m", at_least=0.0),
        Param("hover_thrust_min_command", 0.1, "estimate only while the vertical thrust command is above this",
              at_least=0.0, less_than=1.0),
        Param("hover_thrust_max_tilt", 0.5, "estimate only while tilted less than this", "rad", greater_than=0.0,
              less_than=math.pi / 2),
        Param("hover_thrust_converged_std", 0.01, "converged: standard deviation below this ...",
              greater_than=0.0),
        Param("hover_thrust_converged_time", 1.0, "... with passing innovation tests, for this long", "s",
              at_least=0.0),
    ),
    relations=(
        lambda p: require(p["hover_thrust_min"] < p["hover_thrust_max"],
                          f"parameter 'hover_thrust_min' = {p['hover_thrust_min']:g} must be below hover_thrust_max "
                          f"= {p['hover_thrust_max']:g}"),
        lambda p: _bounds_problem(p),
    ),
)


def hover_thrust_bounds(p: dict[str, Any]) -> tuple[float, float]:
    """The interval the estimate lives in: [hover_thrust_min, hover_thrust_max] narrowed to
    [min_thrust + margin, max_thrust - margin] (so min_thrust < estimate < max_thrust always)."""
    margin = p["hover_thrust_margin"]
    lo = max(p["hover_thrust_min"], p.get("min_thrust", 0.0) + margin)
    hi = min(p["hover_thrust_max"], p.get("max_thrust", 1.0) - margin)
    return lo, hi


def _bounds_problem(p: dict[str, Any]) -> str | None:
    if not p["estimate_hover_thrust"]:
        return None
    lo, hi = hover_thrust_bounds(p)
    if not lo < hi:
        return (f"hover-thrust estimate bounds are empty: [{lo:g}, {hi:g}] from hover_thrust_min/max and "
                f"(min_thrust, max_thrust) narrowed by hover_thrust_margin = {p['hover_thrust_margin']:g}")
    h = p.get("hover_thrust", 0.5)
    return require(lo <= h <= hi, f"parameter 'hover_thrust' = {h:g} must lie within the estimate's bounds "
                                  f"[{lo:g}, {hi:g}] (hover_thrust_min/max, min/max_thrust -+ hover_thrust_margin)")


class HoverThrustFilter:
    """PX4's ZeroOrderHoverThrustEkf (module docstring): ``predict(dt)`` then ``fuse(acc_z, thrust_z)``."""

    LPF_TIME_CONSTANT = 1.0  # s, PX4's _lpf_time_constant (residual bias, signed test ratio)
    NOISE_LEARNING_TIME_CONSTANT = 2.0  # s, PX4's _noise_learning_time_constant
    ACC_VAR_MAX = 400.0  # (m/s^2)^2, PX4's upper clamp of the learned noise
    LARGE_OFFSET = 0.2  # PX4's isLargeOffsetDetected threshold on the low-passed signed test ratio

    def __init__(self, hover_thrust: float, std_init: float = 0.1, process_noise: float = 0.0036,
                 accel_noise: float = 2.0, accel_noise_min: float = 0.5, gate: float = 3.0,
                 bounds: tuple[float, float] = (0.1, 0.9), g: float = 9.81):
        self.lo, self.hi = float(bounds[0]), float(bounds[1])
        self.q_var = float(process_noise) ** 2
        self.acc_var_min = float(accel_noise_min) ** 2
        self.gate = float(gate)
        self.g = float(g)
        self.hover = min(max(float(hover_thrust), self.lo), self.hi)
        self.var = float(std_init) ** 2
        self.acc_var = max(float(accel_noise) ** 2, self.acc_var_min)
        self.dt = 0.02
        self.innov = 0.0
        self.innov_var = 0.0
        self.test_ratio = 0.0
        self._residual_lpf = 0.0
        self._signed_ratio_lpf = 0.0

    @property
    def std(self) -> float:
        return math.sqrt(self.var)

    def predict(self, dt: float) -> None:
        """The state is constant: only its variance grows (random walk)."""
        self.dt = float(dt)
        self.var = min(self.var + self.q_var * self.dt, 1.0)

    def predicted_accel(self, thrust_z: float) -> float:
        return self.g * thrust_z / self.hover - self.g

    def fuse(self, acc_z: float, thrust_z: float) -> bool:
        """One measurement: vertical acceleration (m/s^2, up) and vertical normalised thrust. True if fused."""
        H = -self.g * thrust_z / (self.hover * self.hover)
        R = self.acc_var
        S = max(H * self.var * H + R, R)
        innov = acc_z - self.predicted_accel(thrust_z)
        K = self.var * H / S
        ratio = innov * innov / (self.gate * self.gate * S)
        residual = innov
        accepted = ratio < 1.0
        if accepted:
            self.hover = min(max(self.hover + K * innov, self.lo), self.hi)
            self.var = min(max((1.0 - K * H) * self.var, 1e-10), 1.0)
            residual = acc_z - self.predicted_accel(thrust_z)
        elif abs(self._signed_ratio_lpf) > self.LARGE_OFFSET:
            # rejecting everything for a while: the hover thrust changed (or the filter diverged)
            self.var = min(self.var + 1e3 * self.q_var * self.dt, 1.0)
        a = self.dt / (self.LPF_TIME_CONSTANT + self.dt)
        self._residual_lpf += a * (residual - self._residual_lpf)
        self._signed_ratio_lpf += a * (max(-1.0, min(1.0, math.copysign(ratio, innov))) - self._signed_ratio_lpf)
        b = self.dt / (self.NOISE_LEARNING_TIME_CONSTANT + self.dt)
        r = residual - self._residual_lpf
        self.acc_var = min(max((1.0 - b) * self.acc_var + b * (r * r + H * self.var * H), self.acc_var_min),
                           self.ACC_VAR_MAX)
        self.innov, self.innov_var, self.test_ratio = innov, S, ratio
        return accepted


@dataclass(frozen=True)
class HoverThrustStatus:
    estimate: float
    std: float
    converged: bool
    enabled: bool
    active: bool  # the last velocity sample was used (airborne, thrust ours)
    updates: int  # fused samples
    rejected: int  # samples rejected by the innovation gate
    test_ratio: float
    accel_noise_std: float  # learned, m/s^2
    at_bound: str | None  # "lower" / "upper" while the estimate sits on a bound
    converged_t: float | None  # time of the first convergence


class HoverThrustEstimator:
    """Signal conditioning around :class:`HoverThrustFilter` (module docstring).

    Call :meth:`record_thrust` every control cycle with what was commanded (None when the setpoint
    is not ours or not flown) and :meth:`on_velocity` on every velocity sample."""

    HISTORY_S = 1.0  # thrust history kept, s
    MIN_SAMPLE_DT = 0.005  # s: velocity samples closer than this are not differenced

    def __init__(self, params: dict[str, Any] | None = None):
        self.p = CONTROLLER_PARAMS.merged(HOVER_THRUST_PARAMS).validate(params or {}, allow_unknown=True)
        p = self.p
        self.enabled = bool(p["estimate_hover_thrust"])
        self.bounds = hover_thrust_bounds(p)
        self.filter = HoverThrustFilter(
            p["hover_thrust"], p["hover_thrust_std_init"], p["hover_thrust_process_noise"],
            p["hover_thrust_accel_noise"], p["hover_thrust_accel_noise_min"], p["hover_thrust_gate"],
            self.bounds, p["g"])
        self._initial = float(p["hover_thrust"])
        # (start time, commanded u_z, rotor-lagged u_z at the start); None: not ours / unknown
        self._history: deque[tuple[float, float | None, float | None]] = deque()
        self._v_prev: tuple[float, float] | None = None
        self._a_f: float | None = None
        self._u_f = 0.0
        self._good_since: float | None = None
        self._first_t: float | None = None
        self.converged = False
        self.active = False
        self.updates = 0
        self.rejected = 0
        self.at_bound: str | None = None
        self.converged_at: float | None = None  # time of the first convergence
        self._events: list[str] = []

    # --- outputs -----------------------------------------------------------------------------

    @property
    def estimate(self) -> float:
        """The hover thrust the controller should use now."""
        return self.filter.hover if self.enabled else self._initial

    @property
    def std(self) -> float:
        return self.filter.std

    def status(self) -> HoverThrustStatus:
        f = self.filter
        return HoverThrustStatus(self.estimate, self.std, self.converged, self.enabled, self.active, self.updates,
                                 self.rejected, f.test_ratio, math.sqrt(f.acc_var), self.at_bound,
                                 self.converged_at)

    def pop_events(self) -> list[str]:
        """Lines worth an INFO log since the last call (convergence, reaching a bound)."""
        ev, self._events = self._events, []
        return ev

    # --- inputs ------------------------------------------------------------------------------

    def spool_up(self, amount: float) -> None:
        """Raise the estimate by ``amount`` (within its bounds): a take-off that has not left the
        ground after its ramp says the airframe is heavier than the estimate (the filter learns only
        in the air, so without this a vehicle much heavier than ``hover_thrust`` might never lift)."""
        if self.enabled and amount > 0:
            f = self.filter
            f.hover = min(f.hover + float(amount), f.hi)

    def record_thrust(self, t: float, thrust_normalised: float | None, attitude_xyzw: Any = None) -> None:
        """The normalised thrust commanded at t (after the caps), held until the next call; None when
        the vehicle does not fly it (no setpoint, FCU in charge, idle) or is tilted beyond
        hover_thrust_max_tilt."""
        u_z: float | None = None
        if thrust_normalised is not None and math.isfinite(thrust_normalised) and attitude_xyzw is not None:
            qx, qy = float(attitude_xyzw[0]), float(attitude_xyzw[1])
            cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
            if cos_tilt > math.cos(self.p["hover_thrust_max_tilt"]):
                u_z = float(thrust_normalised) * cos_tilt
        h = self._history
        lag0 = u_z  # after a gap the rotors are assumed at the command
        if u_z is not None and h and h[-1][1] is not None and t >= h[-1][0]:
            lag0 = self._lagged(h[-1], t)
        h.append((t, u_z, lag0))
        while len(h) > 2 and h[1][0] < t - self.HISTORY_S:
            h.popleft()

    def _lagged(self, piece: tuple[float, float | None, float | None], s: float) -> float:
        """Rotor-lagged thrust at time s within a piece (start, command, lagged value at start)."""
        start, c, l0 = piece
        tau = self.p["hover_thrust_motor_lag"]
        if tau <= 0:
            return c
        return c + (l0 - c) * math.exp(-(s - start) / tau)

    def _mean_thrust(self, t0: float, t1: float) -> float | None:
        """Mean of the rotor-lagged vertical thrust over [t0, t1) (exact for a first-order lag of
        piecewise-constant commands); None if any of it is unknown."""
        h = self._history
        if not h or t1 <= t0 or h[0][0] > t0 + 1e-9:
            return None
        tau = self.p["hover_thrust_motor_lag"]
        total = 0.0
        end = math.inf
        for start, c, l0 in reversed(h):  # newest first: the window is the last few pieces
            a, b = max(start, t0), min(end, t1)
            end = start
            if b <= a:
                if start <= t0:
                    break
                continue
            if c is None or l0 is None:
                return None
            total += c * (b - a)
            if tau > 0:
                total += (l0 - c) * tau * (math.exp(-(a - start) / tau) - math.exp(-(b - start) / tau))
        return total / (t1 - t0)

    def on_velocity(self, t: float, velocity_z: float, airborne: bool) -> bool:
        """A vertical velocity sample (map, up) received at t. True if it updated the estimate."""
        if self._v_prev is not None and 0.0 <= t - self._v_prev[0] < self.MIN_SAMPLE_DT:
            return False  # bunched samples (receipt times without stamps): difference across the longer span
        prev, self._v_prev = self._v_prev, (t, float(velocity_z))
        self.active = False
        if not self.enabled or prev is None or not airborne or not math.isfinite(velocity_z):
            self._a_f = None
            return False
        dt = t - prev[0]
        if not self.MIN_SAMPLE_DT <= dt <= 0.2:
            self._a_f = None
            return False
        d = self.p["hover_thrust_delay"]
        u = self._mean_thrust(prev[0] - d, t - d)
        if u is None or u < self.p["hover_thrust_min_command"]:
            self._a_f = None
            return False
        a_raw = (velocity_z - prev[1]) / dt
        tau = self.p["hover_thrust_accel_tau"]
        if self._a_f is None:
            self._a_f, self._u_f = a_raw, u
        else:
            alpha = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)
            self._a_f += alpha * (a_raw - self._a_f)
            self._u_f += alpha * (u - self._u_f)
        self.active = True
        if self._first_t is None:
            self._first_t = t
        f = self.filter
        f.predict(dt)
        accepted = f.fuse(self._a_f, self._u_f)
        if accepted:
            self.updates += 1
        else:
            self.rejected += 1
        self._update_flags(t)
        return accepted

    def _update_flags(self, t: float) -> None:
        f = self.filter
        good = f.std < self.p["hover_thrust_converged_std"] and f.test_ratio < 1.0
        if f.std >= self.p["hover_thrust_converged_std"]:
            if self.converged:
                self._events.append(f"hover thrust estimate no longer converged: {f.hover:.3f} (std {f.std:.4f})")
            self.converged = False
            self._good_since = None
        elif not good and not self.converged:
            self._good_since = None  # the test ratio must pass to converge (not to stay converged, as PX4)
        elif good:
            self._good_since = t if self._good_since is None else self._good_since
            if not self.converged and t - self._good_since >= self.p["hover_thrust_converged_time"]:
                self.converged = True
                if self.converged_at is None:
                    self.converged_at = t
                since = t - (self._first_t if self._first_t is not None else t)
                self._events.append(f"hover thrust estimate converged: {f.hover:.3f} (std {f.std:.4f}, started from "
                                    f"{self._initial:.3f}, {since:.1f} s after the first update)")
        lo, hi = self.bounds
        bound = "lower" if f.hover <= lo + 1e-9 else "upper" if f.hover >= hi - 1e-9 else None
        if bound is not None and bound != self.at_bound:
            self._events.append(f"hover thrust estimate clamped at its {bound} bound {f.hover:.3f} (bounds "
                                f"[{lo:.3f}, {hi:.3f}]: hover_thrust_min/max within (min_thrust, max_thrust) -+ "
                                f"hover_thrust_margin)")
        self.at_bound = bound
