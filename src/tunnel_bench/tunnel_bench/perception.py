"""Perception benchmarks for ``tunnelnav bench`` (printed, never asserted).

Frames: organized 640 x 480 (D435) and 1024 x 768 (L515) clouds rendered by tunnel_sim's depth
cameras (range noise, clustered NaN holes, no return beyond range) in the paper's lab tunnels
(2.4 m wide, 2 m high; rectangular, arched, with a bend) and, when ../shared/data holds it, in
the real mine map; encoded as PointCloud2 with a 16-byte point step like the RealSense driver's.
Every timing includes decoding the PointCloud2 bytes. The reference is the straightforward
Open3D pipeline (:mod:`tunnel_perception.reference`: every point decoded and transformed,
whole-cloud voxel grid, normals on the whole downsampled cloud) on the same frames; Open3D may
use several threads, ours runs on one.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_bench.results import BenchResult, percentiles_ms
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.pipeline import AxisEstimator
from tunnel_perception.pointcloud2 import decode_view, encode
from tunnel_perception.reference import reference_estimate
from tunnel_perception.rig import make_mount
from tunnel_perception.robust import ADJUSTED, ADJUSTED_INVALID, INVALID

MINE_MAP = Path(__file__).resolve().parents[3].parent / "shared" / "data" / "mine_jinchuan_2025-04-21-11-04-46.pcd"
PAPER = "paper (C++/PCL, i5-8259U, Section 6.2)"
REPEAT = 15


@dataclass
class Frame:
    name: str
    msg: Any  # sensor_msgs/PointCloud2
    R: np.ndarray  # optical -> base_link
    t: np.ndarray


def _padded(points: np.ndarray, frame_id: str) -> Any:
    """PointCloud2 with x, y, z and a float32 'intensity' (point_step 16, like RealSense)."""
    return encode(points, frame_id, extra={"intensity": np.zeros(points.shape[:2], dtype=np.float32)})


def _lab_frames(model_name: str, rng: np.random.Generator) -> list[Frame]:
    from tunnel_common.geometry import quat_from_rpy, quat_to_matrix, unit
    from tunnel_sim import tunnel_mesh as tm
    from tunnel_sim.depth_camera import CAMERA_MODELS, DepthCamera, optical_pose
    from tunnel_sim.scoring import WallSurface
    from tunnel_sim.worlds import World

    model = CAMERA_MODELS[model_name]
    mount = make_mount("front", model_name, translation=[0.1, 0.0, 0.0])
    axis = tm.rounded_polyline([(0, 0, 0), (6, 0, 0), (14, 6, 0), (20, 6, 0)], [8.0, 8.0])
    frames = []
    for profile in (tm.rectangle(2.4, 2.0), tm.arch(2.4, 1.1)):
        v, t = tm.sweep(axis, profile, up="gravity")
        world = World("lab", "lab tunnel", v, axis[0], unit(axis[1] - axis[0]), vertices=v, triangles=t, axis=axis)
        cam = DepthCamera(model, WallSurface(world))
        for s, lateral, yaw in ((2.0, 0.15, 0.05), (4.0, -0.25, -0.1), (6.5, 0.3, 0.2)):
            cum = tm.arc_lengths(axis)
            i = min(int(np.searchsorted(cum, s)), axis.shape[0] - 2)
            tangent = unit(axis[i + 1] - axis[i])
            p = axis[i] + lateral * unit(np.cross([0.0, 0.0, 1.0], tangent))
            R_wb = quat_to_matrix(quat_from_rpy(0.02, 0.0, math.atan2(tangent[1], tangent[0]) + yaw))
            R_wo, t_wo = optical_pose(R_wb, p, mount.R_base_optical, mount.t_base_optical)
            frames.append(Frame(f"lab s={s}", _padded(cam.render(R_wo, t_wo, rng), mount.frame),
                                mount.R_base_optical, mount.t_base_optical))
    return frames


def _mine_frames(model_name: str, rng: np.random.Generator, n: int = 6) -> list[Frame]:
    if not MINE_MAP.is_file():
        return []
    from tunnel_common.geometry import quat_from_rpy, quat_to_matrix
    from tunnel_sim.depth_camera import CAMERA_MODELS, DepthCamera, optical_pose
    from tunnel_sim.worlds import load_world

    world = load_world(str(MINE_MAP), start=[-0.4, 1.0, 0.9], heading=[0.983, -0.184, 0.0])
    cam = DepthCamera(CAMERA_MODELS[model_name], world)
    mount = make_mount("front", model_name, translation=[0.1, 0.0, 0.0])
    yaw = math.atan2(world.heading[1], world.heading[0])
    frames = []
    # points on the main drift's centre line (from test_mine_map's clearance search)
    for p in ((-0.26, 1.74, 1.15), (8.58, 0.08, 0.4), (17.71, -0.1, -0.6), (26.28, -3.23, -0.6),
              (34.8, -6.61, -2.6), (43.79, -7.53, -3.6))[:n]:
        R_wb = quat_to_matrix(quat_from_rpy(0.0, 0.0, yaw + rng.uniform(-0.15, 0.15)))
        R_wo, t_wo = optical_pose(R_wb, np.array(p), mount.R_base_optical, mount.t_base_optical)
        frames.append(Frame(f"mine {p}", _padded(cam.render(R_wo, t_wo, rng), mount.frame),
                            mount.R_base_optical, mount.t_base_optical))
    return frames


def _frames(model_name: str) -> list[Frame]:
    rng = np.random.default_rng(2022)
    return _lab_frames(model_name, rng) + _mine_frames(model_name, rng)


@contextmanager
def one_blas_thread() -> Iterator[bool]:
    """numpy's OpenBLAS limited to one thread (its matrix products would use every core): the
    "1 thread" of the fast pipelines' figures. Yields whether the limit could be set."""
    lib = None
    for path in glob.glob(os.path.join(os.path.dirname(np.__file__) + ".libs", "lib*openblas*")):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        names = [(g, t) for g, t in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                      ("openblas_get_num_threads", "openblas_set_num_threads"))
                 if hasattr(lib, g) and hasattr(lib, t)]
        if names:
            get, set_ = getattr(lib, names[0][0]), getattr(lib, names[0][1])
            break
        lib = None
    if lib is None:
        yield False
        return
    before = int(get())
    set_(1)
    try:
        yield True
    finally:
        set_(before)


