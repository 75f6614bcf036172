"""Benchmarks of the whole ROS 2 graph (``tunnelnav bench --only graph``), printed, never asserted.

* cloud stamp -> setpoint latency: 640 x 480 D435 clouds published at 30 Hz into the real graph
  (perception_node at 30 Hz, navigation_node, control_node, mavlink_bridge_node against the
  simulated PX4 as its own process); for each goal, the first /control/setpoint computed after it
  arrived, minus the stamp of the cloud it came from. Clouds are rendered once from the lab2 tunnel
  and replayed with fresh stamps (the simulator cannot render 640 x 480 at 30 Hz). The arrivals
  are taken by an observer process of their own (:func:`observe`): in the publishing process they
  waited behind rclpy's ~5 ms publish of each cloud, which made the goals look late.
* peak memory (RSS) of every node during that flight.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from tunnel_bench.results import BenchResult
from tunnel_bringup.processes import Child, free_udp_port, node_command
from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, stamp_to_seconds

CLOUD_RATE = 30.0


def _frames(n: int = 30):
    """n encoded 640 x 480 clouds of lab2 seen from the take-off height along its first metres."""
    from tunnel_common.geometry import quat_from_yaw, quat_to_matrix
    from tunnel_perception.pointcloud2 import encode
    from tunnel_perception.rig import load_rig
    from tunnel_sim.depth_camera import D435, DepthCamera, optical_pose
    from tunnel_sim.scoring import WallSurface
    from tunnel_sim.worlds import load_world

    world = load_world("lab2", {"world_density": 20.0})
    camera = DepthCamera(D435, WallSurface(world))
    mount = load_rig(Path(os.environ.get("TUNNELNAV_ROOT", ".")) / "config" / "rigs" / "rig1_d435.yaml").cameras[0]
    rng = np.random.default_rng(0)
    out = []
    for x in np.linspace(0.6, 2.0, n):
        R, t = optical_pose(quat_to_matrix(quat_from_yaw(0.0)), np.array([x, 0.1, 1.0]), mount.R_base_optical,
                            mount.t_base_optical)
        out.append(encode(camera.render(R, t, rng), mount.frame))
    return out, mount


def bench_graph_latency() -> list[BenchResult]:
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from tunnel_perception.rig import load_rig, rig_parameters

    frames, _ = _frames()
    root = Path(os.environ.get("TUNNELNAV_ROOT", "."))
    rig = rig_parameters(load_rig(root / "config" / "rigs" / "rig1_d435.yaml"))
    fcu_port, bridge_port = free_udp_port(), free_udp_port()
    control = yaml.safe_load((root / "config" / "control.yaml").read_text())["control_node"]["ros__parameters"]
    params = {
        "mavlink_bridge_node": {"fcu_url": f"udpin:127.0.0.1:{bridge_port}"},
        # the frames are rendered along a fixed path, not from the pose flown: one frame each (the
        # paper's method), a map would register them where the vehicle is and see a false tunnel
        "perception_node": {**rig, "rate_hz": CLOUD_RATE, "d1": 1.25, "d2": 1.75, "n_sections": 3,
                            "map_horizon": 0.0, "section_sizing": "fixed"},
        "navigation_node": {"v": 0.4, "d1": 1.25, "d2": 1.75, "r": 0.5},
        "control_node": {**control, "mission_timeout": 120.0, "axis_timeout": 30.0},
    }
    tmp = Path(tempfile.mkdtemp(prefix="tunnelnav-bench-graph-"))
    (tmp / "params.yaml").write_text(yaml.safe_dump({n: {"ros__parameters": p} for n, p in params.items()}))
    children = [Child("sim_fcu", [*node_command("tunnel_sim", "sim_fcu"), "--port", str(fcu_port), "--remote-port",
                                  str(bridge_port), "--start", "0.6", "0.1", "0.0"], tmp / "sim_fcu.log")]
    children += [Child(n, [*node_command(*pkg), "--ros-args", "--params-file", str(tmp / "params.yaml")],
                       tmp / f"{n}.log")
                 for n, pkg in (("mavlink_bridge_node", ("tunnel_mavlink_bridge", "mavlink_bridge_node")),
                                ("perception_node", ("tunnel_perception", "perception_node")),
                                ("navigation_node", ("tunnel_navigation", "navigation_node")),
                                ("control_node", ("tunnel_control", "control_node")))]
    observed = tmp / "observed.json"
    children.append(Child("observer", [sys.executable, "-m", "tunnel_bench.graph", "observe", str(observed)],
                          tmp / "observer.log"))
    rclpy.init()
    node = rclpy.create_node("bench_graph")
    try:
        for c in children:
            c.start()
        pub = node.create_publisher(PointCloud2, "/camera/front/points", SENSOR_QOS)
        i = 0
        period = 1.0 / CLOUD_RATE
        next_pub = time.monotonic()
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and not observed.exists():
            now = time.monotonic()
            if now >= next_pub:
                msg = frames[i % len(frames)]
                msg.header.stamp = node.get_clock().now().to_msg()
                pub.publish(msg)
                i += 1
                next_pub += period
                for c in children:
                    if i % 30 == 0:
                        c.sample_memory()
            time.sleep(max(0.0, min(0.005, next_pub - time.monotonic())))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for c in reversed(children):
            c.stop()
    if not observed.exists():
        return [BenchResult("graph", "cloud stamp -> setpoint latency", float("nan"), "ms", "p95 <= 50 ms",
                            f"the mission never reached AUTONOMOUS (logs in {tmp})")]
    seen = json.loads(observed.read_text())
    axes, goals, setpoints = seen["axes"], seen["goals"], seen["setpoints"]
    measure_from, measure_to = seen["window"]
    rows: list[BenchResult] = []
    sp = np.array(sorted(setpoints))
    lat_goal, lat_sp = [], []
    for arrival, stamp in goals:
        if not measure_from <= arrival <= measure_to:
            continue
        lat_goal.append(arrival - stamp)
        k = np.searchsorted(sp, arrival)
        if k < sp.size:
            lat_sp.append(sp[k] - stamp)
    lat_goal_ms, lat_sp_ms = np.array(lat_goal) * 1e3, np.array(lat_sp) * 1e3
    note = f"640x480 D435 clouds at {CLOUD_RATE:g} Hz, perception at {CLOUD_RATE:g} Hz, {lat_sp_ms.size} goals"
    for q in (50, 95, 99):
        rows.append(BenchResult("graph", f"cloud stamp -> setpoint p{q}", float(np.percentile(lat_sp_ms, q)), "ms",
                                "p95 <= 50 ms" if q == 95 else "", note if q == 50 else ""))
    lat_in_ms = np.array([a - st for a, st in seen["arrivals"] if measure_from <= a <= measure_to]) * 1e3
    rows.append(BenchResult("graph", "cloud stamp -> perception_node arrival p50 / p95",
                            float(np.percentile(lat_in_ms, 50)), "ms", "",
                            f"p95 {np.percentile(lat_in_ms, 95):.1f} ms; publish + DDS (its heartbeat)"))
    est = seen.get("estimate", {})
    if "latency_ms_p50" in est:
        rows.append(BenchResult("graph", "perception_node estimate p50 / p99", float(est["latency_ms_p50"]), "ms", "",
                                f"p99 {float(est['latency_ms_p99']):.1f} ms; steps 2-9; its status, the last 200 "
                                "clouds"))
    if "cycle_ms_p50" in est:
        rows.append(BenchResult("graph", "perception_node cycle p50 / p99", float(est["cycle_ms_p50"]), "ms",
                                "<= 5 ms", f"p99 {float(est['cycle_ms_p99']):.1f} ms (target <= 10 ms); map insert "
                                "and query, sizing, junctions, steps 2-9; its status, the last 200 clouds"))
    lat_axis_ms = np.array([a - st for a, st in axes if measure_from <= a <= measure_to]) * 1e3
    rows.append(BenchResult("graph", "cloud stamp -> /perception/axis p50 / p95", float(np.percentile(lat_axis_ms, 50)),
                            "ms", "", f"p95 {np.percentile(lat_axis_ms, 95):.1f} ms; DDS + perception"))
    rows.append(BenchResult("graph", "cloud stamp -> /navigation/goal p50 / p95", float(np.percentile(lat_goal_ms, 50)),
                            "ms", "", f"p95 {np.percentile(lat_goal_ms, 95):.1f} ms; + navigation"))
    rows.append(BenchResult("graph", "goals per second", lat_sp_ms.size / 15.0, "Hz", "", "estimates that arrived"))
    for c in children:
        if c.name != "observer":
            rows.append(BenchResult("memory", f"peak RSS {c.name}", c.peak_rss_mb, "MB", "", "during the graph flight"))
    return rows


def observe(out: Path, settle_s: float = 1.0, window_s: float = 15.0, timeout_s: float = 85.0) -> None:
    """The observer: from AUTONOMOUS + ``settle_s``, ``window_s`` of arrivals ((wall time, cloud
    stamp) of axes and goals) and setpoint stamps, written to ``out`` (JSON) at the end."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Header, String

    rclpy.init()
    node = rclpy.create_node("bench_graph_observer")
    axes: list[tuple[float, float]] = []
    arrivals: list[tuple[float, float]] = []  # heartbeats: clouds arriving at perception_node
    goals: list[tuple[float, float]] = []
    setpoints: list[float] = []
    state = {"mission": ""}
    estimate: dict[str, str] = {}  # perception_node's own estimate latency, from its status

    def on_status(m: DiagnosticStatus) -> None:
        if window is not None and time.time() <= window[1]:
            estimate.update({kv.key: kv.value for kv in m.values if kv.key.startswith(("latency_ms", "cycle_ms"))})
    node.create_subscription(Header, "/perception/heartbeat",
                             lambda m: arrivals.append((time.time(), stamp_to_seconds(m.stamp))), SENSOR_QOS)
    node.create_subscription(PoseStamped, "/perception/axis",
                             lambda m: axes.append((time.time(), stamp_to_seconds(m.header.stamp))), COMMAND_QOS)
    node.create_subscription(PoseStamped, "/navigation/goal",
                             lambda m: goals.append((time.time(), stamp_to_seconds(m.header.stamp))), COMMAND_QOS)
    node.create_subscription(PoseStamped, "/control/setpoint",
                             lambda m: setpoints.append(stamp_to_seconds(m.header.stamp)), COMMAND_QOS)
    node.create_subscription(String, "/control/mission_state", lambda m: state.update(mission=m.data), LATCHED_QOS)
    node.create_subscription(DiagnosticStatus, "/perception_node/status", on_status, COMMAND_QOS)
    window: tuple[float, float] | None = None
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
            if window is None and state["mission"] == "AUTONOMOUS":
                window = (time.time() + settle_s, time.time() + settle_s + window_s)
            if window is not None and time.time() > window[1] + 0.2:
                tmp = out.with_suffix(".tmp")
                tmp.write_text(json.dumps({"axes": axes, "arrivals": arrivals, "estimate": estimate, "goals": goals,
                                           "setpoints": setpoints, "window": window}))
                tmp.replace(out)  # whole or absent: the bench waits for it
                return
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


BENCHES = {"graph": bench_graph_latency}

if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "observe":
        observe(Path(sys.argv[2]))
    else:
        sys.exit("usage: python -m tunnel_bench.graph observe OUT.json")
