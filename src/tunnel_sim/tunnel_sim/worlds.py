"""Simulation worlds by name: the paper's Table I scenarios (a)-(g), the lab tunnels, the procedural
worlds (junctions, clutter, chambers: :mod:`tunnel_sim.procedural`) and tunnels read from files
(``.ply``, ``.pcd``, ``.npy`` with an optional sidecar). The :class:`~tunnel_sim.world.World`
itself is defined in :mod:`tunnel_sim.world`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.geometry import rotate_toward, unit
from tunnel_common.params import Param, ParamSet
from tunnel_sim import tunnel_mesh as tm
from tunnel_sim.lab_worlds import LAB_TUNNELS, lab_world
from tunnel_sim.procedural import NAMED_WORLDS, named_world
from tunnel_sim.world import DEFAULT_DENSITY, World

# --- Table I ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    params: dict[str, float]  # Table I
    build: Callable[[], tuple[np.ndarray, Any, str, bool]]  # axis, profile, up mode, closed
    start_s: float = 2.0  # start this far along the axis
    start_offset: float = 0.3  # metres off the axis (left)
    start_yaw_error: float = 0.15  # radians between the initial heading and the axis tangent
    noise: float = 0.0
    default_duration: float = 120.0


def _pipe_smooth_bend():
    corners = [(0, 0, 0), (16, 0, 0), (16, 22, 3), (32, 22, 3)]
    return tm.rounded_polyline(corners, [10.0, 10.0]), tm.circle(2.5), "transport", False


def _torus():
    big = 12.0
    axis = tm.sample_curve(lambda t: np.stack([big * np.cos(t), big * np.sin(t), 0 * t], axis=1),
                           0, 2 * math.pi, 0.25)[:-1]
    return axis, tm.circle(2.0), "transport", True


def _helix():
    radius, pitch, turns = 8.0, 16.0, 2.0
    axis = tm.sample_curve(
        lambda t: np.stack([radius * np.cos(t), radius * np.sin(t), pitch * t / (2 * math.pi)], axis=1),
        0, 2 * math.pi * turns, 0.25)
    return axis, tm.circle(2.5), "transport", False


def _pipe_sharp_bends():
    corners = [(0, 0, 0), (14, 0, 0), (24, 10, 0), (38, 10, 0), (46, 10, 8), (60, 10, 8)]
    return tm.densify(corners), tm.circle(2.5), "transport", False


def _s_sharp_edges():
    headings = [0, 30, 60, 60, 30, 0, -30, -60, -60, -30, 0]
    pts = [np.zeros(3)]
    for h in headings:
        a = math.radians(h)
        pts.append(pts[-1] + 5.0 * np.array([math.cos(a), math.sin(a), 0.0]))
    return tm.densify(pts), tm.regular_polygon(2.5, 8), "gravity", False


def _rectangular():
    corners = [(0, 0, 0), (12, 0, 0), (24, -8, 1.5), (36, -8, 1.5)]
    return tm.rounded_polyline(corners, [10.0, 10.0]), tm.rectangle(5.0, 4.0), "gravity", False


def _complex_pipeline():
    corners = [(0, 0, 0), (40, 0, 0), (70, 25, 5), (100, 25, 5), (125, 0, 15), (160, 0, 15),
               (172, 22, 15), (205, 22, 5), (240, 40, 5)]
    radii = [12.0, 12.0, 12.0, 10.0, 0.0, 10.0, 12.0]  # the 0 is the very sharp bend of Fig. 7
    return tm.rounded_polyline(corners, radii), tm.circle(3.0), "transport", False


SCENARIOS: dict[str, Scenario] = {
    "a": Scenario("a", "pipe with a smooth bend",
                  dict(v=1.0, d1=1.0, d2=3.0, r=1.5, beta0=math.pi / 4, d_sensing=20.0), _pipe_smooth_bend),
    "b": Scenario("b", "torus-shaped tunnel",
                  dict(v=2.0, d1=1.5, d2=3.0, r=1.0, beta0=math.pi / 5, d_sensing=20.0), _torus,
                  start_s=0.0, default_duration=80.0),
    "c": Scenario("c", "helix-shaped tunnel",
                  dict(v=2.0, d1=1.0, d2=3.0, r=1.5, beta0=math.pi / 5, d_sensing=10.0), _helix),
    "d": Scenario("d", "pipe with sharp bends",
                  dict(v=1.0, d1=1.0, d2=2.5, r=1.5, beta0=math.pi / 4, d_sensing=30.0), _pipe_sharp_bends),
    "e": Scenario("e", "S-shaped tunnel with sharp edges",
                  dict(v=2.0, d1=1.0, d2=3.0, r=1.5, beta0=math.pi / 5, d_sensing=10.0), _s_sharp_edges),
    "f": Scenario("f", "rectangular-shaped tunnel",
                  dict(v=1.0, d1=1.0, d2=3.0, r=1.5, beta0=math.pi / 5, d_sensing=10.0), _rectangular),
    "g": Scenario("g", "complex pipeline seen through Gaussian noise",
                  dict(v=5.0, d1=2.0, d2=5.0, r=1.5, beta0=math.pi / 5, d_sensing=25.0), _complex_pipeline,
                  start_s=3.0, noise=0.15),
}


def builtin_world(name: str, density: float = DEFAULT_DENSITY, seed: int = 0) -> World:
    """One of the Table I scenarios, 'a' ... 'g', a lab tunnel of Section 6 ('lab1' ... 'lab3') or
    a named procedural world (``tunnel_sim.procedural.NAMED_WORLDS``: t_junction, duct, chamber, ...)."""
    sc = SCENARIOS.get(name)
    if sc is None:
        if name in LAB_TUNNELS:
            return lab_world(name, density=density, seed=seed)
        if name in NAMED_WORLDS:
            return named_world(name, density=density)
        raise InputError(f"unknown world '{name}': use a-g, lab1-lab3, {', '.join(NAMED_WORLDS)} "
                         f"or a .ply/.pcd/.npy file")
    axis, profile, up, closed = sc.build()
    vertices, triangles = tm.sweep(axis, profile, closed=closed, up=up)
    points = tm.sample_surface(vertices, triangles, density, seed=seed)
    s = tm.arc_lengths(axis, closed)
    i = int(np.searchsorted(s, sc.start_s))
    i = min(i, axis.shape[0] - 2)
    tangent = unit(axis[i + 1] - axis[i])
    side = np.cross([0.0, 0.0, 1.0], tangent)
    side = unit(side) if np.linalg.norm(side) > 1e-6 else unit(np.cross([0.0, 1.0, 0.0], tangent))
    start = axis[i] + sc.start_offset * side
    heading = rotate_toward(tangent, side, sc.start_yaw_error)
    return World(
        name=sc.name, description=sc.description, points=points, start=start, heading=heading,
        params=dict(sc.params), vertices=vertices, triangles=triangles, axis=axis, closed=closed,
        noise=sc.noise, source="builtin",
    )


# --- worlds from files ------------------------------------------------------------------

FILE_WORLD_PARAMS = ParamSet(
    "file world",
    (
        Param("world_voxel", 0.1, "voxel size for downsampling a world cloud read from a file (0 = off)", "m",
              at_least=0.0),
        Param("outlier_neighbors", 20, "statistical outlier filter: neighbours per point (0 = off)", at_least=0),
        Param("outlier_std", 2.0, "statistical outlier filter: std-dev ratio", greater_than=0.0),
        Param("distance_k", 5, "wall distance = distance to the k-th nearest map point", at_least=1),
        Param("world_density", DEFAULT_DENSITY, "points per m^2 sampled on a mesh world", "1/m^2",
              greater_than=0.0),
    ),
)

WORLD_SUFFIXES = (".ply", ".pcd", ".npy")


def load_world(spec: str, params: dict[str, Any] | None = None, start: Any = None, heading: Any = None,
               config_dirs: tuple[Path, ...] = ()) -> World:
    """A scenario name (a-g) or a world file; start/heading from arguments, else the sidecar
    ``<file>.json`` (or ``<stem>.json`` next to it or in ``config_dirs``)."""
    p = FILE_WORLD_PARAMS.validate(params or {}, allow_unknown=True)
    if is_builtin(spec):
        world = builtin_world(spec, density=p["world_density"])
    else:
        world = _world_from_file(Path(spec), p, config_dirs)
    if start is not None:
        world.start = _vec3(start, "--start")
    if heading is not None:
        h = _vec3(heading, "--heading")
        if np.linalg.norm(h) == 0:
            raise InputError("--heading must be a non-zero vector")
        world.heading = unit(h)
    if world.start is None or world.heading is None:
        raise InputError(f"world '{spec}' has no start pose: pass --start X Y Z --heading X Y Z "
                         f"or write a sidecar {Path(spec).with_suffix('.json').name} with 'start' and 'heading'")
    return world


def is_builtin(spec: str) -> bool:
    """A built-in world's name (a-g, lab1-lab3, a procedural world), not a file."""
    return spec in SCENARIOS or spec in _lab_names() or not Path(spec).suffix


