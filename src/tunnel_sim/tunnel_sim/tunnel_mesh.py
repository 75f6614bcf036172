"""Tunnel walls as triangle meshes: a cross-section profile swept along an axis polyline.

Axes are dense polylines (smooth curves) or sparse ones with sharp corners; at every axis
vertex the ring of the mesh lies in the bisector plane of the two adjacent segments (a mitre
joint), so sharp bends give exact, non-self-intersecting walls and smooth curves are
unaffected. Cross-sections are closed polygons (u lateral, w up) in the section plane.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np

from tunnel_common.geometry import unit

Profile = Callable[[float], np.ndarray]  # arc length s -> (K, 2) polygon (u, w)


# --- axes -------------------------------------------------------------------------------

def densify(corners: Sequence[Sequence[float]], spacing: float = 0.25) -> np.ndarray:
    """Straight segments between corners, sampled every ``spacing`` metres; corners kept."""
    pts = [np.asarray(corners[0], dtype=float)]
    for a, b in itertools.pairwise(corners):
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
        pts += [a + (b - a) * (i / n) for i in range(1, n + 1)]
    return np.array(pts)


def rounded_polyline(corners: Sequence[Sequence[float]], radii: Sequence[float] | float,
                     spacing: float = 0.25) -> np.ndarray:
    """Polyline whose interior corners are replaced by circular fillets of the given radii
    (radius 0 keeps a sharp corner), sampled every ``spacing`` metres."""
    c = [np.asarray(p, dtype=float) for p in corners]
    n_inner = len(c) - 2
    radii = [float(radii)] * n_inner if np.isscalar(radii) else [float(r) for r in radii]
    if len(radii) != n_inner:
        raise ValueError("one radius per interior corner")
    cuts = [0.0]
    for i in range(1, len(c) - 1):
        t_in, t_out = unit(c[i] - c[i - 1]), unit(c[i + 1] - c[i])
        turn = math.acos(max(-1.0, min(1.0, float(np.dot(t_in, t_out)))))
        cuts.append(max(radii[i - 1], 0.0) * math.tan(turn / 2))
    cuts.append(0.0)
    for i in range(len(c) - 1):
        if cuts[i] + cuts[i + 1] > np.linalg.norm(c[i + 1] - c[i]) + 1e-9:
            raise ValueError(f"fillets at corners {i} and {i + 1} do not fit on a segment of length "
                             f"{np.linalg.norm(c[i + 1] - c[i]):.2f} m: reduce the radii")
    waypoints: list[np.ndarray] = [c[0]]
    for i in range(1, len(c) - 1):
        t_in, t_out = unit(c[i] - c[i - 1]), unit(c[i + 1] - c[i])
        turn = math.acos(max(-1.0, min(1.0, float(np.dot(t_in, t_out)))))
        r = radii[i - 1]
        if r <= 0 or turn < 1e-6:
            waypoints.append(c[i])
            continue
        cut = r * math.tan(turn / 2)
        p0, p1 = c[i] - t_in * cut, c[i] + t_out * cut
        bis = unit(t_out - t_in)
        centre = c[i] + bis * (r / math.cos(turn / 2))
        n_arc = max(2, int(math.ceil(r * turn / spacing)))
        a0, a1 = p0 - centre, p1 - centre
        for k in range(n_arc + 1):  # slerp between the two radius vectors
            f = k / n_arc
            v = (math.sin((1 - f) * turn) * a0 + math.sin(f * turn) * a1) / math.sin(turn)
            waypoints.append(centre + v)
    waypoints.append(c[-1])
    return densify(waypoints, spacing)


def sample_curve(fn: Callable[[np.ndarray], np.ndarray], t0: float, t1: float, spacing: float = 0.25,
                 oversample: int = 20) -> np.ndarray:
    """Points of a parametric curve fn(t) -> (n, 3) at (nearly) equal arc-length spacing."""
    t = np.linspace(t0, t1, 2000 * oversample)
    p = fn(t)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    n = max(2, int(math.ceil(s[-1] / spacing)) + 1)
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, p[:, j]) for j in range(3)], axis=1)


def arc_lengths(axis: np.ndarray, closed: bool = False) -> np.ndarray:
    """Cumulative arc length at each axis vertex (a closed axis adds the closing segment last)."""
    pts = np.vstack([axis, axis[:1]]) if closed else axis
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


# --- profiles ---------------------------------------------------------------------------

def circle(radius: float, k: int = 40) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, k, endpoint=False)
    return np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)


def regular_polygon(radius: float, sides: int, k: int = 40, phase: float = math.pi / 8) -> np.ndarray:
    """A polygon with sharp edges, resampled to k points (k multiple of sides)."""
    corners = [(radius * math.cos(phase + 2 * math.pi * i / sides), radius * math.sin(phase + 2 * math.pi * i / sides))
               for i in range(sides)]
    return _resample_closed(np.array(corners), k)


def rectangle(width: float, height: float, k: int = 40) -> np.ndarray:
    w, h = width / 2, height / 2
    return _resample_closed(np.array([(w, -h), (w, h), (-w, h), (-w, -h)]), k, keep_corners=True)


def arch(width: float, wall_height: float, k: int = 48, floor_below: float | None = None) -> np.ndarray:
    """Flat floor, vertical walls of ``wall_height``, semicircular roof of radius width/2.
    The axis sits ``floor_below`` above the floor (default: mid-height)."""
    r = width / 2
    total = wall_height + r
    floor = -(floor_below if floor_below is not None else total / 2)
    top_of_wall = floor + wall_height
    roof = [(r * math.cos(a), top_of_wall + r * math.sin(a)) for a in np.linspace(0, math.pi, 13)]
    outline = [(r, floor), *roof, (-r, floor)]
    return _resample_closed(np.array(outline), k, keep_corners=True)


def _resample_closed(poly: np.ndarray, k: int, keep_corners: bool = False) -> np.ndarray:
    """k points evenly spaced along a closed polygon's perimeter (corners kept if asked)."""
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    targets = np.linspace(0.0, s[-1], k, endpoint=False)
    if keep_corners:
        targets = np.unique(np.concatenate([targets, s[:-1]]))
        # drop the samples closest to a corner so that the count stays k
        while targets.size > k:
            gaps = np.diff(np.concatenate([targets, [s[-1]]]))
            corner = np.isin(targets, s[:-1])
            gaps[corner] = np.inf
            targets = np.delete(targets, int(np.argmin(gaps)))
    u = np.interp(targets, s, closed[:, 0])
    w = np.interp(targets, s, closed[:, 1])
    return np.stack([u, w], axis=1)


