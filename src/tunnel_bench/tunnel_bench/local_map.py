"""Local map benchmark for ``tunnelnav bench`` (printed, never asserted).

A vehicle flies at 1 m/s along two tunnels rendered by tunnel_sim's D435 (640 x 480, range
noise, clustered holes) at the camera's 30 Hz, swaying 0.2 m and yawing 0.1 rad: a straight
pipe of radius 2.5 m (a mine drift; the camera sees no wall nearer than 2.6 m ahead) and the
paper's lab tunnel (2.4 m x 2 m, arched, with a bend). Each frame arrives as a PointCloud2 with
a 16-byte point step (the RealSense layout) and is read in place (zero-copy view). Per frame:
:meth:`LocalMap.insert` of the frame, then one :meth:`LocalMap.cloud` query cropped to the band
the robust algorithm reads (sections 1.25-1.75 m +- epsilon, plus two d_safe and a normal
neighbourhood). Frames are timed once the map is in its steady state (after 3.5 s, longer
than the 3 s horizon), single thread; the flight is flown three times through fresh maps (which
evolve identically) and each frame counts with its least time, as the machines are shared.
The pipe is flown with the default radius and horizon (5 m, 3 s: the top and bottom of its
sections, last seen 4.5 m ahead and 5.2 m away, are never in the map) and with the 6 m, 5 s
its geometry needs (:mod:`tunnel_perception.local_map`, Geometry), and with perception_node's
defaults (10 m, 15 s; the 7 s flight fills 7 s of its horizon).

Quality: G1 and G2 of the robust algorithm on the map's W_s against those of the one-frame
pipeline (``AxisEstimator.estimate_views``), as the distance of G to the tunnel's true axis
(the sweep axis of a profile centred on its outline's gravity centre).
"""

from __future__ import annotations

import math
import time

import numpy as np

from tunnel_bench.results import BenchResult, percentiles_ms
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.local_map import LocalMap
from tunnel_perception.pointcloud2 import decode_view, encode

#: The robust algorithm's band along F with the default parameters (pipeline.py's crop):
#: D1 - epsilon - 2 d_safe - 0.2 to DN + epsilon + 2 d_safe + 0.2.
BAND = (1.25 - 0.1 - 0.9 - 0.2, 1.75 + 0.1 + 0.9 + 0.2)
RATE_HZ = 30.0
SPEED = 1.0
STEADY_S = 3.5
RUNS = 3


def _centred(profile: np.ndarray) -> np.ndarray:
    """The profile moved so that its outline's gravity centre (the paper's G of a complete
    section) is the sweep axis."""
    closed = np.vstack([profile, profile[:1]])
    mid, length = 0.5 * (closed[1:] + closed[:-1]), np.linalg.norm(np.diff(closed, axis=0), axis=1)
    return profile - (mid * length[:, None]).sum(axis=0) / length.sum()


def _flight(world_name: str, seconds: float, rng: np.random.Generator) -> tuple[list[tuple], np.ndarray]:
    """[(view, R_map_base, t_map_base, stamp, F_base)] of a flight along the tunnel's axis, and
    the axis."""
    from tunnel_common.geometry import quat_from_rpy, quat_to_matrix, unit
    from tunnel_perception.rig import make_mount
    from tunnel_sim import tunnel_mesh as tm
    from tunnel_sim.depth_camera import D435, DepthCamera, optical_pose
    from tunnel_sim.scoring import WallSurface
    from tunnel_sim.worlds import World

    off_grid = np.array([0.0, 0.0137, 0.0211])
    if world_name == "pipe":
        axis, profile = tm.densify([(0, 0, 0), (30, 0, 0)]) + off_grid, tm.circle(2.5, 96)
    else:
        axis = tm.rounded_polyline([(0, 0, 0), (6, 0, 0), (14, 6, 0), (24, 6, 0)], [8.0, 8.0]) + off_grid
        profile = _centred(tm.arch(2.4, 1.1))
    v, t = tm.sweep(axis, profile, up="gravity")
    world = World(world_name, "bench tunnel", v, axis[0], unit(axis[1] - axis[0]), vertices=v, triangles=t, axis=axis)
    cam = DepthCamera(D435, WallSurface(world))
    mount = make_mount("front", "D435", translation=[0.1, 0.0, 0.0])
    cum = tm.arc_lengths(axis)
    frames = []
    for i in range(int(seconds * RATE_HZ)):
        stamp = i / RATE_HZ
        s = 1.0 + SPEED * stamp
        j = min(int(np.searchsorted(cum, s)), axis.shape[0] - 2)
        tangent = unit(axis[j + 1] - axis[j])
        left = unit(np.cross([0.0, 0.0, 1.0], tangent))
        p = axis[j] + (s - cum[j]) * tangent + 0.2 * math.sin(0.7 * stamp) * left
        velocity = SPEED * tangent + 0.14 * math.cos(0.7 * stamp) * left
        yaw = math.atan2(tangent[1], tangent[0]) + 0.1 * math.sin(1.3 * stamp)
        R = quat_to_matrix(quat_from_rpy(0.02 * math.sin(2.0 * stamp), 0.03 * math.cos(1.1 * stamp), yaw))
        R_wo, t_wo = optical_pose(R, p, mount.R_base_optical, mount.t_base_optical)
        img = cam.render(R_wo, t_wo, rng)
        msg = encode(img, mount.frame, extra={"intensity": np.zeros(img.shape[:2], dtype=np.float32)})
        frames.append((CloudView(decode_view(msg), mount.R_base_optical, mount.t_base_optical), R, p, stamp,
                       unit(R.T @ velocity)))
    return frames, axis


