"""control_node in a real rclpy graph on loopback: the node runs as its installed console script;
this process plays the bridge (pose, velocity, state, Trigger services, flying a QuadrotorModel
with the setpoints it receives), the cloud heartbeat (perception's /perception/heartbeat, or the
camera's PointCloud2 with cloud_heartbeat = clouds) and navigation (goals)."""

from __future__ import annotations

import os
import subprocess
import threading
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.xdist_group("graph")]  # one rclpy graph at a time

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped, TwistStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from tunnel_common.node_support import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, seconds_to_stamp  # noqa: E402
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
EXE = REPO / "install" / "tunnel_control" / "lib" / "tunnel_control" / "control_node"


class FakeVehicle(Node):
    """Bridge + cameras + navigation stand-in."""

    def __init__(self, hover_thrust: float = 0.5):
        super().__init__("fake_vehicle")
        self.model = QuadrotorModel(QuadrotorParams(hover_thrust=hover_thrust, ground_z=0.0),
                                    QuadrotorState.at_rest([0, 0, 0], 0.0, True))
        self.armed = self.offboard = False
        self.clouds_on = self.pose_on = True
        self.heartbeat = "perception"  # or "clouds": what stands for the clouds being alive
        self.lock = threading.Lock()
        self.setpoints: list[tuple[float, float]] = []  # (arrival monotonic, thrust)
        self.states: list[tuple[float, str]] = []
        self.requests: list[tuple[float, str]] = []
        self.last_sp = None
        self._seen = 0
        self._last_physics: float | None = None
        self.pose_pub = self.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
        self.vel_pub = self.create_publisher(TwistStamped, "/vehicle/velocity", COMMAND_QOS)
        self.state_pub = self.create_publisher(DiagnosticStatus, "/vehicle/state", LATCHED_QOS)
        self.cloud_pub = self.create_publisher(PointCloud2, "/camera/front/points", SENSOR_QOS)
        self.heartbeat_pub = self.create_publisher(Header, "/perception/heartbeat", SENSOR_QOS)
        self.goal_pub = self.create_publisher(PoseStamped, "/navigation/goal", COMMAND_QOS)
        self.create_subscription(PoseStamped, "/control/setpoint", self._on_sp, COMMAND_QOS)
        self.create_subscription(String, "/control/mission_state", self._on_state, LATCHED_QOS)
        self.status: dict[str, str] = {}
        self.create_subscription(DiagnosticStatus, "/control_node/status", self._on_status, COMMAND_QOS)
        for name in ("arm", "offboard", "land", "disarm", "takeoff"):
            self.create_service(Trigger, f"/vehicle/{name}", lambda req, resp, n=name: self._srv(n, resp))
        self.create_timer(0.01, self._physics)
        self.create_timer(0.1, self._sensors)
        self._publish_state()

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _srv(self, name: str, resp: Trigger.Response) -> Trigger.Response:
        with self.lock:
            self.requests.append((time.monotonic(), name))
            if name == "arm":
                self.armed = True
            elif name == "offboard":
                self.offboard = True
            elif name == "land":
                self.offboard = False
            elif name == "disarm" and self.model.landed:
                self.armed = self.offboard = False
        self._publish_state()
        resp.success, resp.message = True, "accepted"
        return resp

    def _publish_state(self) -> None:
        msg = DiagnosticStatus(name="fake_bridge", level=DiagnosticStatus.OK)
        msg.values = [KeyValue(key="armed", value=str(self.armed).lower()),
                      KeyValue(key="offboard", value=str(self.offboard).lower()),
                      KeyValue(key="link", value="up"), KeyValue(key="landed", value=str(self.model.landed).lower())]
        self.state_pub.publish(msg)

    def _on_sp(self, msg: PoseStamped) -> None:
        o = msg.pose.orientation
        with self.lock:
            self.setpoints.append((time.monotonic(), msg.pose.position.x))
            self.last_sp = ((o.x, o.y, o.z, o.w), msg.pose.position.x, msg.pose.position.y)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        with self.lock:
            self.status = {kv.key: kv.value for kv in msg.values}

    def _on_state(self, msg: String) -> None:
        with self.lock:
            self.states.append((time.monotonic(), msg.data))

    def _physics(self) -> None:
        now = time.monotonic()  # integrate the time that passed (a loaded machine delays the timer)
        dt = min(max(now - self._last_physics, 0.001), 0.05) if self._last_physics is not None else 0.01
        self._last_physics = now
        with self.lock:
            sp = self.last_sp if (self.armed and self.offboard) else None
        if sp is not None:
            self.model.step(sp[0], sp[1], dt, sp[2])
        else:
            self.model.step([0, 0, 0, 1], 0.45 if (self.armed and not self.model.landed) else 0.0, dt)
        if self.pose_on:
            s = self.model.state
            pose = PoseStamped()
            pose.header.stamp = seconds_to_stamp(self.now())
            pose.header.frame_id = "map"
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, s.position)
            q = s.attitude_xyzw
            pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = \
                map(float, q)
            self.pose_pub.publish(pose)
            tw = TwistStamped()
            tw.header = pose.header
            tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = map(float, s.velocity)
            self.vel_pub.publish(tw)

    def _sensors(self) -> None:
        self._publish_state()
        if self.clouds_on:
            cloud = PointCloud2()
            cloud.header.stamp = seconds_to_stamp(self.now())
            cloud.header.frame_id = "front_optical"
            if self.heartbeat == "clouds":  # only the one the node listens to
                self.cloud_pub.publish(cloud)
            else:
                self.heartbeat_pub.publish(cloud.header)
            s = self.model.state
            goal = PoseStamped()
            goal.header.stamp = cloud.header.stamp
            goal.header.frame_id = "map"
            goal.pose.position.x = float(s.position[0] + 1.25)
            goal.pose.position.z = 1.0
            goal.pose.orientation.w = 1.0
            self.goal_pub.publish(goal)

    # --- test helpers ---
    def state(self) -> str | None:
        with self.lock:
            return self.states[-1][1] if self.states else None

    def wait_state(self, want: str, timeout: float) -> float:
        """Arrival time of the first ``want`` after the previous wait's state (states may pass quickly)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            with self.lock:
                hit = next(((t, i) for i, (t, st) in enumerate(self.states) if st == want and i >= self._seen), None)
            if hit is not None:
                self._seen = hit[1] + 1
                return hit[0]
            time.sleep(0.02)
        raise AssertionError(f"mission state {want} not reached in {timeout} s (last {self.state()}, "
                             f"history {[s for _, s in self.states]})")


@pytest.fixture
def graph(request):
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    rclpy.init()
    hover, extra = getattr(request, "param", (0.5, []))
    node = FakeVehicle(hover)
    if "cloud_heartbeat:=clouds" in extra:
        node.heartbeat = "clouds"
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    thread = threading.Thread(target=ex.spin, daemon=True)
    thread.start()
    proc = subprocess.Popen([str(EXE), "--ros-args", "-p", "takeoff_altitude:=1.0", "-p", "preflight_settle:=0.5",
                             *extra],
                            env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield node, proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        ex.shutdown()
        thread.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize("graph", [(0.5, []), (0.5, ["-p", "cloud_heartbeat:=clouds"])], indirect=True,
                         ids=["perception-heartbeat", "cloud-heartbeat"])
def test_mission_setpoint_rate_and_failsafes(graph):
    node, proc = graph
    node.wait_state("PREFLIGHT", 15.0)
    t_arming = node.wait_state("ARMING", 15.0)
    deadline = time.monotonic() + 5.0  # the requests are asynchronous: arm may be served before offboard
    while time.monotonic() < deadline:
        with node.lock:
            first_sp = node.setpoints[0][0] if node.setpoints else None
            offboard_t = next((t for t, n in node.requests if n == "offboard"), None)
        if offboard_t is not None:
            break
        time.sleep(0.02)
    assert first_sp is not None and offboard_t is not None
    assert offboard_t - first_sp >= 0.9  # PX4: setpoints stream >= 1 s before offboard is requested
    assert t_arming - first_sp >= 0.9
    node.wait_state("TAKEOFF", 5.0)
    node.wait_state("AUTONOMOUS", 20.0)
    # the 100 Hz loop: count the setpoints of a 2 s window
    with node.lock:
        n0 = len(node.setpoints)
    time.sleep(2.0)
    with node.lock:
        window = node.setpoints[n0:]
    rate = len(window) / 2.0
    assert 60 <= rate <= 140, rate
    assert max(th for _, th in node.setpoints) <= 0.75
    assert node.model.state.position[2] > 0.6 and node.model.state.position[0] > 0.2  # flying forward

    node.clouds_on = False  # clouds lost > 0.5 s: hold
    t_hold = node.wait_state("FAILSAFE_HOLD", 3.0)
    node.clouds_on = True
    node.wait_state("AUTONOMOUS", 3.0)
    node.clouds_on = False  # lost > 2 s: land
    node.wait_state("FAILSAFE_HOLD", 3.0)
    t_land = node.wait_state("FAILSAFE_LAND", 5.0)
    assert t_land - t_hold > 1.0
    with node.lock:
        n1 = len(node.setpoints)
    time.sleep(0.3)
    with node.lock:
        assert len(node.setpoints) > n1  # the controller descent keeps streaming (pose is fresh)
    node.pose_on = False  # pose lost: land through the FCU, no setpoints computed from a stale pose
    time.sleep(1.0)
    with node.lock:
        n2 = len(node.setpoints)
        land_requests = [t for t, n in node.requests if n == "land"]
    time.sleep(0.5)
    with node.lock:
        assert len(node.setpoints) == n2
    assert land_requests
    assert proc.poll() is None  # still running


# (failsafe timeouts relaxed: on a loaded 2-core machine this process's 100 Hz fake FCU can stall)
@pytest.mark.parametrize("graph", [(0.65, ["-p", "pose_timeout:=1.0", "-p", "cloud_hold_timeout:=1.5",
                                           "-p", "cloud_land_timeout:=5.0"])], indirect=True)
def test_hover_thrust_estimate_in_the_status(graph):
    """An airframe that hovers at 0.65 (control_node starts from 0.5): the status reports the
    estimate converging to it, and the node logs the convergence."""
    node, proc = graph
    node.wait_state("TAKEOFF", 20.0)
    deadline = time.monotonic() + 30.0
    status: dict[str, str] = {}
    while time.monotonic() < deadline:
        with node.lock:
            status = dict(node.status)
        if status.get("hover_thrust_converged") == "true":
            break
        time.sleep(0.1)
    assert status.get("hover_thrust_converged") == "true", (status, [s for _, s in node.states])
    assert abs(float(status["hover_thrust"]) - 0.65) < 0.03 and len(status["hover_thrust"].split(".")[1]) == 3
    assert float(status["hover_thrust_std"]) < 0.01
    with node.lock:
        assert max(th for _, th in node.setpoints) <= 0.75
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    assert "hover thrust estimate converged: 0.6" in out


def test_bad_parameter_exits_2_with_one_line():
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    proc = subprocess.run([str(EXE), "--ros-args", "-p", "max_thrust:=1.7"], capture_output=True, text=True,
                          timeout=30, env=dict(os.environ))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "max_thrust" in lines[0] and "Traceback" not in proc.stderr

