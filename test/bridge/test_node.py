"""mavlink_bridge_node in a real rclpy graph on loopback, against the simulated PX4 over UDP, and
its bad-input behaviour (one line on stderr, exit status 2)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tunnel_mavlink_bridge.wire import mavlink

NODE = "install/tunnel_mavlink_bridge/lib/tunnel_mavlink_bridge/mavlink_bridge_node"


def node_command(repo: Path, *params: str) -> list[str]:
    exe = repo / NODE
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "tunnel_mavlink_bridge.node"]
    args = [x for p in params for x in ("-p", p)]
    return [*cmd, "--ros-args", *args]


@pytest.mark.ros
def test_node_flies_the_sim_fcu_through_a_ros_graph(repo, make_fcu, lossy_relay, wait):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped, TwistStamped
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import Trigger

    from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS

    fcu = make_fcu()
    relay = lossy_relay(fcu.port, loss=0.0).__enter__()  # lossless; it can swallow COMMAND_LONGs
    proc = subprocess.Popen(node_command(repo, f"fcu_url:=udpout:127.0.0.1:{relay.port}", "vision_topic:=/t265/pose"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bridge_test", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    seen: dict[str, object] = {"poses": 0}
    target = {"z": 0.0}

    def on_state(msg: DiagnosticStatus) -> None:
        seen["state"] = {kv.key: kv.value for kv in msg.values}
        seen["level"] = msg.level

    def on_pose(msg: PoseStamped) -> None:
        seen["pose"] = msg
        seen["poses"] = int(seen["poses"]) + 1

    node.create_subscription(DiagnosticStatus, "/vehicle/state", on_state, LATCHED_QOS)
    node.create_subscription(PoseStamped, "/vehicle/pose", on_pose, COMMAND_QOS)
    node.create_subscription(TwistStamped, "/vehicle/velocity", lambda m: seen.__setitem__("twist", m), COMMAND_QOS)
    setpoints = node.create_publisher(PoseStamped, "/control/setpoint", COMMAND_QOS)
    vision = node.create_publisher(PoseStamped, "/t265/pose", SENSOR_QOS)

    def control() -> None:  # a 50 Hz altitude hold on /vehicle/pose, as the control node would be
        pose, twist = seen.get("pose"), seen.get("twist")
        z = pose.pose.position.z if pose else 0.0
        vz = twist.twist.linear.z if twist else 0.0
        msg = PoseStamped()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id = "map"
        msg.pose.orientation.w = 1.0
        msg.pose.position.x = 0.5 * (1.0 + 0.35 * (target["z"] - z) - 0.35 * vz)
        setpoints.publish(msg)
        v = PoseStamped()
        v.header = msg.header
        v.pose.position.z = z
        v.pose.orientation.w = 1.0
        vision.publish(v)

    def call(name: str) -> Trigger.Response:
        client = node.create_client(Trigger, f"/vehicle/{name}")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(Trigger.Request())
        assert wait(future.done, 10.0)
        return future.result()

    try:
        assert wait(lambda: seen.get("state", {}).get("link") == "up", 20.0), f"no link: {seen.get('state')}"
        assert seen["level"] == DiagnosticStatus.OK
        assert set(seen["state"]) == {"armed", "mode", "offboard", "link", "landed", "battery_v", "battery_pct",
                                      "estimator_ok"}
        assert wait(lambda: int(seen["poses"]) > 10, 20.0)
        assert call("offboard").message.startswith("denied:")  # no setpoints yet
        node.create_timer(0.02, control)
        arm = call("arm")
        assert arm.success and arm.message == "accepted"
        assert wait(lambda: fcu.counters.setpoints > 0, 20.0)  # the stream reaches the FCU (the bridge
        offboard = call("offboard")  # ... then waits until it has run long enough for PX4's rule)
        assert offboard.success, offboard.message
        target["z"] = 1.0
        assert wait(lambda: fcu.snapshot().position[2] > 0.8, 40.0), fcu.snapshot().position
        pose = seen["pose"]
        assert pose.header.frame_id == "map" and abs(pose.pose.position.z - fcu.snapshot().position[2]) < 0.15
        assert seen["state"]["mode"] == "OFFBOARD" and seen["state"]["offboard"] == "true"
        assert wait(lambda: fcu.counters.vision > 10, 20.0)  # /t265/pose reached the FCU as ODOMETRY
        relay.drop_ids = {mavlink.MAVLINK_MSG_ID_COMMAND_LONG}  # the FCU never hears the next command ...
        lost = call("land")
        assert not lost.success and lost.message == "timeout: no COMMAND_ACK after 3 tries"
        snap = fcu.snapshot()  # ... and while the service waited 1.5 s, setpoints kept flowing
        assert snap.mode == "OFFBOARD" and not snap.failsafe and snap.position[2] > 0.7
        relay.drop_ids = set()
        land = call("land")
        assert land.success, land.message
        assert wait(lambda: seen["state"]["armed"] == "false" and seen["state"]["landed"] == "true", 40.0)
    finally:
        relay.__exit__(None, None, None)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
            _, err = proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    assert "Traceback" not in err


def free_udp_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


@pytest.mark.parametrize(("param", "expected"), [
    ("fcu_url:=udp://:14540@127.0.0.1:14557", "is not understood"),
    ("fcu_url:=udpin:127.0.0.1:port", "is not an integer"),
    ("fcu_url:=/dev/ttyTunnelNavAbsent,921600", "not found"),
    ("fcu_url:=udpin:127.0.0.1:{busy}", "already in use"),
    ("max_thrust:=1.5", "max_thrust"),
])
def test_bad_input_is_one_line_and_exit_2(repo, param, expected):
    holder = free_udp_port()
    try:
        param = param.format(busy=holder.getsockname()[1])
        proc = subprocess.run(node_command(repo, param), capture_output=True, text=True, timeout=60,
                              env=dict(os.environ))
    finally:
        holder.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and lines[0].startswith("mavlink_bridge_node: "), proc.stderr
    assert "Traceback" not in proc.stderr