def _lab_names() -> tuple[str, ...]:
    return tuple(LAB_TUNNELS)


def _vec3(v: Any, what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"{what} needs three numbers, got {v!r}") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be finite, got {a.tolist()}")
    return a


def world_file_sidecar(spec: str, config_dirs: tuple[Path, ...] = ()) -> dict[str, Any]:
    """The sidecar of a world file (start, heading, axis, params; see :func:`load_world`), {} for a
    built-in world or a file without one."""
    if is_builtin(spec):
        return {}
    return _sidecar(Path(spec), config_dirs)


def _sidecar(path: Path, config_dirs: tuple[Path, ...]) -> dict[str, Any]:
    for cand in [Path(str(path) + ".json"), path.with_suffix(".json"),
                 *(d / (path.stem + ".json") for d in config_dirs)]:
        if cand.is_file():
            try:
                return json.loads(cand.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise InputError(f"cannot read world sidecar {cand}: {exc}") from None
    return {}


def _world_from_file(path: Path, p: dict[str, Any], config_dirs: tuple[Path, ...]) -> World:
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    if path.suffix.lower() not in WORLD_SUFFIXES:
        raise InputError(f"world file {path} must be .ply, .pcd or .npy (or a built-in world a-g, lab1-lab3)")
    if not path.is_file():
        raise InputError(f"world file {path} does not exist")
    vertices = triangles = None
    if path.suffix.lower() == ".npy":
        try:
            pts = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read world file {path}: {exc}") from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"world file {path} must hold an N x 3 array, got shape {pts.shape}")
        pts = pts.astype(float)
    else:
        pts = None
        if path.suffix.lower() == ".ply":
            with _quiet_stderr():
                mesh = o3d.io.read_triangle_mesh(str(path))
            if len(mesh.triangles) > 0:
                vertices = np.asarray(mesh.vertices, dtype=float)
                triangles = np.asarray(mesh.triangles, dtype=np.int32)
                if not np.all(np.isfinite(vertices)):
                    raise InputError(f"world file {path} has non-finite vertex coordinates")
                pts = tm.sample_surface(vertices, triangles, p["world_density"])
        if pts is None:
            with _quiet_stderr():
                cloud = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
            pts = np.asarray(cloud.points, dtype=float)
    if pts.shape[0] == 0:
        raise InputError(f"world file {path} is empty or not a readable {path.suffix} file")
    bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
    if bad:
        raise InputError(f"world file {path} has {bad} points with NaN or infinite coordinates")
    if vertices is None:
        pts = _clean_cloud(pts, p)
    meta = _sidecar(path, config_dirs)
    axis = np.asarray(meta["axis"], dtype=float) if "axis" in meta else None
    return World(
        name=path.stem, description=meta.get("description", f"world from {path.name}"), points=pts,
        start=_vec3(meta["start"], "sidecar start") if "start" in meta else None,
        heading=unit(_vec3(meta["heading"], "sidecar heading")) if "heading" in meta else None,
        params=dict(meta.get("params", {})), vertices=vertices, triangles=triangles, axis=axis,
        closed=bool(meta.get("closed", False)), noise=float(meta.get("noise", 0.0)),
        distance_k=1 if vertices is not None else int(p["distance_k"]), source=str(path),
    )


@contextlib.contextmanager
def _quiet_stderr():
    """Silence what Open3D's C readers (RPly, the PCD reader) print on file descriptor 2 for a bad
    file: the caller reports the problem in one line of its own."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _clean_cloud(pts: np.ndarray, p: dict[str, Any]) -> np.ndarray:
    """Voxel downsampling (evens out SLAM-map density) and statistical outlier removal."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if p["world_voxel"] > 0:
        cloud = cloud.voxel_down_sample(p["world_voxel"])
    if p["outlier_neighbors"] > 0 and len(cloud.points) > p["outlier_neighbors"]:
        cloud, _ = cloud.remove_statistical_outlier(p["outlier_neighbors"], p["outlier_std"])
    out = np.asarray(cloud.points, dtype=float)
    if out.shape[0] == 0:
        raise InputError("world cloud is empty after voxel downsampling and outlier removal")
    return out


def save_world_ply(world: World, path: Path) -> None:
    """The wall surface the vehicle flew in: the mesh when known, else the (cleaned) cloud."""
    import open3d as o3d

    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    if world.has_mesh:
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(world.vertices),
                                         o3d.utility.Vector3iVector(world.triangles))
        ok = o3d.io.write_triangle_mesh(str(tmp), mesh, write_ascii=False)
    else:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(world.points))
        ok = o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False)
    if not ok:
        raise OSError(f"could not write {path}")
    tmp.replace(path)
