"""Setpoint encoding (type_mask, frames, clamping), PX4's offboard rule, and the streamer's policy."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy
from tunnel_mavlink_bridge.frames import ros_attitude_to_mavlink
from tunnel_mavlink_bridge.setpoints import (
    BURST_FACTOR,
    GRACE_FRACTION,
    IGNORE_ATTITUDE,
    IGNORE_PITCH_RATE,
    IGNORE_ROLL_RATE,
    IGNORE_THRUST,
    IGNORE_YAW_RATE,
    SetpointStreamer,
    StreamMonitor,
    attitude_target_fields,
    encode_attitude_target,
    make_setpoint,
)


def test_fields_type_mask_frames_and_clamp():
    q = quat_from_rpy(0.1, -0.2, math.pi / 2)
    sp = make_setpoint(q, 0.9, 0.0, max_thrust=0.75)
    mask, q_mav, yaw_rate, thrust = attitude_target_fields(sp)
    assert mask == IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE
    assert not mask & (IGNORE_THRUST | IGNORE_ATTITUDE)  # attitude and thrust are what PX4 must use
    assert np.allclose(q_mav, ros_attitude_to_mavlink(q))
    assert thrust == 0.75 and yaw_rate == 0.0
    sp = make_setpoint(q, -0.3, 0.4, max_thrust=0.75)
    mask, _, yaw_rate, thrust = attitude_target_fields(sp)
    assert mask == IGNORE_ROLL_RATE | IGNORE_PITCH_RATE  # the yaw-rate feed-forward is used
    assert yaw_rate == pytest.approx(-0.4)  # FLU +z up -> FRD +z down
    assert thrust == 0.0


def test_encoded_message_round_trips_through_mavlink():
    from tunnel_mavlink_bridge.wire import mavlink

    sp = make_setpoint([0.0, 0.0, 0.0, 1.2], 0.5, 0.0, 0.75)  # normalised
    msg = encode_attitude_target(sp, (1, 1), 1234)
    mav = mavlink.MAVLink(None, 1, 191)
    decoded = mav.decode(bytearray(msg.pack(mav)))
    assert decoded.get_type() == "SET_ATTITUDE_TARGET"
    assert (decoded.target_system, decoded.target_component, decoded.time_boot_ms) == (1, 1, 1234)
    assert np.allclose(decoded.q, ros_attitude_to_mavlink([0, 0, 0, 1]), atol=1e-6)
    assert decoded.thrust == pytest.approx(0.5)


@pytest.mark.parametrize(("q", "thrust", "ff", "why"), [
    ([0, 0, 0, math.nan], 0.5, 0.0, "non-finite quaternion"),
    ([0, 0, 0, 0], 0.5, 0.0, "far from 1"),
    ([0, 0, 0, 1], math.inf, 0.0, "non-finite thrust"),
    ([0, 0, 0, 1], 0.5, math.nan, "feed-forward"),
])
def test_malformed_setpoints_are_refused(q, thrust, ff, why):
    with pytest.raises(ValueError, match=why):
        make_setpoint(q, thrust, ff, 0.75)


def test_offboard_rule_needs_a_second_above_two_hertz():
    m = StreamMonitor()
    for i in range(9):  # 0.8 s at 10 Hz
        m.record(100.0 + 0.1 * i)
    assert not m.offboard_ready(100.8)[0]
    m.record(100.9)
    m.record(101.0)
    m.record(101.1)
    ok, _ = m.offboard_ready(101.1, min_stream_s=1.0)  # PX4's rule itself ...
    assert ok and m.rate_hz(101.1) > 2.0
    assert not m.offboard_ready(101.1)[0]  # ... but the bridge keeps a 0.2 s margin
    m.record(101.2)
    assert m.offboard_ready(101.2)[0]
    assert m.active(101.7) and m.running_for(101.7) == pytest.approx(1.7)
    assert not m.active(101.8) and m.running_for(101.8) == 0.0  # 0.6 s gap: the stream is not running now
    m.record(101.9)  # restarts the clock
    ok, why = m.offboard_ready(101.9)
    assert not ok and "2 Hz for 1 s" in why
    slow = StreamMonitor()
    for i in range(6):  # 2 Hz for 2.5 s: gaps of 0.5 s, but not "above 2 Hz" over the last second
        slow.record(10.0 + 0.5 * i)
    assert not slow.offboard_ready(12.5)[0]


class Sink:
    def __init__(self):
        self.times: list[float] = []
        self.up = True
        self.lock = threading.Lock()

    def send(self, msg) -> bool:
        with self.lock:
            self.times.append(time.monotonic())
        return True


def streamer(sink: Sink, timeout: float = 0.25) -> SetpointStreamer:
    s = SetpointStreamer(sink.send, lambda: (1, 1), lambda: sink.up, rate_hz=100.0, timeout_s=timeout)
    s.start()
    return s


def test_new_setpoints_go_out_at_once_and_bursts_are_capped():
    sink = Sink()
    clock = {"t": 100.0}
    s = SetpointStreamer(sink.send, lambda: (1, 1), lambda: True, 100.0, 0.25, clock=lambda: clock["t"])
    s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75, received=100.0))
    assert len(sink.times) == 1  # sent inside submit(), not on the next tick
    clock["t"] = 100.001
    s.submit(make_setpoint([0, 0, 0, 1], 0.6, 0.0, 0.75, received=100.001))
    assert len(sink.times) == 1  # 1 ms after the last send (< period / BURST_FACTOR): deferred ...
    assert s._next_due() == pytest.approx(100.0 + 0.01 / BURST_FACTOR)  # ... to the capped burst rate
    clock["t"] = 100.003
    s.submit(make_setpoint([0, 0, 0, 1], 0.7, 0.0, 0.75, received=100.003))
    assert len(sink.times) == 2  # 3 ms after: sent at once


def test_a_deferred_setpoint_is_sent_by_the_stream_thread():
    sink = Sink()
    s = streamer(sink, timeout=30.0)  # fresh however late the thread wakes
    try:
        s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75))
        with s._cond:  # the last send moved 0.2 s ahead: the next submit is deferred whatever the load
            s._last_send = time.monotonic() + 0.2
        s.submit(make_setpoint([0, 0, 0, 1], 0.6, 0.0, 0.75))
        assert len(sink.times) == 1
        deadline = time.monotonic() + 10.0
        while len(sink.times) < 2 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert len(sink.times) >= 2  # sent by the stream thread, not by submit()
    finally:
        s.close()


def test_repeats_keep_a_grace_only_after_a_controller_at_about_the_stream_rate():
    sink = Sink()
    clock = {"t": 100.0}
    s = SetpointStreamer(sink.send, lambda: (1, 1), lambda: True, 100.0, 0.25, clock=lambda: clock["t"])

    def fresh_at(t: float) -> None:
        clock["t"] = t
        s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75, received=t))

    fresh_at(100.0)
    assert s._next_due() == pytest.approx(100.01)  # one fresh setpoint: no rate known, no grace
    fresh_at(100.01)  # a controller at 100 Hz: its next setpoint is due before a repeat would be
    assert s._next_due() == pytest.approx(100.01 + 0.01 * (1 + GRACE_FRACTION))
    fresh_at(100.2)  # then a 5 Hz source: its repeats are one period apart from the first
    assert s._next_due() == pytest.approx(100.21)
    assert len(sink.times) == 3  # all three sent at once (no thread started)


def test_held_setpoint_is_repeated_then_stops_when_stale():
    sink = Sink()
    s = streamer(sink, timeout=0.3)
    try:
        s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75))
        deadline = time.monotonic() + 10.0  # the stream stops once the setpoint is 0.3 s old (liveness)
        while s.streaming and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not s.streaming and s.stats.stale_stops == 1
        n = len(sink.times)
        # repeats on a 10 ms grid while the setpoint is fresh (0.3 s): at most 31 however late the thread
        # wakes (fewer then; the rate itself is measured by `tunnelnav bench`)
        assert 1 <= n <= 32 and s.stats.repeats == n - 1, n
        time.sleep(0.2)
        assert len(sink.times) == n  # stopped for good
    finally:
        s.close()


def test_no_stream_while_the_link_is_down():
    sink = Sink()
    sink.up = False
    s = streamer(sink)
    try:
        for _ in range(5):
            s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75))
            time.sleep(0.02)
        assert sink.times == []
        sink.up = True
        s.submit(make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75))
        assert len(sink.times) == 1
    finally:
        s.close()


def test_stamp_age_counts():
    sink = Sink()
    clock = {"ros": 1000.0}
    s = SetpointStreamer(sink.send, lambda: (1, 1), lambda: True, 100.0, 0.25, ros_now=lambda: clock["ros"])
    old = make_setpoint([0, 0, 0, 1], 0.5, 0.0, 0.75, stamp=999.0)  # computed a second ago
    s.submit(old)
    assert sink.times == []  # stale by its stamp even though it just arrived
    assert not s.stamp_plausible(1001.0) and s.stamp_plausible(1000.2) and s.stamp_plausible(0.0)
