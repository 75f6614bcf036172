"""MAVLink command protocol: COMMAND_LONG, wait for COMMAND_ACK, retry, answer in words.

The command micro-service: a command is re-sent with ``confirmation`` incremented when no ACK
arrives within ``timeout``, up to ``retries`` tries in all; MAV_RESULT_IN_PROGRESS extends the
wait without re-sending. Commands with the same id are serialised (an ACK names only the command
id); different commands may be in flight together. PX4 explains a refusal in a STATUSTEXT sent
just before the ACK; the last warning-or-worse text seen while waiting becomes the reason, e.g.
``denied: Arming denied: not in a mode that accepts arming``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from tunnel_mavlink_bridge.wire import mavlink, text_field

IN_PROGRESS_TIMEOUT_S = 10.0

_RESULT_WORDS = {
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: ("denied", "temporarily rejected"),
    mavlink.MAV_RESULT_DENIED: ("denied", "denied by the flight controller"),
    mavlink.MAV_RESULT_UNSUPPORTED: ("denied", "unsupported command"),
    mavlink.MAV_RESULT_FAILED: ("failed", "the flight controller could not execute it"),
    6: ("cancelled", "cancelled by the flight controller"),  # MAV_RESULT_CANCELLED (newer common.xml)
    mavlink.MAV_RESULT_COMMAND_LONG_ONLY: ("denied", "only accepted as COMMAND_LONG"),
    mavlink.MAV_RESULT_COMMAND_INT_ONLY: ("denied", "only accepted as COMMAND_INT"),
}


@dataclass(frozen=True)
class CommandOutcome:
    """What became of a command: ``ok`` only for MAV_RESULT_ACCEPTED; ``words`` is the service answer."""

    ok: bool
    words: str
    result: int | None = None  # MAV_RESULT, None without an ACK
    tries: int = 0


def result_words(result: int, reason: str = "") -> str:
    """A MAV_RESULT (and the FCU's STATUSTEXT reason, if any) in words."""
    if result == mavlink.MAV_RESULT_ACCEPTED:
        return "accepted"
    verb, default = _RESULT_WORDS.get(result, ("failed", f"result code {result}"))
    return f"{verb}: {reason or default}"


@dataclass
class _Pending:
    event: threading.Event = field(default_factory=threading.Event)
    result: int | None = None
    reason: str = ""


class CommandClient:
    """Sends COMMAND_LONG through ``send`` and matches COMMAND_ACKs fed to :meth:`handle`."""

    def __init__(self, send: Callable[[Any], bool], target: Callable[[], tuple[int, int]],
                 own_ids: tuple[int, int], link_up: Callable[[], bool], timeout: float = 0.5, retries: int = 3,
                 clock: Callable[[], float] = time.monotonic):
        self._send = send
        self._target = target
        self._own = own_ids
        self._link_up = link_up
        self.timeout = timeout
        self.retries = retries
        self._clock = clock
        self._pending: dict[int, _Pending] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._guard = threading.Lock()
        self.unmatched_acks = 0

    def handle(self, msg: Any) -> None:
        """Feed every message from the FCU; COMMAND_ACK and STATUSTEXT are used."""
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            tgt = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
            if tgt[0] not in (0, self._own[0]) or tgt[1] not in (0, self._own[1]):
                return  # an answer to somebody else's command (a GCS on the same link)
            with self._guard:
                pending = self._pending.get(msg.command)
            if pending is None:
                self.unmatched_acks += 1
                return
            pending.result = int(msg.result)
            pending.event.set()
        elif kind == "STATUSTEXT" and msg.severity <= mavlink.MAV_SEVERITY_WARNING:
            text = text_field(msg.text)
            with self._guard:
                for pending in self._pending.values():
                    pending.reason = text

    def send(self, command: int, params: Sequence[float] = (), name: str = "") -> CommandOutcome:
        """Send ``command`` with up to 7 params (missing ones 0) and wait for the final ACK."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        with self._guard:
            lock = self._locks.setdefault(command, threading.Lock())
        with lock:
            if not self._link_up():
                return CommandOutcome(False, "failed: no link to the flight controller")
            pending = _Pending()
            with self._guard:
                self._pending[command] = pending
            try:
                return self._exchange(command, p, pending)
            finally:
                with self._guard:
                    self._pending.pop(command, None)

    def _exchange(self, command: int, p: list[float], pending: _Pending) -> CommandOutcome:
        tries = 0
        while tries < self.retries:
            ts, tc = self._target()
            msg = mavlink.MAVLink_command_long_message(ts, tc, command, tries, *p)
            tries += 1
            if not self._send(msg):
                return CommandOutcome(False, "failed: the link to the flight controller is closed", None, tries)
            if not pending.event.wait(self.timeout):
                continue
            deadline = self._clock() + IN_PROGRESS_TIMEOUT_S
            while True:
                pending.event.clear()  # before reading the result: an ACK landing in between sets it again
                if pending.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    break
                remaining = deadline - self._clock()
                if remaining <= 0 or not pending.event.wait(remaining):
                    return CommandOutcome(False, "timeout: still in progress after "
                                          f"{IN_PROGRESS_TIMEOUT_S:g} s", mavlink.MAV_RESULT_IN_PROGRESS, tries)
            result = int(pending.result if pending.result is not None else mavlink.MAV_RESULT_FAILED)
            return CommandOutcome(result == mavlink.MAV_RESULT_ACCEPTED, result_words(result, pending.reason),
                                  result, tries)
        return CommandOutcome(False, f"timeout: no COMMAND_ACK after {tries} tries", None, tries)


class ParamClient:
    """The parameter micro-service, one parameter at a time: PARAM_REQUEST_READ / PARAM_SET, each
    answered by a PARAM_VALUE (fed to :meth:`handle`). Values are floats as on the wire (ArduPilot
    casts integer parameters to float)."""

    def __init__(self, send: Callable[[Any], bool], target: Callable[[], tuple[int, int]],
                 link_up: Callable[[], bool], timeout: float = 0.5, retries: int = 3):
        self._send = send
        self._target = target
        self._link_up = link_up
        self.timeout = timeout
        self.retries = retries
        self._lock = threading.Lock()
        self._guard = threading.Lock()
        self._waiting: tuple[str, threading.Event, list[float]] | None = None

    def handle(self, msg: Any) -> None:
        if msg.get_type() != "PARAM_VALUE":
            return
        name = text_field(msg.param_id)
        with self._guard:
            if self._waiting is not None and self._waiting[0] == name:
                self._waiting[2].append(float(msg.param_value))
                self._waiting[1].set()

    def get(self, name: str) -> float | None:
        """The FCU's value of ``name``, or None when it does not answer."""
        return self._exchange(name, lambda ts, tc: mavlink.MAVLink_param_request_read_message(
            ts, tc, name.encode(), -1), None)

    def set(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_INT32) -> float | None:
        """Set ``name``; the value the FCU echoes (None without an answer)."""
        return self._exchange(name, lambda ts, tc: mavlink.MAVLink_param_set_message(
            ts, tc, name.encode(), float(value), param_type), float(value))

    def _exchange(self, name: str, make: Callable[[int, int], Any], _expect: float | None) -> float | None:
        with self._lock:
            for _ in range(self.retries):
                if not self._link_up():
                    return None
                event, values = threading.Event(), []
                with self._guard:
                    self._waiting = (name, event, values)
                try:
                    if not self._send(make(*self._target())):
                        return None
                    if event.wait(self.timeout):
                        return values[-1]  # a PARAM_SET echo with another value: refused or clamped
                finally:
                    with self._guard:
                        self._waiting = None
            return None
