"""The simulated FCU in its own process (sim_node's built-in autopilot)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tunnel_sim.fcu_process import FcuProcess
from tunnel_sim.sim_fcu import SimFcuConfig
from tunnel_sim.sim_fcu_dynamics import make_dynamics


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is gone for our purpose
        return f.read().split()[2] != "Z"


def test_the_snapshot_mirrors_the_child_and_mavlink_answers():
    from pymavlink import mavutil

    fcu = FcuProcess(SimFcuConfig.from_params({"port": 0, "remote_port": 0, "start": [1.0, 2.0, 0.0],
                                               "start_yaw": 0.5})).start()
    try:
        snap = fcu.snapshot()
        assert np.allclose(snap.position, [1.0, 2.0, 0.0], atol=1e-6)
        assert not snap.armed and snap.landed and snap.mode == "POSCTL"
        yaw = 2 * np.arctan2(snap.attitude_xyzw[2], snap.attitude_xyzw[3])
        assert abs(yaw - 0.5) < 1e-6
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{fcu.port}", source_system=1, source_component=191)
        conn.mav.heartbeat_send(18, 8, 0, 0, 4)  # speak first: it answers the newest peer
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb is not None and hb.autopilot == 12  # MAV_AUTOPILOT_PX4
        conn.close()
        t1 = fcu.snapshot().time
        deadline = time.monotonic() + 10.0  # liveness: it steps every 4 ms
        while fcu.snapshot().time <= t1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert fcu.snapshot().time > t1  # the child keeps stepping
    finally:
        fcu.stop()
    assert not fcu.alive()


@pytest.mark.parametrize("kind", ["quadrotor", "point_mass"])
def test_the_ground_follows_the_world_s_floor(kind):
    """A tunnel that descends below the take-off point: the floor the vehicle comes down on is the
    world's (sim_node looks it up under the vehicle), not the flight controller's start level."""
    model = make_dynamics(kind, 0.5, [0.0, 0.0, 1.0], 0.0, ground_z=0.0)
    model.set_ground(-0.5)
    for _ in range(300):  # no thrust: it drops onto the new floor
        model.step([0.0, 0.0, 0.0, 1.0], 0.0, 0.01)
    assert abs(model.state.position[2] + 0.5) < 1e-6 and model.state.landed


CHILD = """
import sys, time
from tunnel_sim.fcu_process import FcuProcess
from tunnel_sim.sim_fcu import SimFcuConfig
fcu = FcuProcess(SimFcuConfig.from_params({"port": 0, "remote_port": 0})).start()
print(fcu._proc.pid, flush=True)
time.sleep(60)
"""


def test_the_child_dies_with_its_parent():
    parent = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        assert _pid_alive(child)
        os.kill(parent.pid, signal.SIGKILL)  # as a crashed sim_node
        parent.wait(10)
        deadline = time.monotonic() + 10
        while _pid_alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _pid_alive(child), "the FCU process outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
