"""The rolling local map (tunnel_perception.local_map) on scenes of known geometry: a straight pipe
(and flat plates) rendered analytically by a pinhole camera with the D435's intrinsics, so that
every registered point can be checked against the true surface. No timings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import InputError
from tunnel_common.geometry import quat_from_rpy, quat_to_matrix
from tunnel_perception import kernels
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.local_map import (
    MAX_VOXELS_LIMIT,
    MEMORY_BUDGET_BYTES,
    LocalMap,
    fit_pinhole,
    pose_jump,
    worst_case_bytes,
)
from tunnel_perception.pipeline import AxisEstimator
from tunnel_perception.pointcloud2 import decode_view, encode
from tunnel_perception.rig import make_mount
from tunnel_perception.voxel_cloud import GRID_ROTATION

W, H = 640, 480
FX, FY = (W / 2) / math.tan(math.radians(87.0) / 2), (H / 2) / math.tan(math.radians(58.0) / 2)
CX, CY = (W - 1) / 2, (H - 1) / 2
_u, _v = np.meshgrid((np.arange(W) - CX) / FX, (np.arange(H) - CY) / FY)
RAYS = np.stack([_u, _v, np.ones_like(_u)], axis=-1)  # optical rays with z = 1: the depth is the ray parameter
PIPE_R = 2.5
AXIS_YZ = np.array([0.0137, 0.0211])  # the pipe's axis (along map x), off the voxel grid
MOUNT = make_mount("front", translation=[0.1, 0.0, 0.05], rotation=[0.0, 0.15, 0.0])  # pitched down a little
LEVEL = make_mount("front", translation=[0.1, 0.0, 0.0])


def rot(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return quat_to_matrix(quat_from_rpy(roll, pitch, yaw))


def render(R_map_base, t_map_base, *, radius: float | None = PIPE_R, plates=(), max_depth: float = 10.0,
           mount=MOUNT) -> CloudView:
    """An ideal organized (H, W, 3) float32 cloud (optical frame, NaN: no return) of the pipe
    of ``radius`` (None: no pipe) and of square plates x = x0, |y - yc|, |z - zc| <= half
    (``plates``: (x0, yc, zc, half)), seen by ``mount`` on the vehicle at the pose."""
    R_mo = R_map_base @ mount.R_base_optical
    o = R_map_base @ mount.t_base_optical + np.asarray(t_map_base, dtype=float)
    d = RAYS @ R_mo.T
    depth = np.full((H, W), np.inf)
    if radius is not None:
        oy, oz = o[1] - AXIS_YZ[0], o[2] - AXIS_YZ[1]
        a = d[..., 1] ** 2 + d[..., 2] ** 2
        b = 2 * (oy * d[..., 1] + oz * d[..., 2])
        c = oy * oy + oz * oz - radius * radius
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
        depth = np.where(np.isfinite(s) & (s > 0), s, np.inf)
    for x0, yc, zc, half in plates:
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (x0 - o[0]) / d[..., 0]
            hit = (s > 0) & (np.abs(o[1] + s * d[..., 1] - yc) <= half) & (np.abs(o[2] + s * d[..., 2] - zc) <= half)
        depth = np.where(hit & (s < depth), s, depth)
    depth[(depth > max_depth) | (depth < 0.2)] = np.nan
    return CloudView((RAYS * depth[..., None]).astype(np.float32), mount.R_base_optical, mount.t_base_optical)


def wall_distance(p_map: np.ndarray, radius: float = PIPE_R) -> np.ndarray:
    return np.abs(np.hypot(p_map[:, 1] - AXIS_YZ[0], p_map[:, 2] - AXIS_YZ[1]) - radius)


def to_map(points_base: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points_base @ R.T + t


def sorted_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T)]


def in_view(p_map: np.ndarray, R: np.ndarray, t: np.ndarray, margin: float, mount=MOUNT) -> np.ndarray:
    """Whether each map point projects into the camera's image, ``margin`` pixels inside."""
    R_mo = R @ mount.R_base_optical
    o = (p_map - (R @ mount.t_base_optical + t)) @ R_mo
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = FX * o[:, 0] / o[:, 2] + CX, FY * o[:, 1] / o[:, 2] + CY
    return (o[:, 2] > 0) & (u >= margin) & (u <= W - 1 - margin) & (v >= margin) & (v <= H - 1 - margin)


