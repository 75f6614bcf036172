"""The bridge core against the simulated PX4 over real UDP on 127.0.0.1 (no ROS).

No check here bounds a wall-clock time (a loaded machine may delay any thread): waits only say how
long to wait for something to happen (generous: >= 10x the expected time), and a stretch of flight
is the simulated FCU's own time (``fcu_sleep``). The watchdog's timing is checked on a simulated
clock (test_link_watchdog); flight checks use generous height bands; rates are the bench's
(``tunnelnav bench --only mavlink``).
"""

from __future__ import annotations

import socket
import threading
import time

from tunnel_mavlink_bridge.vision import RATE_BURST
from tunnel_mavlink_bridge.wire import mavlink

HOVER = 0.5


def url(port: int) -> str:
    return f"udpout:127.0.0.1:{port}"


def test_arm_offboard_takeoff_hold_land_disarm(make_fcu, make_bridge, altitude_hold, wait, true_height, fcu_sleep):
    fcu = make_fcu()
    bridge, rec = make_bridge(url(fcu.port))
    assert wait(lambda: bridge.state.link_up, 15.0), "no link to the simulated FCU"
    assert wait(lambda: fcu.stream_rate(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 50.0, 15.0), \
        "SET_MESSAGE_INTERVAL did not reach the FCU"
    assert bridge.state.mode == "POSCTL" and not bridge.state.armed and bridge.state.landed is True

    arm = bridge.arm()
    assert arm.ok and arm.words == "accepted"
    with altitude_hold(bridge, rec, HOVER) as pilot:
        assert wait(lambda: bridge.streamer.monitor.offboard_ready(time.monotonic())[0], 15.0)
        offboard = bridge.offboard()
        assert offboard.ok, offboard.words
        assert wait(lambda: bridge.state.offboard and bridge.state.mode == "OFFBOARD", 15.0)
        pilot.target_z = 1.0
        assert wait(lambda: abs(true_height(fcu) - 1.0) < 0.15, 40.0), f"did not climb: {true_height(fcu):.2f} m"
        fcu_sleep(fcu, 1.0)  # hold
        assert abs(true_height(fcu) - 1.0) < 0.2
        assert bridge.state.landed is False
        pose = rec.last_pose
        assert abs(pose.position[2] - true_height(fcu)) < 0.1  # NED -> ENU: the bridge reports height up
        land = bridge.land()
        assert land.ok, land.words
    assert wait(lambda: bridge.state.mode == "AUTO.LAND", 15.0)
    assert wait(lambda: bridge.state.landed is True and not bridge.state.armed, 40.0), bridge.state
    disarm = bridge.disarm()
    assert disarm.ok and disarm.words == "accepted"
    assert rec.modes()[-3:] == ["POSCTL", "OFFBOARD", "AUTO.LAND"], rec.modes()
    assert bridge.streamer.stats.sent > 100 and bridge.link.stats.link_lost == 0


def test_offboard_refused_before_the_stream(make_fcu, make_bridge, wait):
    fcu = make_fcu()
    bridge, _ = make_bridge(url(fcu.port))
    assert wait(lambda: bridge.state.link_up, 15.0)
    local = bridge.offboard()  # the bridge checks PX4's rule first and does not even ask
    assert not local.ok and local.words.startswith("denied:") and "2 Hz" in local.words
    spec = bridge.personality.offboard()
    fcu_answer = bridge.commands.send(spec.command, spec.params, spec.name)  # ask anyway: the FCU refuses
    assert fcu_answer.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert fcu_answer.words.startswith("denied: Offboard denied"), fcu_answer.words
    assert fcu.snapshot().mode == "POSCTL"


def test_stale_setpoints_stop_the_stream_and_the_fcu_lands(make_fcu, make_bridge, altitude_hold, wait, true_height):
    fcu = make_fcu()
    bridge, rec = make_bridge(url(fcu.port), setpoint_timeout=0.25)
    assert wait(lambda: bridge.state.link_up, 15.0)
    assert bridge.arm().ok
    with altitude_hold(bridge, rec, HOVER) as pilot:
        assert wait(lambda: bridge.streamer.monitor.offboard_ready(time.monotonic())[0], 15.0)
        assert bridge.offboard().ok
        pilot.target_z = 1.0
        assert wait(lambda: true_height(fcu) > 0.8, 40.0)
        pilot.paused = True  # the controller stalls: no new setpoints
        assert wait(lambda: not bridge.streamer.streaming, 10.0)
        sent = bridge.streamer.stats.sent
        time.sleep(0.3)
        assert bridge.streamer.stats.sent == sent, "stale setpoints were still streamed"
        # COM_OF_LOSS_T after the last setpoint (its timing: test_sim_fcu_commander, simulated clock)
        assert wait(lambda: fcu.snapshot().mode == "AUTO.LAND", 20.0)
        assert fcu.snapshot().failsafe
    assert wait(lambda: bridge.state.mode == "AUTO.LAND", 15.0)
    assert wait(lambda: not fcu.snapshot().armed and fcu.snapshot().landed, 40.0)


def test_heartbeat_loss_detected_and_recovery_after_fcu_restart(make_fcu, make_bridge, wait):
    fcu = make_fcu()
    port = fcu.port
    bridge, rec = make_bridge(url(port))
    assert wait(lambda: bridge.state.link_up and bridge.streams_requested == 1, 15.0)
    bridge.submit_setpoint([0, 0, 0, 1], 0.1)
    fcu.stop()
    assert wait(lambda: not bridge.state.link_up, 10.0)  # link_timeout 1 s: timing in test_link_watchdog
    assert bridge.link.stats.link_lost == 1
    assert bridge.state.key_values()["link"] == "lost" and bridge.state.level == "ERROR"
    sent = bridge.streamer.stats.sent
    for _ in range(10):
        bridge.submit_setpoint([0, 0, 0, 1], 0.1)  # fresh setpoints, but no link: nothing goes out
        time.sleep(0.01)
    assert bridge.streamer.stats.sent == sent

    restarted = make_fcu(port=port)
    assert wait(lambda: bridge.state.link_up, 20.0), "the bridge did not reconnect"
    assert wait(lambda: bridge.streams_requested >= 2, 15.0), "streams were not re-requested after the restart"
    assert restarted.stream_rate(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION) == 50.0
    assert not restarted.snapshot().armed and not bridge.state.armed  # never re-arms by itself
    n = len(rec.poses)
    assert wait(lambda: len(rec.poses) > n + 20, 20.0)


def test_twenty_percent_packet_loss_still_holds_offboard(make_fcu, make_bridge, lossy_relay, altitude_hold, wait,
                                                         true_height, fcu_sleep):
    fcu = make_fcu()
    with lossy_relay(fcu.port, loss=0.2) as relay:
        # commands: 8 tries (each try needs command and ACK through: p = 0.64); heartbeat_timeout
        # 10 s: 1 Hz heartbeats with 20 % loss would miss 5 s in a row too often for a test
        bridge, rec = make_bridge(url(relay.port), command_retries=8, heartbeat_timeout=10.0)
        assert wait(lambda: bridge.state.link_up, 20.0)
        assert bridge.arm().ok
        with altitude_hold(bridge, rec, HOVER) as pilot:
            assert wait(lambda: bridge.streamer.streaming, 15.0)
            offboard = bridge.offboard()  # the stream is young: the bridge waits until it has run 1.2 s
            assert offboard.ok, offboard.words
            pilot.target_z = 1.0
            assert wait(lambda: true_height(fcu) > 0.8, 40.0)
            modes = set()
            t_end = fcu.snapshot().time + 4.0  # 4 s of the FCU's flight
            while fcu.snapshot().time < t_end:
                modes.add(fcu.snapshot().mode)
                fcu_sleep(fcu, 0.05)
            assert modes == {"OFFBOARD"}, modes
            assert not fcu.snapshot().failsafe
            assert bridge.link.stats.link_lost == 0
        assert relay.dropped > 0.1 * (relay.dropped + relay.forwarded)


def test_takeoff_and_land_commands(make_fcu, make_bridge, wait, true_height):
    fcu = make_fcu()
    bridge, _ = make_bridge(url(fcu.port), takeoff_altitude=1.2)
    assert wait(lambda: bridge.state.link_up, 15.0)
    refused = bridge.takeoff()
    assert not refused.ok and refused.words == "denied: Takeoff denied: not armed"
    assert bridge.arm().ok
    assert wait(lambda: bridge.telemetry.home_altitude_amsl is not None, 15.0)
    takeoff = bridge.takeoff()  # param7 = home AMSL + 1.2 m
    assert takeoff.ok, takeoff.words
    assert wait(lambda: bridge.state.mode == "AUTO.LOITER", 40.0), bridge.state.mode
    assert abs(true_height(fcu) - 1.2) < 0.2
    refused = bridge.disarm()
    assert not refused.ok and "not landed" in refused.words
    assert bridge.land().ok
    assert wait(lambda: not bridge.state.armed and bridge.state.landed is True, 40.0)


def test_vision_poses_reach_the_fcu_rate_limited(make_fcu, make_bridge, wait):
    fcu = make_fcu(vision_required=True)
    bridge, _ = make_bridge(url(fcu.port), vision_rate=30.0)
    assert wait(lambda: bridge.state.link_up, 15.0)
    denied = bridge.arm()
    assert not denied.ok and denied.words == "denied: Arming denied: no position estimate (vision)"
    assert wait(lambda: bridge.state.estimator_ok is False, 15.0)
    submitted, t0 = 0, time.monotonic()
    while time.monotonic() < t0 + 1.0:  # a 100 Hz camera, each frame twice (a burst the limit must thin)
        for _ in range(2):
            assert bridge.submit_vision([0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]) is None
            submitted += 1
        time.sleep(0.01)
    span = time.monotonic() - t0
    fwd = bridge.vision
    # the limit's rule, however the loop was paced: 30 Hz of stamps, and a credit of RATE_BURST periods
    assert fwd.forwarded + fwd.decimated + fwd.stale == submitted and fwd.decimated > 0
    assert fwd.forwarded <= span * 30.0 + RATE_BURST + 1, (fwd.forwarded, span)
    assert bridge.arm().ok  # (while the poses are fresh)
    assert wait(lambda: fcu.counters.vision == fwd.forwarded, 15.0), (fcu.counters.vision, fwd.forwarded)
    assert wait(lambda: bridge.state.estimator_ok is True, 15.0)


class TcpFcu:
    """A TCP MAVLink peer (as ArduPilot SITL serves 5760): heartbeats at 10 Hz to whoever connects."""

    def __init__(self, port: int = 0):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self.server.settimeout(0.1)
        conn = None
        while not self._stop.is_set():
            if conn is None:
                try:
                    conn, _ = self.server.accept()
                except TimeoutError:
                    continue
            hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16, 3, 3)
            try:
                conn.sendall(hb.pack(self.mav))
            except OSError:
                conn.close()
                conn = None
            self._stop.wait(0.1)
        if conn is not None:
            conn.close()
        self.server.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def test_tcp_link_lost_when_the_peer_closes_and_reopened(make_bridge, wait):
    fcu = TcpFcu()
    port = fcu.port
    bridge, _ = make_bridge(f"tcp:127.0.0.1:{port}")
    try:
        assert wait(lambda: bridge.state.link_up and bridge.state.mode == "POSCTL", 15.0)
        fcu.close()
        assert wait(lambda: not bridge.state.link_up, 15.0)
        cpu = time.process_time()
        time.sleep(1.0)
        assert time.process_time() - cpu < 0.5  # no busy loop on the closed socket (CPU time: load cannot add to it)
        fcu = TcpFcu(port)
        assert wait(lambda: bridge.state.link_up, 20.0), "the TCP port was not reopened"
        assert bridge.link.stats.reopened >= 1
    finally:
        fcu.close()
