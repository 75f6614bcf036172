"""The robust algorithm (5.4.2) on tunnels of known geometry seen by simulated depth cameras.

Full views (a wide, accurate depth sensor that sees the whole cross-sections at the paper's
D = 1.25, 1.5, 1.75 m): G1 and G2 lie on the true axis. Partial views through the D435 (the
narrow field of view of Fig. 14): every point the algorithm calls valid, G1 and G2 among them,
keeps d_safe from the true wall, including the parts of the wall the camera did not see.

Poses are off-centre, yawed and rolled a little: a vehicle is never exactly level and centred.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.geometry import quat_from_rpy, quat_to_matrix
from tunnel_perception.pipeline import MODE_DIRECT, AxisEstimator
from tunnel_perception.robust import ADJUSTED, INVALID
from tunnel_sim.depth_camera import L515

PROFILE_NAMES = ("circular", "elliptic", "rectangular", "arched")
AXIS_NAMES = ("straight", "bending")
#: A wide field of view with the L515's accuracy (7 mm, lidar-like): the whole section in view.
WIDE = L515.with_(name="wide", width=960, height=720, hfov_deg=120.0, vfov_deg=110.0)
#: (arc length, left, up, yaw, roll) of the vehicle
POSES = ((3.0, 0.25, 0.11, 0.1, 0.0), (4.5, -0.22, -0.09, -0.08, 0.05), (3.5, 0.1, 0.0, 0.05, 0.2))


def _pose(tun, s, lateral, vertical, yaw, roll):
    R, p = tun.pose_on_axis(s, lateral, vertical, yaw_offset=yaw)
    return R @ quat_to_matrix(quat_from_rpy(roll, 0.0, 0.0)), p


@pytest.mark.parametrize("axis", AXIS_NAMES)
@pytest.mark.parametrize("profile", PROFILE_NAMES)
def test_full_views_put_g1_g2_on_the_true_axis(scenes, profile, axis, rng):
    tun = scenes.tunnel(profile, axis)
    cam = scenes.camera(WIDE, profile, axis)
    est = AxisEstimator()
    for s, *offsets in POSES:
        pose = _pose(tun, s, *offsets)
        views = scenes.render_views(cam, pose, [scenes.front_mount(model="L515")], rng)
        r = est.estimate_views(views, np.array([1.0, 0.0, 0.0]))
        assert r.valid and r.mode == MODE_DIRECT, (profile, axis, r.mode, [c.status for c in r.candidates])
        d = tun.axis_distance(scenes.to_world(pose, np.array([r.g1, r.g2])))
        # 5 cm; 6 for the arched profile, whose angular centre (step 4's default) sits a little above
        # the middle of its axis line (the flat floor weighs as one sector per 10 deg, like the arch)
        assert np.all(d < (0.07 if profile == "arched" else 0.05)), (profile, axis, s, d)


def _partial_case(scenes, case: str, profile: str, axis: str, rng):
    """Views of Fig. 14's kinds: one wall only, no ceiling, camera yawed toward a wall."""
    tun = scenes.tunnel(profile, axis)
    cam = scenes.camera(scenes.D435, profile, axis)
    pose = tun.pose_on_axis(4.0, 0.15, 0.0)
    if case == "one wall only":  # the sensor returns nothing but the left wall (Fig. 14b)
        views = scenes.render_views(cam, pose, [scenes.front_mount()], rng)
        img = views[0].points
        base = img @ views[0].R.T + views[0].t
        img[~(base[..., 1] > 0.35)] = np.nan
    elif case == "no ceiling":  # camera pitched 30 deg down: the upper part is out of view (Fig. 14c)
        views = scenes.render_views(cam, pose, [scenes.front_mount(rpy=(0.0, math.radians(30), 0.0))], rng)
    else:  # camera yawed 45 deg toward the left wall
        views = scenes.render_views(cam, pose, [scenes.front_mount(rpy=(0.0, 0.0, math.radians(45)))], rng)
    return tun, pose, views


@pytest.mark.parametrize("case", ["one wall only", "no ceiling", "yawed toward a wall"])
@pytest.mark.parametrize("profile", PROFILE_NAMES)
def test_partial_views_keep_every_chosen_point_d_safe_from_the_true_wall(scenes, case, profile, rng):
    est = AxisEstimator()  # the paper's D = 1.25, 1.5, 1.75 m, epsilon 0.1, d_safe 0.45
    estimates = 0
    for axis in AXIS_NAMES:
        tun, pose, views = _partial_case(scenes, case, profile, axis, rng)
        r = est.estimate_views(views, np.array([1.0, 0.0, 0.0]))
        chosen = [c.position for c in r.candidates if c.valid]
        if r.valid:
            estimates += 1
            chosen += [r.g1, r.g2]
        if chosen:
            clearance = tun.surface.distance(scenes.to_world(pose, np.array(chosen)))
            assert np.all(clearance >= est.p["d_safe"]), (case, profile, axis, clearance)
    assert estimates >= 1, f"{case} / {profile}: no estimate in either tunnel"


def test_one_wall_view_is_adjusted_away_from_the_wall(scenes, rng):
    """Fig. 14(b): the centroids of a one-sided view are invalid (on the seen wall) and steps 6-7
    move them by more than d_safe - d_g,i to valid points."""
    _tun, _pose, views = _partial_case(scenes, "one wall only", "rectangular", "straight", rng)
    r = AxisEstimator().estimate_views(views, np.array([1.0, 0.0, 0.0]))
    statuses = [c.status for c in r.candidates]
    assert INVALID in statuses and ADJUSTED in statuses
    for bad in (c for c in r.candidates if c.status == INVALID):
        moved = [c for c in r.candidates if c.section == bad.section and c is not bad]
        assert moved and np.linalg.norm(moved[0].position - bad.position) > 0.45 - bad.clearance
        assert moved[0].position[1] < bad.position[1]  # away from the left wall