def _axis_errors(results: list, poses: list, track) -> tuple[float, np.ndarray]:
    """(share of valid estimates, distances of G1 and G2 of the valid ones to the axis)."""
    valid = [(r, R, p) for r, (R, p) in zip(results, poses, strict=True) if r.valid]
    if not valid:
        return 0.0, np.array([math.nan])
    g = np.array([R @ x + p for r, R, p in valid for x in (r.g1, r.g2)])
    return len(valid) / len(results), track.project(g)[1]


def _timed_flight(frames: list[tuple], radius: float, horizon: float,
                  keep: bool) -> tuple[LocalMap, np.ndarray, np.ndarray, list]:
    """One flight through a fresh map: per frame the insert and query seconds, and (``keep``,
    after the steady state) W_s for the estimates."""
    lmap = LocalMap(0.05, radius, horizon)
    t_ins, t_q, clouds = [], [], []
    for i, (view, R, p, stamp, F) in enumerate(frames):
        t0 = time.perf_counter()
        lmap.insert([view], R, p, stamp)
        t1 = time.perf_counter()
        W = lmap.cloud(R, p, 5.0, heading=F, band=BAND)
        t_ins.append(t1 - t0)
        t_q.append(time.perf_counter() - t1)
        if keep and i >= int(STEADY_S * RATE_HZ):
            clouds.append(W)
    return lmap, np.array(t_ins), np.array(t_q), clouds


def bench_local_map() -> list[BenchResult]:
    from tunnel_bench.perception import one_blas_thread
    from tunnel_perception.pipeline import AxisEstimator
    from tunnel_sim.scoring import AxisTrack

    rng = np.random.default_rng(2022)
    g = "local map"
    rows: list[BenchResult] = []
    steady = int(STEADY_S * RATE_HZ)
    with one_blas_thread():
        flights = {name: _flight(name, 7.0, rng) for name in ("pipe", "lab")}
        # the last: perception_node's defaults (a D435's reach; the 7 s flight fills 7 of its 15 s)
        for world_name, radius, horizon in (("pipe", 5.0, 3.0), ("pipe", 6.0, 5.0), ("lab", 5.0, 3.0),
                                            ("pipe", 10.0, 15.0)):
            frames, axis = flights[world_name]
            # the same flight three times (the map evolves identically): each frame's least time
            runs = [_timed_flight(frames, radius, horizon, keep=k == 0) for k in range(RUNS)]
            lmap, clouds = runs[0][0], runs[0][3]
            t_ins = np.min([r[1] for r in runs], axis=0)[steady:]
            t_q = np.min([r[2] for r in runs], axis=0)[steady:]
            t_sum = np.min([r[1] + r[2] for r in runs], axis=0)[steady:]
            on_map, one_frame = AxisEstimator(), AxisEstimator()
            t_rob, res_map, res_one, poses = [], [], [], []
            for (view, R, p, _, F), W in zip(frames[steady:], clouds, strict=True):
                on_map.reset()
                t0 = time.perf_counter()
                res_map.append(on_map.estimate_downsampled(W, F))
                t_rob.append(time.perf_counter() - t0)
                one_frame.reset()
                res_one.append(one_frame.estimate_views([view], F))
                poses.append((R, p))
            note = (f"{len(t_ins)} frames after {STEADY_S:g} s, each the least of {RUNS} identical runs; voxel 5 cm; "
                    f"1 thread")
            w = f"D435 640x480, {world_name} (radius {radius:g} m, horizon {horizon:g} s)"
            for what, arr in (("insert", t_ins), ("query (band crop)", t_q), ("insert + query", t_sum)):
                p50, p99 = percentiles_ms(arr)
                target = "<= 2.5 ms" if what == "insert + query" else ""
                rows.append(BenchResult(g, f"{w}: {what} p50", p50, "ms", target, note))
                rows.append(BenchResult(g, f"{w}: {what} p99", p99, "ms", "", note))
            r50, r99 = percentiles_ms(np.array(t_rob))
            size = np.mean([W.shape[0] for W in clouds])
            rows.append(BenchResult(g, f"{w}: robust steps 2-9 on the map's W_s p50", r50, "ms", "",
                                    f"p99 {r99:.2f} ms (one run); |W_s| {size:.0f} on average (the band crop)"))
            rows.append(BenchResult(g, f"{w}: voxels held (end)", float(len(lmap)), "", "",
                                    f"in {lmap.bricks} bricks of 4x4x4"))
            st = lmap.stats
            rows.append(BenchResult(g, f"{w}: points registered per frame (mean)", st.points_added / st.frames, "", "",
                                    f"of 307200 pixels (per-tile stride, interleave {lmap.interleave})"))
            rows.append(BenchResult(g, f"{w}: memory (allocated for the cap)", lmap.memory_bytes / 1e6, "MB",
                                    "<= 200 MB", f"worst case {lmap.worst_case_bytes / 1e6:.1f} MB at "
                                    f"max_voxels {lmap.max_voxels}"))
            rows.append(BenchResult(g, f"{w}: voxels dropped per frame", (st.expired_horizon + st.expired_radius
                                                                          + st.freed + st.evicted) / st.frames, "",
                                    "", f"horizon {st.expired_horizon}, radius {st.expired_radius}, free space "
                                    f"{st.freed}, evicted {st.evicted} over {st.frames} frames"))
            track = AxisTrack(axis)
            for name, res in (("map", res_map), ("one frame", res_one)):
                share, err = _axis_errors(res, poses, track)
                rows.append(BenchResult(g, f"{w}: G1/G2 to the true axis, {name}, p50", float(np.median(err)) * 100,
                                        "cm", "", f"p90 {np.percentile(err, 90) * 100:.1f} cm; valid in "
                                        f"{share * 100:.0f} % of {len(res)} frames"))
    return rows


BENCHES = {"local_map": bench_local_map}
