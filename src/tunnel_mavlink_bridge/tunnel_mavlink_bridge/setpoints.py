"""The attitude + thrust setpoint stream: ``/control/setpoint`` -> SET_ATTITUDE_TARGET.

Encoding (paper Section 6: mass-normalised thrust and attitude at 100 Hz): the desired attitude of
base_link (FLU) in map (ENU) becomes PX4's FRD-in-NED quaternion (:mod:`.frames`), the thrust is
clamped to ``[0, max_thrust]``, and the yaw-rate feed-forward (FLU, about +z up) becomes PX4's body
yaw rate (FRD, about +z down: the sign flips). type_mask ignores the roll and pitch rates, and the
yaw rate too when the feed-forward is zero: PX4 then tracks the quaternion and the thrust.

Timing: every new setpoint is sent at once (the ROS -> UDP latency is one write), and the newest
is repeated so that the stream never falls below ``rate`` (default 100 Hz): a repeat is due one
period after the last send (plus a 10 % grace after a fresh setpoint when fresh ones come about as
often as the stream rate, so that a controller at the same nominal rate is not interleaved with
repeats; a slower source gets no grace, its repeats stay one period apart). Bursts are capped at
5x the rate. The stream
stops when the newest setpoint is older than ``timeout`` (by its header stamp or its arrival,
whichever is older) or the link is down: PX4's offboard-loss failsafe then takes over after
COM_OF_LOSS_T. :class:`StreamMonitor` tells whether PX4's offboard entry rule (more than a second of
setpoints above 2 Hz) is met by what was actually sent, with a 0.2 s margin for what the FCU missed.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from tunnel_mavlink_bridge.frames import ros_attitude_to_mavlink
from tunnel_mavlink_bridge.px4 import OFFBOARD_MIN_RATE_HZ, OFFBOARD_MIN_STREAM_S
from tunnel_mavlink_bridge.wire import mavlink

IGNORE_ROLL_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
IGNORE_PITCH_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
IGNORE_YAW_RATE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

GRACE_FRACTION = 0.1
BURST_FACTOR = 5.0
FUTURE_STAMP_TOLERANCE_S = 0.5
#: The bridge asks for OFFBOARD only after 1 s + this of streaming.
ENTRY_MARGIN_S = 0.2


@dataclass(frozen=True)
class AttitudeSetpoint:
    """One validated setpoint: attitude of base_link in map ([x, y, z, w], unit), thrust in
    [0, max_thrust], yaw-rate feed-forward (rad/s, FLU), ``stamp`` (ROS s, 0 = unknown) and
    ``received`` (monotonic s)."""

    q_enu_flu: np.ndarray
    thrust: float
    yaw_rate_ff: float
    stamp: float
    received: float


def make_setpoint(q_xyzw: Any, thrust: float, yaw_rate_ff: float, max_thrust: float, stamp: float = 0.0,
                  received: float | None = None) -> AttitudeSetpoint:
    """Validate and clamp; raises ValueError (with the reason) for a setpoint that must be dropped."""
    q = np.asarray(q_xyzw, dtype=float).reshape(4)
    if not np.all(np.isfinite(q)):
        raise ValueError("non-finite quaternion")
    n = float(np.linalg.norm(q))
    if not 0.5 < n < 1.5:
        raise ValueError(f"quaternion norm {n:.3g} is far from 1")
    thrust = float(thrust)
    yaw_rate_ff = float(yaw_rate_ff)
    if not math.isfinite(thrust):
        raise ValueError("non-finite thrust")
    if not math.isfinite(yaw_rate_ff):
        raise ValueError("non-finite yaw-rate feed-forward")
    return AttitudeSetpoint(q / n, min(max(thrust, 0.0), max_thrust), yaw_rate_ff, float(stamp),
                            time.monotonic() if received is None else received)


def attitude_target_fields(sp: AttitudeSetpoint, rates_all_or_none: bool = False) -> tuple[int, list[float], float,
                                                                                          float]:
    """(type_mask, q [w, x, y, z] FRD in NED, body yaw rate FRD, thrust) for SET_ATTITUDE_TARGET.
    ``rates_all_or_none`` (ArduPilot): with a yaw-rate feed-forward all three rates are sent (roll and
    pitch rate 0), never a partial set, which ArduCopter rejects."""
    mask = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE
    if sp.yaw_rate_ff == 0.0:
        mask |= IGNORE_YAW_RATE
    elif rates_all_or_none:
        mask = 0
    q = ros_attitude_to_mavlink(sp.q_enu_flu)
    return mask, [float(x) for x in q], -sp.yaw_rate_ff, sp.thrust


def encode_attitude_target(sp: AttitudeSetpoint, target: tuple[int, int], time_boot_ms: int,
                           rates_all_or_none: bool = False) -> Any:
    mask, q, yaw_rate, thrust = attitude_target_fields(sp, rates_all_or_none)
    return mavlink.MAVLink_set_attitude_target_message(time_boot_ms & 0xFFFFFFFF, target[0], target[1], mask, q,
                                                       0.0, 0.0, yaw_rate, thrust)


class StreamMonitor:
    """Send times of the stream: rate over the last second, and how long it has run without a gap
    longer than 1 / OFFBOARD_MIN_RATE_HZ (PX4's offboard entry rule needs >= 1 s of that)."""

    def __init__(self, window_s: float = 1.0):
        self._window = window_s
        self._times: deque[float] = deque()
        self._run_start = -math.inf
        self._last = -math.inf
        self._lock = threading.Lock()

    def record(self, t: float) -> None:
        with self._lock:
            if t - self._last > 1.0 / OFFBOARD_MIN_RATE_HZ:
                self._run_start = t
            self._last = t
            self._times.append(t)
            while self._times and self._times[0] < t - self._window:
                self._times.popleft()

    def rate_hz(self, now: float) -> float:
        with self._lock:
            return sum(1 for x in self._times if now - self._window < x <= now) / self._window

    def active(self, now: float) -> bool:
        """The last send was at most 1 / OFFBOARD_MIN_RATE_HZ ago."""
        with self._lock:
            return now - self._last <= 1.0 / OFFBOARD_MIN_RATE_HZ

    def running_for(self, now: float) -> float:
        """Seconds the stream has run above 2 Hz without a gap (0 when it is not running now)."""
        with self._lock:
            if now - self._last > 1.0 / OFFBOARD_MIN_RATE_HZ:
                return 0.0
            return now - self._run_start

    def offboard_ready(self, now: float,
                       min_stream_s: float = OFFBOARD_MIN_STREAM_S + ENTRY_MARGIN_S) -> tuple[bool, str]:
        """PX4's rule, checked on what we sent, with a margin (the FCU sees the stream a little
        later and may miss its first messages): (ok, why not)."""
        running = self.running_for(now)
        rate = self.rate_hz(now)
        if running < min_stream_s or rate <= OFFBOARD_MIN_RATE_HZ:
            return False, (f"setpoint stream at {rate:.0f} Hz for {running:.1f} s; PX4 needs more than "
                           f"{OFFBOARD_MIN_RATE_HZ:g} Hz for {OFFBOARD_MIN_STREAM_S:g} s before OFFBOARD")
        return True, ""


@dataclass
class StreamStats:
    sent: int = 0
    repeats: int = 0
    stale_stops: int = 0
    dropped: int = 0


class SetpointStreamer:
    """Streams the newest setpoint as SET_ATTITUDE_TARGET (see the module docstring for the timing)."""

    def __init__(self, send: Callable[[Any], bool], target: Callable[[], tuple[int, int]],
                 link_up: Callable[[], bool], rate_hz: float = 100.0, timeout_s: float = 0.25,
                 ros_now: Callable[[], float] | None = None, clock: Callable[[], float] = time.monotonic,
                 logger: Any = None, interval_log: int = 0):
        self._send = send
        self._target = target
        self._link_up = link_up
        self.period = 1.0 / rate_hz
        self.timeout = timeout_s
        self._ros_now = ros_now
        self._clock = clock
        self._log = logger
        self._cond = threading.Condition()
        self._newest: AttitudeSetpoint | None = None
        self._pending = False
        self._last_send = -math.inf
        self._last_was_repeat = False
        self._last_fresh = -math.inf  # when the last fresh (not repeated) setpoint was sent
        self._fresh_gap = math.inf  # the interval between the last two fresh setpoints sent
        self._streaming = False
        self._idle = False
        self._stop = False
        self._thread: threading.Thread | None = None
        self._t0 = clock()
        self.monitor = StreamMonitor()
        self.stats = StreamStats()
        self.rates_all_or_none = False  # set by the bridge once the autopilot is known (ArduPilot: True)
        self.intervals: deque[float] = deque(maxlen=interval_log or 1)
        self._log_intervals = interval_log > 0

    # --- input --------------------------------------------------------------------------------

    def submit(self, sp: AttitudeSetpoint) -> None:
        """A new setpoint: sent now unless a burst is being capped or the stream may not run."""
        with self._cond:
            self._newest = sp
            now = self._clock()
            if now - self._last_send >= self.period / BURST_FACTOR and self._may_send(sp, now):
                self._emit(sp, now, repeat=False)  # the stream thread's next deadline only moves later
            else:
                self._pending = True
            if self._pending or self._idle:
                self._cond.notify()

    def age(self, sp: AttitudeSetpoint, now: float) -> float:
        """Age of a setpoint: since it arrived, or since its stamp if that is older."""
        age = now - sp.received
        if sp.stamp > 0 and self._ros_now is not None:
            age = max(age, self._ros_now() - sp.stamp)
        return age

    def stamp_plausible(self, stamp: float) -> bool:
        """A stamp more than 0.5 s in the future is a clock error: such setpoints are dropped."""
        return not (stamp > 0 and self._ros_now is not None and stamp - self._ros_now() > FUTURE_STAMP_TOLERANCE_S)

    @property
    def streaming(self) -> bool:
        return self._streaming

    # --- the thread ---------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="setpoint-stream", daemon=True)
        self._thread.start()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        with self._cond:
            while not self._stop:
                now = self._clock()
                due = self._next_due()
                if now < due < math.inf:
                    self._cond.wait(due - now)
                    continue
                sp = self._newest
                if sp is not None and due < math.inf and self._may_send(sp, now):
                    self._emit(sp, now, repeat=not self._pending)
                    continue
                self._idle = True  # nothing to stream: sleep until submit() or close() notifies
                self._cond.wait()
                self._idle = False

    def _next_due(self) -> float:
        if self._newest is None:
            return math.inf
        if self._pending:
            return self._last_send + self.period / BURST_FACTOR
        if self._last_was_repeat or self._fresh_gap > 2 * self.period:
            return self._last_send + self.period
        return self._last_send + self.period * (1.0 + GRACE_FRACTION)  # a controller at about the rate

    def _may_send(self, sp: AttitudeSetpoint, now: float) -> bool:
        fresh = self.age(sp, now) <= self.timeout
        ok = fresh and self._link_up()
        if self._streaming and not ok:
            self._streaming = False
            self.stats.stale_stops += 1
            if self._log is not None:
                why = "the link is down" if fresh else f"the newest setpoint is older than {self.timeout:g} s"
                self._log.warning(f"setpoint stream stopped: {why} (the FCU's offboard-loss failsafe takes over)")
        return ok

    def _emit(self, sp: AttitudeSetpoint, now: float, repeat: bool) -> None:
        msg = encode_attitude_target(sp, self._target(), int((now - self._t0) * 1000), self.rates_all_or_none)
        if not self._send(msg):
            return
        if self._log_intervals and self._last_send > -math.inf:
            self.intervals.append(now - self._last_send)
        if repeat and self._last_was_repeat and now - self._last_send < 2 * self.period:
            self._last_send += self.period  # keep repeats on a fixed grid: no drift from wake-up delays
        else:
            self._last_send = now
        self._last_was_repeat = repeat
        if not repeat:
            self._fresh_gap, self._last_fresh = now - self._last_fresh, now
        self._pending = False
        self._streaming = True
        self.stats.sent += 1
        self.stats.repeats += int(repeat)
        self.monitor.record(now)
