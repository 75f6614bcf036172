"""`tunnelnav demo --fcu URL` against an autopilot in another process (issue 7).

The autopilot is ``sim_fcu`` run on its own (PX4 or ArduPilot personality, an airframe whose hover
thrust control_node does not know, a lagging attitude loop, noisy and late telemetry), on free
UDP ports of 127.0.0.1, exactly as PX4 SITL or ArduPilot SITL would be run beside the stack. The
flight is the whole mission; sim_node only renders the camera from the autopilot's pose.

The bad-input cases: an autopilot that never answers, one that refuses to arm, and a link that
drops in flight (the autopilot's process frozen with SIGSTOP: no message either way)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tunnel_bringup.processes import free_udp_port
from tunnelnav_testing import (
    SHARED_AUTOPILOT,
    Demo,
    autopilot_priority,
    bag_statuses,
    bag_topics,
    node_executable,
    stop_process,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("graph")]

#: An airframe unlike the simulation profile's: attitude lag, telemetry noise and latency.
AIRFRAME = ["attitude_lag=0.12", "position_noise=0.005", "velocity_noise=0.02", "attitude_noise=0.003",
            "telemetry_latency=0.02"]


class ExternalFcu:
    """``sim_fcu`` as its own process: binds ``port``, sends to the bridge's ``udpin`` port."""

    def __init__(self, log: Path, *, autopilot: str = "px4", hover_thrust: float = 0.5,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0), start_yaw: float = 0.0,
                 params: tuple[str, ...] = ()):
        self.port, self.bridge_port = free_udp_port(), free_udp_port()
        cmd = [node_executable("tunnel_sim", "sim_fcu"), "--port", str(self.port), "--remote-port",
               str(self.bridge_port), "--autopilot", autopilot, "--hover-thrust", str(hover_thrust),
               "--start", *map(str, start), "--start-yaw", str(start_yaw)]
        for p in (*SHARED_AUTOPILOT, *params):
            cmd += ["--param", p]
        self.log = log
        self._out = open(log, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT, env=dict(os.environ),
                                     start_new_session=True, preexec_fn=autopilot_priority)
        deadline = time.monotonic() + 20
        while "MAVLink 2 on udp" not in log.read_text():
            assert self.proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)

    @property
    def url(self) -> str:
        return f"udpin:127.0.0.1:{self.bridge_port}"

    def stop(self) -> None:
        with_signal = self.proc.poll() is None
        if with_signal:
            os.kill(self.proc.pid, signal.SIGCONT)
        stop_process(self.proc)
        self._out.close()


@pytest.fixture
def external_fcu(tmp_path):
    started: list[ExternalFcu] = []

    def start(**kw) -> ExternalFcu:
        fcu = ExternalFcu(tmp_path / f"sim_fcu_{len(started)}.log", **kw)
        started.append(fcu)
        return fcu

    yield start
    for fcu in started:
        fcu.stop()


def airborne_statuses(bag: Path, topic: str) -> list[dict[str, str]]:
    return [s for s in bag_statuses(bag, topic) if s.get("state") in ("AUTONOMOUS", "TERMINATING")]


@pytest.mark.parametrize(("autopilot", "hover"), [("px4", 0.35), ("px4", 0.65), ("ardupilot", 0.35),
                                                  ("ardupilot", 0.65)])
def test_demo_flies_an_external_autopilot_of_unknown_hover_thrust(tmp_path, external_fcu, autopilot, hover):
    # somewhere else on the autopilot's map, heading north-east: the tunnel is placed there
    fcu = external_fcu(autopilot=autopilot, hover_thrust=hover, start=(3.0, -2.0, 0.0), start_yaw=0.7,
                       params=tuple(AIRFRAME))
    run = tmp_path / "out"
    demo = Demo(run, fcu_url=fcu.url, record=True)
    code = demo.finish(timeout=240)
    out = demo.output()
    assert code == 0, out + "\n--- sim_fcu:\n" + fcu.log.read_text()[-3000:]
    assert "all 6 nodes up" in out and "mission complete: landed, disarmed" in out, out
    phases = demo.phases()
    for state in ("PREFLIGHT", "ARMING", "TAKEOFF", "AUTONOMOUS", "TERMINATING", "LANDING", "LANDED"):
        assert state in phases, phases
    assert "FAILSAFE_LAND" not in phases, phases
    summary = json.loads((run / "summary.json").read_text())
    assert not summary["collided"], summary
    assert summary["min_wall_distance_m"] > 0.25, summary
    assert summary["progress_m"] > 4.0, summary  # lab2 is ~6 m long
    assert summary["thrust_max"] <= 0.75, summary
    for name in ("trajectory.csv", "world.ply", "summary.json", "velocity_distance.png", "thrust_attitude.png"):
        assert (run / name).is_file(), name
    bag = run / "bag"
    counts = bag_topics(bag)
    for topic in ("/camera/front/points", "/perception/axis", "/control/setpoint", "/vehicle/pose",
                  "/control_node/status", "/mavlink_bridge_node/status"):
        assert counts.get(topic, 0) > 0, (topic, counts)
    bridge = bag_statuses(bag, "/mavlink_bridge_node/status")[-1]
    assert bridge.get("autopilot") == autopilot, bridge
    # the hover-thrust estimate (from 0.5) has converged to the airframe's in autonomous flight
    estimates = [float(s["hover_thrust"]) for s in airborne_statuses(bag, "/control_node/status")]
    assert estimates, "no control_node status recorded in autonomous flight"
    assert abs(estimates[-1] - hover) < 0.03, (hover, estimates[-10:])
    assert max(float(s["thrust"]) for s in bag_statuses(bag, "/control_node/status")
               if s.get("thrust", "nan") != "nan") <= 0.75