def _time_fast(frames: list[Frame], params: dict) -> tuple[np.ndarray, list]:
    with one_blas_thread():
        return _time_fast_unpinned(frames, params)


def _time_fast_unpinned(frames: list[Frame], params: dict) -> tuple[np.ndarray, list]:
    """(len(frames) * REPEAT,) seconds, frame by frame, and each frame's result. The frames are
    taken in turn, so every cycle starts on a cloud that is not in the cache (a new frame is
    not either; one frame over and over measured ~0.35 ms less at p50)."""
    est = AxisEstimator(params)
    F = np.array([1.0, 0.0, 0.0])
    samples = np.empty((len(frames), REPEAT))
    results: list = [None] * len(frames)
    for i in range(REPEAT + 2):
        for j, f in enumerate(frames):
            est.reset()
            t0 = time.perf_counter()
            results[j] = est.estimate_views([CloudView(decode_view(f.msg), f.R, f.t)], F)
            dt = time.perf_counter() - t0
            if i >= 2:  # two warm-up rounds
                samples[j, i - 2] = dt
    return samples.ravel(), results


def _time_reference(frames: list[Frame]) -> tuple[np.ndarray, list]:
    est = AxisEstimator()
    F = np.array([1.0, 0.0, 0.0])
    samples, results = [], []
    for f in frames:
        for _ in range(3):
            est.reset()
            t0 = time.perf_counter()
            r = reference_estimate([(f.msg, f.R, f.t)], F, est)
            samples.append(time.perf_counter() - t0)
        results.append(r)
    return np.array(samples), results


def _normals_used(r) -> bool:
    return any(c.status in (INVALID, ADJUSTED, ADJUSTED_INVALID) for c in r.candidates)


