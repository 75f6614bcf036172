"""Ground truth for scoring a flight: distance to the true wall, wall crossings, progress
along the tunnel axis, and against a route of a world (``World.routes``: offset from its axis,
fraction of it flown) and its open spaces (entering a chamber)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from tunnel_sim.tunnel_mesh import arc_lengths
from tunnel_sim.world import Box, World


class WallSurface:
    """Distance queries against the world's wall: exact against the mesh when the world has
    one (Open3D raycasting scene), else the distance to the k-th nearest wall point."""

    def __init__(self, world: World):
        self.world = world
        self._tree = cKDTree(world.points)
        self._scene = None
        if world.has_mesh:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            mesh = o3d.t.geometry.TriangleMesh()
            mesh.vertex.positions = o3d.core.Tensor(world.vertices.astype(np.float32))
            mesh.triangle.indices = o3d.core.Tensor(world.triangles.astype(np.int32))
            scene.add_triangles(mesh)
            self._scene = scene

    @property
    def scene(self):
        """The Open3D RaycastingScene of the wall mesh (None for cloud worlds)."""
        return self._scene

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the wall, metres."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if self._scene is not None:
            import open3d as o3d

            q = o3d.core.Tensor(pts.astype(np.float32))
            # a live clearance query stays on one core (beside the flight stack); a whole trajectory
            # scored at the end uses them all
            threads = 1 if len(pts) < 1000 else 0
            return self._scene.compute_distance(q, nthreads=threads).numpy().astype(float)
        k = self.world.distance_k
        d, _ = self._tree.query(pts, k=k)
        return d if k == 1 else d[:, -1]

    def is_inside(self, point: np.ndarray) -> bool | None:
        """Whether a point is inside the tunnel: most rays from it cross the wall mesh an odd number
        of times (rays leaving through an open end count 0). None for cloud worlds."""
        if self._scene is None:
            return None
        import open3d as o3d

        dirs = np.random.default_rng(0).normal(size=(15, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        rays = np.hstack([np.broadcast_to(np.asarray(point, dtype=float), dirs.shape), dirs]).astype(np.float32)
        hits = self._scene.count_intersections(o3d.core.Tensor(rays)).numpy()
        return bool(np.count_nonzero(hits % 2 == 1) > dirs.shape[0] // 2)

    def floor_below(self, point: np.ndarray) -> float | None:
        """z of the wall straight below the point (the floor the vehicle stands on); for a cloud
        world, the highest wall point within 0.2 m sideways below it. None when nothing is below
        (e.g. past a tunnel's open end)."""
        p = np.asarray(point, dtype=float)
        if self._scene is None:
            near = self.world.points
            sel = near[(np.abs(near[:, 0] - p[0]) < 0.2) & (np.abs(near[:, 1] - p[1]) < 0.2) & (near[:, 2] < p[2])]
            return float(sel[:, 2].max()) if sel.shape[0] else None
        import open3d as o3d

        ray = np.array([[p[0], p[1], p[2], 0.0, 0.0, -1.0]], dtype=np.float32)
        t = float(self._scene.cast_rays(o3d.core.Tensor(ray), nthreads=1)["t_hit"].numpy()[0])
        return float(p[2] - t) if np.isfinite(t) else None

    def nearest_points(self, point: np.ndarray, k: int) -> np.ndarray:
        """The k wall sample points nearest to ``point``."""
        _, idx = self._tree.query(point, k=min(k, self.world.points.shape[0]))
        return self.world.points[np.atleast_1d(idx)]

    def first_crossing(self, path: np.ndarray) -> int | None:
        """Index i of the first path segment path[i] -> path[i+1] that passes through the wall
        mesh, or None (always None for cloud worlds: use ``distance``)."""
        if self._scene is None or path.shape[0] < 2:
            return None
        import open3d as o3d

        d = np.diff(path, axis=0)
        length = np.linalg.norm(d, axis=1)
        ok = np.isfinite(length) & (length > 1e-9)  # NaN rows: not judged (e.g. standing on the floor)
        dirs = np.zeros_like(d)
        dirs[ok] = d[ok] / length[ok, None]
        rays = np.hstack([np.nan_to_num(path[:-1]), dirs]).astype(np.float32)
        t_hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()
        hit = np.flatnonzero(ok & (t_hit <= np.nan_to_num(length)))
        return int(hit[0]) if hit.size else None


def contact_height_position(position: np.ndarray, floor: float, vehicle_radius: float) -> np.ndarray:
    """Where the clearance of a vehicle on or near the floor by intent (take-off, landing) is
    judged: no lower than the contact height, so the floor under the landing gear is not a wall
    collision while the walls beside it still are."""
    judged = np.array(position, dtype=float)
    judged[2] = max(judged[2], floor + vehicle_radius + 0.02)
    return judged


class AxisTrack:
    """Curvilinear coordinate q~ along the world's axis (paper, Section 2 notation)."""

    def __init__(self, axis: np.ndarray, closed: bool = False):
        self.closed = closed
        pts = np.vstack([axis, axis[:1]]) if closed else np.asarray(axis, dtype=float)
        self.a = pts[:-1]
        self.d = np.diff(pts, axis=0)
        self.len2 = np.einsum("ij,ij->i", self.d, self.d)
        self.s0 = arc_lengths(axis, closed)[:-1] if closed else arc_lengths(axis)[:-1]
        self.length = float(arc_lengths(axis, closed)[-1])

    def project(self, points: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, np.ndarray]:
        """(arc-length coordinate, distance to the axis) of each point."""
        pts = np.atleast_2d(points)
        s_out = np.empty(pts.shape[0])
        r_out = np.empty(pts.shape[0])
        for lo in range(0, pts.shape[0], chunk):
            p = pts[lo: lo + chunk]
            rel = p[:, None, :] - self.a[None, :, :]
            t = np.clip(np.einsum("nmj,mj->nm", rel, self.d) / np.maximum(self.len2, 1e-12), 0.0, 1.0)
            foot = self.a[None] + t[..., None] * self.d[None]
            dist = np.linalg.norm(p[:, None, :] - foot, axis=2)
            j = np.argmin(dist, axis=1)
            rows = np.arange(p.shape[0])
            s_out[lo: lo + chunk] = self.s0[j] + t[rows, j] * np.sqrt(self.len2[j])
            r_out[lo: lo + chunk] = dist[rows, j]
        return s_out, r_out

    def progress(self, path: np.ndarray) -> np.ndarray:
        """Arc length travelled along the axis since path[0], unwrapped on closed axes
        (so that two loops of a torus read 2 L)."""
        s, _ = self.project(path)
        if self.closed:
            ds = np.diff(s)
            ds[ds > self.length / 2] -= self.length
            ds[ds < -self.length / 2] += self.length
            s = s[0] + np.concatenate([[0.0], np.cumsum(ds)])
        return s - s[0]


def axis_offset_rms(path: np.ndarray, axis: np.ndarray) -> float:
    """Root mean square distance of the path's points from a route's axis polyline, metres."""
    pts = np.atleast_2d(np.asarray(path, dtype=float))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        return math.nan
    _, r = AxisTrack(axis).project(pts)
    return float(np.sqrt(np.mean(r * r)))


def axis_fraction(path: np.ndarray, axis: np.ndarray, max_offset: float = math.inf) -> float:
    """Fraction of a route's axis flown: the farthest arc length along it that the path reached
    (points farther than ``max_offset`` from the axis do not count, e.g. a flight that took the
    other branch), less the path start's, over the route's length from the path start (routes
    begin at the world start, so normally over the route's length). In [0, 1]."""
    pts = np.atleast_2d(np.asarray(path, dtype=float))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        return 0.0
    track = AxisTrack(axis)
    s, r = track.project(pts)
    near = r <= max_offset
    remaining = track.length - s[0]
    if not np.any(near) or remaining <= 1e-9:
        return 0.0
    return float(np.clip((s[near].max() - s[0]) / remaining, 0.0, 1.0))


def route_scores(world: World, path: np.ndarray, surface: WallSurface) -> dict[str, dict[str, float]]:
    """Per route of the world: its length, the path's RMS offset from its axis and the fraction
    of it flown, counting only path points nearer to that axis than its wall is (the median wall
    distance of the axis points), so a flight down another branch earns no progress on this one."""
    out = {}
    for name, axis in world.routes.items():
        gate = float(np.median(surface.distance(axis)))
        out[name] = {"length_m": float(AxisTrack(axis).length), "axis_offset_rms_m": axis_offset_rms(path, axis),
                     "axis_fraction": axis_fraction(path, axis, max_offset=gate)}
    return out


def first_inside(path: np.ndarray, region: Box) -> int | None:
    """Index of the first path point inside the region (e.g. ``World.open_spaces['chamber']``), or None."""
    pts = np.atleast_2d(np.asarray(path, dtype=float))
    ok = np.all(np.isfinite(pts), axis=1)
    inside = np.zeros(pts.shape[0], dtype=bool)
    inside[ok] = region.contains(pts[ok])
    hit = np.flatnonzero(inside)
    return int(hit[0]) if hit.size else None


def line_progress(path: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Progress along a straight reference direction (cloud worlds without an axis)."""
    d = direction / max(float(np.linalg.norm(direction)), 1e-12)
    return (path - path[0]) @ d


def path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if path.shape[0] > 1 else 0.0


def nan_min(x: np.ndarray) -> float:
    return float(np.nanmin(x)) if x.size and np.any(np.isfinite(x)) else math.nan