def test_an_autopilot_that_never_answers_stops_the_run_with_exit_5(tmp_path):
    silent = f"udpin:127.0.0.1:{free_udp_port()}"  # nobody sends there
    run = tmp_path / "silent"
    demo = Demo(run, "tunnelnav.fcu_timeout=4", fcu_url=silent)
    code = demo.finish(timeout=120)
    out = demo.output()
    assert code == 5, out
    assert f"no answer from the flight controller at {silent} in 4 s" in out, out
    assert "TAKEOFF" not in demo.phases()
    assert bag_topics(run / "bag").get("/vehicle/state", 0) > 0  # the bag is readable


def test_an_autopilot_without_a_position_estimate_is_never_armed_and_the_run_says_why(tmp_path, external_fcu):
    # the EKF wants vision poses (EKF2_EV_CTRL) and none are sent: its estimator reports no position
    fcu = external_fcu(params=("vision_required=true",))
    run = tmp_path / "no-estimate"
    demo = Demo(run, "tunnelnav.estimator_timeout=6", fcu_url=fcu.url)
    code = demo.finish(timeout=120)
    out = demo.output()
    assert code == 5, out
    assert "estimator has had no position for 6 s" in out, out
    assert "ARMING" not in demo.phases(), out  # control_node asks the FCU to arm only in ARMING
    assert bag_topics(run / "bag").get("/control/mission_state", 0) > 0


def test_an_autopilot_that_refuses_to_arm_stops_the_run_with_its_reason(tmp_path, external_fcu):
    # the same autopilot with control_node's estimator check off: PX4 denies the arm request itself
    fcu = external_fcu(params=("vision_required=true",))
    run = tmp_path / "refused"
    demo = Demo(run, "control_node.arming_timeout=4", "control_node.estimator_check=false", fcu_url=fcu.url)
    code = demo.finish(timeout=120)
    out = demo.output()
    assert code == 5, out
    assert "the flight controller did not arm" in out and "no position estimate" in out, out
    assert "TAKEOFF" not in demo.phases()
    assert bag_topics(run / "bag").get("/control/mission_state", 0) > 0


def test_a_link_lost_in_flight_hands_over_to_the_autopilot_and_exits_5(tmp_path, external_fcu):
    fcu = external_fcu()
    run = tmp_path / "dropped"
    demo = Demo(run, "tunnelnav.link_lost_grace=3", fcu_url=fcu.url)
    demo.wait_for("mission AUTONOMOUS")
    time.sleep(1.0)
    os.kill(fcu.proc.pid, signal.SIGSTOP)  # the cable pulled: nothing either way
    demo.wait_for("FCU link lost", timeout=60)
    code = demo.finish(timeout=120)
    out = demo.output()
    os.kill(fcu.proc.pid, signal.SIGCONT)
    # the cause, from the bridge's own record of the silence (its timing: test_link_watchdog, the bench)
    bridge_log = (run / "logs" / "mavlink_bridge_node.log").read_text()
    assert re.search(r"link LOST: no message from the FCU for (1\.[0-9]+|[2-9][0-9.]*) s", bridge_log), \
        bridge_log[-3000:]
    assert code == 5, out
    assert "FCU link lost in flight for 3 s: the autopilot's own offboard-loss failsafe" in out, out
    phases = demo.phases()
    assert phases.index("AUTONOMOUS") < len(phases) - 1, phases  # control_node noticed (pose lost -> land)
    counts = bag_topics(run / "bag")  # closed cleanly, readable
    assert counts.get("/control/setpoint", 0) > 0
