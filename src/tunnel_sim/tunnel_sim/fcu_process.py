"""The simulated flight controller in its own process, as a real autopilot is its own computer.

sim_node renders depth images in Python; in one process that work holds the interpreter lock
for tens of milliseconds (hundreds on a loaded machine) and the flight controller's physics and
MAVLink streams, a thread beside it, would stall with it: telemetry gaps a real PX4 never has.
:class:`FcuProcess` runs :class:`tunnel_sim.sim_fcu.SimFcu` in a child process and mirrors its
:meth:`snapshot` into shared memory at 250 Hz (one record under one lock). The child stops by
itself when its parent disappears (a SIGKILLed sim_node takes its FCU with it, so the bridge
sees the link drop), and on SIGTERM/SIGINT.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import sys
import time
from typing import Any

import numpy as np

from tunnel_sim.sim_fcu import SimFcu, SimFcuConfig, SimFcuSnapshot

#: time, position 3, velocity 3, attitude 4, body rates 3, landed, armed, failsafe, thrust, battery (the mode
#: name travels in its own char array)
_FIELDS = 1 + 3 + 3 + 4 + 3 + 1 + 1 + 1 + 1 + 1
_MODE_LEN = 32
MIRROR_RATE_HZ = 250.0


def _child(config: SimFcuConfig, values: Any, mode: Any, seq: Any, port: Any, ready: Any, parent: int,
           ground: Any) -> None:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
    fcu = SimFcu(config).start()
    port.value = fcu.port
    ready.set()
    period = 1.0 / MIRROR_RATE_HZ
    try:
        applied = math.nan
        while os.getppid() == parent:
            floor = float(ground.value)
            if math.isfinite(floor) and floor != applied:
                fcu.set_ground(floor)
                applied = floor
            s = fcu.snapshot()
            record = [s.time, *s.position, *s.velocity, *s.attitude_xyzw, *s.body_rates, float(s.landed),
                      float(s.armed), float(s.failsafe), s.thrust, s.battery_pct]
            name = s.mode.encode()[:_MODE_LEN]
            with seq.get_lock():
                values[:] = record
                mode.raw = name.ljust(_MODE_LEN, b"\0")
                seq.value += 1
            time.sleep(period)
    finally:
        fcu.stop()


class FcuProcess:
    """:class:`SimFcu` in a child process: ``start()``, ``port``, ``snapshot()``, ``stop()``."""

    def __init__(self, config: SimFcuConfig):
        self.config = config
        ctx = mp.get_context("spawn")  # no fork of a process that runs DDS threads
        self._values = ctx.Array("d", _FIELDS, lock=False)
        self._mode = ctx.Array("c", _MODE_LEN, lock=False)
        self._seq = ctx.Value("q", 0)
        self._port = ctx.Value("i", 0)
        self._ground = ctx.Value("d", math.nan, lock=False)  # the floor under the vehicle, from the parent
        self._ready = ctx.Event()
        self._proc = ctx.Process(target=_child, name="sim_fcu", daemon=True,
                                 args=(config, self._values, self._mode, self._seq, self._port, self._ready,
                                       os.getpid(), self._ground))

    def start(self, timeout: float = 30.0) -> FcuProcess:
        self._proc.start()
        if not self._ready.wait(timeout) or not self._proc.is_alive():
            self.stop()
            raise RuntimeError("the simulated flight controller did not start (see the log above)")
        deadline = time.monotonic() + timeout
        while self._seq.value == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        return self

    @property
    def port(self) -> int:
        return int(self._port.value)

    def alive(self) -> bool:
        return self._proc.is_alive()

    def set_ground(self, z: float) -> None:
        """The floor under the vehicle (map z), for the child's ground contact (:meth:`SimFcu.set_ground`)."""
        self._ground.value = float(z)

    def snapshot(self) -> SimFcuSnapshot:
        """The child's newest true state and status (at most 1 / MIRROR_RATE_HZ old)."""
        with self._seq.get_lock():
            v = np.array(self._values[:], dtype=float)
            mode = bytes(self._mode.raw).rstrip(b"\0").decode(errors="replace")
        return SimFcuSnapshot(time=float(v[0]), position=v[1:4], velocity=v[4:7], attitude_xyzw=v[7:11],
                              body_rates=v[11:14], landed=bool(v[14]), armed=bool(v[15]), mode=mode,
                              failsafe=bool(v[16]), thrust=float(v[17]), battery_pct=float(v[18]))

    def stop(self, timeout: float = 5.0) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout)
