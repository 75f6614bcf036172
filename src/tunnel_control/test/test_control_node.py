"""control_node in a real rclpy graph on loopback: the node runs as its installed console script;
this process plays the bridge (pose, velocity, state, Trigger services, flying a QuadrotorModel
with the setpoints it receives), the cloud heartbeat (perception's /perception/heartbeat, or the
camera's PointCloud2 with cloud_heartbeat = clouds) and navigation (goals).

The checks are the order and the cause of what happens, and time only as the node's own clock
tells it: the stamps on its setpoints, the times of its log lines, its status counters, and the
stamps this process put on the heartbeats (the same system clock). When this process wakes up is
never measured: the timing rules are tested on a simulated clock (test_mission, test_control_core)
and the 100 Hz loop is measured by ``tunnelnav bench --only control_loop``."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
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
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from tunnel_common.node_support import (  # noqa: E402
    COMMAND_QOS,
    LATCHED_QOS,
    SENSOR_QOS,
    seconds_to_stamp,
    stamp_to_seconds,
)
from tunnel_control.quadrotor_model import QuadrotorModel, QuadrotorParams, QuadrotorState  # noqa: E402

REPO = Path(__file__).resolve().parents[3]
EXE = REPO / "install" / "tunnel_control" / "lib" / "tunnel_control" / "control_node"
#: Every setpoint kept (reliable, deep): the stamps of the first ones are what the checks read.
ALL_SETPOINTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE)
#: rcutils' default layout, set explicitly: {time} is the system clock in seconds.
LOG_FORMAT = "[{severity}] [{time}] [{name}]: {message}"
MISSION_LINE = re.compile(r"\[(\d+\.\d+)\] \[control_node\]: mission ([A-Z_]+): (.*)")


def wait_until(condition, timeout: float, period: float = 0.02) -> bool:
    """Liveness: poll ``condition`` until it holds, at most ``timeout`` s (generous)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(period)
    return condition()


def mission_log(log: Path) -> list[tuple[float, str, str]]:
    """(system time, state, reason) of every ``mission STATE: reason`` line control_node logged."""
    return [(float(m[1]), m[2], m[3]) for m in MISSION_LINE.finditer(log.read_text())]