def voxel_index(p_map: np.ndarray, voxel: float) -> set[tuple[int, int, int]]:
    """The voxel of each map point (a centroid lies in its voxel)."""
    return set(map(tuple, np.floor(p_map @ GRID_ROTATION.T / voxel).astype(np.int64).tolist()))


def fly(lmap: LocalMap, poses, *, dt: float = 0.1, t0: float = 0.0, **scene) -> None:
    for i, (R, t) in enumerate(poses):
        lmap.insert([render(R, t, **scene)], R, t, t0 + i * dt)


#: A centroid of points on the pipe lies within the sag of a voxel's diagonal chord of the wall
#: (L^2 / 8R, 0.4 mm for 5 cm voxels on a 2.5 m pipe) plus float32 rounding: far below voxel / 2.
ON_WALL = 1e-3


# -- arguments ------------------------------------------------------------------------------

@pytest.mark.parametrize(("kwargs", "word"), [
    ({"voxel_size": 0.0}, "voxel_size"), ({"radius": -1.0}, "map_radius"), ({"horizon_s": -0.1}, "map_horizon"),
    ({"max_voxels": 0}, "map_max_voxels"), ({"max_voxels": MAX_VOXELS_LIMIT + 1}, "map_max_voxels"),
    ({"sample_spacing": 1.5}, "map_sample_spacing"), ({"max_stride": 3}, "map_max_stride"),
    ({"interleave": 0}, "map_interleave"), ({"free_space_tolerance": math.nan}, "map_free_space_tolerance"),
    ({"radius": math.inf}, "map_radius"),
])
def test_bad_arguments_raise_one_clear_value_error(kwargs, word):
    with pytest.raises(ValueError, match=word):
        LocalMap(**kwargs)


def test_worst_case_memory_stays_within_the_budget():
    assert worst_case_bytes(MAX_VOXELS_LIMIT) <= MEMORY_BUDGET_BYTES == 200_000_000
    lmap = LocalMap(0.05, 5.0, 3.0, 100_000)
    assert lmap.memory_bytes <= lmap.worst_case_bytes == worst_case_bytes(100_000)


def test_bad_inputs_raise_input_error():
    lmap = LocalMap()
    view = render(np.eye(3), np.zeros(3))
    with pytest.raises(InputError, match="rotation"):
        lmap.insert([view], np.eye(3) * 2.0, np.zeros(3), 0.0)
    with pytest.raises(InputError, match="not finite"):
        lmap.insert([view], np.eye(3), [np.nan, 0.0, 0.0], 0.0)
    with pytest.raises(InputError, match="stamp"):
        lmap.insert([view], np.eye(3), np.zeros(3), math.inf)
    with pytest.raises(InputError, match="shape"):
        lmap.insert([CloudView(np.zeros((4, 2), np.float32), np.eye(3), np.zeros(3))], np.eye(3), np.zeros(3), 0.0)
    with pytest.raises(InputError, match="both"):
        lmap.cloud(np.eye(3), np.zeros(3), 5.0, heading=np.array([1.0, 0.0, 0.0]))
    with pytest.raises(InputError, match="lo <= hi"):
        lmap.cloud(np.eye(3), np.zeros(3), 5.0, heading=np.array([1.0, 0.0, 0.0]), band=(2.0, 1.0))


# -- registration ---------------------------------------------------------------------------

def test_points_are_registered_on_the_true_wall_by_a_rotating_translating_vehicle():
    """Frames from a vehicle that moves, yaws, pitches and rolls: every centroid, read back in
    base_link at another pose and moved to the map, lies on the pipe's wall."""
    poses = [(rot(0.12 * math.sin(i), 0.1 * math.cos(0.7 * i), 0.35 * math.sin(0.5 * i)),
              np.array([0.3 * i, 0.4 * math.sin(0.9 * i), -0.3 * math.cos(0.6 * i)])) for i in range(10)]
    lmap = LocalMap(0.05, 6.0, 10.0)
    fly(lmap, poses)
    R_q, t_q = rot(0.05, -0.1, 2.0), np.array([1.7, -0.2, 0.3])  # any query pose
    W = lmap.cloud(R_q, t_q, 20.0)
    assert W.shape[0] == len(lmap) > 10_000
    assert wall_distance(to_map(W, R_q, t_q)).max() < ON_WALL
    assert np.linalg.norm(W, axis=1).max() <= 6.0 + np.linalg.norm(t_q - poses[-1][1])  # the radius held


