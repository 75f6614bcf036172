"""A simulated flight controller that speaks MAVLink 2 like PX4 or ArduCopter, on a UDP port of 127.0.0.1.

It is what ``make demo`` and the bridge tests fly against: the same bridge that talks to a
Pixhawk over USB (paper Section 6) talks to this over UDP. Inside, the vehicle is a dynamics model
in map ENU / base_link FLU (:mod:`.sim_fcu_dynamics`: the quadrotor of eq. (11)-(14) from
tunnel_control when installed); outside, everything is NED/FRD, converted with
:mod:`tunnel_mavlink_bridge.frames`, as PX4 would send it. The commander logic (modes, arming,
offboard rules, failsafes) is :mod:`.sim_fcu_commander`, on
:mod:`.sim_fcu_commander_base`.

Network behaviour (PX4's UDP MAVLink instance): bound to ``host:port``; until some peer speaks it
sends to ``host:remote_port`` (PX4 SITL: port 14580, remote 14540, where MAVSDK/MAVROS listen),
afterwards to the newest peer that sent a valid message. It answers HEARTBEAT-less peers too.

Messages: HEARTBEAT (PX4 custom modes, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4), ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, ODOMETRY (velocity in BODY_FRD, as PX4 sends it), SYS_STATUS (battery),
EXTENDED_SYS_STATE (landed state), ESTIMATOR_STATUS, HOME_POSITION, STATUSTEXT, COMMAND_ACK and
TIMESYNC answers; streams are set with MAV_CMD_SET_MESSAGE_INTERVAL (and one-shot
MAV_CMD_REQUEST_MESSAGE). Input: SET_ATTITUDE_TARGET, COMMAND_LONG, ODOMETRY /
VISION_POSITION_ESTIMATE (the vision pose), TIMESYNC, HEARTBEAT. With a signing key it signs
everything and drops unsigned or badly signed input (counted).

Personality (``autopilot``): ``px4`` (default) as above, or ``ardupilot``: HEARTBEAT with
MAV_AUTOPILOT_ARDUPILOTMEGA and ArduCopter mode numbers, EKF_STATUS_REPORT instead of
ESTIMATOR_STATUS, GPS_GLOBAL_ORIGIN in answer to SET_GPS_GLOBAL_ORIGIN (and on request), PARAM_VALUE
for GUID_OPTIONS and GUID_TIMEOUT (PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST), SET_MODE,
and the commander of :class:`.sim_fcu_commander.ArduPilotCommander` (GUIDED_NOGPS, GUIDED take-off,
LAND, no arming without an EKF origin, GUID_TIMEOUT).

Knobs that make tests honest: ``hover_thrust`` (0.05-0.95), ``attitude_lag`` (inner attitude loop
time constant), ``position_noise`` / ``velocity_noise`` / ``attitude_noise`` (standard deviations
added to every reported pose message, fresh per message, seeded by ``noise_seed``) and
``telemetry_latency`` (the reported state is the true state that long ago). ``snapshot()`` is always
the true, current state; the commander flies on the true state too.

Run it with ``sim_fcu`` (``ros2 run tunnel_sim sim_fcu``) or in-process with :class:`SimFcu`
(``start()``/``stop()``, ``snapshot()`` for the true state).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import math
import select
import signal
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_multiply, quat_to_matrix
from tunnel_common.params import Param, ParamSet, parse_assignments, require
from tunnel_mavlink_bridge.frames import (
    attitude_enu_flu_to_ned_frd,
    enu_to_ned,
    flu_to_frd,
    mavlink_attitude_to_ros,
    xyzw_to_wxyz,
)
from tunnel_mavlink_bridge.wire import SigningGuard, configure_signing, load_signing_key, mavlink, text_field
from tunnel_sim.sim_fcu_commander import COMMANDERS, CommanderConfig, OffboardSetpoint, geodetic, make_commander
from tunnel_sim.sim_fcu_dynamics import DYNAMICS, BodyState, make_dynamics

M = mavlink
#: Stream rates (Hz) at boot, before anybody asks: modest, as PX4's default link profile.
DEFAULT_STREAMS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0, M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0, M.MAVLINK_MSG_ID_HOME_POSITION: 0.0, M.MAVLINK_MSG_ID_ODOMETRY: 0.0,
}
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_VISION_POSITION
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_SENSOR_BATTERY)
ESTIMATOR_GOOD = (M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
                  | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_VERT_ABS | M.ESTIMATOR_POS_VERT_AGL)
ESTIMATOR_NO_POSITION = M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_VERT_ABS
MAX_CATCH_UP_STEPS = 5
AUTOPILOTS = tuple(COMMANDERS)
#: messages that carry the pose: telemetry noise is added to these
POSE_MESSAGES = {M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ODOMETRY}

SIM_FCU_PARAMS = ParamSet(
    "simulated FCU",
    (
        Param("host", "127.0.0.1", "address to bind (keep it on loopback)"),
        Param("port", 14580, "UDP port to bind (0 = any free port)", at_least=0, at_most=65535),
        Param("remote_port", 14540, "UDP port to send to until a peer speaks (0 = wait for a peer)", at_least=0,
              at_most=65535),
        Param("system_id", 1, "MAVLink system id", at_least=1, at_most=255),
        Param("component_id", 1, "MAVLink component id (1 = autopilot)", at_least=1, at_most=255),
        Param("physics_rate", 250.0, "dynamics integration rate", "Hz", at_least=50.0, at_most=2000.0),
        Param("dynamics", "auto", "vehicle model: tunnel_control's quadrotor, a point mass, or auto", choices=DYNAMICS),
        Param("autopilot", "px4", "personality: PX4 or ArduPilot (ArduCopter)", choices=AUTOPILOTS),
        Param("hover_thrust", 0.5, "normalised thrust that hovers (PX4 MPC_THR_HOVER, ArduPilot MOT_THST_HOVER)",
              at_least=0.05, at_most=0.95),
        Param("attitude_lag", 0.15, "time constant of the inner attitude loop (roll/pitch)", "s", at_least=0.01,
              at_most=2.0),
        Param("position_noise", 0.0, "std of the reported position (each axis)", "m", at_least=0.0, at_most=10.0),
        Param("velocity_noise", 0.0, "std of the reported velocity (each axis)", "m/s", at_least=0.0, at_most=10.0),
        Param("attitude_noise", 0.0, "std of the reported attitude (each axis)", "rad", at_least=0.0, at_most=1.0),
        Param("telemetry_latency", 0.0, "the reported state is the true state this long ago", "s", at_least=0.0,
              at_most=2.0),
        Param("noise_seed", 1, "seed of the telemetry noise", at_least=0),
        Param("guid_timeout", 3.0, "ArduPilot GUID_TIMEOUT: guided attitude targets time out after this", "s",
              at_least=0.1, at_most=5.0),
        Param("guid_options", 0, "ArduPilot GUID_OPTIONS at boot (8 = thrust is thrust; ArduPilot's default 0 = "
              "climb rate)", at_least=0),
        Param("start", [0.0, 0.0, 0.0], "start position (map ENU); the vehicle rests on the ground there", "m",
              length=3),
        Param("start_yaw", 0.0, "start heading (map ENU, from x toward y)", "rad"),
        Param("origin_amsl", 500.0, "altitude of the local origin above mean sea level", "m"),
        Param("offboard_loss_timeout", 1.0, "COM_OF_LOSS_T: offboard lost after this long without a setpoint", "s",
              greater_than=0.0, at_most=60.0),
        Param("offboard_loss_action", "land", "COM_OBL_RC_ACT: what the offboard-loss failsafe does",
              choices=("land", "hold")),
        Param("takeoff_altitude", 1.5, "MIS_TAKEOFF_ALT: default take-off height above home", "m", greater_than=0.2),
        Param("land_speed", 0.7, "MPC_LAND_SPEED", "m/s", greater_than=0.0, at_most=3.0),
        Param("climb_speed", 1.0, "MPC_TKO_SPEED", "m/s", greater_than=0.0, at_most=5.0),
        Param("disarm_land_s", 2.0, "COM_DISARM_LAND: disarm this long after landing (0 = never)", "s", at_least=0.0),
        Param("disarm_preflight_s", 10.0, "COM_DISARM_PRFLT: disarm when armed on the ground this long (0 = never)",
              "s", at_least=0.0),
        Param("vision_required", False, "the EKF has a position only while vision poses arrive (EKF2_EV_CTRL)"),
        Param("battery_minutes", 15.0, "armed time from full (16.8 V) to empty (12.8 V)", "min", greater_than=0.0),
        Param("signing_key_file", "", "MAVLink 2 signing key file ('' = unsigned)"),
    ),
    relations=(lambda p: require(p["port"] == 0 or p["port"] != p["remote_port"],
                                 "port and remote_port must differ"),),
)


@dataclass(frozen=True)
class SimFcuConfig:
    host: str = "127.0.0.1"
    port: int = 14580
    remote_port: int = 14540
    system_id: int = 1
    component_id: int = 1
    physics_rate: float = 250.0
    dynamics: str = "auto"
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw: float = 0.0
    battery_minutes: float = 15.0
    signing_key: bytes | None = None
    commander: CommanderConfig = field(default_factory=CommanderConfig)
    autopilot: str = "px4"
    attitude_lag: float = 0.15
    position_noise: float = 0.0
    velocity_noise: float = 0.0
    attitude_noise: float = 0.0
    telemetry_latency: float = 0.0
    noise_seed: int = 1

    @classmethod
    def from_params(cls, values: dict[str, Any] | None = None) -> SimFcuConfig:
        """Validate through SIM_FCU_PARAMS (raises ParameterError / InputError)."""
        p = SIM_FCU_PARAMS.validate(values or {})
        key = load_signing_key(p["signing_key_file"]) if p["signing_key_file"] else None
        cmd = CommanderConfig(hover_thrust=p["hover_thrust"], offboard_loss_timeout=p["offboard_loss_timeout"],
                              offboard_loss_action=p["offboard_loss_action"], takeoff_altitude=p["takeoff_altitude"],
                              land_speed=p["land_speed"], climb_speed=p["climb_speed"],
                              disarm_land_s=p["disarm_land_s"], disarm_preflight_s=p["disarm_preflight_s"],
                              vision_required=p["vision_required"], origin_amsl=p["origin_amsl"],
                              guid_timeout=p["guid_timeout"], guid_options=p["guid_options"])
        return cls(host=p["host"], port=p["port"], remote_port=p["remote_port"], system_id=p["system_id"],
                   component_id=p["component_id"], physics_rate=p["physics_rate"], dynamics=p["dynamics"],
                   start=tuple(p["start"]), start_yaw=p["start_yaw"], battery_minutes=p["battery_minutes"],
                   signing_key=key, commander=cmd, autopilot=p["autopilot"], attitude_lag=p["attitude_lag"],
                   position_noise=p["position_noise"], velocity_noise=p["velocity_noise"],
                   attitude_noise=p["attitude_noise"], telemetry_latency=p["telemetry_latency"],
                   noise_seed=p["noise_seed"])


@dataclass(frozen=True)
class SimFcuSnapshot:
    """The true state (map ENU / base_link FLU) and the FCU's status at one instant."""

    time: float  # seconds since boot
    position: np.ndarray
    velocity: np.ndarray
    attitude_xyzw: np.ndarray
    body_rates: np.ndarray
    landed: bool
    armed: bool
    mode: str
    failsafe: bool
    thrust: float
    battery_pct: float