class FakeVehicle(Node):
    """Bridge + cameras + navigation stand-in."""

    def __init__(self, hover_thrust: float = 0.5):
        super().__init__("fake_vehicle")
        self.model = QuadrotorModel(QuadrotorParams(hover_thrust=hover_thrust, ground_z=0.0),
                                    QuadrotorState.at_rest([0, 0, 0], 0.0, True))
        self.armed = self.offboard = False
        self.clouds_on = True
        self.pose_on = False  # switched on once control_node is matched both ways (start_pose)
        self.heartbeat = "perception"  # or "clouds": what stands for the clouds being alive
        self.estimator = "unknown"  # estimator_ok on /vehicle/state: true, false or unknown
        self.lock = threading.Lock()
        self.setpoints: list[tuple[float, float]] = []  # (stamp: control_node's clock, thrust), as received
        self.states: list[str] = []
        self.requests: list[tuple[str, int]] = []  # (service, setpoints received by then)
        self.heartbeats: list[float] = []  # stamps of the cloud heartbeats published (this node's clock)
        self.statuses: list[dict[str, str]] = []
        self.last_sp = None
        self._seen = 0
        self._last_physics: float | None = None
        self.pose_pub = self.create_publisher(PoseStamped, "/vehicle/pose", COMMAND_QOS)
        self.vel_pub = self.create_publisher(TwistStamped, "/vehicle/velocity", COMMAND_QOS)
        self.state_pub = self.create_publisher(DiagnosticStatus, "/vehicle/state", LATCHED_QOS)
        self.cloud_pub = self.create_publisher(PointCloud2, "/camera/front/points", SENSOR_QOS)
        self.heartbeat_pub = self.create_publisher(Header, "/perception/heartbeat", SENSOR_QOS)
        self.goal_pub = self.create_publisher(PoseStamped, "/navigation/goal", COMMAND_QOS)
        self.sp_sub = self.create_subscription(PoseStamped, "/control/setpoint", self._on_sp, ALL_SETPOINTS)
        self.create_subscription(String, "/control/mission_state", self._on_state, LATCHED_QOS)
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
            self.requests.append((name, len(self.setpoints)))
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
                      KeyValue(key="link", value="up"), KeyValue(key="landed", value=str(self.model.landed).lower()),
                      KeyValue(key="estimator_ok", value=self.estimator)]
        self.state_pub.publish(msg)

    def _on_sp(self, msg: PoseStamped) -> None:
        o = msg.pose.orientation
        with self.lock:
            self.setpoints.append((stamp_to_seconds(msg.header.stamp), msg.pose.position.x))
            self.last_sp = ((o.x, o.y, o.z, o.w), msg.pose.position.x, msg.pose.position.y)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        with self.lock:
            self.statuses.append({kv.key: kv.value for kv in msg.values})

    @property
    def status(self) -> dict[str, str]:
        with self.lock:
            return dict(self.statuses[-1]) if self.statuses else {}

    def _on_state(self, msg: String) -> None:
        with self.lock:
            self.states.append(msg.data)

    def _physics(self) -> None:
        # integrate all the time that passed, in steps of at most 10 ms (a loaded machine delays the
        # timer): the model's time stays the stamps' time, as a real vehicle's would
        now = self.now()
        elapsed = now - self._last_physics if self._last_physics is not None else 0.01
        self._last_physics = now
        with self.lock:
            sp = self.last_sp if (self.armed and self.offboard) else None
        steps = min(max(1, math.ceil(elapsed / 0.01 - 1e-9)), 1000)
        for _ in range(steps if elapsed > 0 else 0):
            if sp is not None:
                self.model.step(sp[0], sp[1], elapsed / steps, sp[2])
            else:
                self.model.step([0, 0, 0, 1], 0.45 if (self.armed and not self.model.landed) else 0.0, elapsed / steps)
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
            with self.lock:
                self.heartbeats.append(stamp_to_seconds(cloud.header.stamp))
            s = self.model.state
            goal = PoseStamped()
            goal.header.stamp = cloud.header.stamp
            goal.header.frame_id = "map"
            goal.pose.position.x = float(s.position[0] + 1.25)
            goal.pose.position.z = 1.0
            goal.pose.orientation.w = 1.0
            self.goal_pub.publish(goal)

    # --- test helpers ---
    def start_pose(self, timeout: float = 30.0) -> None:
        """Start the pose stream once both ends are matched: control_node streams setpoints from its
        first pose on, and the checks read the first one. A status received proves that the node's
        writers know this node's readers up to the status reader, created after the setpoint one
        (discovery announces and matches them in that order)."""
        assert wait_until(lambda: self.pose_pub.get_subscription_count() > 0 and self.sp_sub.get_publisher_count() > 0
                          and bool(self.status), timeout), "control_node did not match the pose and setpoint topics"
        self.pose_on = True

    def state(self) -> str | None:
        with self.lock:
            return self.states[-1] if self.states else None

    def wait_state(self, want: str, timeout: float) -> None:
        """The first ``want`` after the previous wait's state (states may pass quickly), within
        ``timeout`` s (generous: liveness, not a time bound)."""
        def seen() -> bool:
            with self.lock:
                hit = next((i for i, st in enumerate(self.states) if st == want and i >= self._seen), None)
            if hit is not None:
                self._seen = hit + 1
            return hit is not None

        assert wait_until(seen, timeout), (f"mission state {want} not reached in {timeout} s (last {self.state()}, "
                                           f"history {self.states})")

    def setpoint_count(self) -> int:
        with self.lock:
            return len(self.setpoints)