def test_a_single_forward_camera_gets_complete_cross_sections_from_the_map():
    """The D435 in a pipe of radius 2.5 m sees no wall at all 1.25-1.75 m ahead (it enters the
    87 x 58 deg view 2.6 m ahead at the sides, 4.5 m ahead at the top): one frame has no section,
    so the robust algorithm has no G1/G2. Flown forward (1 m/s, 30 Hz), the map holds the whole
    cross-section (seen from farther back), and G1/G2 lie on the axis though the vehicle flies
    0.4 m off it. The top of the section was seen 4.5 m ahead, 5.2 m away: the map's radius
    must reach that."""
    offset = np.array([0.0, 0.4, 0.0])
    poses = [(np.eye(3), np.array([i / 30.0, 0.0, 0.0]) + offset) for i in range(150)]  # 5 m
    rolling, single = LocalMap(0.05, 6.0, 10.0), LocalMap(0.05, 6.0, 0.0)
    for i, (R, t) in enumerate(poses):
        rolling.insert([render(R, t, mount=LEVEL)], R, t, i / 30.0)
    R, t = poses[-1]
    single.insert([render(R, t, mount=LEVEL)], R, t, 0.0)

    def bins_hit(lmap: LocalMap) -> int:
        W = lmap.cloud(R, t, 5.0, heading=np.array([1.0, 0.0, 0.0]), band=(1.4, 1.6))
        ang = np.arctan2(W[:, 2] - AXIS_YZ[1], W[:, 1] - (AXIS_YZ[0] - offset[1]))
        return np.unique(np.floor((ang + math.pi) / (2 * math.pi) * 24).astype(int)).size

    assert bins_hit(rolling) == 24  # points all around the circle
    assert bins_hit(single) <= 6
    F = np.array([1.0, 0.0, 0.0])
    band = (1.25 - 0.1 - 2 * 0.45 - 0.2, 1.75 + 0.1 + 2 * 0.45 + 0.2)
    one = AxisEstimator({"algorithm": "robust"}).estimate_downsampled(single.cloud(R, t, 5.0, heading=F, band=band), F)
    assert not one.valid
    res = AxisEstimator({"algorithm": "robust"}).estimate_downsampled(rolling.cloud(R, t, 5.0, heading=F, band=band), F)
    assert res.valid and res.mode == "direct"
    axis_base = AXIS_YZ - offset[1:]
    for g in (res.g1, res.g2):  # within the 5 cm of the one-frame known-geometry tests (voxel discretisation)
        assert np.linalg.norm(g[1:] - axis_base) < 0.05


# -- the revisit rule, free space, occlusion --------------------------------------------------

@pytest.mark.parametrize("interleave", [1, 2])
def test_a_misregistered_frame_leaves_no_trace_in_view(interleave):
    """A frame registered with a wrong pose (3.6 cm, 1 deg off: up to 14 cm at 6 m), then the same
    view with the right pose for two sampling cycles: the wrong points are neither averaged into
    re-observed voxels (the latest cycle's points replace them) nor left in neighbouring voxels
    (dropped as seen through or re-observed): every centroid in view lies on the true wall. (A
    strip the right view does not see keeps what the wrong frame put there, until it expires.)"""
    R, t = rot(0.0, 0.05, 0.1), np.array([1.0, 0.3, -0.2])
    lmap = LocalMap(0.05, 6.0, 10.0, interleave=interleave)
    view = render(R, t)
    lmap.insert([view], rot(0.0, 0.05, 0.1 + math.radians(1.0)), t + np.array([0.0, 0.03, 0.02]), 0.0)
    assert wall_distance(to_map(lmap.cloud(R, t, 10.0), R, t)).max() > 0.03  # the wrong frame is in
    for i in range(2 * interleave ** 2):
        lmap.insert([view], R, t, 0.1 * (i + 1))
    W = to_map(lmap.cloud(R, t, 10.0), R, t)
    seen = in_view(W, R, t, 10.0)
    assert seen.mean() > 0.9
    assert wall_distance(W[seen]).max() < ON_WALL
    assert lmap.stats.freed > 0


