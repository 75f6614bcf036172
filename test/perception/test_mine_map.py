"""The robust algorithm on the real mine map (Jinchuan drift, ../shared/data): views rendered
by the simulated cameras (surfel splats of the SLAM map) from poses inside the main drift give
valid points that keep d_safe from the map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy, quat_to_matrix, unit
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.pipeline import AxisEstimator
from tunnel_perception.rig import load_rig
from tunnel_sim.depth_camera import D435, L515, DepthCamera, optical_pose
from tunnel_sim.scoring import WallSurface
from tunnel_sim.worlds import load_world

START = np.array([-0.4, 1.0, 0.9])
HEADING = unit(np.array([0.983, -0.184, 0.0]))


@pytest.fixture(scope="module")
def mine(mine_map):
    # distance_k=1: clearance to the nearest map point (stricter than the simulator's 5th)
    world = load_world(str(mine_map), {"distance_k": 1}, start=START, heading=HEADING)
    d435 = DepthCamera(D435, world)
    return world, WallSurface(world), d435, DepthCamera(L515, d435.scene)


def _drift_poses(world, surface, scene, n: int, spacing: float) -> list[np.ndarray]:
    """Positions along the main drift: every ``spacing`` m from the start, the point of the
    cross-section (a 4 x 4 m grid) with the largest clearance among those enclosed by the map
    (rays up, down, left and right all hit it)."""
    import open3d as o3d

    left = np.array([-HEADING[1], HEADING[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    a, b = np.meshgrid(np.linspace(-2, 2, 17), np.linspace(-2, 2, 17))
    offsets = a.ravel()[:, None] * left + b.ravel()[:, None] * up
    p, poses = START.copy(), []
    for _ in range(n):
        cand = p + offsets
        rays = np.concatenate([np.hstack([cand, np.broadcast_to(d, cand.shape)]) for d in (up, -up, left, -left)])
        t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().reshape(4, -1)
        clear = surface.distance(cand)
        clear[~np.all(t < 7.0, axis=0)] = -1.0
        p = cand[int(np.argmax(clear))]
        poses.append(p.copy())
        p = p + spacing * HEADING
    return poses


@pytest.mark.parametrize("rig_name", ["rig1_d435", "rig2_d435_l515"])
def test_views_from_the_main_drift_give_valid_points_clear_of_the_map(mine, repo, rig_name):
    """The paper's parameters (sections at 1.25, 1.5, 1.75 m, d_safe 0.45 m) and rigs."""
    world, surface, d435, l515 = mine
    rig = load_rig(repo / "config" / "rigs" / f"{rig_name}.yaml")
    est = AxisEstimator()
    rng = np.random.default_rng(11)
    yaw0 = math.atan2(HEADING[1], HEADING[0])
    estimates = 0
    for p in _drift_poses(world, surface, d435.scene, 6, 9.0):
        R_wb = quat_to_matrix(quat_from_rpy(0.0, 0.0, yaw0 + rng.uniform(-0.15, 0.15)))
        views = []
        for m in rig.cameras:
            cam = d435 if m.model == "D435" else l515
            R_wo, t_wo = optical_pose(R_wb, p, m.R_base_optical, m.t_base_optical)
            views.append(CloudView(cam.render(R_wo, t_wo, rng), m.R_base_optical, m.t_base_optical))
        est.reset()
        r = est.estimate_views(views, np.array([1.0, 0.0, 0.0]))
        valid = [c.position for c in r.candidates if c.valid]
        if valid:
            clearance = surface.distance(np.array(valid) @ R_wb.T + p)
            assert np.all(clearance >= est.p["d_safe"]), (rig_name, p, clearance)
        estimates += r.valid
    assert estimates >= 4, f"{rig_name}: only {estimates} of 6 views gave G1/G2"