@pytest.fixture
def graph(request, tmp_path):
    """(fake vehicle, control_node process, its log file)."""
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    from tunnelnav_testing import FLIGHT_NICE, flight_priority

    rclpy.init()
    hover, extra = getattr(request, "param", (0.5, []))
    node = FakeVehicle(hover)
    if "cloud_heartbeat:=clouds" in extra:
        node.heartbeat = "clouds"
    ex = SingleThreadedExecutor()
    ex.add_node(node)

    def spin() -> None:  # the fake vehicle stands for the bridge and the FCU: it flies at the flight's priority
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), FLIGHT_NICE)
        ex.spin()

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    log = tmp_path / "control_node.log"
    out = open(log, "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([str(EXE), "--ros-args", "-p", "takeoff_altitude:=1.0", "-p", "preflight_settle:=0.5",
                             *extra],
                            env={**os.environ, "RCUTILS_CONSOLE_OUTPUT_FORMAT": LOG_FORMAT}, stdout=out,
                            stderr=subprocess.STDOUT, text=True, preexec_fn=flight_priority)
    try:
        yield node, proc, log
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        out.close()
        ex.shutdown()
        thread.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()


def stop(proc: subprocess.Popen) -> None:
    """End control_node (SIGTERM) so that its log is complete."""
    proc.terminate()
    proc.wait(timeout=10)


def last_before(stamps: list[float], t: float) -> float:
    return max(s for s in stamps if s < t)


#: Failsafe timeouts of a shared machine (tunnelnav_testing.SHARED_MACHINE's reasoning): this
#: process's fake vehicle may be descheduled for a few hundred ms, which must not read as a lost pose.
TIMEOUTS = {"pose_timeout": 0.8, "cloud_hold_timeout": 1.0, "cloud_land_timeout": 3.0}
SHARED = [a for k, v in TIMEOUTS.items() for a in ("-p", f"{k}:={v}")]


@pytest.mark.parametrize("graph", [(0.5, SHARED), (0.5, [*SHARED, "-p", "cloud_heartbeat:=clouds"])], indirect=True,
                         ids=["perception-heartbeat", "cloud-heartbeat"])
def test_mission_setpoint_stream_and_failsafes(graph):
    node, proc, log = graph
    node.start_pose()
    node.wait_state("PREFLIGHT", 30.0)
    node.wait_state("ARMING", 30.0)
    assert wait_until(lambda: {"offboard", "arm"} <= {n for n, _ in node.requests}, 30.0), node.requests
    node.wait_state("TAKEOFF", 30.0)
    node.wait_state("AUTONOMOUS", 60.0)
    n0 = node.setpoint_count()
    assert wait_until(lambda: node.setpoint_count() > n0 + 100, 30.0)  # the loop keeps streaming
    assert wait_until(lambda: node.model.state.position[0] > 0.2, 60.0)  # flying forward ...
    assert node.model.state.position[2] > 0.6  # ... at the takeoff altitude
    with node.lock:
        assert max(th for _, th in node.setpoints) <= 0.75

    node.clouds_on = False  # clouds lost > cloud_hold_timeout: hold
    node.wait_state("FAILSAFE_HOLD", 30.0)
    node.clouds_on = True
    node.wait_state("AUTONOMOUS", 30.0)
    node.clouds_on = False  # lost > cloud_land_timeout: land
    node.wait_state("FAILSAFE_HOLD", 30.0)
    node.wait_state("FAILSAFE_LAND", 30.0)
    n1 = node.setpoint_count()
    assert wait_until(lambda: node.setpoint_count() > n1, 30.0)  # the controller descent streams (pose fresh)
    node.pose_on = False  # pose lost: land through the FCU, no setpoints computed from a stale pose
    assert wait_until(lambda: any(n == "land" for n, _ in node.requests), 30.0), node.requests
    node.wait_state("LANDED", 60.0)  # the FCU landed it
    assert proc.poll() is None  # still running
    stop(proc)

    # the times, from the node's own records (its log lines, its setpoint stamps, the heartbeats' stamps)
    lines = mission_log(log)
    order = [st for _, st, _ in lines]
    assert order.index("PREFLIGHT") < order.index("ARMING") < order.index("TAKEOFF") < order.index("AUTONOMOUS")
    first_sp = node.setpoints[0][0]
    for t, st, why in lines:
        if st == "ARMING":  # offboard_lead: setpoints stream >= 1 s before offboard + arm are asked (PX4)
            assert why == "preflight checks passed" and t - first_sp >= 1.0, (t - first_sp, lines)
    assert all(c > 0 for k, c in node.requests if k in ("offboard", "arm"))  # asked with the stream running
    stamps = [t for t, _ in node.setpoints]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # one per tick, in order
    failsafes = [(t, st, why) for t, st, why in lines if st in ("FAILSAFE_HOLD", "FAILSAFE_LAND")
                 and why.startswith("no cloud heartbeat")]
    assert [st for _, st, _ in failsafes] == ["FAILSAFE_HOLD", "FAILSAFE_HOLD", "FAILSAFE_LAND"], lines
    beats = list(node.heartbeats)
    for t, st, why in failsafes:  # caused by the silence, and never before its timeout (the node's clock)
        timeout = TIMEOUTS["cloud_hold_timeout" if st == "FAILSAFE_HOLD" else "cloud_land_timeout"]
        assert why == f"no cloud heartbeat for more than {timeout:g} s", (st, why)
        assert t - last_before(beats, t) > timeout, (st, t - last_before(beats, t))
    handover = [t for t, st, why in lines if st == "FAILSAFE_LAND" and why.startswith("vehicle pose stale")]
    assert len(handover) == 1 and handover[0] > failsafes[-1][0], lines  # after the clouds' land, once
    assert stamps[-1] < handover[0]  # no setpoint after the FCU took over
    resumed = next((t, why) for t, st, why in lines if st == "AUTONOMOUS" and t > failsafes[0][0])
    assert resumed[1] == "cloud heartbeat back"
    assert any(failsafes[0][0] < b < resumed[0] for b in beats)  # a heartbeat came between hold and resume


