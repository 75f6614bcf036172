import json

import numpy as np
import pytest

from tunnel_common.errors import InputError
from tunnel_common.geometry import angle_between
from tunnel_sim.scoring import AxisTrack, WallSurface
from tunnel_sim.worlds import SCENARIOS, builtin_world, load_world, save_world_ply


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_builtin_world_satisfies_assumption_3_1(name):
    w = builtin_world(name, density=20.0)
    assert w.has_mesh and w.points.shape[0] > 1000
    track = AxisTrack(w.axis, w.closed)
    s, r = track.project(w.start[None])
    v, delta = w.params["v"], 0.1
    assert r[0] <= w.params["r"] - v * delta  # r(c(0)) <= R - eps0
    i = min(int(np.searchsorted(track.s0, s[0])), track.d.shape[0] - 1)
    assert angle_between(w.heading, track.d[i]) < 1.2  # alpha
    assert WallSurface(w).distance(w.start[None])[0] > 1.0


def test_world_files_round_trip(tmp_path):
    w = builtin_world("f", density=20.0)
    save_world_ply(w, tmp_path / "mesh.ply")
    np.save(tmp_path / "cloud.npy", w.points)
    meta = {"start": w.start.tolist(), "heading": w.heading.tolist(), "params": {"v": 0.5}}
    for stem in ("mesh", "cloud"):
        (tmp_path / f"{stem}.json").write_text(json.dumps(meta))
    mesh = load_world(str(tmp_path / "mesh.ply"))
    assert mesh.has_mesh and mesh.triangles.shape == w.triangles.shape
    assert np.allclose(mesh.start, w.start) and mesh.params == {"v": 0.5}
    cloud = load_world(str(tmp_path / "cloud.npy"), {"world_voxel": 0.2, "outlier_neighbors": 0})
    assert not cloud.has_mesh and 0 < cloud.points.shape[0] < w.points.shape[0]
    # start and heading from arguments win over the sidecar
    again = load_world(str(tmp_path / "cloud.npy"), start=[1, 0, 0], heading=[0, 2, 0])
    assert np.allclose(again.start, [1, 0, 0]) and np.allclose(again.heading, [0, 1, 0])


def test_pcd_cloud(tmp_path):
    import open3d as o3d

    pts = builtin_world("a", density=10.0).points
    o3d.io.write_point_cloud(str(tmp_path / "w.pcd"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    w = load_world(str(tmp_path / "w.pcd"), start=[2, 0, 0], heading=[1, 0, 0])
    assert w.points.shape[0] > 1000 and w.distance_k == 5


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("missing.npy", "does not exist"),
        ("empty.pcd", "empty or not a readable"),
        ("garbage.ply", "empty or not a readable"),
        ("nan.npy", "NaN or infinite"),
        ("shape.npy", "N x 3 array"),
        ("nostart.npy", "no start pose"),
        ("world.txt", "must be .ply, .pcd or .npy"),
        ("q", "unknown world 'q'"),
    ],
)
def test_bad_world_files(tmp_path, content, fragment):
    good = np.random.default_rng(0).uniform(-3, 3, (500, 3))
    path = tmp_path / content
    if content == "empty.pcd":
        path.write_text("")
    elif content == "garbage.ply":
        path.write_bytes(b"\x00\x01 not a ply file")
    elif content == "nan.npy":
        bad = good.copy()
        bad[7, 1] = np.nan
        np.save(path, bad)
    elif content == "shape.npy":
        np.save(path, good[:, :2])
    elif content == "nostart.npy":
        np.save(path, good)
    elif content == "world.txt":
        path.write_text("1 2 3")
    spec = content if content == "q" else str(path)
    kwargs = {} if content == "nostart.npy" else {"start": [0, 0, 0], "heading": [1, 0, 0]}
    with pytest.raises(InputError) as exc:
        load_world(spec, **kwargs)
    assert fragment in str(exc.value) and "\n" not in str(exc.value)
