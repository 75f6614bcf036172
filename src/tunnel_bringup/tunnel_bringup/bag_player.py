"""``tunnelnav replay BAG --play``: a bag's messages onto the live ROS 2 graph, with their timing.

Every topic of the bag whose message type is installed gets a publisher with the QoS its
recorded publishers offered (best effort if any of them was, transient local if all were;
unknown: reliable, volatile). Messages are published as the recorded serialized bytes
(``Publisher.publish(bytes)``, no deserialisation) at ``t_wall = t0 + (t_bag - t_bag0) / rate``
(:class:`PlaySchedule`: every due time is counted from the start, so a late wake-up makes the
messages it delayed go out at once and the later ones keep their times -- no drift). Before the
first message the player waits until a subscriber of one of its topics is discovered (and 0.3 s
more for the others), at most ``discovery_s``, so that nodes already running see the first
messages. SIGINT (Ctrl-C) and SIGTERM stop it cleanly between two messages. A damaged bag is
played up to the damage, the error is named and the exit status is 2.

The last line says what was played on the player's own clock (:class:`PlayRecord`): the bag time
covered, the span of the schedule (bag time / rate), when the last message went out and how far
behind its due time the latest one was. :func:`play_messages` is the pacing loop on an injected
clock (tested on a simulated one); ``tunnelnav bench --only bringup.play`` measures the lateness.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tunnel_bringup.bag_io import BagSource, qos_is_latched, qos_is_reliable
from tunnel_bringup.bag_recorder import message_class


def publisher_qos(offered: tuple[Any, ...]) -> Any:
    """The rclpy QoS to re-publish a topic recorded with ``offered`` (rosbags Qos) profiles."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(qos_is_reliable(q) for q in offered) if offered else True
    latched = bool(offered) and all(qos_is_latched(q) for q in offered)
    depth = max([10, *(int(q.depth) for q in offered)])
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class _Stop:
    """Set by SIGINT / SIGTERM; checked between messages."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old = {s: signal.signal(s, self._on) for s in (signal.SIGINT, signal.SIGTERM)}

    def _on(self, signum: int, _frame: Any) -> None:
        self.signal = signum

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _sleep_until(deadline: float, stop: _Stop | None = None) -> bool:
    """Sleep until ``deadline`` (monotonic) in short steps; False when stopped."""
    while stop is None or stop.signal is None:
        left = deadline - time.monotonic()
        if left <= 0:
            return True
        time.sleep(min(left, 0.05))
    return False


@dataclass(frozen=True)
class PlaySchedule:
    """When each message is due: ``start + (t_bag - bag0) / rate`` on the player's clock."""

    start: float  # the player's clock at the first message
    bag0_ns: int  # bag time of the first message
    rate: float

    def due(self, t_bag_ns: int) -> float:
        return self.start + (t_bag_ns - self.bag0_ns) * 1e-9 / self.rate


@dataclass
class PlayRecord:
    """What the player did, on its own clock (seconds from the schedule's start)."""

    rate: float = 1.0
    played: int = 0
    bag_span_s: float = 0.0  # bag time from the first message played to the last
    due_span_s: float = 0.0  # when the last message was due (bag_span_s / rate)
    last_sent_s: float = 0.0  # when the last message went out
    lateness_s: list[float] = field(default_factory=list)  # per message: sent - due (>= 0)

    @property
    def max_late_s(self) -> float:
        return max(self.lateness_s, default=0.0)

    def summary(self) -> str:
        return (f"{self.played} messages played, {self.bag_span_s:.3f} s of bag time scheduled over "
                f"{self.due_span_s:.3f} s at {self.rate:g}x, the last sent at {self.last_sent_s:.3f} s "
                f"(at most {self.max_late_s * 1e3:.0f} ms behind its time)")


def play_messages(messages: Iterable[tuple[str, int, bytes]], publish: Callable[[str, bytes], None], rate: float,
                  clock: Callable[[], float] = time.monotonic,
                  sleep_until: Callable[[float], bool] = _sleep_until,
                  record: PlayRecord | None = None) -> PlayRecord:
    """Publish ``(topic, t_bag_ns, raw)`` in order, each at its :class:`PlaySchedule` time on
    ``clock``; ``sleep_until(deadline)`` returns False to stop. Returns (and fills) ``record``."""
    record = record if record is not None else PlayRecord()
    record.rate = rate
    schedule: PlaySchedule | None = None
    for topic, t, raw in messages:
        if schedule is None:
            schedule = PlaySchedule(clock(), t, rate)
        due = schedule.due(t)
        if not sleep_until(due):
            break
        sent = clock()
        publish(topic, raw)
        record.played += 1
        record.bag_span_s = (t - schedule.bag0_ns) * 1e-9
        record.due_span_s = due - schedule.start
        record.last_sent_s = sent - schedule.start
        record.lateness_s.append(sent - due)
    return record


def _await_subscribers(node: Any, pubs: list[Any], timeout: float, stop: _Stop, grace: float = 0.3) -> bool:
    """Wait until some publisher has a subscriber (then ``grace`` more for the others to match),
    at most ``timeout``; False when stopped."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and stop.signal is None:
        if any(p.get_subscription_count() > 0 for p in pubs):
            return _sleep_until(time.monotonic() + grace, stop)
        rclpy.spin_once(node, timeout_sec=0.05)
    return stop.signal is None


def play_bag(bag: str | Path, rate: float = 1.0, discovery_s: float = 3.0, progress: bool = True,
             say: Any = None, record: PlayRecord | None = None) -> int:
    """Publish ``bag`` (see the module docstring); returns the exit status. ``record`` (if given)
    is filled with what was played."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    record = record if record is not None else PlayRecord()
    source = BagSource(bag)
    stop = _Stop()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bag_player")
    try:
        pubs = {}
        for spec in source.topics.values():
            cls = message_class(spec.msgtype)
            if cls is None:
                say(f"tunnelnav replay --play: not playing {spec.name}: type {spec.msgtype} is not installed")
                continue
            pubs[spec.name] = node.create_publisher(cls, spec.name, publisher_qos(spec.qos))
        say(f"tunnelnav replay --play: {len(pubs)} topics of {bag} at {rate:g}x (Ctrl-C stops)")
        if not _await_subscribers(node, list(pubs.values()), discovery_s, stop):
            return 0
        last_report = time.monotonic()

        def publish(topic: str, raw: bytes) -> None:
            nonlocal last_report
            pubs[topic].publish(raw)
            if progress and time.monotonic() - last_report >= 5.0:
                last_report = time.monotonic()
                say(f"tunnelnav replay --play: {record.played + 1} messages, bag time {record.bag_span_s:.1f} s")

        wanted = ((spec.name, t, raw) for spec, t, raw in source.messages() if spec.name in pubs)
        play_messages(wanted, publish, rate, sleep_until=lambda deadline: _sleep_until(deadline, stop),
                      record=record)
        how = "stopped" if stop.signal is not None else "done"
        say(f"tunnelnav replay --play: {how}: {record.summary()}")
        if source.error is not None:
            say(f"tunnelnav replay --play: {bag}: {source.error}")
            return 2
        return 0
    finally:
        source.close()
        node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
