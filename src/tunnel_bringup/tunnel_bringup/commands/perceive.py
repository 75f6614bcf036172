"""``tunnelnav perceive``: G1 and G2 of one depth cloud (paper Section 5.4), printed.

The cloud is in the body frame (base_link: x forward, y left, z up) with the vehicle at the
origin: ``.npy`` (N x 3, or H x W x 3 organized, metres), ``.pcd`` or ``.ply``. Non-finite
points are ignored. ``--json`` prints one object with ``g1``, ``g2`` (cloud frame), ``valid``,
``mode`` (direct, adjusted, none, terminated) and, with ``--repeat N``, ``latency_ms``
{``p50``, ``p99``} of the estimate over N runs (the file is read once).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.params import parse_assignments
from tunnel_perception.pipeline import ALGORITHMS, PERCEPTION_PARAMS, AxisEstimator

HELP = "estimate G1/G2 (Section 5.4) from one cloud in the body frame and print them"
CLOUD_SUFFIXES = (".npy", ".pcd", ".ply")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cloud", required=False, type=Path, help="cloud in the body frame: .npy (N x 3 or H x W x 3), "
                   ".pcd or .ply")
    p.add_argument("--velocity", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="vehicle velocity in the body frame, m/s (heading F of eq. 7)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default=None,
                   help="robust (5.4.2, default) or simple (5.4.1)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME=VALUE",
                   help="perception parameter (repeatable); see --list-params")
    p.add_argument("--repeat", type=int, default=0, metavar="N", help="run N times and report latency percentiles")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--list-params", action="store_true", help="list the perception parameters and exit")


def load_cloud(path: Path) -> np.ndarray:
    """(N, 3) or (H, W, 3) float64 points of a cloud file; InputError when it is not one."""
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise InputError(f"cloud file {path} must be .npy, .pcd or .ply")
    if not path.is_file():
        raise InputError(f"cloud file {path} does not exist")
    if suffix == ".npy":
        try:
            pts = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read cloud file {path}: {exc}") from None
        if pts.ndim not in (2, 3) or pts.shape[-1] != 3 or not np.issubdtype(pts.dtype, np.number):
            raise InputError(f"cloud file {path} must hold an N x 3 or H x W x 3 array of numbers, got {pts.shape}")
        return pts.astype(np.float64)
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(cloud.points, dtype=np.float64)
    if pts.shape[0] == 0 and path.stat().st_size > 0 and not _declares_no_points(path):
        raise InputError(f"cloud file {path} is not a readable {suffix} point cloud")
    return pts


def _declares_no_points(path: Path) -> bool:
    """True for a .pcd/.ply whose header states zero points (an empty but valid cloud)."""
    head = path.read_bytes()[:4096].decode("ascii", "replace").lower()
    return "points 0" in head or "element vertex 0" in head


def run(args: argparse.Namespace) -> int:
    if args.list_params:
        for prm in PERCEPTION_PARAMS:
            unit = f" [{prm.unit}]" if prm.unit else ""
            print(f"{prm.name:20s} default {prm.default!s:10.10s} {prm.bounds_text():22s} {prm.description}{unit}")
        return 0
    if args.cloud is None or args.velocity is None:
        raise InputError("--cloud FILE and --velocity X Y Z are required")
    if not all(math.isfinite(v) for v in args.velocity):
        raise InputError(f"--velocity must be finite, got {args.velocity}")
    if args.repeat < 0:
        raise InputError(f"--repeat must be >= 0, got {args.repeat}")
    params = parse_assignments(args.param)
    if args.algorithm:
        params["algorithm"] = args.algorithm
    est = AxisEstimator(params)
    points = load_cloud(args.cloud)
    velocity = np.array(args.velocity, dtype=float)
    result = est.estimate(points, velocity)
    latencies = [result.latency_s]
    for _ in range(max(0, args.repeat - 1)):
        est.reset()
        latencies.append(est.estimate(points, velocity).latency_s)
    out = result.to_json()
    if args.repeat:
        p50, p99 = (float(np.percentile(latencies, q)) * 1e3 for q in (50, 99))
        out["latency_ms"] = {"p50": round(p50, 4), "p99": round(p99, 4), "runs": len(latencies)}
    if args.json:
        print(json.dumps(out))
        return 0
    fmt = lambda v: "none" if v is None else "[" + ", ".join(f"{x:.3f}" for x in v) + "]"  # noqa: E731
    print(f"algorithm {out['algorithm']}, mode {out['mode']}, valid {out['valid']}")
    print(f"G1 {fmt(out['g1'])}  G2 {fmt(out['g2'])}  (cloud frame, m)")
    for c in out.get("candidates", []):
        print(f"  section {c['section']}: {c['status']:16s} at {fmt(c['position'])}, clearance {c['clearance']:.3f} m")
    if "latency_ms" in out:
        print(f"latency p50 {out['latency_ms']['p50']:.3f} ms, p99 {out['latency_ms']['p99']:.3f} ms "
              f"over {out['latency_ms']['runs']} runs")
    return 0
