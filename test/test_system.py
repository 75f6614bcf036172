"""End to end: the whole graph -- sim_node (world, camera, simulated PX4), mavlink_bridge_node,
perception_node, navigation_node, control_node and the recorder, each its own process, over real
DDS on loopback and MAVLink over UDP -- started by the orchestrator as `make demo` does.

The flights run one at a time (xdist group "graph") so that they do not share the CPU."""

from __future__ import annotations

import json
import os
import re
import signal
import time

import numpy as np
import pytest

from tunnelnav_testing import Demo, bag_topics

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.xdist_group("graph")]


def test_the_graph_flies_the_lab_tunnel_to_its_end(tmp_path, repo):
    run = tmp_path / "flight"
    demo = Demo(run)
    code = demo.finish()
    out = demo.output()
    assert code == 0, out
    assert "all 6 nodes up" in out and "mission complete: landed, disarmed" in out
    phases = demo.phases()
    for state in ("PREFLIGHT", "ARMING", "TAKEOFF", "AUTONOMOUS", "TERMINATING", "LANDING", "LANDED"):
        assert state in phases, phases
    # a loaded machine may delay a cloud past cloud_hold_timeout (a brief FAILSAFE_HOLD, then on),
    # but never so long that the vehicle has to land
    assert "FAILSAFE_LAND" not in phases, phases
    summary = json.loads((run / "summary.json").read_text())
    assert not summary["collided"]
    assert summary["min_wall_distance_m"] > 0.3
    assert summary["progress_m"] > 4.0  # lab2 is ~6 m long; the planes see its open end ~1.75 m early
    assert summary["thrust_max"] <= 0.75
    for png in ("velocity_distance.png", "thrust_attitude.png", "phases.png"):
        assert (run / png).is_file()
    bag = repo / "bags" / run.name
    try:
        counts = bag_topics(bag)
        for topic in ("/camera/front/points", "/perception/axis", "/navigation/goal", "/control/setpoint",
                      "/vehicle/pose", "/control/mission_state"):
            assert counts.get(topic, 0) > 0, (topic, counts)
        # the stream runs through the flight (its rate is the control_loop bench's): setpoints recorded in
        # autonomous flight and while landing, by the recorder's clock
        phase_at = mission_phases(bag)
        sp = setpoint_times(bag)
        assert any(phase_at["AUTONOMOUS"] < t < phase_at["TERMINATING"] for t in sp), phase_at
        assert any(phase_at["LANDING"] < t < phase_at["LANDED"] for t in sp), phase_at
        assert (bag / "tunnelnav_params.yaml").is_file()
    finally:
        import shutil

        shutil.rmtree(bag, ignore_errors=True)


def mission_phases(bag) -> dict[str, int]:
    """Bag time (ns) at which each mission state was first recorded."""
    from rosbags.highlevel import AnyReader

    out: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        cons = [c for c in reader.connections if c.topic == "/control/mission_state"]
        for con, t, raw in reader.messages(connections=cons):
            out.setdefault(reader.deserialize(raw, con.msgtype).data, t)
    return out


def setpoint_times(bag) -> list[int]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        cons = [c for c in reader.connections if c.topic == "/control/setpoint"]
        return [t for _, t, _ in reader.messages(connections=cons)]


def test_killing_perception_in_flight_holds_then_lands(tmp_path):
    demo = Demo(tmp_path / "kill_perception", record=False)  # policy: failsafe
    demo.wait_for("mission AUTONOMOUS")
    time.sleep(2.0)
    os.kill(demo.child_pid("perception_node"), signal.SIGKILL)
    code = demo.finish()
    out = demo.output()
    assert "perception_node died (killed by SIGKILL): the flight stack's failsafe takes over" in out, out
    assert code == 3, out
    phases = demo.phases()
    autonomous = phases.index("AUTONOMOUS")
    after = phases[autonomous + 1:]
    assert "FAILSAFE_HOLD" in after and after[-1] == "LANDED", phases  # hold, then land
    # each failsafe's cause is printed under its phase line: the cloud heartbeat came from perception
    assert "FAILSAFE_HOLD: no cloud heartbeat for more than 0.5 s" in out, out
    assert "FAILSAFE_LAND: no cloud heartbeat for more than 2 s" in out, out
    assert json.loads((tmp_path / "kill_perception" / "summary.json").read_text())["collided"] is False


LINK_TIMEOUT = 1.0


def test_killing_the_simulated_fcu_is_reported_as_link_loss(tmp_path):
    """The cause and the order, from the nodes' own records: the bridge declares the link lost for
    silence longer than link_timeout (its own measurement of the quiet time, in its log), after the
    kill, and the mission hands over to the autopilot. How soon is the watchdog's rule, tested on a
    simulated clock (test_link_watchdog) and measured by `tunnelnav bench --only mavlink_link_loss`."""
    run = tmp_path / "kill_fcu"
    # the vehicle's link timeout: the run stops (sim_node died) before the shared machine's would
    demo = Demo(run, f"mavlink_bridge_node.link_timeout={LINK_TIMEOUT}", "control_node.pose_timeout=0.8", record=False)
    demo.wait_for("mission AUTONOMOUS")
    os.kill(demo.child_pid("sim_node"), signal.SIGKILL)  # the simulated PX4 lives in sim_node
    demo.wait_for("FCU link lost", timeout=60.0)
    demo.finish()
    out = demo.output()
    assert "sim_node died" in out, out
    bridge_log = (run / "logs" / "mavlink_bridge_node.log").read_text()
    quiet = re.findall(r"link LOST: no message from the FCU for ([0-9.]+) s", bridge_log)
    assert len(quiet) == 1, bridge_log[-3000:]
    assert float(quiet[0]) >= LINK_TIMEOUT  # never declared early (printed to 10 ms: just over reads equal)
    assert "FAILSAFE_LAND" in demo.phases(), out  # the pose stops first or the link: either hands over


def test_a_malformed_cloud_stream_does_not_stop_the_flight(tmp_path):
    from sensor_msgs.msg import PointCloud2, PointField

    from tunnel_common.node_support import SENSOR_QOS
    from tunnelnav_testing import RosProbe

    demo = Demo(tmp_path / "malformed", record=False)
    demo.wait_for("all 5 nodes up")
    rng = np.random.default_rng(0)
    sent = 0
    with RosProbe("garbage") as probe:
        pub = probe.node.create_publisher(PointCloud2, "/camera/front/points", SENSOR_QOS)
        during_flight = 0  # sent once the mission flies autonomously
        while demo.proc.poll() is None and not any("mission TERMINATING" in ln for _, ln in demo.lines):
            msg = PointCloud2()
            msg.header.frame_id = "front_optical"
            msg.header.stamp = probe.node.get_clock().now().to_msg()
            msg.height, msg.width = 1, int(rng.integers(1, 500))
            msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]  # no y, z
            msg.point_step = 4
            msg.row_step = 4 * msg.width
            msg.data = rng.integers(0, 255, size=int(rng.integers(0, 2000)), dtype=np.uint8).tobytes()
            pub.publish(msg)
            sent += 1
            during_flight += any("mission AUTONOMOUS" in ln for _, ln in demo.lines)
            probe.spin_for(0.1)
    code = demo.finish()
    assert code == 0, demo.output()
    assert during_flight > 0  # garbage throughout the autonomous flight
    status = json.loads((tmp_path / "malformed" / "orchestrator.json").read_text())["node_statuses"]
    assert int(status["perception_node"]["malformed"]) > 0
    assert "TERMINATING" in demo.phases()