@dataclass
class SimFcuCounters:
    received: int = 0
    setpoints: int = 0
    setpoints_dropped: int = 0
    vision: int = 0
    commands: int = 0
    sent: int = 0
    bad_data: int = 0


class _Peer:
    """pymavlink writes packed messages here; they go to the newest peer (or the remote port)."""

    def __init__(self, sock: socket.socket, default: tuple[str, int] | None):
        self.sock = sock
        self.address = default
        self.heard = False

    def write(self, buf: bytes) -> None:
        if self.address is None:
            return
        with contextlib.suppress(OSError):  # nobody listening (ECONNREFUSED) is normal for UDP
            self.sock.sendto(buf, self.address)


class SimFcu:
    """The simulated PX4 or ArduCopter (see the module docstring). ``start()`` binds and runs a thread;
    raises InputError when the port is taken."""

    def __init__(self, config: SimFcuConfig | None = None):
        self.config = config or SimFcuConfig()
        c = self.config
        ground = float(c.start[2])
        if c.autopilot not in AUTOPILOTS:
            raise InputError(f"autopilot '{c.autopilot}' must be one of {', '.join(AUTOPILOTS)}")
        self.dynamics = make_dynamics(c.dynamics, c.commander.hover_thrust, np.array(c.start, dtype=float),
                                      c.start_yaw, ground, c.attitude_lag)
        self.commander = make_commander(c.autopilot, c.commander)
        self._rng = np.random.default_rng(c.noise_seed)
        self._history: deque[tuple[float, BodyState]] = deque()
        self._streams_known = {**DEFAULT_STREAMS}
        if c.autopilot == "ardupilot":
            self._streams_known.pop(M.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
            self._streams_known[M.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = 1.0
            self._streams_known[M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN] = 0.0
        self.counters = SimFcuCounters()
        self.signing: SigningGuard | None = None
        self._sock: socket.socket | None = None
        self._peer: _Peer | None = None
        self._mav: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._t0 = 0.0
        self._sim_t = 0.0
        self._thrust = 0.0
        self._battery = 100.0
        self._streams: dict[int, list[float]] = {}
        self._snapshot: SimFcuSnapshot | None = None

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> SimFcu:
        c = self.config
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((c.host, c.port))
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"UDP port {c.port} on {c.host} is already in use") from None
            raise InputError(f"cannot bind {c.host}:{c.port}: {exc.strerror}") from None
        sock.setblocking(False)
        self._sock = sock
        self._peer = _Peer(sock, (c.host, c.remote_port) if c.remote_port else None)
        self._mav = mavlink.MAVLink(self._peer, srcSystem=c.system_id, srcComponent=c.component_id)
        self._mav.robust_parsing = True
        if c.signing_key is not None:
            self.signing = configure_signing(self._mav, c.signing_key, link_id=0)
        self._t0 = time.monotonic()
        now = 0.0
        for msg_id, hz in self._streams_known.items():
            self._streams[msg_id] = [1.0 / hz if hz > 0 else 0.0, now]
        self._publish_snapshot()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-fcu", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> SimFcu:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        """The bound UDP port (useful with port=0)."""
        if self._sock is None:
            raise RuntimeError("SimFcu not started")
        return int(self._sock.getsockname()[1])

    def snapshot(self) -> SimFcuSnapshot:
        """Thread-safe copy of the true state and status."""
        with self._lock:
            assert self._snapshot is not None
            return self._snapshot

    def set_ground(self, z: float) -> None:
        """The floor under the vehicle (map z) from here on: the simulator's world knows it (a tunnel
        that descends below the take-off point), the flight controller's own model only starts flat."""
        self.dynamics.set_ground(float(z))

    def stream_rate(self, msg_id: int) -> float:
        """Current rate (Hz) of a stream, 0 when off."""
        interval = self._streams.get(msg_id, [0.0])[0]
        return 1.0 / interval if interval > 0 else 0.0

    # --- main loop ----------------------------------------------------------------------------

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _run(self) -> None:
        period = 1.0 / self.config.physics_rate
        next_step = self._now()
        while not self._stop.is_set():
            wait = max(0.0, next_step - self._now())
            try:
                ready, _, _ = select.select([self._sock], [], [], wait)
            except (OSError, ValueError):
                return
            if ready:
                self._drain()
            now = self._now()
            steps = 0
            while now >= next_step and steps < MAX_CATCH_UP_STEPS:
                self._physics(next_step, period)
                next_step += period
                steps += 1
            if now - next_step > 10 * period:  # fell far behind (a loaded machine): do not spiral
                next_step = now
            self._send_streams(now)
            self._flush_texts()

    def _drain(self) -> None:
        assert self._sock is not None and self._peer is not None
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:
                self.counters.bad_data += 1
                continue
            for msg in msgs:
                if msg.get_type() == "BAD_DATA":
                    self.counters.bad_data += 1
                    continue
                self._peer.address = addr
                self._peer.heard = True
                self.counters.received += 1
                try:
                    self._handle(msg)
                except (ValueError, TypeError) as exc:
                    self.counters.bad_data += 1
                    self._text(M.MAV_SEVERITY_WARNING, f"sim_fcu: dropped {msg.get_type()}: {exc}")

    def _physics(self, t: float, dt: float) -> None:
        cmd = self.commander
        state = self.dynamics.state
        q, thrust, yaw_ff = cmd.control(t, state)
        self._thrust = thrust
        self.dynamics.step(q, thrust, dt, yaw_ff)
        self._sim_t = t + dt
        if self.config.telemetry_latency > 0:
            self._record_history()
        if cmd.armed:
            drain = 100.0 / (self.config.battery_minutes * 60.0) * (0.5 + thrust / cmd.config.hover_thrust / 2.0)
            self._battery = max(0.0, self._battery - drain * dt)
        self._publish_snapshot()

    def _record_history(self) -> None:
        s = self.dynamics.state
        copy = BodyState(np.array(s.position, dtype=float), np.array(s.velocity, dtype=float),
                         np.array(s.attitude_xyzw, dtype=float), np.array(s.body_rates, dtype=float), bool(s.landed))
        self._history.append((self._sim_t, copy))
        keep_from = self._sim_t - self.config.telemetry_latency
        while len(self._history) > 1 and self._history[1][0] <= keep_from:
            self._history.popleft()

    def reported_state(self) -> Any:
        """What the telemetry reports: the true state ``telemetry_latency`` ago (no noise yet)."""
        if self.config.telemetry_latency <= 0 or not self._history:
            return self.dynamics.state
        return self._history[0][1]

    def _noisy(self, s: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, attitude [x, y, z, w]) of ``s`` with the configured noise added."""
        c = self.config
        p = np.array(s.position, dtype=float)
        v = np.array(s.velocity, dtype=float)
        q = np.array(s.attitude_xyzw, dtype=float)
        if c.position_noise > 0:
            p = p + self._rng.normal(0.0, c.position_noise, 3)
        if c.velocity_noise > 0:
            v = v + self._rng.normal(0.0, c.velocity_noise, 3)
        if c.attitude_noise > 0:
            rot = self._rng.normal(0.0, c.attitude_noise, 3)  # small rotation about the body axes
            angle = float(np.linalg.norm(rot))
            if angle > 1e-12:
                dq = np.array([*(rot / angle * math.sin(angle / 2)), math.cos(angle / 2)])
                q = quat_multiply(q, dq)
                q = q / np.linalg.norm(q)
        return p, v, q

    def _publish_snapshot(self) -> None:
        s = self.dynamics.state
        cmd = self.commander
        snap = SimFcuSnapshot(self._sim_t, np.array(s.position, dtype=float), np.array(s.velocity, dtype=float),
                              np.array(s.attitude_xyzw, dtype=float), np.array(s.body_rates, dtype=float),
                              bool(s.landed), cmd.armed, cmd.mode_name, cmd.failsafe, self._thrust, self._battery)
        with self._lock:
            self._snapshot = snap

    # --- input --------------------------------------------------------------------------------

    def _for_us(self, msg: Any) -> bool:
        return getattr(msg, "target_system", 0) in (0, self.config.system_id)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        t = self._now()
        if kind == "SET_ATTITUDE_TARGET":
            if self._for_us(msg):
                self._on_attitude_target(t, msg)
        elif kind == "COMMAND_LONG":
            if self._for_us(msg) and msg.target_component in (0, self.config.component_id):
                self._on_command(t, msg)
        elif kind in ("ODOMETRY", "VISION_POSITION_ESTIMATE"):
            self.counters.vision += 1
            self.commander.on_vision(t)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(M.MAVLink_timesync_message(int(t * 1e9), msg.ts1))
        elif self.config.autopilot == "ardupilot" and self._for_us(msg):
            self._ardupilot_message(t, kind, msg)

    def _ardupilot_message(self, t: float, kind: str, msg: Any) -> None:
        cmd = self.commander
        if kind == "SET_GPS_GLOBAL_ORIGIN":
            if cmd.on_origin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3):
                self._flush_texts()
                self._send_message(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        elif kind == "SET_MODE" and msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            cmd.set_mode(t, int(msg.custom_mode), self.dynamics.state)
        elif kind == "PARAM_REQUEST_READ":
            self._send_param(text_field(msg.param_id))
        elif kind == "PARAM_REQUEST_LIST":
            for name in cmd.params:
                self._send_param(name)
        elif kind == "PARAM_SET":
            name = text_field(msg.param_id)
            if cmd.set_parameter(name, float(msg.param_value)) is not None:
                self._send_param(name)

    def _send_param(self, name: str) -> None:
        cmd = self.commander
        value = cmd.parameter(name)
        if value is None:
            return
        names = list(cmd.params)
        self._send(M.MAVLink_param_value_message(name.encode(), float(value), M.MAV_PARAM_TYPE_INT32 if name ==
                                                 "GUID_OPTIONS" else M.MAV_PARAM_TYPE_REAL32, len(names),
                                                 names.index(name)))

    def _on_attitude_target(self, t: float, msg: Any) -> None:
        self.counters.setpoints += 1
        mask = int(msg.type_mask)
        if mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE and self.commander.attitude_target_ok(mask):
            self.commander.on_setpoint(t, None)  # proof of life; body-rate control is not simulated
            return
        q = np.array(msg.q, dtype=float)
        if not np.all(np.isfinite(q)) or not 0.5 < np.linalg.norm(q) < 1.5 or not math.isfinite(msg.thrust):
            self.counters.setpoints_dropped += 1
            return
        if not self.commander.attitude_target_ok(mask):
            self.counters.setpoints_dropped += 1
            return
        previous = self.commander.setpoint
        thrust = previous.thrust if (mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and previous) else msg.thrust
        yaw_ff = 0.0 if mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else -float(msg.body_yaw_rate)
        if not math.isfinite(yaw_ff):
            yaw_ff = 0.0
        sp = OffboardSetpoint(mavlink_attitude_to_ros(q), min(max(float(thrust), 0.0), 1.0), yaw_ff)
        self.commander.on_setpoint(t, sp)

    def _on_command(self, t: float, msg: Any) -> None:
        self.counters.commands += 1
        params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(params[0]), params[1])
        elif msg.command == M.MAV_CMD_REQUEST_MESSAGE:  # a known message not available now (no origin) is not sent
            sent = self._send_message(int(params[0]))
            known = sent or int(params[0]) in self._streams_known
            result = M.MAV_RESULT_ACCEPTED if known else M.MAV_RESULT_UNSUPPORTED
        else:
            result = self.commander.command(t, int(msg.command), params, self.dynamics.state)
        self._flush_texts()
        self._send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent()))

    def _set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in self._streams_known or not math.isfinite(interval_us):
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us < 0:
            interval = 0.0
        elif interval_us == 0:
            hz = self._streams_known[msg_id]
            interval = 1.0 / hz if hz > 0 else 0.0
        else:
            interval = max(interval_us * 1e-6, 1.0 / self.config.physics_rate)
        self._streams[msg_id] = [interval, self._now()]
        return M.MAV_RESULT_ACCEPTED

    # --- output -------------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        try:
            self._mav.send(msg)
            self.counters.sent += 1
        except OSError:
            pass

    def _text(self, severity: int, text: str) -> None:
        self._send(M.MAVLink_statustext_message(severity, text[:50].encode("utf-8")))

    def _flush_texts(self) -> None:
        texts, self.commander.texts = self.commander.texts, []
        for severity, text in texts:
            self._text(severity, text)

    def _send_streams(self, now: float) -> None:
        for msg_id, entry in self._streams.items():
            interval, due = entry
            if interval <= 0 or now < due:
                continue
            entry[1] = due + interval if now - due < interval else now + interval
            self._send_message(msg_id)

    def _send_message(self, msg_id: int) -> bool:
        msg = self._message(msg_id)
        if msg is None:
            return False
        self._send(msg)
        return True

    def _message(self, msg_id: int) -> Any | None:
        s = self.reported_state()
        cmd = self.commander
        t = self._now()
        boot_ms = int(t * 1000)
        p_enu, v_enu, q_enu = self._noisy(s) if msg_id in POSE_MESSAGES else (s.position, s.velocity,
                                                                                s.attitude_xyzw)
        pos = enu_to_ned(p_enu)
        vel = enu_to_ned(v_enu)
        q_ned = attitude_enu_flu_to_ned_frd(q_enu)
        q = [float(x) for x in xyzw_to_wxyz(q_ned)]
        rates = [float(x) for x in flu_to_frd(s.body_rates)]
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if cmd.armed else 0)
            status = M.MAV_STATE_STANDBY if not cmd.armed else (
                M.MAV_STATE_CRITICAL if cmd.failsafe else M.MAV_STATE_ACTIVE)
            return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, cmd.autopilot_id, base, cmd.custom_mode, status,
                                               3)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message(boot_ms, *q, *rates, [0.0, 0.0, 0.0, 0.0])
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAVLink_local_position_ned_message(boot_ms, *map(float, pos), *map(float, vel))
        if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            v_body = quat_to_matrix(q_ned).T @ vel  # PX4 sends the velocity in the body frame
            unknown = [math.nan] + [0.0] * 20
            return M.MAVLink_odometry_message(int(t * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD,
                                              *map(float, pos), q, *map(float, v_body), *rates, unknown, unknown, 0,
                                              M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            volts = 12.8 + 4.0 * self._battery / 100.0
            amps = 10.0 * self._thrust / cmd.config.hover_thrust if cmd.armed else 0.3
            return M.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 250, int(volts * 1000), int(amps * 100),
                                                int(round(self._battery)), 0, 0, 0, 0, 0, 0)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, cmd.landed_state(s))
        if msg_id == M.MAVLINK_MSG_ID_ESTIMATOR_STATUS:
            flags = ESTIMATOR_GOOD if cmd.estimator_ok(t) else ESTIMATOR_NO_POSITION
            return M.MAVLink_estimator_status_message(int(t * 1e6), flags, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.05, 0.05)
        if msg_id == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT:
            flags = ESTIMATOR_GOOD if cmd.estimator_ok(t) else ESTIMATOR_NO_POSITION | M.EKF_UNINITIALIZED
            return M.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.05, 0.0, 0.0)
        if msg_id == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            origin = cmd.origin
            if origin is None:
                return None
            return M.MAVLink_gps_global_origin_message(int(round(origin[0] * 1e7)), int(round(origin[1] * 1e7)),
                                                       int(round(origin[2] * 1000)), int(t * 1e6))
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            home = cmd.home if cmd.home is not None else np.array(self.config.start, dtype=float)
            h = enu_to_ned(home)
            lat = lon = 0
            alt = cmd.config.origin_amsl + float(home[2])
            if cmd.origin is not None:
                lat_deg, lon_deg, alt = geodetic(cmd.origin, home)
                lat, lon = int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7))
            return M.MAVLink_home_position_message(lat, lon, int(round(alt * 1000)), *map(float, h),
                                                   [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(t * 1e6))
        return None


# --- command line ---------------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sim_fcu", description="A simulated PX4 or ArduCopter flight controller speaking MAVLink 2 on "
                "UDP (TunnelNav). It listens on --port and sends to --remote-port until a peer speaks.")
    p.add_argument("--port", type=int, help="UDP port to bind (default 14580; 0 = any free port)")
    p.add_argument("--remote-port", type=int, help="UDP port to send to before a peer speaks (default 14540)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, help="personality: px4 (default) or ardupilot (ArduCopter)")
    p.add_argument("--hover-thrust", type=float, help="normalised hover thrust, 0.05-0.95 (default 0.5)")
    p.add_argument("--attitude-lag", type=float, metavar="S", help="inner attitude loop time constant (default 0.15 s)")
    p.add_argument("--telemetry-noise", type=float, nargs=3, metavar=("POS", "VEL", "ATT"),
                   help="std of the reported position (m), velocity (m/s) and attitude (rad) (default 0 0 0)")
    p.add_argument("--telemetry-latency", type=float, metavar="S", help="reported state delayed by S (default 0)")
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "Z"), help="start position, map ENU (m)")
    p.add_argument("--start-yaw", type=float, help="start heading (rad, ENU)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="any parameter (repeatable)")
    p.add_argument("--list-params", action="store_true", help="list the parameters and exit")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = run until killed)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.list_params:
        for prm in SIM_FCU_PARAMS:
            print(f"{prm.name:22s} {prm.default!s:18s} {prm.description}" + (f" [{prm.unit}]" if prm.unit else ""))
        return 0
    try:
        values: dict[str, Any] = dict(parse_assignments(args.param))
        noise = args.telemetry_noise or (None, None, None)
        for name, value in (("port", args.port), ("remote_port", args.remote_port), ("hover_thrust", args.hover_thrust),
                            ("start", args.start), ("start_yaw", args.start_yaw),
                            ("signing_key_file", args.signing_key), ("autopilot", args.autopilot),
                            ("attitude_lag", args.attitude_lag), ("position_noise", noise[0]),
                            ("velocity_noise", noise[1]), ("attitude_noise", noise[2]),
                            ("telemetry_latency", args.telemetry_latency)):
            if value is not None:
                values[name] = value
        fcu = SimFcu(SimFcuConfig.from_params(values)).start()
    except InputError as exc:
        print(f"sim_fcu: {exc}", file=sys.stderr, flush=True)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    c = fcu.config
    kind = "PX4-like" if c.autopilot == "px4" else "ArduPilot-like (ArduCopter)"
    print(f"sim_fcu: {kind} flight controller, MAVLink 2 on udp {c.host}:{fcu.port}"
          + (f", sending to {c.remote_port} until a peer speaks" if c.remote_port else ""), flush=True)
    stop.wait(args.duration if args.duration > 0 else None)
    fcu.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
