"""The rolling local map of perception: every camera frame registered in the world frame ``map``.

With one forward depth camera (D435, 87 x 58 deg) the vehicle sees only part of each tunnel
cross-section 1.25-1.75 m ahead (in a pipe of radius 2.5 m none of it: the wall enters the view
2.6 m ahead at the sides, 4.5 m ahead at the top), so the section gravity centres G1, G2 of
Section 5.4 are biased and the vehicle wanders off the axis. Perception therefore reads its
W_s (step 1) from this map: each frame's points, registered with the vehicle pose at the
frame's stamp, are kept in a bounded voxel structure around the vehicle for a horizon in metres
and seconds; the walls a section needs were seen from farther back. Usage::

    lmap = LocalMap(voxel_size=0.05, radius=5.0, horizon_s=3.0)
    pose = (R_map_base, t_map_base)                     # the vehicle AT the frame's stamp
    if lmap.last_pose is not None and (why := pose_jump(lmap.last_pose, pose, stamp - lmap.newest_stamp,
                                                        max_speed, max_rate)):
        lmap.clear()                                    # relocalised: warn with `why`
    lmap.insert(views, R_map_base, t_map_base, stamp)   # a CloudView per camera
    W = lmap.cloud(R_map_base, t_map_base, max_range, heading=F, band=(lo, hi))  # base_link
    AxisEstimator(...).estimate_downsampled(W, F)        # steps 2-9 (StaticCloud(W))

**Data structure.** A voxel grid fixed in ``map`` (so a voxel keeps its key wherever the vehicle
goes), voxels floor(q / voxel) of q = GRID_ROTATION @ p_map: :mod:`tunnel_perception.voxel_cloud`'s
grid, tilted so that floor, walls and ceiling of a tunnel along map x weigh as they do in
base_link (for other headings the walls weigh 1.41-1.63 voxels per voxel area instead of 1.63;
the weight depends on the normal only, so opposite walls weigh the same and a complete
section's centroid is not biased). Voxels live in bricks of 4 x 4 x 4 (the voxel hashing of
Niessner et al. 2013, :mod:`tunnel_perception.kernels`): a small open-addressing hash of bricks
(the probe of the one-frame grid's table, backward-shift deletion), per voxel the float32 sums
of the points' offsets from its corner and their count (the centroid) and the number of the
frame that last met it (its stamp: a ring of frame stamps), per brick a bitmask of its voxels
and bounds of their frames. Neighbouring voxels share cache lines and whole bricks are culled by
their bounds (range, band, view, age). The one-frame grid's flat table is not reused: it only
grows within a cycle, while this one deletes every frame (expiry, free space, the cap).

**Insert.** Each view's points (camera frame, read in place: PointCloud2 records of any point
step) go optical -> base_link -> map in one affine map to voxel units, in float64; NaN/Inf and
points farther than the radius (or the insert's ``max_range``) from the vehicle are dropped
and counted. Organized clouds are cut into 8 x 8 pixel tiles:

- *Stride*: a tile is sampled every s-th row and column, s the largest power of two <= 8 with
  s * d <= ``sample_spacing`` * voxel (0.5), d the pixel footprint measured on the tile's four
  corner points (the largest corner-to-corner distance per pixel: range and incidence, and a
  depth edge inside the tile, all make it larger); s = 1 when a corner has no return. A smooth
  surface is then sampled at most half a voxel apart, so only slivers of voxels can be missed:
  in a lab-size pipe the stride drops 60 % of the points and misses < 3 % of the voxels, and the
  sections' gravity centres move about as much as (1.3 times) a 1 cm shift of the grid already
  moves them (the tests).
- *Interleave*: each frame registers the tiles of one phase (blocks of 4 x 4 tiles, every
  ``interleave``-th block row and column), each camera stepping through the interleave**2
  phases by itself: a cycle of 9 frames (0.3 s at 30 Hz) registers every tile once, at a ninth
  of the cost per frame. Whole tiles, not sparse pixels, so that each region holds the samples
  of one frame (one frame's wavy noise, not the union of nine noise draws: thinner walls).

**Revisit rule.** A voxel met for the first time in a frame restarts its sums: the latest
frame's points replace the older ones. Accumulating (or decaying) would average older frames'
registration error (drift, a relocalisation's residue) and older noise into the centroid; the
newest frame is registered with the pose nearest the vehicle's present one, which is what
steps 3-7 compare against.

**Free space** (the newest frame owns what it sees). After registering, a voxel not met by
the frame whose centroid projects onto a tile the frame registered, and lies no deeper than
that tile's deepest return plus ``free_space_tolerance`` / cos(incidence) (incidence from the
tile's depth span, the factor capped at 3), is dropped: what it held is gone, or was seen again
elsewhere (a misregistered older copy of a wall, another noise draw). Deeper voxels are
occluded and kept; tiles without returns give no evidence. So the map is a mosaic in which
every region holds the last frame that saw it: in view, one frame; out of view (walls beside
and behind, the top and bottom of the sections), the last frame that had them in view. The
test needs the camera's pinhole, fitted once from the organized cloud itself (x/z against the
column) and checked on 25 pixels every frame; unorganized clouds get none.

**Expiry and bounds.** Voxels not met for ``horizon_s`` (at the newest stamp) and voxels whose
centroid is farther than ``radius`` from the vehicle are dropped after every insert;
``horizon_s`` 0 keeps only the latest frame (registered whole: interleave 1). ``max_voxels``
caps the voxels and max_voxels // 8 the bricks (a surface fills 16 of a brick's 64 voxels on
average): when either is full the oldest bricks (by the last frame that met them) not met by
the current frame are evicted, 1/16 of the bricks at a time; a frame that alone exceeds the cap
keeps what fits (``stats.truncated_frames``). The table is allocated once for the cap:
:func:`worst_case_bytes` (84.4 MB at the default 500 000 voxels, <= 200 MB up to
:data:`MAX_VOXELS_LIMIT`); the OS commits pages as bricks fill.

**Drift.** In view the map is the newest frame, so drift matters only for what is out of view:
its error relative to the vehicle is the drift over the time since it was last seen, bounded by
the horizon (and by the distance: the radius). A relocalisation (a pose jump larger than motion
explains, :func:`pose_jump`) would shift the whole out-of-view part at once: the caller clears
the map with a warning.

**Geometry.** The map must reach where the hidden parts of a section were seen: in a tunnel of
radius r with a camera of vertical half-FOV a pitched down by b, the top of the section D ahead
was last seen r / tan(a - b) ahead, so radius >= hypot(r / tan(a - b), r) and horizon >=
(r / tan(a - b) - D) / speed. A level D435 in a 2.5 m pipe: 4.5 m ahead, radius 5.2 m, 3.3 s
at 1 m/s (with radius 5 m the top and bottom of the sections stay empty and G jumps vertically).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from tunnel_common.errors import InputError
from tunnel_common.params import Param, ParamSet
from tunnel_perception import kernels
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.voxel_cloud import GRID_ROTATION

#: Pixel tiles of an organized cloud: each gets its own sample stride and free-space depths.
TILE = 8
#: The free-space tolerance along a ray grows with the incidence as 1 / cos, up to this factor.
MAX_SECANT = 3.0
#: Bricks per voxel of the cap: max_voxels // VOXELS_PER_BRICK bricks (a surface fills 16 of a
#: brick's 64 voxels on average; scattered returns fewer, and then the bricks bound the memory).
VOXELS_PER_BRICK = 8
#: A cloud that is not a pinhole image (no free-space test) is tried again after this many frames.
PINHOLE_RETRY = 30
#: Cameras (image size and mount) whose interleave phase and pinhole the map keeps.
MAX_CAMERAS = 16
#: Frames whose stamps the map remembers (a voxel not met for this many frames has expired).
STAMP_RING = 1 << 16
#: The worst-case memory of a map (its table, allocated at construction) stays below this.
MEMORY_BUDGET_BYTES = 200_000_000
_GRID_TO_MAP = np.ascontiguousarray(GRID_ROTATION.T)


def _bricks_for(max_voxels: int) -> int:
    return max(kernels.BRICK_VOXELS, max_voxels // VOXELS_PER_BRICK)


def worst_case_bytes(max_voxels: int) -> int:
    """The memory of a map capped at ``max_voxels``: its table (allocated whole at construction,
    the operating system commits the pages as the bricks fill) and the ring of frame stamps."""
    bricks = _bricks_for(max_voxels)
    slots = 1 << (2 * bricks - 1).bit_length()
    per_brick = 8 + 3 * 4 + 8 + kernels.BRICK_VOXELS * (4 * 4 + 4)
    return slots * 16 + bricks * per_brick + STAMP_RING * 8


#: The largest max_voxels within MEMORY_BUDGET_BYTES.
MAX_VOXELS_LIMIT = 1_150_000
assert worst_case_bytes(MAX_VOXELS_LIMIT) <= MEMORY_BUDGET_BYTES < worst_case_bytes(MAX_VOXELS_LIMIT + 50_000)

LOCAL_MAP_PARAMS = ParamSet(
    "local map",
    (
        Param("voxel_size", 0.05, "voxel of the map (its centroids are W_s of step 1)", "m", greater_than=0.0),
        Param("map_radius", 5.0, "voxels farther than this from the vehicle are dropped", "m", greater_than=0.0),
        Param("map_horizon", 3.0, "voxels not seen for this long are dropped (0: the map is the latest frame)", "s",
              at_least=0.0),
        Param("map_max_voxels", 500_000, "hard cap on the voxels held (the oldest bricks are evicted)", at_least=1,
              at_most=MAX_VOXELS_LIMIT),
        Param("map_sample_spacing", 0.5, "organized clouds are sampled so that samples lie at most this many voxels "
              "apart on the surface (per-tile stride from the measured pixel footprint)", greater_than=0.0,
              at_most=1.0),
        Param("map_max_stride", 8, "largest sample stride in pixels", choices=(1, 2, 4, 8)),
        Param("map_interleave", 3, "each frame registers the pixel tiles of every n-th row and column of tiles, "
              "in turn: n*n frames register the whole image (1: every frame all of it; horizon 0 forces 1)",
              at_least=1, at_most=4),
        Param("map_free_space", True, "voxels that the newest frame sees through (or up to) are dropped"),
        Param("map_free_space_tolerance", 0.15, "a voxel farther than this behind the surface the newest frame sees "
              "(along the surface normal) is occluded, kept", "m", at_least=0.0),
    ),
)


@dataclass(frozen=True)
class LocalMapStats:
    """Counts since the map was made (points are samples of the clouds)."""

    frames: int = 0
    points_added: int = 0
    points_nonfinite: int = 0  # NaN / Inf
    points_out_of_range: int = 0  # beyond the radius / the insert's max_range (or the key range)
    expired_horizon: int = 0  # voxels not seen for horizon_s
    expired_radius: int = 0  # voxels left behind farther than the radius
    freed: int = 0  # voxels the newest frame showed as free space (or re-observed elsewhere)
    evicted: int = 0  # voxels dropped by the max_voxels cap (oldest bricks first)
    truncated_frames: int = 0  # frames whose own voxels alone exceeded the cap (the rest dropped)
    clears: int = 0


def _pose(R: Any, t: Any) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) as C-contiguous float64 copies (the kernels' array types), checked: finite, R a
    rotation (orthonormal within 1e-5, det +1). Plain float arithmetic: numpy's checks cost
    tens of microseconds a call."""
    R = np.array(R, dtype=np.float64)
    t = np.array(t, dtype=np.float64)
    if R.shape != (3, 3) or t.size != 3:
        raise InputError(f"a pose is a (3, 3) rotation and a 3-vector, got shapes {R.shape} and {t.shape}")
    t = t.reshape(3)
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    if not all(math.isfinite(x) for x in (a, b, c, d, e, f, g, h, i, *t.tolist())):
        raise InputError("pose is not finite")
    rows = ((a, b, c), (d, e, f), (g, h, i))
    gram = max(abs(sum(x * y for x, y in zip(rows[m], rows[n], strict=True)) - (m == n))
               for m in range(3) for n in range(m, 3))
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if gram > 1e-5 or det < 0:
        raise InputError("pose rotation is not a rotation matrix (orthonormal, det +1)")
    return R, t