# --- sweep ------------------------------------------------------------------------------

def sweep(axis: np.ndarray, profile: Profile | np.ndarray, closed: bool = False,
          up: str = "gravity") -> tuple[np.ndarray, np.ndarray]:
    """Vertices (M*K, 3) and triangles (T, 3) of the tube around ``axis``.

    ``up='gravity'`` keeps the profile's w axis as close to world z as possible (floors stay
    flat: rectangular and arched tunnels); ``up='transport'`` carries the frame along the axis
    without twist (pipes, helices, loops)."""
    axis = np.asarray(axis, dtype=float)
    if closed and np.linalg.norm(axis[0] - axis[-1]) < 1e-9:
        axis = axis[:-1]
    m = axis.shape[0]
    seg = np.roll(axis, -1, axis=0) - axis if closed else np.diff(axis, axis=0)
    tangents = seg / np.linalg.norm(seg, axis=1, keepdims=True)
    n_seg = tangents.shape[0]
    ups = segment_ups(tangents, up)
    lefts = np.cross(ups, tangents)
    s_vertex = arc_lengths(axis, closed)[:m]
    fixed = None if callable(profile) else np.asarray(profile, dtype=float)
    rings = []
    for i in range(m):
        if closed:
            j_in, j_out = (i - 1) % n_seg, i
        else:
            j_in, j_out = max(i - 1, 0), min(i, n_seg - 1)
        t_in, t_out = tangents[j_in], tangents[j_out]
        n_b = unit(t_in + t_out)
        prof = fixed if fixed is not None else np.asarray(profile(float(s_vertex[i])), dtype=float)
        offsets = prof[:, :1] * lefts[j_in] + prof[:, 1:2] * ups[j_in]
        lam = -(offsets @ n_b) / float(np.dot(t_in, n_b))
        rings.append(axis[i] + offsets + lam[:, None] * t_in)
    vertices = np.concatenate(rings)
    k = rings[0].shape[0]
    tris = []
    n_rings = m if closed else m - 1
    ring = np.arange(k)
    nxt = np.roll(ring, -1)
    for i in range(n_rings):
        a, b = i * k, ((i + 1) % m) * k
        tris.append(np.stack([a + ring, b + ring, b + nxt], axis=1))
        tris.append(np.stack([a + ring, b + nxt, a + nxt], axis=1))
    return vertices, np.concatenate(tris).astype(np.int32)


