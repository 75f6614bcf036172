"""The closed loop on the real mine map (Jinchuan drift, ../shared/data) past the curtain at
32 m: a curtain hangs from the roof down to 2.7 m above the floor, with a pile in an alcove
beside it, and no straight path reaches the sections beyond it. One forward D435 must get under
it on the free-space path (tunnel_perception.free_space), keeping d_safe."""

from __future__ import annotations

import numpy as np

from tunnel_sim.run import SimRequest, run_sim

BEFORE_THE_CURTAIN = [27.6, -4.52, -1.04]  # on the main drift's flight line, 5 m before it (without the
# free-space path a flight from here ends at x = 32.7 m)
HEADING = [0.983, -0.184, 0.0]


def test_one_camera_flies_under_the_curtain_at_32_m(mine_map, repo, tmp_path):
    req = SimRequest(world=str(mine_map), model="quadrotor", start=BEFORE_THE_CURTAIN, heading=HEADING,
                     duration=35.0, out=tmp_path, plots=False)
    s = run_sim(req, config_dirs=(repo / "config" / "worlds",), log=lambda _: None)
    assert not s["collided"]
    assert s["min_true_distance_airborne_m"] >= s["d_safe_m"]
    assert s["perception"]["free_space_fraction"] > 0.0
    final = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1, usecols=(1,))[-1]
    assert final > 36.0, f"stopped at x = {final:.1f} m, before the curtain's far side"