def fit_pinhole(points: np.ndarray) -> np.ndarray | None:
    """(fx, fy, cx, cy) of an organized (H, W, 3) cloud whose pixel (row v, column u) holds a
    point on the pinhole ray ((u - cx) / fx, (v - cy) / fy, 1), fitted to its finite points (a
    32 x 32 lattice); None when it is not such a cloud (a residual above 0.25 px, too few or
    too clustered returns)."""
    h, w = points.shape[:2]
    sv, su = max(1, h // 32), max(1, w // 32)
    sub = np.asarray(points[::sv, ::su], dtype=np.float64)
    rows, cols = np.arange(0, h, sv)[:, None], np.arange(0, w, su)[None, :]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(sub).all(axis=2) & (sub[..., 2] > 1e-6)
    if ok.sum() < 16:
        return None
    z = sub[..., 2][ok]
    out = []
    for ray, pix in ((sub[..., 0][ok] / z, np.broadcast_to(cols, ok.shape)[ok]),
                     (sub[..., 1][ok] / z, np.broadcast_to(rows, ok.shape)[ok])):
        if np.unique(pix).size < 4:
            return None
        design = np.column_stack([ray, np.ones_like(ray)])
        (f, c), *_ = np.linalg.lstsq(design, pix.astype(np.float64), rcond=None)
        if not (f > 0) or np.abs(design @ (f, c) - pix).max() > 0.25:
            return None
        out.append((f, c))
    (fx, cx), (fy, cy) = out
    return np.array([fx, fy, cx, cy])


@dataclass
class _Carve:
    """One view's evidence for the free-space test: where its optical frame is in the map,
    its pinhole and the deepest return of each tile."""

    P: np.ndarray  # (3, 4): grid coordinates -> its optical frame
    intr: np.ndarray
    dims: tuple[int, ...]  # width, height, tiles across, tile, interleave, phase_r, phase_c
    depth: np.ndarray  # (tiles, 2) float32: smallest and largest depth of each tile's returns


class LocalMap:
    """A bounded voxel map in the world frame ``map`` around the vehicle (module docstring)."""

    def __init__(self, voxel_size: float = 0.05, radius: float = 5.0, horizon_s: float = 3.0,
                 max_voxels: int = 500_000, *, sample_spacing: float = 0.5, max_stride: int = 8,
                 interleave: int = 3, free_space: bool = True, free_space_tolerance: float = 0.15):
        p = LOCAL_MAP_PARAMS.validate({
            "voxel_size": voxel_size, "map_radius": radius, "map_horizon": horizon_s, "map_max_voxels": max_voxels,
            "map_sample_spacing": sample_spacing, "map_max_stride": max_stride, "map_interleave": interleave,
            "map_free_space": free_space, "map_free_space_tolerance": free_space_tolerance})
        self.voxel = p["voxel_size"]
        self.radius = p["map_radius"]
        self.horizon_s = p["map_horizon"]
        self.max_voxels = p["map_max_voxels"]
        self.spacing = p["map_sample_spacing"] * self.voxel
        self.max_stride = p["map_max_stride"]
        self.interleave = 1 if self.horizon_s == 0 else p["map_interleave"]
        self.free_space = p["map_free_space"]
        self.tolerance = p["map_free_space_tolerance"]
        self._table = kernels.new_map_table(_bricks_for(self.max_voxels))
        self._state = np.zeros(2, dtype=np.int64)  # bricks, voxels in use
        self._ring = np.zeros(STAMP_RING)  # stamp of frame f at f % STAMP_RING
        self._frame = 0
        self._newest: float | None = None
        self._last_pose: tuple[np.ndarray, np.ndarray] | None = None
        self._intrinsics: dict[tuple, tuple[np.ndarray | None, int]] = {}  # camera -> (pinhole, frame fitted)
        self._views_seen: dict[tuple, int] = {}  # camera -> frames registered (its interleave phase)
        self._counts = np.zeros(3, dtype=np.int64)  # scratch of the kernels
        self._stats = LocalMapStats()
        kernels.warm_up_local_map()

    @staticmethod
    def from_params(params: Mapping[str, Any] | None = None) -> LocalMap:
        """A map from :data:`LOCAL_MAP_PARAMS` values (other names ignored: the perception set)."""
        p = LOCAL_MAP_PARAMS.validate({k: v for k, v in (params or {}).items() if k in LOCAL_MAP_PARAMS.names})
        return LocalMap(p["voxel_size"], p["map_radius"], p["map_horizon"], p["map_max_voxels"],
                        sample_spacing=p["map_sample_spacing"], max_stride=p["map_max_stride"],
                        interleave=p["map_interleave"], free_space=p["map_free_space"],
                        free_space_tolerance=p["map_free_space_tolerance"])

    # -- state -----------------------------------------------------------------------------

    def __len__(self) -> int:
        """Voxels held."""
        return int(self._state[1])

    @property
    def bricks(self) -> int:
        """Bricks in use (of max_voxels // VOXELS_PER_BRICK)."""
        return int(self._state[0])

    @property
    def memory_bytes(self) -> int:
        """Bytes of the map's arrays (allocated for the cap at construction: the worst case)."""
        return int(sum(a.nbytes for a in self._table) + self._ring.nbytes)

    @property
    def worst_case_bytes(self) -> int:
        return worst_case_bytes(self.max_voxels)

    @property
    def stamp_span(self) -> tuple[float, float] | None:
        """(oldest, newest) stamp of the voxels held; None when empty."""
        if self._state[1] == 0:
            return None
        lo, hi = kernels.map_stamp_span(self._table, self._state, self._frame, self._ring)
        return float(lo), float(hi)

    @property
    def stats(self) -> LocalMapStats:
        return self._stats

    @property
    def last_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The pose (R_map_base, t_map_base) of the last insert (for :func:`pose_jump`)."""
        return self._last_pose

    @property
    def newest_stamp(self) -> float | None:
        return self._newest

    def clear(self) -> None:
        """Drop every voxel (e.g. on a relocalisation: :func:`pose_jump`)."""
        self._table[0][:, 0] = kernels.EMPTY
        self._state[:] = 0
        self._newest = None
        self._last_pose = None
        self._stats = replace(self._stats, clears=self._stats.clears + 1)

    # -- insert ----------------------------------------------------------------------------

    def insert(self, views: Sequence[CloudView], R_map_base: Any, t_map_base: Any, stamp: float,
               max_range: float | None = None) -> int:
        """Register one frame (the clouds of ``views``, taken at ``stamp``, the vehicle at pose
        (R_map_base, t_map_base) at that stamp) and expire what it outdates. Points farther than
        the radius (or ``max_range``) from the vehicle, and NaN/Inf, are dropped. Returns the
        number of points registered."""
        R, t = _pose(R_map_base, t_map_base)
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise InputError(f"frame stamp {stamp} is not finite")
        reach = self.radius
        if max_range is not None:
            if not float(max_range) > 0:
                raise InputError(f"max_range = {max_range} must be > 0")
            reach = min(reach, float(max_range))
        self._frame += 1
        self._ring[self._frame % STAMP_RING] = stamp
        now = stamp if self._newest is None else max(self._newest, stamp)
        counts = self._counts
        counts[:] = 0
        added, truncated, evicted = 0, False, 0
        carves: list[_Carve] = []
        for view in views:
            k, cut, gone, carve = self._insert_view(view, R, t, reach)
            added += k
            truncated |= cut
            evicted += gone
            if carve is not None:
                carves.append(carve)
        nonfinite, far = int(counts[0]), int(counts[1])
        counts[:] = 0
        kernels.map_sweep(self._frame, 1, self._ring, now, self.horizon_s, t, self.radius ** 2,
                          self.voxel, _GRID_TO_MAP, *self._carve_arrays(carves), self.tolerance, MAX_SECANT,
                          self._table, self._state, counts)
        s = self._stats
        self._stats = replace(s, frames=s.frames + 1, points_added=s.points_added + added,
                              points_nonfinite=s.points_nonfinite + nonfinite,
                              points_out_of_range=s.points_out_of_range + far,
                              expired_horizon=s.expired_horizon + int(counts[0]),
                              expired_radius=s.expired_radius + int(counts[1]), freed=s.freed + int(counts[2]),
                              evicted=s.evicted + evicted, truncated_frames=s.truncated_frames + int(truncated))
        self._newest = now
        self._last_pose = (R.copy(), t.copy())
        return added

    def _insert_view(self, view: CloudView, R: np.ndarray, t: np.ndarray,
                     reach: float) -> tuple[int, bool, int, _Carve | None]:
        pts = view.points
        if pts.ndim not in (2, 3) or pts.shape[-1] < 3:
            raise InputError(f"a cloud is (N, 3) or (H, W, 3), got shape {pts.shape}")
        R_bo = np.asarray(view.R, dtype=np.float64)
        t_bo = np.asarray(view.t, dtype=np.float64).reshape(3)
        R_mo, t_mo = R @ R_bo, R @ t_bo + t
        A = np.ascontiguousarray(GRID_ROTATION @ R_mo / self.voxel)
        b = GRID_ROTATION @ t_mo / self.voxel + float(kernels.MAP_KEY_OFFSET)
        c_cam = R_bo.T @ (-t_bo)  # the vehicle in the camera frame
        organized = pts.ndim == 3 and min(pts.shape[:2]) > 1
        if pts.dtype != np.float32 or not pts.dtype.isnative:
            pts = pts.astype(np.float32)
        if organized:
            h, w = pts.shape[:2]
            flat, tile = pts.reshape(h * w, -1)[:, :3], TILE
        else:
            flat = pts.reshape(-1, pts.shape[-1])[:, :3]
            h, w, tile = 1, flat.shape[0], 1
        tw, th = -(-w // tile), -(-h // tile)
        n_tiles = tw * th
        depth = np.empty((n_tiles if organized else 1, 2), dtype=np.float32)
        key = ((h, w), R_bo.tobytes(), t_bo.tobytes())  # the camera
        interleave, phase = 1, 0
        if organized:
            if len(self._views_seen) > MAX_CAMERAS:  # mounts that change every frame: no memory of them
                self._views_seen.clear()
                self._intrinsics.clear()
            count = self._views_seen.get(key, 0)
            self._views_seen[key] = count + 1
            interleave, phase = self.interleave, count % self.interleave ** 2  # each camera on its own
        phase_r, phase_c = phase % interleave, (phase // interleave + phase) % interleave
        added, start, resume, truncated, evicted = 0, 0, 0, False, 0
        while start < n_tiles:
            start, resume, k = kernels.map_insert_tiles(
                flat, w, h, tile, start, resume, self.max_stride if organized else 1, self.spacing, interleave,
                phase_r, phase_c, A, b, c_cam, reach * reach, self._frame, self._frame, self._table,
                self._state, self.max_voxels, depth, self._counts)
            added += k
            if start < n_tiles:
                gone = self._evict()
                evicted += gone
                if not gone:  # the frame alone fills the map: its remaining tiles are dropped
                    truncated = True
                    depth[start:] = np.nan
                    break
        carve = None
        if organized and self.free_space:
            intr = self._pinhole(key, flat, w, h)
            if intr is not None:
                R_om = R_mo.T  # grid q -> optical: R_om (G^T q - t_mo)
                P = np.hstack([R_om @ _GRID_TO_MAP, -(R_om @ t_mo)[:, None]])
                carve = _Carve(P, intr, (w, h, tw, tile, interleave, phase_r, phase_c), depth)
        return added, truncated, evicted, carve

    def _pinhole(self, key: tuple, flat: np.ndarray, w: int, h: int) -> np.ndarray | None:
        """The view's pinhole: fitted once per camera (image size and mount) and checked every
        frame on a 5 x 5 lattice of its points (a cloud that is not a pinhole image is tried
        again every PINHOLE_RETRY frames)."""
        intr, tried = self._intrinsics.get(key, (None, -PINHOLE_RETRY))
        if intr is not None and kernels.pinhole_residual(flat, w, h, intr, 5) <= 0.5:
            return intr
        if intr is None and self._frame - tried < PINHOLE_RETRY:
            return None
        intr = fit_pinhole(flat.reshape(h, w, 3))
        self._intrinsics[key] = (intr, self._frame)
        return intr

    @staticmethod
    def _carve_arrays(carves: list[_Carve]) -> tuple[np.ndarray, ...]:
        v = len(carves)
        tiles = max((c.depth.shape[0] for c in carves), default=1)
        P = np.empty((v, 3, 4))
        intr = np.empty((v, 4))
        dims = np.empty((v, 7), dtype=np.int64)
        depth = np.full((v, tiles, 2), np.nan, dtype=np.float32)
        for i, c in enumerate(carves):
            P[i], intr[i], dims[i] = c.P, c.intr, c.dims
            depth[i, :c.depth.shape[0]] = c.depth
        return P, intr, dims, depth

    def _evict(self) -> int:
        """Evict the oldest bricks not met by the current frame, a batch of 1/16 of the bricks;
        returns the voxels evicted (0: nothing to evict)."""
        nb = int(self._state[0])
        last = self._table[4][:nb]
        old = last[last != self._frame]
        if old.size == 0:
            return 0
        k = min(old.size, max(1, self._table[1].size // 16))
        threshold = int(np.partition(old, k - 1)[k - 1])
        return int(kernels.map_evict(threshold, self._frame, k, self._table, self._state))

    # -- query -----------------------------------------------------------------------------

    def cloud(self, R_map_base: Any, t_map_base: Any, max_range: float,
              heading: np.ndarray | None = None, band: tuple[float, float] | None = None) -> np.ndarray:
        """(N, 3) float64 voxel centroids in base_link for the vehicle at (R_map_base,
        t_map_base), within ``max_range`` of it and, with ``heading`` F (base_link) and
        ``band`` = (lo, hi), with a distance p . F ahead in [lo, hi]."""
        R, t = _pose(R_map_base, t_map_base)
        if not float(max_range) >= 0:
            raise InputError(f"max_range = {max_range} must be >= 0")
        if (heading is None) != (band is None):
            raise InputError("the band crop needs both heading and band")
        F = np.zeros(3)
        lo = hi = 0.0
        if heading is not None and band is not None:
            F = np.asarray(heading, dtype=np.float64).reshape(3)
            norm = float(np.linalg.norm(F))
            if not (math.isfinite(norm) and norm > 1e-9):
                raise InputError(f"heading {F.tolist()} must be a finite non-zero vector")
            F = F / norm
            lo, hi = float(band[0]), float(band[1])
            if not lo <= hi:
                raise InputError(f"band ({lo:g}, {hi:g}) needs lo <= hi")
        M = np.ascontiguousarray(R.T @ _GRID_TO_MAP)
        o = -(R.T @ t)
        return kernels.map_query(self._table, self._state, self.voxel, M, o, float(max_range), F, lo, hi,
                                 heading is not None)


def pose_jump(prev_pose: tuple[Any, Any], pose: tuple[Any, Any], dt: float, max_speed: float, max_rate: float, *,
              position_slack: float = 0.05, angle_slack: float = 0.05) -> str | None:
    """Why ``pose`` cannot follow ``prev_pose`` after ``dt`` seconds by motion (at most
    ``max_speed`` m/s and ``max_rate`` rad/s, plus the slacks for pose noise), or None when it
    can: a relocalisation (or a clock reset) after which the caller clears the map. Poses are
    (R_map_base, t_map_base)."""
    R0, t0 = (np.asarray(x, dtype=np.float64) for x in prev_pose)
    R1, t1 = (np.asarray(x, dtype=np.float64) for x in pose)
    if not all(np.isfinite(a).all() for a in (R0, t0, R1, t1)):
        return "pose is not finite"
    if not math.isfinite(dt) or dt < 0:
        return f"time went backwards (dt = {dt:.3f} s)"
    moved = float(np.linalg.norm(t1.reshape(3) - t0.reshape(3)))
    allowed = max_speed * dt + position_slack
    if moved > allowed:
        return (f"position jumped {moved:.2f} m in {dt:.3f} s (motion explains <= {allowed:.2f} m at "
                f"{max_speed:g} m/s)")
    turned = math.acos(max(-1.0, min(1.0, (float(np.trace(R0.T @ R1)) - 1.0) / 2.0)))
    allowed = max_rate * dt + angle_slack
    if turned > allowed:
        return (f"attitude jumped {math.degrees(turned):.1f} deg in {dt:.3f} s (motion explains <= "
                f"{math.degrees(allowed):.1f} deg at {max_rate:g} rad/s)")
    return None
