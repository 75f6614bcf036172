"""The online hover-thrust estimate (tunnel_control.hover_thrust): PX4's zero-order EKF on its own,
the signal conditioning (velocity difference, matched thrust window, airborne gating), and in closed
loop with ControlCore flying a QuadrotorModel whose true hover thrust differs from the parameter,
fed at 50 Hz with noisy velocity as from a real FCU."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import ParameterError
from tunnel_control.control_core import CONTROL_PARAMS, ControlCore
from tunnel_control.hover_thrust import HOVER_THRUST_PARAMS, HoverThrustEstimator, HoverThrustFilter
from tunnel_control.mission import MissionState
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState

G = 9.81
LEVEL = np.array([0.0, 0.0, 0.0, 1.0])


class Fcu:
    """Accepts every request at once."""

    def __init__(self):
        self.armed = self.offboard = False

    def handle(self, actions):
        for a in actions:
            if a == "arm":
                self.armed = True
            elif a == "offboard":
                self.offboard = True
            elif a == "disarm":
                self.armed = self.offboard = False


def fly(true_hover: float, params: dict | None = None, duration: float = 30.0, vel_noise: float = 0.03,
        seed: int = 1):
    """Take off from the floor and follow a straight corridor (x axis, z = 1.2) with ControlCore at
    100 Hz; pose and velocity reach the core at 50 Hz, the velocity with white noise ``vel_noise``.
    Returns per-cycle rows (t, state, z, thrust, estimate, std, converged) and the core."""
    rng = np.random.default_rng(seed)
    core = ControlCore({"takeoff_altitude": 1.2, **(params or {})})
    model = QuadrotorModel(QuadrotorParams(hover_thrust=true_hover, ground_z=0.0),
                           QuadrotorState.at_rest([0, 0, 0], 0.0, True))
    fcu = Fcu()
    rows = []
    dt = 0.01
    for k in range(int(duration / dt)):
        t = k * dt
        s = model.state
        if k % 2 == 0:  # 50 Hz from the FCU
            core.on_pose(t, s.position, s.attitude_xyzw)
            core.on_twist(t, s.velocity + rng.normal(0.0, vel_noise, 3), stamp=t)
        core.on_cloud(t)
        core.on_vehicle_state(fcu.armed, fcu.offboard, True, model.landed)
        if k % 10 == 0:
            g1 = np.array([s.position[0] + 1.25, 0.0, 1.2])
            core.on_goal(t, g1, [1.0, 0.0, 0.0], stamp=t)
        core.on_terminated(t, bool(s.position[0] > 4.0))
        out = core.step(t)
        fcu.handle(out.mission.actions)
        sp = out.setpoint
        if sp is not None and fcu.armed and fcu.offboard:
            model.step(sp.attitude_xyzw, sp.thrust_normalised, dt, sp.yaw_rate_ff)
        else:
            model.step(LEVEL, 0.0, dt)
        h = core.hover
        rows.append((t, out.mission.state, float(s.position[2]), sp.thrust_normalised if sp is not None else math.nan,
                     h.estimate, h.std, h.converged))
        if out.mission.state == MissionState.LANDED and not fcu.armed:
            break
    return rows, core


@pytest.mark.parametrize("truth", [0.35, 0.65])
def test_closed_loop_converges_from_0_5_within_0_03(truth):
    rows, core = fly(truth)
    est = np.array([r[4] for r in rows])
    t = np.array([r[0] for r in rows])
    states = [r[1] for r in rows]
    assert MissionState.AUTONOMOUS in states and states[-1] == MissionState.LANDED  # the whole mission
    assert core.hover.converged and core.hover.converged_at is not None
    conv = t >= core.hover.converged_at
    assert np.all(np.abs(est[conv] - truth) < 0.03), np.max(np.abs(est[conv] - truth))
    assert abs(est[-1] - truth) < 0.015
    assert core.hover.updates > 500 and core.hover.status().std < 0.01
    thrust = np.array([r[3] for r in rows])
    assert np.nanmax(thrust) <= 0.75
    # with the learned hover thrust the vehicle holds the corridor height while flying along it
    auto = np.array([s == MissionState.AUTONOMOUS for s in states]) & conv
    z = np.array([r[2] for r in rows])
    assert auto.sum() > 200 and np.max(np.abs(z[auto] - 1.2)) < 0.15


def test_without_the_estimate_the_wrong_hover_thrust_shows():
    """The same flight with estimate_hover_thrust = false: the 0.5 parameter on a 0.65 airframe
    cannot even climb to the takeoff height (what the closed-loop test above would catch)."""
    rows, core = fly(0.65, {"estimate_hover_thrust": False}, duration=20.0)
    assert core.hover.estimate == 0.5 and core.hover.updates == 0
    assert max(r[2] for r in rows) < 1.0
    assert MissionState.AUTONOMOUS not in {r[1] for r in rows}


def test_filter_alone_converges_on_hover_measurements():
    for truth in (0.35, 0.65):
        f = HoverThrustFilter(0.5)
        rng = np.random.default_rng(0)
        for _ in range(250):  # 5 s at 50 Hz: hovering (a = 0 + noise) at the true hover thrust
            f.predict(0.02)
            f.fuse(rng.normal(0.0, 0.5), truth)
        assert f.hover == pytest.approx(truth, abs=0.01) and f.std < 0.01


def _hover_feed(est: HoverThrustEstimator, truth: float, t0: float, duration: float, rng, airborne=True,
                noise=0.03, thrust=None):
    """A vehicle hovering at the true hover thrust: commands at 100 Hz, velocity samples at 50 Hz."""
    t = t0
    while t < t0 + duration - 1e-9:
        est.record_thrust(t, truth if thrust is None else thrust, LEVEL)
        if round(t * 100) % 2 == 0:
            est.on_velocity(t, rng.normal(0.0, noise), airborne)
        t += 0.01
    return t


def test_no_update_when_not_airborne():
    rng = np.random.default_rng(2)
    est = HoverThrustEstimator({})
    # on the floor: thrust well below hover, no acceleration: must not pull the estimate down
    _hover_feed(est, 0.5, 0.0, 5.0, rng, airborne=False, thrust=0.3)
    assert est.estimate == 0.5 and est.updates == 0 and not est.converged
    _hover_feed(est, 0.5, 5.0, 5.0, rng, airborne=True, thrust=0.3)  # the same data, airborne: it would learn
    assert est.estimate < 0.4


def test_no_update_on_the_ground_in_control_core_only_the_take_off_spool_up():
    """Armed on the floor with the motors running below lift-off (TAKEOFF, FCU says landed):
    ControlCore does not let the filter learn; a take-off still on the ground after
    takeoff_spool_delay raises the estimate at takeoff_spool_rate (a heavier airframe must lift)."""
    core = ControlCore({})
    began = None
    for k in range(500):
        t = k * 0.01
        core.on_pose(t, [0, 0, 0.08], LEVEL)
        core.on_twist(t, [0, 0, 0], stamp=t)
        core.on_cloud(t)
        core.on_vehicle_state(True, True, True, True)
        out = core.step(t)
        if began is None and out.mission.state.value == "TAKEOFF":
            began = t
        if began is not None and t < began + core.p["takeoff_spool_delay"]:
            assert core.hover.estimate == 0.5  # within the delay: as configured
    assert core.hover.updates == 0 and began is not None
    spooled = (4.99 - began - core.p["takeoff_spool_delay"]) * core.p["takeoff_spool_rate"]
    assert core.hover.estimate == pytest.approx(0.5 + spooled, abs=0.002)


def test_thrust_floor_and_tilt_stop_updates():
    rng = np.random.default_rng(3)
    est = HoverThrustEstimator({})
    _hover_feed(est, 0.05, 0.0, 2.0, rng)  # below hover_thrust_min_command
    assert est.updates == 0
    tilted = np.array([math.sin(0.35), 0.0, 0.0, math.cos(0.35)])  # 0.7 rad roll > hover_thrust_max_tilt
    for k in range(200):
        est.record_thrust(k * 0.01, 0.5, tilted)
        est.on_velocity(k * 0.01, 0.0, True)
    assert est.updates == 0 and est.rejected == 0


def test_gate_rejects_a_velocity_spike():
    def glitched(gate):
        est = HoverThrustEstimator({"hover_thrust_gate": gate})
        t = _hover_feed(est, 0.42, 0.0, 10.0, np.random.default_rng(4))
        assert est.converged and est.estimate == pytest.approx(0.42, abs=0.01)
        before, rejected = est.estimate, est.rejected
        est.record_thrust(t, 0.42, LEVEL)
        fused = est.on_velocity(t, 0.3, True)  # a 0.3 m/s glitch in one sample (15 m/s^2 over 20 ms)
        return fused, est.rejected - rejected, est.estimate - before, est, t

    fused, rejected, change, est, t = glitched(3.0)  # PX4's default gate
    assert not fused and rejected == 1 and change == 0.0
    _hover_feed(est, 0.42, t + 0.01, 2.0, np.random.default_rng(9))  # and it goes on hovering, converged
    assert est.converged and est.estimate == pytest.approx(0.42, abs=0.01)
    fused, rejected, change, _, _ = glitched(10.0)  # a gate opened wide lets the glitch through
    assert fused and rejected == 0 and abs(change) > 0.003


def test_estimate_is_bounded_and_clamping_is_reported():
    rng = np.random.default_rng(5)
    est = HoverThrustEstimator({})  # max_thrust 0.75 - margin 0.05: the upper bound is 0.70
    assert est.bounds == pytest.approx((0.1, 0.7))
    _hover_feed(est, 0.85, 0.0, 10.0, rng)  # an airframe that needs 0.85 to hover
    assert est.estimate == pytest.approx(0.7)
    assert any("clamped at its upper bound 0.700" in e for e in est.pop_events())
    assert est.status().at_bound == "upper"
    low = HoverThrustEstimator({"hover_thrust_min": 0.3})
    _hover_feed(low, 0.2, 0.0, 10.0, rng)
    assert low.estimate == pytest.approx(0.3) and low.status().at_bound == "lower"


def test_never_commands_above_max_thrust():
    """A heavy airframe (0.66) under a 0.72 cap: the estimate stays below max_thrust - margin and
    every setpoint of the climb respects the cap."""
    rows, _ = fly(0.66, {"max_thrust": 0.72, "takeoff_speed": 0.6}, duration=12.0)
    assert np.nanmax([r[3] for r in rows]) <= 0.72
    assert max(r[4] for r in rows) <= 0.72 - 0.05 + 1e-9


def test_converged_event_and_status():
    rng = np.random.default_rng(6)
    est = HoverThrustEstimator({})
    _hover_feed(est, 0.38, 0.0, 8.0, rng)
    events = est.pop_events()
    assert any(e.startswith("hover thrust estimate converged: 0.3") for e in events), events
    st = est.status()
    assert st.converged and st.enabled and st.updates > 300 and st.converged_t is not None
    assert est.pop_events() == []


def test_parameters_are_validated():
    assert {"estimate_hover_thrust", "hover_thrust_min", "hover_thrust_max"} <= set(CONTROL_PARAMS.names)
    assert "hover_thrust" not in HOVER_THRUST_PARAMS.names  # one hover_thrust parameter: the SMC's
    with pytest.raises(ParameterError, match="hover_thrust_min"):
        CONTROL_PARAMS.validate({"hover_thrust_min": 0.6, "hover_thrust_max": 0.5})
    with pytest.raises(ParameterError, match="bounds"):
        CONTROL_PARAMS.validate({"hover_thrust": 0.72})  # < max_thrust 0.75, but above 0.75 - margin
    CONTROL_PARAMS.validate({"hover_thrust": 0.72, "estimate_hover_thrust": False})  # fixed: as before
    with pytest.raises(ParameterError, match="empty"):
        CONTROL_PARAMS.validate({"hover_thrust_max": 0.2, "min_thrust": 0.18, "hover_thrust": 0.19})
    lo, hi = HoverThrustEstimator({"min_thrust": 0.2, "max_thrust": 0.6, "hover_thrust": 0.4}).bounds
    assert 0.2 < lo < hi < 0.6  # inside (min_thrust, max_thrust): min_thrust < estimate < max_thrust holds


def test_velocity_is_differenced_at_its_stamps():
    """Receipt times jitter with the transport; the acceleration comes from the FCU's stamps (same
    clock), unless a stamp is implausibly far from its receipt (clock mismatch)."""
    core = ControlCore({})
    core.on_twist(10.0, [0, 0, 0.1], stamp=9.98)
    assert core.hover._v_prev == (9.98, 0.1)
    core.on_twist(10.02, [0, 0, 0.2], stamp=3.0)
    assert core.hover._v_prev == (10.02, 0.2)
    core.on_twist(10.04, [0, 0, 0.3])
    assert core.hover._v_prev == (10.04, 0.3)


def test_rotor_lag_and_window_make_the_measurement_model_exact():
    """A thrust sweep on a noiseless first-order-lagged toy vehicle: with the matched window and
    lag the innovations stay tiny (the model is exact), without the lag they do not."""
    def run(motor_lag):
        est = HoverThrustEstimator({"hover_thrust": 0.45, "hover_thrust_motor_lag": motor_lag})
        v, lag, dt = 0.0, 0.4, 0.002
        worst = 0.0
        for k in range(5000):
            t = k * dt
            if k % 5 == 0:  # 100 Hz commands
                u = 0.45 + 0.1 * math.sin(2 * math.pi * 1.5 * t)
                est.record_thrust(t, u, LEVEL)
            lag += (u - lag) * (1 - math.exp(-dt / 0.03))
            v += (G * lag / 0.45 - G) * dt
            if (k + 1) % 10 == 0:  # 50 Hz velocity samples
                est.on_velocity(t + dt, v, True)
                if t > 1.0:
                    worst = max(worst, abs(est.filter.innov))
        return worst

    assert run(0.03) < 0.1
    assert run(0.0) > 5 * run(0.03)