# (failsafe timeouts relaxed: on a loaded 2-core machine this process's 100 Hz fake FCU can stall)
@pytest.mark.parametrize("graph", [(0.5, SHARED)], indirect=True)
def test_no_arming_while_the_bridge_reports_the_estimator_without_a_position(graph):
    """PX4 arms for offboard attitude without a position estimate: control_node waits in PREFLIGHT,
    says why in its status, and arms once /vehicle/state reports the estimator good."""
    node, _proc, _log = graph
    node.estimator = "false"
    node.start_pose()
    assert wait_until(lambda: "estimator" in node.status.get("preflight_waiting", ""), 30.0, 0.1), node.status
    time.sleep(2.0)  # preflight_settle 0.5 s and offboard_lead 1 s have passed: it would have armed by now
    assert node.state() == "PREFLIGHT" and not node.requests, (node.states, node.requests)
    node.estimator = "true"
    node.wait_state("ARMING", 30.0)
    assert wait_until(lambda: {"offboard", "arm"} <= {n for n, _ in node.requests}, 30.0), node.requests
    assert wait_until(lambda: node.status.get("preflight_waiting") == "none", 30.0, 0.1), node.status


@pytest.mark.parametrize("graph", [(0.65, ["-p", "pose_timeout:=1.0", "-p", "cloud_hold_timeout:=1.5",
                                           "-p", "cloud_land_timeout:=5.0"])], indirect=True)
def test_hover_thrust_estimate_in_the_status(graph):
    """An airframe that hovers at 0.65 (control_node starts from 0.5): the status reports the
    estimate converging to it, and the node logs the convergence."""
    node, proc, log = graph
    node.start_pose()
    node.wait_state("TAKEOFF", 30.0)
    assert wait_until(lambda: node.status.get("hover_thrust_converged") == "true", 60.0, 0.1), \
        (node.status, node.states)
    status = node.status
    assert abs(float(status["hover_thrust"]) - 0.65) < 0.03 and len(status["hover_thrust"].split(".")[1]) == 3
    assert float(status["hover_thrust_std"]) < 0.01
    with node.lock:
        assert max(th for _, th in node.setpoints) <= 0.75
    stop(proc)
    assert "hover thrust estimate converged: 0.6" in log.read_text()


def test_bad_parameter_exits_2_with_one_line():
    if not EXE.exists():
        pytest.skip(f"{EXE} not built: run make setup")
    proc = subprocess.run([str(EXE), "--ros-args", "-p", "max_thrust:=1.7"], capture_output=True, text=True,
                          timeout=30, env=dict(os.environ))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "max_thrust" in lines[0] and "Traceback" not in proc.stderr