def test_free_space_removes_what_is_gone_and_keeps_what_is_occluded():
    R, t = np.eye(3), np.array([0.0, 0.0, 0.0])
    lmap = LocalMap(0.05, 6.0, 10.0, interleave=1)

    def near_plane(x0: float, half: float) -> int:
        p = to_map(lmap.cloud(R, t, 10.0), R, t)
        return int(np.count_nonzero((np.abs(p[:, 0] - x0) < 0.03) & (np.abs(p[:, 1]) < half)
                                    & (np.abs(p[:, 2]) < half)))

    end = (4.0, 0.0, 0.0, 3.0)  # an end wall across the pipe, 4 m ahead
    lmap.insert([render(R, t, plates=[end, (2.5, 0.0, 0.0, 0.6)])], R, t, 0.0)  # a box in front of it
    assert near_plane(2.5, 0.55) > 200
    lmap.insert([render(R, t, plates=[end])], R, t, 0.1)  # the box is gone: seen through
    assert near_plane(2.5, 0.55) == 0
    behind = near_plane(4.0, 0.45)
    assert behind > 200
    lmap.insert([render(R, t, plates=[end, (2.0, 0.0, 0.0, 0.5)])], R, t, 0.2)  # a box hides part of the wall
    assert near_plane(2.0, 0.45) > 200
    assert near_plane(4.0, 0.45) == behind  # occluded: kept


def test_no_free_space_evidence_without_returns_or_a_pinhole():
    """Holes (no return) and clouds that are not pinhole images (unorganized, or not in an optical
    frame) never remove anything."""
    R, t = np.eye(3), np.zeros(3)
    lmap = LocalMap(0.05, 6.0, 10.0, interleave=1)
    lmap.insert([render(R, t, plates=[(3.0, 0.0, 0.0, 0.8)])], R, t, 0.0)
    n = len(lmap)
    empty = CloudView(np.full((H, W, 3), np.nan, np.float32), MOUNT.R_base_optical, MOUNT.t_base_optical)
    lmap.insert([empty], R, t, 0.1)
    assert len(lmap) == n and lmap.stats.freed == 0
    far = render(R, t, radius=None, plates=[(8.0, 0.0, 0.0, 20.0)])  # a wall behind the plate, as a list
    lmap.insert([CloudView(far.points.reshape(-1, 3), far.R, far.t)], R, t, 0.2)
    assert lmap.stats.freed == 0
    assert fit_pinhole(far.points) is not None and fit_pinhole(far.points.transpose(1, 0, 2)) is None


# -- expiry -------------------------------------------------------------------------------------

def test_voxels_not_seen_for_the_horizon_expire():
    lmap = LocalMap(0.05, 6.0, 2.5, interleave=1)
    R_fwd, R_back, t = np.eye(3), rot(yaw=math.pi), np.zeros(3)
    lmap.insert([render(R_fwd, t)], R_fwd, t, 0.0)
    ahead = lambda: int(np.count_nonzero(to_map(lmap.cloud(R_fwd, t, 10.0), R_fwd, t)[:, 0] > 1.0))  # noqa: E731
    n0 = ahead()
    assert n0 > 1000
    for stamp in (1.0, 2.0):  # turned around: the walls ahead are out of view, not seen
        lmap.insert([render(R_back, t)], R_back, t, stamp)
        assert ahead() == n0
    assert lmap.stamp_span == (0.0, 2.0)
    lmap.insert([render(R_back, t)], R_back, t, 3.0)
    assert ahead() == 0 and lmap.stats.expired_horizon >= n0
    assert lmap.stamp_span == (3.0, 3.0)


def test_voxels_left_farther_than_the_radius_are_dropped():
    lmap = LocalMap(0.05, 4.0, 100.0)
    for i in range(25):
        t = np.array([0.5 * i, 0.0, 0.0])
        lmap.insert([render(np.eye(3), t)], np.eye(3), t, 0.1 * i)
        W = lmap.cloud(np.eye(3), t, math.inf)
        assert np.linalg.norm(W, axis=1).max() <= 4.0 + 1e-9
    assert lmap.stats.expired_radius > 1000


