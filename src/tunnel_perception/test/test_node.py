"""perception_node through a real rclpy graph on loopback: the installed console script runs as
a subprocess; this process publishes camera clouds, the vehicle pose and velocity, and listens
to /perception/axis, /perception/terminated, the debug topics and the status."""

from __future__ import annotations

import math
import os
import re
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Bool, Header  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from tunnel_common.geometry import quat_from_yaw, quat_to_matrix  # noqa: E402
from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, seconds_to_stamp  # noqa: E402
from tunnel_perception.pipeline import AxisEstimator  # noqa: E402
from tunnel_perception.pointcloud2 import encode  # noqa: E402
from tunnel_perception.rig import make_mount  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
EXE = REPO / "install" / "tunnel_perception" / "lib" / "tunnel_perception" / "perception_node"


def pipe_points(n: int = 30000, seed: int = 0) -> np.ndarray:
    """A straight circular pipe (radius 1.2 m) along base_link x, axis through (0, 0.2, -0.1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.3, 5.0, n)
    a = rng.uniform(0, 2 * math.pi, n)
    return np.stack([x, 0.2 + 1.2 * np.cos(a), -0.1 + 1.2 * np.sin(a)], axis=1)


class Harness(Node):
    def __init__(self, cameras: list[str]):
        super().__init__("perception_test_harness")
        self.lock = threading.Lock()
        self.axes: list[PoseStamped] = []
        self.terminated: list[bool] = []
        self.markers: list[MarkerArray] = []
        self.sections: list[PointCloud2] = []
        self.status: list[DiagnosticStatus] = []
        self.heartbeats: list[Header] = []
        self.cloud_pubs = {c: self.create_publisher(PointCloud2, f"/camera/{c}/points", SENSOR_QOS) for c in cameras}
        self.pose_pub = self.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
        self.vel_pub = self.create_publisher(TwistStamped, "/vehicle/velocity", COMMAND_QOS)
        self.create_subscription(PoseStamped, "/perception/axis", lambda m: self._keep(self.axes, m), COMMAND_QOS)
        self.create_subscription(Bool, "/perception/terminated", lambda m: self._keep(self.terminated, m.data),
                                 LATCHED_QOS)
        self.create_subscription(MarkerArray, "/perception/debug/points", lambda m: self._keep(self.markers, m),
                                 COMMAND_QOS)
        self.create_subscription(PointCloud2, "/perception/debug/sections", lambda m: self._keep(self.sections, m),
                                 SENSOR_QOS)
        self.create_subscription(DiagnosticStatus, "/perception_node/status", lambda m: self._keep(self.status, m),
                                 COMMAND_QOS)
        self.create_subscription(Header, "/perception/heartbeat", lambda m: self._keep(self.heartbeats, m),
                                 SENSOR_QOS)

    def _keep(self, store: list, item) -> None:
        with self.lock:
            store.append(item)

    def vehicle(self, yaw: float, v_map: np.ndarray) -> None:
        now = seconds_to_stamp(self.get_clock().now().nanoseconds * 1e-9)
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = now, "map"
        q = quat_from_yaw(yaw)
        pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = (
            float(x) for x in q)
        self.pose_pub.publish(pose)
        tw = TwistStamped()
        tw.header = pose.header
        tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = (float(x) for x in v_map)
        self.vel_pub.publish(tw)


@pytest.fixture
def graph():
    """(start(params) -> Harness): runs perception_node with the parameters and a harness node."""
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    rclpy.init()
    procs, nodes = [], []
    executor = SingleThreadedExecutor()
    spin = threading.Thread(target=executor.spin, daemon=True)

    def start(params: dict[str, str], cameras: list[str]) -> Harness:
        args = [str(EXE), "--ros-args"] + [a for k, v in params.items() for a in ("-p", f"{k}:={v}")]
        procs.append(subprocess.Popen(args, env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True))
        h = Harness(cameras)
        nodes.append(h)
        executor.add_node(h)
        if not spin.is_alive():
            spin.start()
        return h

    yield start
    for p in procs:
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
    executor.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()


def wait_for(cond, timeout: float, tick=None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if tick is not None:
            tick()
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def _x_axis(q) -> np.ndarray:
    return quat_to_matrix([q.x, q.y, q.z, q.w])[:, 0]


def test_axis_from_two_rotated_cameras_matches_the_estimator_in_base_link(graph):
    """Two cameras with rotated, shifted mounts each see half the pipe; the node merges them in
    base_link, rotates the map-frame velocity into base_link with the pose, and publishes the
    same G1/G2 as the estimator on the base_link points."""
    a = make_mount("left", translation=[0.1, 0.05, 0.0], rotation=[0.1, 0.3, 0.5])
    b = make_mount("right", translation=[0.1, -0.05, 0.02], optical_rotation=[0.2, -0.4, -0.3])
    params = {"cameras": "[left, right]", "rate_hz": "10.0", "section_sizing": "fixed",  # the estimator's D_i
              "left.translation": "[0.1, 0.05, 0.0]", "left.rotation": "[0.1, 0.3, 0.5]",
              "right.translation": "[0.1, -0.05, 0.02]", "right.optical_rotation": "[0.2, -0.4, -0.3]"}
    h = graph(params, ["left", "right"])
    pts = pipe_points()
    halves = {"left": (a, pts[pts[:, 1] >= 0.2]), "right": (b, pts[pts[:, 1] < 0.2])}
    yaw, v_map = math.pi / 2, np.array([-0.3, 0.6, 0.0])  # body x points along map y
    v_base = quat_to_matrix(quat_from_yaw(yaw)).T @ v_map
    expected = AxisEstimator().estimate(pts, v_base)
    assert expected.valid
    stamp = seconds_to_stamp(1234.5)

    def publish():
        h.vehicle(yaw, v_map)
        for name, (m, p) in halves.items():
            h.cloud_pubs[name].publish(encode((p - m.t_base_optical) @ m.R_base_optical, m.frame, stamp))

    def velocity_known() -> bool:  # the node has matched and heard the vehicle topics
        with h.lock:
            return bool(h.status) and {kv.key: kv.value for kv in h.status[-1].values}["velocity_known"] == "True"

    # clouds are processed on arrival: before the vehicle topics are matched, F is the body x axis
    assert wait_for(velocity_known, 25.0, lambda: h.vehicle(yaw, v_map)), "the node never knew the velocity"
    with h.lock:
        n = len(h.axes)
    assert wait_for(lambda: len(h.axes) >= n + 3, 25.0, publish), "no /perception/axis"
    with h.lock:
        axis = h.axes[-1]
    assert axis.header.frame_id == "base_link"
    assert (axis.header.stamp.sec, axis.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
    g1 = np.array([axis.pose.position.x, axis.pose.position.y, axis.pose.position.z])
    np.testing.assert_allclose(g1, expected.g1, atol=2e-3)
    direction = (expected.g2 - expected.g1) / np.linalg.norm(expected.g2 - expected.g1)
    np.testing.assert_allclose(_x_axis(axis.pose.orientation), direction, atol=2e-3)
    n_status = len(h.status)
    assert wait_for(lambda: h.markers and len(h.status) > n_status, 20.0, publish)
    with h.lock:
        spheres = [m for m in h.markers[-1].markers if m.type == m.SPHERE]
        values = {kv.key: kv.value for kv in h.status[-1].values}
    assert len(spheres) == len(expected.candidates)
    assert int(values["valid_count"]) == expected.n_valid and values["velocity_known"] == "True"


def test_a_cloud_is_processed_on_arrival_and_rate_hz_caps_the_estimates(graph):
    """rate_hz = 0.01: the budget holds BURST estimates and gains one every 100 s. The first clouds
    are processed when they arrive; after BURST of them the clouds of the next seconds are not."""
    from tunnel_perception.core import BURST

    h = graph({"rate_hz": "0.01"}, ["front"])
    front = make_mount("front")
    cloud = encode((pipe_points() - front.t_base_optical) @ front.R_base_optical, "front_optical")
    assert wait_for(lambda: len(h.axes) >= BURST, 30.0, lambda: h.cloud_pubs["front"].publish(cloud)), \
        "the first clouds were not processed on arrival"
    for _ in range(15):  # 3 s more clouds at ~5 Hz
        h.cloud_pubs["front"].publish(cloud)
        time.sleep(0.2)
    assert len(h.axes) == BURST, len(h.axes)


def test_a_cloud_that_finds_no_token_is_processed_when_one_comes(graph):
    """rate_hz = 1: three clouds in quick succession after a quiet spell: two are processed on
    arrival (the burst), the third when the next token comes (~1 s later: its timing is the core's,
    test_core), and nothing after that. Each cloud is sent once the node has the previous one (its
    heartbeat says so), so none is lost in the subscription's queue however slow the node is."""
    h = graph({"rate_hz": "1.0"}, ["front"])
    front = make_mount("front")
    points = (pipe_points() - front.t_base_optical) @ front.R_base_optical
    cloud = encode(points, "front_optical")
    assert wait_for(lambda: len(h.axes) >= 1, 30.0, lambda: h.cloud_pubs["front"].publish(cloud))
    before = -1
    while before != len(h.axes):  # until the loop's last cloud is handled and the bucket is full again
        before = len(h.axes)
        time.sleep(2.5)

    def arrived(sec: int) -> bool:
        with h.lock:
            return any(b.stamp.sec == sec for b in h.heartbeats)

    for sec in (2001, 2002, 2003):
        h.cloud_pubs["front"].publish(encode(points, "front_optical", seconds_to_stamp(float(sec))))
        assert wait_for(lambda s=sec: arrived(s), 20.0), sec  # best effort: the first try normally arrives
    assert wait_for(lambda: {a.header.stamp.sec for a in h.axes} >= {2001, 2002, 2003}, 30.0), (before, len(h.axes))
    time.sleep(1.5)
    assert len(h.axes) == before + 3  # the waiting cloud once, no stale repeats


