"""The MAVLink link to one flight controller: connection, reader thread, heartbeat, watchdog, reconnect.

- Opens ``fcu_url`` (:mod:`.fcu_url`) as MAVLink 2 with our own system/component ids, optionally
  signed (:mod:`.wire`).
- The target (system, component) is the first vehicle heartbeat's source (an autopilot field other
  than MAV_AUTOPILOT_INVALID), unless set; messages from other systems are counted and ignored.
- Sends HEARTBEAT at 1 Hz as an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER).
- Link watchdog: the link is *up* from the first target heartbeat while (a) some message from the
  target arrived within ``link_timeout`` (default 1 s) and (b) a heartbeat arrived within
  ``heartbeat_timeout``. PX4 sends HEARTBEAT at only 1 Hz, so a 1 s heartbeat timeout would flap on
  jitter; the telemetry streams (50 Hz) prove liveness within ``link_timeout`` instead.
- I/O errors (a USB cable pulled, a TCP peer gone) close the port; it is reopened every second.
  UDP sockets never need that. Link changes are reported through ``on_link_change(up, reason)``.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tunnel_common.errors import InputError
from tunnel_mavlink_bridge.fcu_url import FcuUrl, check_fcu_available
from tunnel_mavlink_bridge.wire import SigningGuard, enable_signing, mavlink, open_connection

MessageHandler = Callable[[Any], None]
LinkHandler = Callable[[bool, str], None]

HEARTBEAT_PERIOD_S = 1.0
REOPEN_PERIOD_S = 1.0
WATCHDOG_PERIOD_S = 0.05


@dataclass(frozen=True)
class LinkConfig:
    url: FcuUrl
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 0  # 0: from the first vehicle heartbeat
    target_component: int = 0  # 0: from the first vehicle heartbeat
    link_timeout: float = 1.0
    heartbeat_timeout: float = 5.0
    signing_key: bytes | None = None
    signing_link_id: int = 1


@dataclass
class LinkStats:
    received: int = 0
    sent: int = 0
    foreign: int = 0  # messages from systems other than the target
    bad_data: int = 0  # framing/CRC errors (signature rejections are counted by the SigningGuard)
    reopened: int = 0
    link_lost: int = 0


class FcuLink:
    """One MAVLink connection to a flight controller, with its own reader and supervisor threads."""

    def __init__(self, config: LinkConfig, on_message: MessageHandler, on_link_change: LinkHandler,
                 logger: Any = None, clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._on_message = on_message
        self._on_link_change = on_link_change
        self._log = logger or logging.getLogger("tunnel_mavlink_bridge")
        self._clock = clock
        self._conn: Any = None
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.stats = LinkStats()
        self.signing: SigningGuard | None = None
        self.target_system = config.target_system
        self.target_component = config.target_component
        self._up = False
        self._last_rx = -1e9
        self._last_heartbeat = -1e9
        self._last_reopen_try = -1e9
        self.last_heartbeat: Any = None

    # --- lifecycle ----------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port now; raises InputError when it cannot be used (port in use, no device)."""
        check_fcu_available(self.config.url)
        self._conn = self._connect()

    def _connect(self) -> Any:
        url = self.config.url
        try:
            conn = open_connection(url.pymavlink_device, url.baud, self.config.system_id, self.config.component_id)
        except OSError as exc:
            raise InputError(f"fcu_url '{url}': {exc.strerror or exc}") from None
        except ValueError as exc:
            raise InputError(f"fcu_url '{url}': {exc}") from None
        if self.config.signing_key is not None:
            guard = enable_signing(conn, self.config.signing_key, self.config.signing_link_id)
            if self.signing is not None:  # keep counting across reopened ports
                guard.unsigned_rejected = self.signing.unsigned_rejected
                guard.bad_signature = self.signing.bad_signature
            self.signing = guard
        return conn

    def start(self) -> None:
        if self._conn is None:
            self.open()
        for name, target in (("mavlink-rx", self._reader), ("mavlink-supervisor", self._supervisor)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        with self._send_lock:
            if self._conn is not None:
                with contextlib.suppress(OSError):
                    self._conn.close()
                self._conn = None

    # --- state --------------------------------------------------------------------------------

    @property
    def up(self) -> bool:
        return self._up

    @property
    def mav(self) -> Any:
        """A MAVLink encoder (``mav.<message>_encode(...)``) with our ids."""
        conn = self._conn
        if conn is None:
            raise RuntimeError("link not open")
        return conn.mav

    def encoder(self) -> Any:
        """A MAVLink instance usable for encoding even while the port is closed."""
        return mavlink.MAVLink(None, srcSystem=self.config.system_id, srcComponent=self.config.component_id)

    def seconds_since_message(self) -> float:
        return self._clock() - self._last_rx

    # --- sending ------------------------------------------------------------------------------

    def send(self, msg: Any) -> bool:
        """Send one message (thread-safe). False when the port is closed or the write failed."""
        with self._send_lock:
            conn = self._conn
            if conn is None:
                return False
            try:
                conn.mav.send(msg)
            except OSError as exc:
                self._log.warning(f"MAVLink write failed: {exc}")
                return False
            self.stats.sent += 1
            return True

    def _send_heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    # --- reading ------------------------------------------------------------------------------

    def _reader(self) -> None:
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                self._stop.wait(0.05)
                continue
            try:
                fd = conn.fd
                if fd is not None:
                    ready, _, _ = select.select([fd], [], [], 0.05)
                    if not ready:
                        continue
                data = conn.recv(4096)
                if not data:
                    if self.config.url.kind == "tcp":  # readable but empty: the peer closed the connection
                        raise ConnectionError("connection closed by the flight controller")
                    if fd is None:
                        self._stop.wait(0.002)
                    continue
                msgs = conn.mav.parse_buffer(data) or []
            except (OSError, ValueError) as exc:
                self._port_failed(exc)
                continue
            except Exception as exc:  # a pymavlink parser bug must not kill the link
                self.stats.bad_data += 1
                self._log.warning(f"MAVLink parse error dropped: {exc}")
                continue
            for msg in msgs:
                self._dispatch(msg)

    def _dispatch(self, msg: Any) -> None:
        if msg.get_type() == "BAD_DATA":
            self.stats.bad_data += 1
            return
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        is_hb = msg.get_type() == "HEARTBEAT"
        if self.target_system == 0 or self.target_component == 0:
            if not (is_hb and self._is_vehicle(msg) and self._matches_config(src_sys, src_comp)):
                self.stats.foreign += 1
                return
            self.target_system, self.target_component = src_sys, src_comp
            self._log.info(f"MAVLink: flight controller is system {src_sys} component {src_comp}")
        if src_sys != self.target_system:
            self.stats.foreign += 1
            return
        if src_comp == self.target_component:
            now = self._clock()
            self._last_rx = now
            if is_hb:
                self._last_heartbeat = now
                self.last_heartbeat = msg
                if not self._up:
                    self._set_up(True, f"heartbeat from system {src_sys}")
        elif is_hb:
            return  # another component of the vehicle (camera, gimbal, a second companion)
        self.stats.received += 1
        try:
            self._on_message(msg)
        except Exception as exc:  # a malformed message must never kill the reader
            self._log.warning(f"MAVLink {msg.get_type()} dropped: {exc}")

    @staticmethod
    def _is_vehicle(msg: Any) -> bool:
        return msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type not in (
            mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
            mavlink.MAV_TYPE_CAMERA if hasattr(mavlink, "MAV_TYPE_CAMERA") else -1)

    def _matches_config(self, src_sys: int, src_comp: int) -> bool:
        c = self.config
        return (c.target_system in (0, src_sys)) and (c.target_component in (0, src_comp))

    # --- supervision --------------------------------------------------------------------------

    def _supervisor(self) -> None:
        next_hb = self._clock()
        while not self._stop.is_set():
            now = self._clock()
            if now >= next_hb:
                self._send_heartbeat()
                next_hb = max(next_hb + HEARTBEAT_PERIOD_S, now + 0.5 * HEARTBEAT_PERIOD_S)
            self.watch(now)
            if self._conn is None and now - self._last_reopen_try >= REOPEN_PERIOD_S:
                self._last_reopen_try = now
                self._reopen()
            self._stop.wait(WATCHDOG_PERIOD_S)

    def watch(self, now: float) -> None:
        """One watchdog check at ``now`` (the link clock): the link goes down when the FCU has been
        quiet for more than ``link_timeout`` (or without a HEARTBEAT for ``heartbeat_timeout``).
        The supervisor thread calls it every WATCHDOG_PERIOD_S; the reason names the quiet time."""
        if not self._up:
            return
        quiet = now - self._last_rx
        hb_quiet = now - self._last_heartbeat
        if quiet > self.config.link_timeout:
            self._set_up(False, f"no message from the FCU for {quiet:.2f} s")
        elif hb_quiet > self.config.heartbeat_timeout:
            self._set_up(False, f"no HEARTBEAT from the FCU for {hb_quiet:.2f} s")

    def _set_up(self, up: bool, reason: str) -> None:
        with self._state_lock:
            if self._up == up:
                return
            self._up = up
            if not up:
                self.stats.link_lost += 1
                if self.config.target_system == 0:  # rediscover: the FCU may come back with other ids
                    self.target_system = 0
                if self.config.target_component == 0:
                    self.target_component = 0
        try:
            self._on_link_change(up, reason)
        except Exception as exc:
            self._log.error(f"link change handler failed: {exc}")

    def _port_failed(self, exc: BaseException) -> None:
        self._log.warning(f"MAVLink port {self.config.url} failed ({exc}); reopening every {REOPEN_PERIOD_S:g} s")
        with self._send_lock:
            conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.close()
        self._last_reopen_try = self._clock()
        self._set_up(False, f"port failed: {exc}")

    def _reopen(self) -> None:
        try:
            check_fcu_available(self.config.url)
            conn = self._connect()
        except InputError:
            return
        with self._send_lock:
            self._conn = conn
        self.stats.reopened += 1
        self._log.info(f"MAVLink port {self.config.url} reopened")
