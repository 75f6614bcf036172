"""Camera rigs (config/rigs, node parameters) and the voxel grid of step 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import InputError
from tunnel_perception.cloud_ops import CloudView, merge_views
from tunnel_perception.rig import (
    R_LINK_OPTICAL,
    camera_param_set,
    load_rig,
    make_mount,
    mounts_from_parameters,
    rig_from_dict,
    rig_parameters,
)
from tunnel_perception.voxel_cloud import GRID_ROTATION, VoxelGrid, voxel_downsample


def test_the_papers_two_rigs_load(repo):
    rig1 = load_rig("rig1_d435", (repo / "config" / "rigs",))
    assert [c.name for c in rig1.cameras] == ["front"] and rig1.cameras[0].model == "D435"
    np.testing.assert_allclose(rig1.cameras[0].R_base_optical, R_LINK_OPTICAL)  # looking straight ahead
    rig2 = load_rig(repo / "config" / "rigs" / "rig2_d435_l515.yaml")
    front, up = rig2.camera("front"), rig2.camera("up")
    assert (front.model, up.model) == ("D435", "L515") and up.topic == "/camera/up/points"
    assert front.R_base_optical[2, 2] < 0 < up.R_base_optical[2, 2]  # optical axes tilted down / up
    assert front.frame == "front_optical"


def test_rig_parameters_round_trip(repo):
    rig = load_rig(repo / "config" / "rigs" / "rig2_d435_l515.yaml")
    params = rig_parameters(rig)
    assert params["cameras"] == ["front", "up"]
    values = {}
    for name in params["cameras"]:
        values.update(camera_param_set(name).validate({k: v for k, v in params.items() if k.startswith(name + ".")}))
    for a, b in zip(mounts_from_parameters(values, params["cameras"]), rig.cameras, strict=True):
        np.testing.assert_allclose(a.R_base_optical, b.R_base_optical, atol=1e-12)
        np.testing.assert_allclose(a.t_base_optical, b.t_base_optical)
        assert (a.topic, a.frame, a.model) == (b.topic, b.frame, b.model)


def test_optical_rotation_and_rotation_describe_the_same_mount():
    pitch = math.radians(20)
    m1 = make_mount("cam", rotation=[0.0, pitch, 0.0])
    m2 = make_mount("cam", optical_rotation=[float(x) for x in _quat(m1.R_base_optical)])
    np.testing.assert_allclose(m1.R_base_optical, m2.R_base_optical, atol=1e-9)
    assert m1.R_base_optical[:, 2] @ np.array([0, 0, -1.0]) == pytest.approx(math.sin(pitch))  # looks down


def _quat(R):
    from tunnel_common.geometry import matrix_to_quat

    return matrix_to_quat(R)


@pytest.mark.parametrize("cameras, words", [
    ({"front": {"rotation": [0.1, 0.0, 0.0, 0.5]}}, "not unit length"),
    ({"front": {"rotation": [0.1, 0.2]}}, "rotation"),
    ({"front": {"rotation": "level"}}, "rotation"),
    ({"front": {"translation": [0, 0]}}, "translation"),
    ({"front": {"rotation": [0, 0, 0], "optical_rotation": [0, 0, 0]}}, "both"),
    ({"front": {"rotaton": [0, 0, 0]}}, "unknown keys"),
    ({"1cam": {}}, "camera name"),
    ({"a": {"topic": "/t"}, "b": {"topic": "/t"}}, "share a topic"),
    ({}, "at least one camera"),
])
def test_bad_rigs_are_input_errors(cameras, words):
    with pytest.raises(InputError, match=words):
        rig_from_dict({"cameras": cameras})


def test_voxel_grid_matches_open3d_and_accumulates_in_batches():
    import open3d as o3d

    rng = np.random.default_rng(4)
    P = rng.normal(0, 1.5, (30000, 3))
    v = 0.1
    grid = VoxelGrid(v, np.zeros(3), 10.0)
    grid.add(P[:9000])
    grid.add(P[9000:])
    ours = grid.centroids
    q = P @ GRID_ROTATION.T
    lo = np.floor(q.min(axis=0) / v) * v - v
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(q))
    pcd = pcd.voxel_down_sample_and_trace(v, lo, q.max(0) + v, False)[0]
    theirs = np.asarray(pcd.points) @ GRID_ROTATION
    assert ours.shape == theirs.shape
    np.testing.assert_allclose(ours[np.lexsort(ours.T)], theirs[np.lexsort(theirs.T)], atol=1e-9)
    np.testing.assert_allclose(np.sort(voxel_downsample(P, v), axis=0), np.sort(ours, axis=0), atol=1e-9)


def test_merge_views_transforms_and_drops_non_finite():
    pts = np.array([[[0.0, 0.0, 1.0], [np.nan, 0, 0]], [[1.0, 2.0, 3.0], [np.inf, 1, 1]]], dtype=np.float32)
    out = merge_views([CloudView(pts, R_LINK_OPTICAL, np.array([0.1, 0.0, 0.0]))])
    np.testing.assert_allclose(out, [[1.1, 0.0, 0.0], [3.1, -1.0, -2.0]], atol=1e-6)