def segment_ups(tangents: np.ndarray, mode: str) -> np.ndarray:
    """The section frame's up vector of each segment (unit tangents (n, 3)), ``mode`` as in :func:`sweep`."""
    z = np.array([0.0, 0.0, 1.0])
    if mode == "gravity":
        ups = z[None, :] - (tangents @ z)[:, None] * tangents
        norms = np.linalg.norm(ups, axis=1, keepdims=True)
        if np.any(norms < 1e-6):
            raise ValueError("up='gravity' needs an axis that is never vertical")
        return ups / norms
    if mode != "transport":
        raise ValueError(f"unknown up mode {mode!r}")
    ups = np.empty_like(tangents)
    ref = z if abs(tangents[0] @ z) < 0.9 else np.array([0.0, 1.0, 0.0])
    ups[0] = unit(ref - (ref @ tangents[0]) * tangents[0])
    for i in range(1, tangents.shape[0]):
        u = ups[i - 1] - (ups[i - 1] @ tangents[i]) * tangents[i]
        ups[i] = unit(u)
    return ups


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, density: float, seed: int = 0) -> np.ndarray:
    """Points on the mesh surface at ``density`` points per square metre, stratified per
    triangle: each triangle gets floor(area * density + u) points (u uniform in [0, 1)) at
    random places inside it. The density is uniform in expectation (no bias of the section
    centroids of eq. (10) toward tightly curved walls) and the count per triangle is fixed to
    within one, which keeps the centroids' sampling noise far below pure random sampling."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    rng = np.random.default_rng(seed)
    counts = np.floor(areas * density + rng.random(areas.size)).astype(np.int64)
    tri = np.repeat(np.arange(triangles.shape[0]), counts)
    n = tri.size
    r1 = np.sqrt(rng.random(n))
    r2 = rng.random(n)
    w0, w1, w2 = 1 - r1, r1 * (1 - r2), r1 * r2
    return w0[:, None] * a[tri] + w1[:, None] * b[tri] + w2[:, None] * c[tri]


def horizontal_section(vertices: np.ndarray, triangles: np.ndarray, z: float) -> np.ndarray:
    """(n, 2, 3) segments where the plane at height z cuts the mesh (a plan view of the walls)."""
    return plane_section(vertices, triangles, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0]))


def plane_section(vertices: np.ndarray, triangles: np.ndarray, point: np.ndarray, normal: np.ndarray
                  ) -> np.ndarray:
    """(n, 2, 3) segments where the plane through ``point`` with ``normal`` cuts the mesh."""
    d = (vertices - point) @ unit(np.asarray(normal, dtype=float))
    dt = d[triangles]
    cut = (dt.min(axis=1) < 0) & (dt.max(axis=1) >= 0)
    tri = triangles[cut]
    dt = dt[cut]
    points = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        da, db = dt[:, a], dt[:, b]
        cross = (da < 0) != (db < 0)
        f = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
        p = vertices[tri[:, a]] + f[:, None] * (vertices[tri[:, b]] - vertices[tri[:, a]])
        points.append(np.where(cross[:, None], p, np.nan))
    pts = np.stack(points, axis=1)  # (n, 3 edges, 3): two of the three edges cross
    ok = np.isfinite(pts[..., 0])
    order = np.argsort(~ok, axis=1, kind="stable")[:, :2]
    return np.take_along_axis(pts, order[..., None], axis=1)