def test_bad_clouds_are_dropped_counted_and_empty_ones_terminate(graph):
    h = graph({"k": "3", "rate_hz": "10.0"}, ["front"])
    front = make_mount("front")
    good = encode((pipe_points() - front.t_base_optical) @ front.R_base_optical, "front_optical")
    bad = encode(np.zeros((10, 3), np.float32), "front_optical", seconds_to_stamp(777.0))
    bad.row_step = 7  # inconsistent with data
    wrong_frame = encode(np.zeros((10, 3), np.float32), "somewhere_else", seconds_to_stamp(778.0))
    empty = encode(np.zeros((0, 3), np.float32), "front_optical")
    assert wait_for(lambda: len(h.axes) >= 1, 20.0, lambda: h.cloud_pubs["front"].publish(good)), "no axis"
    published = {"bad": 0, "wrong_frame": 0}
    for name, msg in (("bad", bad), ("wrong_frame", wrong_frame)):
        def send(m=msg, k=name) -> None:
            h.cloud_pubs["front"].publish(m)
            published[k] += 1

        def beat_of(m=msg) -> bool:  # a cloud arrived: the heartbeat says so, whatever it held (control holds
            with h.lock:             # without it)
                return any((b.stamp.sec, b.frame_id) == (m.header.stamp.sec, m.header.frame_id) for b in h.heartbeats)

        assert wait_for(beat_of, 20.0, send), name
    n_axes = len(h.axes)
    assert wait_for(lambda: len(h.axes) > n_axes, 10.0, lambda: h.cloud_pubs["front"].publish(good)), \
        "the node stopped working after malformed clouds"

    def counts():
        with h.lock:
            if not h.status:
                return {}
            return {kv.key: kv.value for kv in h.status[-1].values}

    assert wait_for(lambda: int(counts().get("malformed", 0)) >= 1 and int(counts().get("wrong_frame", 0)) >= 1, 20.0)
    cut = serialize_message(good)[:60]  # bytes that are not a PointCloud2: CDR that ends early
    # more malformed than the bad clouds ever published: the cut CDR counts too
    assert wait_for(lambda: int(counts()["malformed"]) > published["bad"], 20.0,
                    lambda: h.cloud_pubs["front"].publish(cut)), "cut CDR not counted as malformed"
    n_axes = len(h.axes)
    assert wait_for(lambda: len(h.axes) > n_axes, 10.0, lambda: h.cloud_pubs["front"].publish(good)), \
        "the node stopped working after bytes that are not a cloud"
    assert wait_for(lambda: True in h.terminated, 20.0, lambda: h.cloud_pubs["front"].publish(empty)), \
        "no /perception/terminated after k empty cycles"
    with h.lock:
        assert h.terminated[0] is False  # latched false at start, then true


