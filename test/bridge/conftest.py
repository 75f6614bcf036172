"""Fixtures for the bridge tests: a simulated PX4 on a free UDP port of 127.0.0.1, bridges
connected to it, a lossy UDP relay, and a tiny altitude controller that flies through the bridge."""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import pytest

from tunnel_mavlink_bridge.bridge import MavlinkBridge
from tunnel_mavlink_bridge.params import BridgeConfig
from tunnel_sim.sim_fcu import SimFcu, SimFcuConfig
from tunnel_sim.sim_fcu_commander import CommanderConfig

FAST_FCU = CommanderConfig(takeoff_altitude=1.0, land_speed=1.0, climb_speed=1.0, disarm_land_s=1.0,
                           disarm_preflight_s=0.0)


def wait_until(condition: Callable[[], bool], timeout: float, period: float = 0.01) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` s pass (False). Liveness only: the
    timeouts are generous (>= 10x the expected time); no test reads how long it took."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(period)
    return condition()


def sim_sleep(fcu: SimFcu, seconds: float) -> None:
    """Let ``seconds`` of the simulated FCU's own time pass (its physics may lag the wall clock on
    a loaded machine: a check after a wall-clock sleep would see less of the flight)."""
    t0 = fcu.snapshot().time
    assert wait_until(lambda: fcu.snapshot().time >= t0 + seconds, 10 * seconds + 10.0), "the simulated FCU stalled"


@pytest.fixture
def make_fcu() -> Iterator[Callable[..., SimFcu]]:
    """Start simulated FCUs (port 0 = a free port, no remote port unless given; SimFcuConfig or
    CommanderConfig fields as keywords); stopped at the end."""
    started: list[SimFcu] = []

    def make(**overrides: Any) -> SimFcu:
        commander = {k: overrides.pop(k) for k in list(overrides) if k in CommanderConfig.__dataclass_fields__}
        values = {"port": 0, "remote_port": 0, "commander": replace(FAST_FCU, **commander), **overrides}
        fcu = SimFcu(SimFcuConfig(**values)).start()
        started.append(fcu)
        return fcu

    yield make
    for fcu in started:
        fcu.stop()


class Recorder:
    """Collects what the bridge reports."""

    def __init__(self) -> None:
        self.poses: list[Any] = []
        self.states: list[Any] = []
        self.lock = threading.Lock()

    def pose(self, p: Any) -> None:
        with self.lock:
            self.poses.append(p)

    def state(self, s: Any) -> None:
        with self.lock:
            self.states.append(s)

    @property
    def last_pose(self) -> Any:
        with self.lock:
            return self.poses[-1] if self.poses else None

    def modes(self) -> list[str]:
        with self.lock:
            out: list[str] = []
            for s in self.states:
                if not out or out[-1] != s.mode:
                    out.append(s.mode)
            return out


@pytest.fixture
def make_bridge() -> Iterator[Callable[..., tuple[MavlinkBridge, Recorder]]]:
    """Start bridges: ``make_bridge(fcu_url, **params)`` -> (bridge, recorder); closed at the end."""
    started: list[MavlinkBridge] = []

    def make(fcu_url: str, **params: Any) -> tuple[MavlinkBridge, Recorder]:
        rec = Recorder()
        bridge = MavlinkBridge(BridgeConfig.from_params({"fcu_url": fcu_url, **params}), on_pose=rec.pose,
                               on_state=rec.state)
        bridge.start()
        started.append(bridge)
        return bridge, rec

    yield make
    for bridge in started:
        bridge.close()


class AltitudeHold:
    """A test pilot: level attitude, thrust from a PD loop on the bridge's reported height, sent
    through ``submit_setpoint`` at ``rate`` Hz until stopped (or paused)."""

    def __init__(self, bridge: MavlinkBridge, recorder: Recorder, hover_thrust: float = 0.5, rate: float = 50.0):
        self.bridge = bridge
        self.recorder = recorder
        self.hover = hover_thrust
        self.period = 1.0 / rate
        self.target_z = 0.0
        self.paused = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> AltitudeHold:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            if self.paused:
                continue
            pose = self.recorder.last_pose
            z, vz = (pose.position[2], pose.velocity[2]) if pose is not None else (0.0, 0.0)
            thrust = self.hover * (1.0 + 0.35 * (self.target_z - z) - 0.35 * vz)
            self.bridge.submit_setpoint([0.0, 0.0, 0.0, 1.0], thrust, 0.0, time.time())


@pytest.fixture
def altitude_hold() -> type[AltitudeHold]:
    return AltitudeHold


class LossyRelay:
    """A UDP relay on 127.0.0.1 that drops ``loss`` of the datagrams in each direction (seeded),
    or sends each twice (``duplicate``, a replay): the bridge talks to the relay's port, the relay
    to the FCU's."""

    def __init__(self, fcu_port: int, loss: float, seed: int = 5, duplicate: bool = False):
        self.fcu = ("127.0.0.1", fcu_port)
        self.loss = loss
        self.duplicate = duplicate
        self.drop_ids: set[int] = set()  # MAVLink 2 message ids dropped toward the FCU (one message per datagram)
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.client: tuple[str, int] | None = None
        self.forwarded = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.05)
            if not ready:
                continue
            data, addr = self.sock.recvfrom(65535)
            if addr == self.fcu:
                dest = self.client
            else:
                self.client = addr
                dest = self.fcu
            if dest is None:
                continue
            if dest == self.fcu and len(data) > 10 and data[0] == 0xFD and \
                    int.from_bytes(data[7:10], "little") in self.drop_ids:
                self.dropped += 1
                continue
            if self.rng.random() < self.loss:
                self.dropped += 1
                continue
            self.forwarded += 1
            self.sock.sendto(data, dest)
            if self.duplicate:
                self.sock.sendto(data, dest)


@pytest.fixture
def lossy_relay() -> type[LossyRelay]:
    return LossyRelay


@pytest.fixture
def wait() -> Callable[..., bool]:
    return wait_until


@pytest.fixture
def fcu_sleep() -> Callable[[SimFcu, float], None]:
    return sim_sleep


def height(fcu: SimFcu) -> float:
    return float(fcu.snapshot().position[2])


@pytest.fixture
def true_height() -> Callable[[SimFcu], float]:
    return height