def test_the_voxel_cap_evicts_the_oldest_first():
    """Three frames looking three ways, a cap that holds two and a half: the third evicts half of
    what only the first saw, and nothing of the second or of itself."""
    t = np.zeros(3)
    Rs = [rot(yaw=yaw) for yaw in (0.0, math.pi, math.pi / 2)]
    seen = []
    for R in Rs:
        alone = LocalMap(0.05, 6.0, 100.0, interleave=1)
        alone.insert([render(R, t)], R, t, 0.0)
        seen.append(voxel_index(alone.cloud(np.eye(3), t, 10.0), 0.05))
    only_first = seen[0] - seen[1] - seen[2]
    cap = len(seen[0] | seen[1] | seen[2]) - len(only_first) // 2
    capped = LocalMap(0.05, 6.0, 100.0, max_voxels=cap, interleave=1)
    for i, R in enumerate(Rs):
        capped.insert([render(R, t)], R, t, float(i))
        assert len(capped) <= cap
    held = voxel_index(capped.cloud(np.eye(3), t, 10.0), 0.05)
    assert seen[1] <= held and seen[2] <= held
    gone = len(only_first - held)
    shared = len(seen[0] & (seen[1] | seen[2]))  # may be evicted while the newer frame is halfway, and met again
    assert gone >= len(only_first) // 2 and gone <= capped.stats.evicted <= gone + shared
    assert capped.stats.truncated_frames == 0
    assert capped.stamp_span == (0.0, 2.0)


def test_a_frame_larger_than_the_cap_is_truncated():
    """A frame with more voxels than the cap fills it (its voxels or its bricks, max_voxels // 8)
    and drops the rest; the next frame evicts the older one first."""
    tiny = LocalMap(0.05, 6.0, 100.0, max_voxels=4000, interleave=1)

    def full() -> bool:
        return len(tiny) == 4000 or tiny.bricks == 4000 // 8

    tiny.insert([render(np.eye(3), np.zeros(3))], np.eye(3), np.zeros(3), 0.0)
    assert full() and len(tiny) <= 4000 and tiny.stats.truncated_frames == 1
    tiny.insert([render(rot(yaw=math.pi), np.zeros(3))], rot(yaw=math.pi), np.zeros(3), 1.0)  # looking back
    assert full() and tiny.stats.truncated_frames == 2 and tiny.stamp_span == (1.0, 1.0)


def test_horizon_zero_holds_exactly_the_latest_frame():
    poses = [(rot(0.0, 0.0, 0.1 * i), np.array([0.4 * i, 0.1 * i, 0.0])) for i in range(4)]
    one = LocalMap(0.05, 5.0, 0.0, interleave=2)  # horizon 0 registers whole frames
    fly(one, poses)
    R, t = poses[-1]
    fresh = LocalMap(0.05, 5.0, 0.0)
    fresh.insert([render(R, t)], R, t, 0.0)
    np.testing.assert_array_equal(sorted_rows(one.cloud(R, t, 10.0)), sorted_rows(fresh.cloud(R, t, 10.0)))
    # and that frame is the plain voxel grid (every pixel, no sampling) of its points in the map grid
    every = LocalMap(0.05, 5.0, 0.0, max_stride=1)
    view = render(R, t)
    every.insert([view], R, t, 0.0)
    p = view.points.reshape(-1, 3).astype(np.float64)
    p = p[np.isfinite(p).all(axis=1)] @ MOUNT.R_base_optical.T + MOUNT.t_base_optical
    p = p[np.linalg.norm(p, axis=1) <= 5.0]
    q = to_map(p, R, t) @ GRID_ROTATION.T / 0.05
    _, inv = np.unique(np.floor(q).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    cells = np.stack([np.bincount(inv, weights=q[:, a]) for a in range(3)], axis=1) / np.bincount(inv)[:, None]
    ref = ((cells * 0.05) @ GRID_ROTATION - t) @ R  # grid -> map -> base_link
    np.testing.assert_allclose(sorted_rows(every.cloud(R, t, 10.0)), sorted_rows(ref), atol=1e-7)  # float32 sums


# -- input handling -----------------------------------------------------------------------------

def test_nan_and_inf_points_are_dropped_and_counted():
    R, t = rot(0.0, 0.0, 0.2), np.array([0.5, 0.2, 0.1])
    view = render(R, t)
    img = view.points.copy()
    rng = np.random.default_rng(3)
    bad = rng.random((H, W)) < 0.05
    img[bad & (rng.random((H, W)) < 0.5)] = np.nan
    img[bad & ~np.isnan(img[..., 0]), 1] = np.inf
    img[rng.random((H, W)) < 0.01, 2] = -np.inf
    finite = np.isfinite(img).all(axis=2)
    kw = {"max_stride": 1, "interleave": 1, "free_space": False}
    organized, listed = LocalMap(0.05, 5.0, 1.0, **kw), LocalMap(0.05, 5.0, 1.0, **kw)
    organized.insert([CloudView(img, view.R, view.t)], R, t, 0.0)
    listed.insert([CloudView(img[finite], view.R, view.t)], R, t, 0.0)
    assert organized.stats.points_nonfinite == np.count_nonzero(~finite)
    np.testing.assert_allclose(sorted_rows(organized.cloud(R, t, 10.0)), sorted_rows(listed.cloud(R, t, 10.0)),
                               atol=1e-7)


def test_point_layouts_give_the_same_map():
    """A PointCloud2's padded records (read-only buffer or writeable) and a packed float32 or
    float64 array register the same points."""
    R, t = np.eye(3), np.array([0.2, 0.0, 0.0])
    view = render(R, t)
    msg = encode(view.points, "front_optical", extra={"intensity": np.zeros((H, W), np.float32)})
    padded = decode_view(msg)
    assert padded.strides[1] == 16
    results = []
    for pts in (view.points, padded, view.points.astype(np.float64)):
        lmap = LocalMap(0.05, 5.0, 1.0)
        lmap.insert([CloudView(pts, view.R, view.t)], R, t, 0.0)
        results.append(sorted_rows(lmap.cloud(R, t, 10.0)))
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])


