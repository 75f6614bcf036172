"""Benchmarks of the bridge (``tunnelnav bench``): the 100 Hz setpoint stream through a real ROS graph.

``mavlink_bridge_node`` runs as its own process against a minimal MAVLink peer on 127.0.0.1 (it
sends heartbeats, acknowledges commands and timestamps every SET_ATTITUDE_TARGET datagram it
receives). This process publishes ``/control/setpoint``:

1. at 100 Hz for 1,000 setpoints: stream rate, interval p50/p99, ROS publish -> UDP datagram
   latency p50/p99 (each setpoint carries a unique thrust, so its first datagram is found), and the
   bridge process's CPU time per 1,000 setpoints sent (psutil; includes rclpy and telemetry);
2. at 5 Hz for 3 s: the stream held at 100 Hz by the bridge's own timer (interval p50/p99).

Also: the watchdog's link-loss detection time (``mavlink_link_loss``) and the vision poses
forwarded from a 100 Hz camera through the 30 Hz limit (``mavlink_vision``).

Targets (issue 5): 100 Hz with p99 interval < 12 ms on this 2-core machine, latency p99 < 5 ms.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

from tunnel_bench.results import BenchResult
from tunnel_mavlink_bridge.wire import mavlink

RATE_HZ = 100.0
COUNT = 1000
HOLD_S = 3.0
GROUP = "mavlink"
#: Thrust offsets that tell the runs apart (all below max_thrust 0.75; float32 resolves 1e-4 steps).
MEASURED_BASE = 0.3
HELD_BASE = 0.1


class _Peer:
    """A minimal FCU: heartbeats at 10 Hz, ACKs every command, records setpoint datagrams."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=1)
        self.client: tuple[str, int] | None = None
        self.arrivals: list[tuple[float, float]] = []  # (monotonic time, thrust)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def write(self, buf: bytes) -> None:
        if self.client is not None:
            self.sock.sendto(buf, self.client)

    def start(self) -> _Peer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.1
                self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16, mavlink.MAV_STATE_ACTIVE)
            ready, _, _ = select.select([self.sock], [], [], 0.02)
            if not ready:
                continue
            data, addr = self.sock.recvfrom(65535)
            t = time.monotonic()
            self.client = addr
            for msg in self.mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "SET_ATTITUDE_TARGET":
                    self.arrivals.append((t, float(msg.thrust)))
                elif kind == "COMMAND_LONG":
                    self.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent())


def _thrust(i: int) -> float:
    return 0.2 + 1e-4 * i


