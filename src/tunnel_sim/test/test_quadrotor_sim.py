"""``tunnelnav sim --model quadrotor``: the lab tunnels with one D435 and the robust pipeline (whole
missions), the Table I worlds with a wide-FOV rig (shortened), outputs, the emulated FCU."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tunnel_sim.quadrotor_sim import EmulatedFcu, resolve_rig
from tunnel_sim.run import SimRequest, run_sim
from tunnelnav_testing import run_cli

pytestmark = pytest.mark.slow

MISSION = ["PREFLIGHT", "ARMING", "TAKEOFF", "AUTONOMOUS", "TERMINATING", "LANDING", "LANDED"]


def _fly(world: str, tmp_path, duration: float | None = None, **params):
    req = SimRequest(world=world, model="quadrotor", params={k: str(v) for k, v in params.items()},
                     duration=duration, out=tmp_path / world, plots=False)
    return run_sim(req, log=lambda m: None)


@pytest.mark.parametrize("world", ["lab1", "lab2", "lab3"])
def test_lab_tunnels_flown_collision_free_with_one_d435(world, tmp_path):
    s = _fly(world, tmp_path)
    assert s["perception"]["cameras"] == ["D435"] and s["perception"]["algorithm"] == "robust"
    cycle, steps = s["perception"]["cycle_ms"], s["perception"]["latency_ms"]
    assert cycle["p99"] >= cycle["p50"] >= steps["p50"] > 0  # the whole cycle holds steps 2-9
    assert not s["collided"], s["stop_reason"]
    assert s["min_true_distance_airborne_m"] > s["vehicle_radius_m"]
    assert s["thrust_max"] <= 0.75
    assert [p["state"] for p in s["mission_phases"]] == MISSION
    assert s["landed"] and s["final_state"] == "LANDED"
    assert s["progress_m"] > 0.6 * s["axis_length_m"]  # most of the tunnel, then the open end terminates
    assert s["autonomous_mean_speed_m_s"] == pytest.approx(0.4, abs=0.08)  # the experiments' 0.4 m/s
    assert s["params"]["trajectory"] == ("minjerk" if world == "lab1" else "trapezoid")  # as in Section 6.1


@pytest.mark.parametrize("truth", [0.35, 0.65])
def test_lab2_flown_with_an_unknown_hover_thrust(truth, tmp_path):
    """Issue 7: the airframe hovers at 0.35 or 0.65, the controller starts from its 0.5 parameter
    and learns it online (tunnel_control.hover_thrust) during the takeoff."""
    s = _fly("lab2", tmp_path, vehicle_hover_thrust=truth)
    assert s["params"]["hover_thrust"] == 0.5 and s["vehicle_hover_thrust"] == truth
    assert not s["collided"], s["stop_reason"]
    assert s["min_true_distance_airborne_m"] > s["vehicle_radius_m"]
    assert [p["state"] for p in s["mission_phases"]] == MISSION and s["landed"]
    assert s["progress_m"] > 0.6 * s["axis_length_m"]
    assert s["thrust_max"] <= 0.75
    assert abs(s["hover_thrust_estimate"] - truth) < 0.03 and s["hover_thrust_converged"]
    takeoff = next(p["t"] for p in s["mission_phases"] if p["state"] == "TAKEOFF")
    auto = next(p["t"] for p in s["mission_phases"] if p["state"] == "AUTONOMOUS")
    assert s["hover_thrust_within_0_03_t_s"] is not None and takeoff < s["hover_thrust_within_0_03_t_s"] < auto


def test_continue_policy_hovers_rotates_and_lands_at_the_open_end(tmp_path):
    s = _fly("lab2", tmp_path, stop_policy="continue")
    states = [p["state"] for p in s["mission_phases"]]
    assert "HOLD" in states and states[-1] == "LANDED"
    assert not s["collided"] and s["min_true_distance_airborne_m"] > s["vehicle_radius_m"]
    assert s["progress_m"] > 0.6 * s["axis_length_m"]  # it never turned back down the tunnel


@pytest.mark.parametrize("world", list("abcdefg"))
def test_table_i_worlds_flown_with_a_wide_fov_rig(world, tmp_path):
    extra = {"max_range": 8.0} if world == "g" else {}  # g: D2 = 5 m, the crop must reach it
    s = _fly(world, tmp_path, duration=20.0, rig="wide5_d435", takeoff_speed=0.6, **extra)
    assert not s["collided"], s["stop_reason"]
    assert s["thrust_max"] <= 0.75
    assert s["min_true_distance_airborne_m"] > 1.0  # near the axis of 2-3 m tunnels
    assert s["progress_m"] > 2.5
    assert s["final_state"] == "AUTONOMOUS"  # shortened: still flying when the duration ends
    assert s["perception"]["valid_fraction"] > 0.8


def test_cli_outputs_and_plots(tmp_path):
    out = tmp_path / "run"
    proc = run_cli("sim", "--world", "lab1", "--model", "quadrotor", "--duration", "9", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout[proc.stdout.index("{"):])
    for key in ("thrust_max", "thrust_cap", "min_true_distance_airborne_m", "mission_phases", "phase_durations_s",
                "perception", "tracking_error_rms_m"):
        assert key in summary
    assert summary["thrust_cap"] == 0.75
    for name in ("trajectory.csv", "world.ply", "summary.json", "path.png", "position.png", "wall_distance.png",
                 "velocity_distance.png", "thrust_attitude.png", "phases.png"):
        assert (out / name).is_file(), name
    header, *rows = (out / "trajectory.csv").read_text().splitlines()
    assert header == "t,x,y,z,vx,vy,vz,mode"
    modes = {r.rsplit(",", 1)[1] for r in rows}
    assert {"PREFLIGHT", "TAKEOFF", "AUTONOMOUS"} <= modes
    z = np.array([float(r.split(",")[3]) for r in rows])
    assert z[0] == pytest.approx(0.08) and z.max() > 0.8  # from the floor (gear height) up


@pytest.mark.parametrize(("args", "needle"), [
    (["--param", "max_thrust=2"], "max_thrust"),
    (["--param", "rig=no_such_rig"], "rig"),
    (["--param", "trajectory=spline"], "trajectory"),
])
def test_bad_input_exits_2_with_one_line(args, needle, tmp_path):
    proc = run_cli("sim", "--world", "lab1", "--model", "quadrotor", "--duration", "1", "--out", str(tmp_path), *args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr


def test_emulated_fcu_follows_px4_rules():
    fcu = EmulatedFcu(offboard_loss_timeout=0.5)
    assert fcu.handle(0.0, "offboard", landed=True).startswith("denied")  # no setpoint stream yet
    fcu.last_setpoint_t = 0.0
    assert fcu.handle(0.1, "offboard", landed=True) == "accepted" and fcu.offboard
    assert fcu.handle(0.1, "arm", landed=True) == "accepted" and fcu.armed
    assert fcu.handle(5.0, "disarm", landed=False).startswith("denied")  # in the air
    fcu.last_setpoint_t = 5.0
    fcu.supervise(5.2, landed=False)
    assert fcu.offboard
    fcu.supervise(5.6, landed=False)  # the stream stopped: PX4's offboard-loss failsafe
    assert not fcu.offboard and fcu.auto_land
    fcu.supervise(9.0, landed=True)  # auto-disarm after touchdown
    assert not fcu.armed


def test_builtin_wide_rig():
    rig = resolve_rig("wide5_d435")
    assert [c.name for c in rig.cameras] == ["front", "left", "right", "up", "down"]
    axes = np.array([c.R_base_optical[:, 2] for c in rig.cameras])  # optical z in base_link
    np.testing.assert_allclose(axes[0], [1, 0, 0], atol=1e-9)
    assert axes[1][1] > 0.9 and axes[2][1] < -0.9 and axes[3][2] > 0.9 and axes[4][2] < -0.9
    assert resolve_rig("rig1_d435").cameras[0].model == "D435"  # config/rigs files come first