def test_two_cameras_in_one_frame():
    up = make_mount("up", translation=[0.0, 0.0, 0.1], rotation=[0.0, -1.2, 0.0])
    R, t = np.eye(3), np.array([0.5, 0.0, 0.0])
    lmap = LocalMap(0.05, 6.0, 10.0, interleave=1)
    k = lmap.insert([render(R, t), render(R, t, mount=up)], R, t, 0.0)
    p = to_map(lmap.cloud(R, t, 10.0), R, t)
    assert k > 0 and wall_distance(p).max() < ON_WALL
    assert np.count_nonzero(p[:, 2] > 2.0) > 1000  # the roof overhead, from the up camera


def test_cameras_inserted_in_turn_each_cover_their_whole_image():
    """Each camera steps through the interleave phases on its own: two cameras inserted one
    after the other (a frame each) register their whole images in a cycle of their own frames,
    whatever the cycle length."""
    up = make_mount("up", translation=[0.0, 0.0, 0.1], rotation=[0.0, -1.2, 0.0])
    R, t = np.eye(3), np.array([0.5, 0.0, 0.0])
    whole = LocalMap(0.05, 6.0, 10.0, interleave=1, free_space=False)
    whole.insert([render(R, t), render(R, t, mount=up)], R, t, 0.0)
    turns = LocalMap(0.05, 6.0, 10.0, interleave=2, free_space=False)
    for i in range(4):
        turns.insert([render(R, t)], R, t, 0.1 * i)
        turns.insert([render(R, t, mount=up)], R, t, 0.1 * i + 0.05)
    got, want = (voxel_index(to_map(m.cloud(R, t, 10.0), R, t), 0.05) for m in (turns, whole))
    assert got == want


# -- sampling ---------------------------------------------------------------------------------