def bench_setpoint_stream() -> list[BenchResult]:
    import psutil
    import rclpy
    from geometry_msgs.msg import PoseStamped

    from tunnel_common.node_support import COMMAND_QOS

    peer = _Peer().start()
    cmd = [sys.executable, "-m", "tunnel_mavlink_bridge.node", "--ros-args", "-p",
           f"fcu_url:=udpout:127.0.0.1:{peer.port}", "-p", "setpoint_timeout:=0.25", "--log-level", "warn"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("mavlink_bench", context=context)
    pub = node.create_publisher(PoseStamped, "/control/setpoint", COMMAND_QOS)
    try:
        if not _wait(lambda: pub.get_subscription_count() > 0 and peer.client is not None, 30.0):
            raise RuntimeError("mavlink bench: the bridge node did not come up: " + (proc.stderr.read()
                               if proc.poll() is not None else "no subscription"))
        time.sleep(1.0)  # link up, streams requested
        ps = psutil.Process(proc.pid)
        publish_times = _publish(node, pub, 0.0, RATE_HZ, COUNT)  # warm-up run, not measured
        time.sleep(0.5)
        first = len(peer.arrivals)
        cpu0 = sum(ps.cpu_times()[:2])
        publish_times = _publish(node, pub, MEASURED_BASE, RATE_HZ, COUNT)
        time.sleep(0.1)
        cpu1 = sum(ps.cpu_times()[:2])
        driven = peer.arrivals[first:]
        time.sleep(0.5)
        held_start = len(peer.arrivals)
        _publish(node, pub, HELD_BASE, 5.0, int(HOLD_S * 5))
        held = peer.arrivals[held_start:]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        peer.stop()
    return _results(publish_times, driven, held, cpu1 - cpu0)


def _publish(node, pub, base: float, rate: float, count: int) -> list[float]:
    from geometry_msgs.msg import PoseStamped

    times: list[float] = []
    period = 1.0 / rate
    t_next = time.monotonic()
    for i in range(count):
        t_next += period
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        msg = PoseStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.orientation.w = 1.0
        msg.pose.position.x = _thrust(i) + base
        times.append(time.monotonic())
        pub.publish(msg)
    return times


def _results(publish_times: list[float], driven: list[tuple[float, float]], held: list[tuple[float, float]],
             cpu_s: float) -> list[BenchResult]:
    rows: list[BenchResult] = []
    t = np.array([a for a, _ in driven])
    if len(t) > 2:
        iv = np.diff(t) * 1e3
        span = t[-1] - t[0]
        load = os.getloadavg()[0]
        rows.append(BenchResult(GROUP, "setpoint stream rate, ROS at 100 Hz", (len(t) - 1) / span, "Hz", "100 Hz",
                                f"{len(t)} SET_ATTITUDE_TARGET datagrams for {COUNT} ROS setpoints; load average "
                                f"{load:.1f} on {os.cpu_count()} cores"))
        rows.append(BenchResult(GROUP, "stream interval p50, ROS at 100 Hz", float(np.percentile(iv, 50)), "ms",
                                "10 ms"))
        rows.append(BenchResult(GROUP, "stream interval p99, ROS at 100 Hz", float(np.percentile(iv, 99)), "ms",
                                "< 12 ms", f"max {iv.max():.1f} ms"))
    first: dict[int, float] = {}
    for when, thrust in driven:
        i = int(round((thrust - MEASURED_BASE - _thrust(0)) / 1e-4))
        if 0 <= i < len(publish_times) and i not in first:
            first[i] = when
    lat = np.array([first[i] - publish_times[i] for i in sorted(first)]) * 1e3
    if len(lat):
        rows.append(BenchResult(GROUP, "ROS setpoint -> UDP datagram latency p50", float(np.percentile(lat, 50)),
                                "ms", "", f"{len(lat)} of {COUNT} setpoints matched"))
        rows.append(BenchResult(GROUP, "ROS setpoint -> UDP datagram latency p99", float(np.percentile(lat, 99)),
                                "ms", "< 5 ms"))
    if len(t):
        rows.append(BenchResult(GROUP, "bridge CPU per 1,000 setpoints sent", cpu_s / len(t) * 1e3 * 1e3, "ms",
                                "", "whole node process: rclpy, encoding, telemetry; 1 s = 100 % of one core"))
    th = np.array([a for a, _ in held])
    if len(th) > 2:
        iv = np.diff(th) * 1e3
        rows.append(BenchResult(GROUP, "held setpoint stream rate (ROS at 5 Hz)", (len(th) - 1) / (th[-1] - th[0]),
                                "Hz", "100 Hz", "repeats from the bridge's own timer"))
        rows.append(BenchResult(GROUP, "held stream interval p50", float(np.percentile(iv, 50)), "ms", "10 ms"))
        rows.append(BenchResult(GROUP, "held stream interval p99", float(np.percentile(iv, 99)), "ms", "< 12 ms",
                                "includes the short gaps when a new setpoint is sent at once"))
    return rows


def _wait(condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return False


def bench_link_loss(trials: int = 5) -> list[BenchResult]:
    """FCU silent -> the bridge reports the link lost: the watchdog's detection time, wall clock.

    The bridge core (in process) is linked to the minimal peer; once the link is up the peer stops
    (a killed autopilot: no message either way) and the time until the bridge's state says lost is
    taken, ``trials`` times. The rule itself (lost at the first check after ``link_timeout``) is
    tested on a simulated clock; this is what a real machine adds to it."""
    timeout = 1.0
    delays = [d for d in (_link_loss_delay(timeout) for _ in range(trials)) if d is not None]
    d = np.array(delays) * 1e3
    if not d.size:
        return []
    return [BenchResult(GROUP, "FCU silent -> link lost p50", float(np.percentile(d, 50)), "ms",
                        f"<= {timeout * 1e3 + 50:.0f} ms",
                        f"link_timeout {timeout:g} s + one 50 ms watchdog check, from the peer's stop (its "
                        f"last message up to 0.1 s earlier); {d.size} trials, max {d.max():.0f} ms")]


def _link_loss_delay(timeout: float) -> float | None:
    """Seconds from the peer falling silent to the bridge's state saying the link is lost."""
    from tunnel_mavlink_bridge.bridge import BridgeConfig, MavlinkBridge

    peer = _Peer().start()
    lost_at: list[float] = []
    bridge = MavlinkBridge(BridgeConfig.from_params({"fcu_url": f"udpout:127.0.0.1:{peer.port}",
                                                     "link_timeout": timeout}),
                           on_state=lambda st: None if st.link_up else lost_at.append(time.monotonic()))
    bridge.start()
    try:
        if not _wait(lambda: bridge.state.link_up, 10.0):
            raise RuntimeError("mavlink bench: no link to the minimal peer")
        time.sleep(0.5)
        stopped = time.monotonic()
        peer.stop()
        return lost_at[0] - stopped if _wait(lambda: bool(lost_at), 10.0) else None
    finally:
        bridge.close()


def bench_vision_forwarding(seconds: float = 2.0, camera_hz: float = 100.0, limit_hz: float = 30.0
                            ) -> list[BenchResult]:
    """Vision poses from a ``camera_hz`` source, stamped with the wall clock, through the bridge's rate
    limit (``vision_rate``): the rate that goes out (the rule itself is tested on given stamps)."""
    from tunnel_mavlink_bridge.vision import VisionForwarder

    fwd = VisionForwarder(rate_hz=limit_hz)
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic()) < t0 + seconds:
        fwd.encode([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], int(now * 1e6))
        k += 1
        time.sleep(max(0.0, t0 + k / camera_hz - time.monotonic()))
    span = time.monotonic() - t0
    return [BenchResult(GROUP, f"vision poses forwarded from a {camera_hz:g} Hz camera", fwd.forwarded / span, "Hz",
                        f"{limit_hz:g} Hz", f"{k} poses in {span:.1f} s, {fwd.decimated} held back")]


BENCHES = {"mavlink_setpoint_stream": bench_setpoint_stream, "mavlink_link_loss": bench_link_loss,
           "mavlink_vision": bench_vision_forwarding}