@pytest.mark.parametrize("param, value, words", [
    ("d_safe", "0.0", "d_safe"),
    ("distances", "[1.5, 1.2, 1.8]", "strictly increasing"),
    ("d2", "1.0", "d2"),
    ("front.rotation", "[0.1, 0.2, 0.3, 0.4]", "not unit length"),
    ("front.rotation", "[0.1]", "rotation"),
    ("front.translation", "[0.0, 0.1]", "translation"),
    ("cameras", "['bad name']", "camera name"),
])
def test_bad_parameters_refuse_to_start_with_one_line(param, value, words):
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    proc = subprocess.run([str(EXE), "--ros-args", "-p", f"{param}:={value}"], capture_output=True, text=True,
                          timeout=60, env=dict(os.environ))
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("perception_node:"), proc.stderr


def test_the_node_says_it_loads_the_compiled_kernels_and_how_long_it_took(tmp_path):
    """On its progress logger (the orchestrator relays it): the line before the kernels load, then
    the time, or how many had to be compiled (a cold numba cache)."""
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    log = tmp_path / "perception_node.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([str(EXE)], stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))
    try:
        assert wait_for(lambda: "robust pipeline at" in log.read_text(), 600), log.read_text()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    lines = [ln for ln in log.read_text().splitlines() if "[perception_node.progress]" in ln]
    assert lines[0].endswith("[perception_node.progress]: loading the compiled kernels...")
    assert re.search(r"\]: (compiled kernels loaded in \d+\.\d s|\d+ kernel signatures compiled in \d+\.\d s)",
                     lines[1]), lines