def _bench_camera(model_name: str, target: str) -> list[BenchResult]:
    frames = _frames(model_name)
    size = "640x480" if model_name == "D435" else "1024x768"
    g = "perception"
    rows = []
    t_fast, fast = _time_fast(frames, {})
    p50, p99 = percentiles_ms(t_fast)
    n_norm = sum(_normals_used(r) for r in fast)
    note = f"{len(frames)} frames ({n_norm} with steps 6-7), decode included, 1 thread"
    rows.append(BenchResult(g, f"{model_name} {size}: robust p50", p50, "ms", target.split(",")[0], note))
    rows.append(BenchResult(g, f"{model_name} {size}: robust p99", p99, "ms", target.split(",")[1].strip(), note))
    per_frame = t_fast.reshape(len(frames), REPEAT)
    with_n = [i for i, r in enumerate(fast) if _normals_used(r)]
    without = [i for i, r in enumerate(fast) if not _normals_used(r)]
    if without:
        rows.append(BenchResult(g, f"{model_name} {size}: robust without steps 6-7, p50",
                                float(np.median(per_frame[without]) * 1e3), "ms", "", f"{PAPER}: < 5 ms"))
    if with_n:
        rows.append(BenchResult(g, f"{model_name} {size}: robust with normals (steps 6-7), p50",
                                float(np.median(per_frame[with_n]) * 1e3), "ms", "", f"{PAPER}: < 70 ms"))
    t_simple, _ = _time_fast(frames, {"algorithm": "simple"})
    s50, s99 = percentiles_ms(t_simple)
    rows.append(BenchResult(g, f"{model_name} {size}: simple p50 / p99", s50, "ms", "",
                            f"p99 {s99:.2f} ms; {PAPER}: < 1 ms"))
    t_ref, ref = _time_reference(frames)
    r50, r99 = percentiles_ms(t_ref)
    rows.append(BenchResult(g, f"{model_name} {size}: Open3D reference p50 / p99", r50, "ms", "",
                            f"p99 {r99:.1f} ms; whole-cloud voxel grid + normals (Open3D threads: "
                            f"{os.environ.get('OMP_NUM_THREADS', 'default')})"))
    rows.append(BenchResult(g, f"{model_name} {size}: speed-up over the reference (p50)", r50 / p50, "x", ">= 10x"))
    both = [(a, b) for a, b in zip(fast, ref, strict=True) if a.valid and b.valid]
    same = sum(a.valid == b.valid for a, b in zip(fast, ref, strict=True))
    diff = [max(np.linalg.norm(a.g1 - b.g1), np.linalg.norm(a.g2 - b.g2)) for a, b in both]
    rows.append(BenchResult(g, f"{model_name} {size}: max |G - G_reference|", (max(diff) if diff else math.nan) * 100,
                            "cm", "<= 2 cm", f"{len(both)} frames with G1/G2 in both, validity agrees on "
                            f"{same}/{len(frames)}"))
    return rows


def bench_d435() -> list[BenchResult]:
    return _bench_camera("D435", "<= 3 ms, <= 6 ms")


def bench_l515() -> list[BenchResult]:
    return _bench_camera("L515", ", ")


def bench_codec() -> list[BenchResult]:
    from tunnel_perception.pointcloud2 import decode

    rng = np.random.default_rng(0)
    img = rng.normal(0, 2, (480, 640, 3)).astype(np.float32)
    img[rng.random((480, 640)) < 0.1] = np.nan
    msg = _padded(img, "front_optical")
    t = []
    for _ in range(30):
        t0 = time.perf_counter()
        decode(msg)
        t.append(time.perf_counter() - t0)
    t_view = []
    for _ in range(200):
        t0 = time.perf_counter()
        decode_view(msg)
        t_view.append(time.perf_counter() - t0)
    return [BenchResult("perception", "PointCloud2 640x480 decode to finite (N, 3)", percentiles_ms(np.array(t))[0],
                        "ms", "", "point_step 16, 10% NaN"),
            BenchResult("perception", "PointCloud2 640x480 zero-copy view (hot path)",
                        percentiles_ms(np.array(t_view))[0] * 1e3, "us", "", "what the pipelines decode with")]


BENCHES = {"perception_d435": bench_d435, "perception_l515": bench_l515, "perception_codec": bench_codec}