def test_the_stride_rule_keeps_the_occupied_voxels():
    """In a lab-size pipe (radius 1.2 m, walls 1-4 m away) the per-tile stride samples far fewer
    points than every pixel yet misses almost no voxel (measured spacing <= half a voxel), and
    interleaved frames together cover what one whole frame does."""
    R, t = rot(0.0, 0.05, 0.15), np.array([0.0, 0.3, 0.1])
    view = render(R, t, radius=1.2)
    kw = {"free_space": False}
    every, strided, inter = (LocalMap(0.05, 5.0, 10.0, max_stride=1, interleave=1, **kw),
                             LocalMap(0.05, 5.0, 10.0, interleave=1, **kw), LocalMap(0.05, 5.0, 10.0, **kw))
    n_every = every.insert([view], R, t, 0.0)
    n_strided = strided.insert([view], R, t, 0.0)
    n_inter = sum(inter.insert([view], R, t, 0.1 * i) for i in range(inter.interleave ** 2))  # one cycle
    assert n_strided < 0.45 * n_every and n_inter == n_strided
    full = voxel_index(to_map(every.cloud(R, t, 10.0), R, t), 0.05)
    for lmap in (strided, inter):
        got = voxel_index(to_map(lmap.cloud(R, t, 10.0), R, t), 0.05)
        assert got <= full and len(full - got) < 0.03 * len(full)


