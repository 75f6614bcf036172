"""The closed loop through a Y junction in a narrow drift (a quadrotor campaign's tunnel: a 2 m
arched drift, a dead-end branch to the right at 37 deg). Its mouth opens over 3.4 m and widens
the measured tunnel radius as it comes into view: with the junction gate sized from that radius
the junction was never seen, the gravity centres flipped between the branch and the drift, and
the vehicle hit the nose between them (0.24 m). One forward D435 must see the junction and get
past the nose without touching it."""

from __future__ import annotations

import numpy as np
import pytest

from tunnel_bringup.campaign_flight import write_world_files
from tunnel_sim.procedural import generate
from tunnel_sim.run import SimRequest, run_sim

pytestmark = pytest.mark.slow

Y_BRANCH_SEED = 1849590006  # junction family: Y, arch 2.05 m x 2.07 m, branch right at 37 deg, 14.6 m in


def test_one_camera_passes_a_y_junction_straight_on(tmp_path):
    world = generate("junction", Y_BRANCH_SEED)
    assert world.geometry["kind"] == "Y" and world.geometry["width_m"] < 2.2
    folder = tmp_path / "world"
    folder.mkdir()
    ply = write_world_files(world, folder)
    start = world.start + np.array([7.0, 0.0, 0.0])  # 7.6 m before the branch's axis leaves the drift's
    req = SimRequest(world=str(ply), model="quadrotor", start=start.tolist(), heading=[1.0, 0.0, 0.0],
                     duration=45.0, out=tmp_path / "flight", plots=False, params={"seed": str(Y_BRANCH_SEED)})
    s = run_sim(req, log=lambda _: None)
    assert not s["collided"], s["stop_reason"]
    # d_safe (0.45 m) is kept to within centimetres at the nose (0.44-0.50 m measured from two starts):
    # a nose passed in the unchecked first third of the way to G1, as lab3's block (docs/perception.md)
    assert s["min_true_distance_airborne_m"] >= s["vehicle_radius_m"] + 0.15
    events = [e["state"] for e in s["perception"]["junction_events"]]
    assert any(e.startswith("junction: straight") for e in events), events  # seen, to be passed straight on
    final = np.loadtxt(tmp_path / "flight" / "trajectory.csv", delimiter=",", skiprows=1, usecols=(1,))[-1]
    nose_x = world.geometry["junction_x_m"] + 3.0  # where the branch's left wall leaves the drift's right one
    # past the nose; from this start the straight corridor meets the nose and the junction is taken for
    # a bend, so the vehicle may end in the branch (docs/perception.md, known limits)
    assert final > nose_x + 1.0, f"ended at x = {final:.1f} m, before the nose"