def test_the_stride_moves_section_centroids_no_more_than_the_grid_alignment_does():
    """The gravity centres of the sections (slabs 1.25, 1.5, 1.75 m ahead) of one frame depend on
    where the voxel grid happens to lie by centimetres already (the vehicle 1 cm elsewhere): the
    sampling stride must not add more than that. A stride rule that undersamples (spacing one
    voxel) moves them about three times as much."""
    rng = np.random.default_rng(1)
    F = np.array([1.0, 0.0, 0.0])

    def centres(view, R, t, **kw) -> np.ndarray:
        lmap = LocalMap(0.05, 5.0, 0.0, free_space=False, **kw)
        lmap.insert([view], R, t, 0.0)
        return np.array([lmap.cloud(R, t, 5.0, heading=F, band=(x - 0.1, x + 0.1)).mean(axis=0)
                         for x in (1.25, 1.5, 1.75)])

    alignment, stride, coarse = [], [], []
    for _ in range(10):
        R = rot(*rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.3, 0.3))
        t = np.array([rng.uniform(0.0, 3.0), rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
        moved = t + rng.normal(scale=0.01, size=3)
        ref = centres(render(R, t, radius=1.2), R, t, max_stride=1)
        alignment += list(np.linalg.norm(centres(render(R, moved, radius=1.2), R, moved, max_stride=1) - ref, axis=1))
        stride += list(np.linalg.norm(centres(render(R, t, radius=1.2), R, t) - ref, axis=1))
        coarse += list(np.linalg.norm(centres(render(R, t, radius=1.2), R, t, sample_spacing=1.0) - ref, axis=1))
    assert np.median(stride) < 1.5 * np.median(alignment)
    assert np.median(coarse) > 2.0 * np.median(alignment)


def test_band_crop_is_the_cloud_cut_along_the_heading():
    R, t = rot(0.0, 0.0, 0.3), np.array([0.5, -0.2, 0.1])
    lmap = LocalMap(0.05, 6.0, 10.0, interleave=1)
    fly(lmap, [(R, t + np.array([0.2 * i, 0.0, 0.0])) for i in range(3)])
    F = np.array([2.0, 0.5, -0.2])  # any length: normalised
    all_ = lmap.cloud(R, t, 4.0)
    s = all_ @ (F / np.linalg.norm(F))
    want = all_[(s >= 1.0) & (s <= 2.5)]
    np.testing.assert_array_equal(lmap.cloud(R, t, 4.0, heading=F, band=(1.0, 2.5)), want)
    assert 0 < want.shape[0] < all_.shape[0]
    assert np.linalg.norm(all_, axis=1).max() <= 4.0


def test_clear_and_state():
    lmap = LocalMap()
    assert len(lmap) == 0 and lmap.stamp_span is None and lmap.cloud(np.eye(3), np.zeros(3), 5.0).shape == (0, 3)
    R, t = np.eye(3), np.zeros(3)
    lmap.insert([render(R, t)], R, t, 5.0)
    assert len(lmap) > 0 and lmap.stamp_span == (5.0, 5.0) and lmap.last_pose[1].tolist() == [0, 0, 0]
    lmap.clear()
    assert len(lmap) == 0 and lmap.cloud(R, t, 5.0).shape == (0, 3) and lmap.stats.clears == 1
    assert lmap.last_pose is None and lmap.newest_stamp is None
    lmap.insert([render(R, t)], R, t, 6.0)
    assert len(lmap) > 0


# -- pose jumps ---------------------------------------------------------------------------------

def test_pose_jump_detects_what_motion_cannot_explain():
    a = (np.eye(3), np.zeros(3))
    assert pose_jump(a, (rot(yaw=0.05), np.array([0.1, 0.0, 0.0])), 0.1, 2.0, 1.5) is None
    reason = pose_jump(a, (np.eye(3), np.array([1.0, 0.0, 0.0])), 0.1, 2.0, 1.5)
    assert reason and "position jumped 1.00 m" in reason
    reason = pose_jump(a, (rot(yaw=0.6), np.zeros(3)), 0.1, 2.0, 1.5)
    assert reason and "attitude jumped 34.4 deg" in reason
    assert "backwards" in pose_jump(a, a, -0.5, 2.0, 1.5)
    assert "not finite" in pose_jump(a, (np.eye(3), np.array([np.nan, 0, 0])), 0.1, 2.0, 1.5)
    # a long gap explains a long way
    assert pose_jump(a, (np.eye(3), np.array([1.0, 0.0, 0.0])), 1.0, 2.0, 1.5) is None


# -- the compiled table -------------------------------------------------------------------------

def test_the_brick_table_stays_consistent_through_deletions():
    """Random clouds, a small cap and a short horizon: many insertions, evictions and expiries
    (backward-shift deletion of bricks, bricks moved); every occupied slot points at a brick with
    its key, every brick's key is found by probing, and the voxel counts add up."""
    rng = np.random.default_rng(9)
    lmap = LocalMap(0.1, 3.0, 0.35, max_voxels=6000, interleave=1)
    for i in range(40):
        pts = rng.normal(scale=1.2, size=(rng.integers(200, 3000), 3)).astype(np.float32)
        t = np.array([0.1 * i, 0.0, 0.0])
        lmap.insert([CloudView(pts, np.eye(3), np.zeros(3))], np.eye(3), t, 0.1 * i)
        bslots, bkeys, bcount, _, _, vsum, _, bmask = lmap._table
        nb = lmap.bricks
        occupied = bslots[:, 0] >= 0
        assert np.count_nonzero(occupied) == nb <= 6000 // 8
        np.testing.assert_array_equal(bkeys[bslots[occupied, 1]], bslots[occupied, 0])
        mask = bslots.shape[0] - 1
        for key in bkeys[:nb]:
            assert bslots[kernels._map_slot(bslots, key, mask), 0] == key
        np.testing.assert_array_equal(bcount[:nb], np.count_nonzero(vsum[:nb, :, 3], axis=1))
        bits = (bmask[:nb, None] >> np.arange(64)) & 1
        np.testing.assert_array_equal(bits.astype(bool), vsum[:nb, :, 3] != 0)
        assert len(lmap) == bcount[:nb].sum() <= 6000 and bcount[:nb].min() > 0
    st = lmap.stats
    assert st.evicted > 0 and st.expired_horizon > 0 and st.expired_radius > 0


@pytest.mark.parametrize("padded", [False, True])
@pytest.mark.parametrize("organized", [True, False])
@pytest.mark.parametrize("as_bytes", [False, True])
def test_no_map_kernel_compiles_after_warm_up(padded, organized, as_bytes):
    from tunnel_perception.pointcloud2 import layout_of, xyz_image

    kernels.warm_up_local_map()
    before = {k: len(k.signatures) for k in kernels.LOCAL_MAP_COMPILED}
    view = render(np.eye(3), np.zeros(3))
    pts = view.points if organized else view.points.reshape(-1, 3)
    msg = encode(pts, "cam", extra={"i": np.zeros(pts.shape[:-1], np.float32)} if padded else None)
    xyz = xyz_image(bytes(msg.data), layout_of(msg)) if as_bytes else decode_view(msg)
    lmap = LocalMap(0.05, 5.0, 1.0, max_voxels=20_000)
    for i in range(3):
        lmap.insert([CloudView(xyz, view.R, view.t)], np.eye(3), np.array([0.1 * i, 0.0, 0.0]), 0.5 * i)
    lmap.cloud(np.eye(3), np.zeros(3), 5.0, heading=np.array([1.0, 0.0, 0.0]), band=(0.0, 2.0))
    lmap.cloud(np.eye(3), np.zeros(3), 5.0)
    assert {k: len(k.signatures) for k in kernels.LOCAL_MAP_COMPILED} == before
