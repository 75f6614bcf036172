"""Step 1 of 5.4.2 (the downsampled cloud W_s) built only where steps 3-7 look.

The paper voxel-downsamples the whole cloud (PCL VoxelGrid; our reference: Open3D), but the
robust algorithm only ever uses W_s in three places: the section slabs of step 3, and the
neighbourhoods of the candidate points for the clearance of step 5/7 and the normals of step 6.
:class:`LazyVoxelCloud` voxelises those regions, from the full-resolution points, so its W_s
there is the same as the reference's:

1. Each organized camera view is cut into ``block`` x ``block`` pixel blocks, each bounded by
   five sample pixels (its four corners and its centre). Unorganized clouds use blocks of one
   point (the point itself is the sample and the only pixel).
2. A region (:meth:`LazyVoxelCloud.add_slabs`, :meth:`LazyVoxelCloud.add_balls`) is grown by one
   voxel (its extent along F for a slab, its diagonal for a ball), and selects the blocks whose
   samples come within ``margin`` of it (the margin covers the extent of a block). Every pixel of
   a newly selected block is added to the voxel grid (range-cropped): an added point is a real
   point of the cloud, so it never makes a voxel wrong, and a voxel holding a point outside the
   grown region has its centroid outside the region (the voxel is smaller than the growth), so
   the extra points of a block never reach a centroid the steps use. Unorganized clouds add the
   points inside the grown region.
3. Voxels accumulate sums and counts (:class:`VoxelGrid`), so blocks added later complete the
   voxels they share with earlier ones: every voxel whose centroid lies in a region holds all its
   points, i.e. it equals the whole-cloud voxel.

The hot path is one compiled pass (:func:`tunnel_perception.kernels.accumulate_image_blocks`, numba)
over the pixels of the newly selected blocks, reading the decoded float32 records in place (any
point step): each point is transformed in float64 to voxel units, range-cropped (which also
drops NaN/Inf) and added to the grid's hash table of voxel sums and counts; every point is
placed in float64, so its voxel is the one of the float64 reference grid.

The voxel grid is anchored at multiples of ``voxel`` in grid coordinates (floor(q / voxel),
q = GRID_ROTATION @ p), the same grid as :func:`tunnel_perception.reference.reference_downsample`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from tunnel_perception import kernels
from tunnel_perception.cloud_ops import CloudView, sq_norms

#: Axes of the voxel grid in base_link (q = GRID_ROTATION @ p): base_link x, y, z become the
#: grid directions (1, -1, 0)/sqrt2, (1, 1, -2)/sqrt6 and (1, 1, 1)/sqrt3. A voxel grid counts
#: |n|_1 / voxel^2 voxels per unit area of a surface with normal n (1 for a surface parallel to
#: voxel faces, up to sqrt3 on a diagonal), so with base_link-aligned voxels the flat floor, the
#: vertical walls and the ceiling of a level-flying vehicle would weigh up to 1.7 times less than
#: a curved roof, and a wall lying near a voxel face would fall into one or two voxel layers at
#: random: the section centroids would move by centimetres. In this grid floors, walls and
#: ceilings all weigh 1.56-1.73.
GRID_ROTATION = np.array([[1 / np.sqrt(2), 1 / np.sqrt(6), 1 / np.sqrt(3)],
                          [-1 / np.sqrt(2), 1 / np.sqrt(6), 1 / np.sqrt(3)],
                          [0.0, -2 / np.sqrt(6), 1 / np.sqrt(3)]])


def _sort_keys(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, keys[order]). The keys are ranked into few bits and packed with the index into
    one int64, whose plain sort is several times faster than an argsort."""
    n = keys.size
    lo, hi = int(keys.min()), int(keys.max())
    idx_bits = max(1, int(n - 1).bit_length())
    if hi - lo < (1 << (63 - idx_bits)):
        packed = ((keys.astype(np.int64) - lo) << idx_bits) | np.arange(n, dtype=np.int64)
        packed.sort()
        order = packed & ((1 << idx_bits) - 1)
        return order, (packed >> idx_bits) + lo
    order = np.argsort(keys)
    return order, keys[order].astype(np.int64)


class VoxelGrid:
    """Sums and counts of the points of each occupied voxel; points can be added in batches and
    the centroids (the voxel grid filter's output) read at any time. Voxels are floor(q / voxel)
    in grid coordinates q = GRID_ROTATION @ p; the points must lie within ``extent`` of
    ``centre`` (base_link; farther ones are clipped into the border voxels, which lie wholly
    outside that sphere). Voxel coordinates are kept relative to ``origin`` (``bits`` per axis,
    one integer key per voxel) and the sums as the points' offsets from their voxel's corner
    (in voxels): small numbers. The voxels live in a hash table (:mod:`tunnel_perception.kernels`),
    in the order they were first met. ``expected`` voxels (e.g. the previous frame's count) fit
    without growing the table."""

    def __init__(self, voxel: float, centre: np.ndarray | None = None, extent: float = 1e5, expected: int = 0):
        self.voxel = voxel
        self.centre = np.zeros(3) if centre is None else np.asarray(centre, dtype=float).reshape(3)
        self.centre_grid = GRID_ROTATION @ self.centre
        self.extent = extent
        if voxel > 0:
            self.origin = np.floor((self.centre_grid - extent) / voxel).astype(np.int64) - 2
            self.bits = min(21, int(np.ceil(2 * extent / voxel) + 6).bit_length())
            self._origin64 = self.origin.astype(np.float64)
            self._table = kernels.new_table(max(_TABLE_MIN, 1 << int(2.5 * expected).bit_length()))
        self._n = 0
        self._plain: tuple[np.ndarray, np.ndarray] = (np.empty((3, 0)), np.empty(0))  # voxel <= 0: the points
        self._centroids: np.ndarray | None = np.empty((0, 3))

    def __len__(self) -> int:
        return self._n

    @property
    def sums(self) -> np.ndarray:
        """(3, M) sums of the points' offsets from their voxel's corner, in voxels (voxel <= 0:
        the grid coordinates of the points)."""
        if self.voxel <= 0:
            return self._plain[0]
        return self._table[3][:self._n, :3].T

    @property
    def counts(self) -> np.ndarray:
        """(M,) float64 point counts."""
        if self.voxel <= 0:
            return self._plain[1]
        return self._table[3][:self._n, 3]

    def add(self, points: np.ndarray) -> None:
        """Add (N, 3) base_link points."""
        self.add_grid_columns(GRID_ROTATION @ np.asarray(points, dtype=np.float64).T)

    def voxel_coordinates(self, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(keys, cells) of a (3, N) array of voxel-unit coordinates relative to ``origin``
        (u = q / voxel - origin): the integer part clipped to the grid packed into one key per
        point, and the integer part (unclipped; NaN for NaN)."""
        top = (1 << self.bits) - 1
        with np.errstate(invalid="ignore"):  # NaN/Inf: clipped into a border voxel
            cell = np.floor(cols)
            ijk = cell.astype(np.int64)
        np.clip(ijk, 0, top, out=ijk)
        key = ijk[0] << (2 * self.bits)
        key |= ijk[1] << self.bits
        key |= ijk[2]
        return key, cell

    def add_grid_columns(self, cols: np.ndarray) -> None:
        """Add points given as a (3, N) array of grid coordinates (float32 or float64)."""
        n = cols.shape[1]
        if n == 0:
            return
        if self.voxel <= 0:  # no downsampling: every point is its own "voxel"
            sums, counts = self._plain
            self._plain = np.concatenate([sums, cols], axis=1), np.concatenate([counts, np.ones(n)])
            self._n = self._plain[1].size
            self._centroids = None
            return
        u = np.asarray(cols, dtype=np.float64) * (1.0 / self.voxel) - self.origin[:, None].astype(np.float64)
        key, cell = self.voxel_coordinates(u)
        np.clip(cell, 0, (1 << self.bits) - 1, out=cell)  # points outside the grid: in a border voxel
        self.add_voxel_sums(key, np.subtract(u, cell, out=u), None)

    def _reserve(self, more: int) -> None:
        """Room in the table for ``more`` new voxels (load at most one half)."""
        cap = self._table[0].size
        need = 2 * (self._n + more)
        if need > cap:
            while cap < need:
                cap *= 4
            self._table = kernels.rehash(*self._table, self._n, cap)

    def add_voxel_sums(self, keys: np.ndarray, offsets: np.ndarray, counts: np.ndarray | None) -> None:
        """Add partial voxels: their keys, (3, K) sums of the points' offsets from the voxel
        corner and point counts (None: one point each)."""
        if keys.size == 0:
            return
        self._reserve(keys.size)
        c = np.ones(keys.size) if counts is None else np.asarray(counts, dtype=np.float64)
        self._n = kernels.add_sums(np.ascontiguousarray(keys, dtype=np.int64),
                                   np.ascontiguousarray(offsets, dtype=np.float64), c, *self._table, self._n)
        self._centroids = None

    def accumulate_image_blocks(self, pts: np.ndarray, w: int, h: int, bsz: int, blocks: np.ndarray,
                                A: np.ndarray, b: np.ndarray, c: np.ndarray, r2: float) -> int:
        """Add the points of the (ascending) ``bsz`` x ``bsz`` blocks of an h x w image (camera
        frame; an unorganized cloud: a 1 x N image of 1 x 1 blocks) within sqrt(r2) of c, placed
        by u = A p + b (voxel units relative to ``origin``), in one compiled pass
        (:func:`tunnel_perception.kernels.accumulate_image_blocks`). Returns the number of points
        added."""
        start, added = 0, 0
        while start < blocks.size:
            self._reserve(bsz * bsz)
            start, self._n, k = kernels.accumulate_image_blocks(pts, w, h, bsz, blocks, start, A, b, c, r2,
                                                                self.bits, *self._table, self._n)
            added += k
            if start < blocks.size:  # stopped before overfilling the table: grow it
                self._reserve(self._table[0].size // 2)
        if added:
            self._centroids = None
        return added

    @property
    def centroids(self) -> np.ndarray:
        """(M, 3) base_link centroid of each occupied voxel."""
        if self._centroids is None:
            if self.voxel <= 0:
                self._centroids = np.ascontiguousarray((GRID_ROTATION.T @ (self.sums / self.counts)).T)
            else:
                _, _, dkeys, dacc = self._table
                self._centroids = kernels.voxel_centroids(dkeys, dacc, self._n, self.bits, self._origin64,
                                                          self.voxel, _GRID_TO_BASE)
        return self._centroids


_GRID_TO_BASE = np.ascontiguousarray(GRID_ROTATION.T)

#: Initial slots of a VoxelGrid's hash table (grown by 4x when half full).
_TABLE_MIN = 1 << 14


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroid of the points of every occupied voxel of size ``voxel`` (the voxel grid filter of
    step 1; it also evens out the density that would bias the section centroids of step 4): the
    (M, 3) centroids of an (N, 3) base_link cloud on :class:`VoxelGrid`'s grid, in one go (one sort
    of int64 keys, absolute sums by ``np.bincount``). ``voxel`` <= 0 returns the points unchanged."""
    if voxel <= 0 or points.shape[0] == 0:
        return points
    q = GRID_ROTATION @ np.asarray(points, dtype=np.float64).T
    lo = np.floor(np.fmin.reduce(q, axis=1) / voxel) - 1.0
    idx = (np.floor(q * (1.0 / voxel)) - lo[:, None]).astype(np.int64)
    bits = max(1, int(idx.max()).bit_length())
    if 3 * bits > 63:  # a far outlier: the general grid
        grid = VoxelGrid(voxel, np.zeros(3), float(np.abs(points).max()) + voxel)
        grid.add(points)
        return grid.centroids
    key = (idx[0] << (2 * bits)) | (idx[1] << bits) | idx[2]
    order, k = _sort_keys(key)
    new = np.empty(k.size, dtype=bool)
    new[0] = True
    np.not_equal(k[1:], k[:-1], out=new[1:])
    ids = np.empty(k.size, dtype=np.intp)
    ids[order] = np.cumsum(new) - 1
    nv = int(ids[order[-1]] + 1)
    counts = np.bincount(ids, minlength=nv)
    sums = np.stack([np.bincount(ids, weights=q[j], minlength=nv) for j in range(3)])
    return np.ascontiguousarray((GRID_ROTATION.T @ (sums / counts)).T)


#: Superblocks of _SUPER x _SUPER blocks cull the blocks a ball can reach.
_SUPER = 8


@lru_cache(maxsize=8)
def _superblocks(bh: int, bw: int) -> tuple[np.ndarray, int, int]:
    """The block indices of every superblock ((sh*sw, _SUPER^2), -1 past the edge), sh, sw."""
    S = _SUPER
    sh, sw = -(-bh // S), -(-bw // S)
    r = np.arange(sh)[:, None, None, None] * S + np.arange(S)[None, None, :, None]
    c = np.arange(sw)[None, :, None, None] * S + np.arange(S)[None, None, None, :]
    members = np.where((r < bh) & (c < bw), r * bw + c, -1).reshape(sh * sw, S * S).astype(np.intp)
    members.flags.writeable = False
    return members, sh, sw


@lru_cache(maxsize=8)
def _block_layout(h: int, w: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel indices of an h x w image cut into b x b blocks (shared by all frames of a size):
    the corner samples ((bh+1) x (bw+1)), the centre samples (bh x bw), and the pixels of each
    block ((bh*bw, b*b), row-major inside the block; -1 beyond the image edge)."""
    bh, bw = -(-h // b), -(-w // b)
    rows = np.minimum(np.arange(bh + 1) * b, h - 1)
    cols = np.minimum(np.arange(bw + 1) * b, w - 1)
    rows_m = np.minimum(np.arange(bh) * b + b // 2, h - 1)
    cols_m = np.minimum(np.arange(bw) * b + b // 2, w - 1)
    corners = (rows[:, None] * w + cols[None, :]).ravel()
    centres = (rows_m[:, None] * w + cols_m[None, :]).ravel()
    r = (np.arange(bh)[:, None, None, None] * b + np.arange(b)[None, None, :, None])  # (bh, 1, b, 1)
    c = (np.arange(bw)[None, :, None, None] * b + np.arange(b)[None, None, None, :])  # (1, bw, 1, b)
    pix = np.where((r < h) & (c < w), r * w + c, -1).reshape(bh * bw, b * b).astype(np.intp)
    for a in (corners, centres, pix):
        a.flags.writeable = False
    return corners.astype(np.intp), centres.astype(np.intp), pix


def _merge_intervals(centres: np.ndarray, half: float) -> list[tuple[float, float]]:
    """The union of the intervals [D - half, D + half] as disjoint sorted intervals."""
    out: list[tuple[float, float]] = []
    for D in np.sort(np.asarray(centres, dtype=float)):
        lo, hi = D - half, D + half
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def _in_intervals(s: np.ndarray, intervals: list[tuple[float, float]]) -> np.ndarray:
    """Whether each value lies in one of the intervals."""
    sel = np.zeros(s.shape, dtype=bool)
    for lo, hi in intervals:
        sel |= (s >= lo) & (s <= hi)
    return sel


class _ViewBlocks:
    """One camera view cut into pixel blocks (module docstring). Regions are moved into the
    camera frame, so the block tests run on the samples as decoded."""

    def __init__(self, view: CloudView, block: int, grid: VoxelGrid, max_range: float):
        pts = view.points
        self.R = np.asarray(view.R, dtype=np.float64)
        self.t = np.asarray(view.t, dtype=np.float64).reshape(3)
        c = grid.centre
        self.c_cam = self.R.T @ (c - self.t)  # the vehicle in this camera's frame
        self.max_range = max_range
        self.grid = grid
        if grid.voxel > 0:  # camera point p -> voxel units u = A p + b relative to the grid origin
            self.A64 = np.ascontiguousarray(GRID_ROTATION @ self.R / grid.voxel)
            self.b64 = np.ascontiguousarray(GRID_ROTATION @ self.t / grid.voxel - grid.origin)
        self.organized = pts.ndim == 3 and min(pts.shape[:2]) > 1 and block > 1  # a 1 x N image is a list
        if self.organized:
            h, w = pts.shape[:2]
            b = int(block)
            self.h, self.w, self.b = h, w, b
            self.bh, self.bw = -(-h // b), -(-w // b)
            if pts.dtype != np.float32 or not pts.dtype.isnative:  # the kernel reads native float32
                pts = pts.astype(np.float32)
            self.flat = pts.reshape(h * w, 3)
            corner_pix, centre_pix, self._pix = _block_layout(h, w, b)
            # samples as (3, rows, cols) arrays: element-wise work on long rows is fastest
            self.corners = kernels.gather_columns(self.flat, corner_pix).reshape(3, self.bh + 1, self.bw + 1)
            self.centres = kernels.gather_columns(self.flat, centre_pix).reshape(3, self.bh, self.bw)
            self._boxes: tuple[np.ndarray, ...] | None = None
            self.taken = np.zeros(self.bh * self.bw, dtype=bool)  # blocks added
        else:
            self.flat = np.ascontiguousarray(pts.reshape(-1, 3), dtype=np.float32)
            self.b = 1
            self.taken = np.zeros(self.flat.shape[0], dtype=bool)  # points added

    # -- regions ---------------------------------------------------------------------------

    def _select(self, blocks: np.ndarray) -> np.ndarray:
        """The blocks of a boolean selection not added before; they are marked added."""
        new = np.flatnonzero(blocks & ~self.taken)
        self.taken[new] = True
        return new

    def take_slabs(self, F: np.ndarray, distances: np.ndarray, half: float, margin: float) -> int:
        """Add the points with |(p - c) . F - D_i| <= half for some i to the grid (organized: of
        every block whose samples come within ``margin`` of that); returns how many."""
        f = self.R.T @ F  # s = (R p + t - c) . F = p . f + s0
        s0 = float((self.t - self.grid.centre) @ F)
        intervals = _merge_intervals(np.asarray(distances, dtype=float) - s0, half)
        if not self.organized:
            with np.errstate(invalid="ignore"):
                sel = _in_intervals(self.flat @ f.astype(np.float32), intervals)
            return self._accumulate(self._select(sel))
        sel = np.zeros(self.bh * self.bw, dtype=bool)
        kernels.blocks_near_slabs(self.corners, self.centres, f, np.array(intervals, dtype=np.float64).reshape(-1, 2),
                                  margin, self.taken, sel)
        return self._accumulate(self._select(sel))

    def _block_boxes(self) -> tuple[np.ndarray, ...]:
        """Axis-aligned boxes (camera frame) of the five samples of every block, (3, blocks) lo
        and hi; the boxes of superblocks of ``_SUPER`` x ``_SUPER`` blocks (3, superblocks) lo and
        hi, and the blocks of each superblock ((superblocks, _SUPER^2), -1 past the edge)."""
        if self._boxes is None:
            members, _, _ = _superblocks(self.bh, self.bw)
            self._boxes = (*kernels.block_boxes(self.corners, self.centres, members), members)
        return self._boxes

    def take_balls(self, centres: np.ndarray, radii: np.ndarray, margin: float) -> int:
        """Add the points within radii[j] of some centres[j] (base_link) to the grid (organized:
        of every block whose samples come within radii[j] + ``margin``); returns how many."""
        g_cam = (np.atleast_2d(centres) - self.t) @ self.R  # R^T (g - t) for each centre
        if not self.organized:
            sq = sq_norms(self.flat)
            sel = np.zeros(self.flat.shape[0], dtype=bool)
            with np.errstate(invalid="ignore"):
                for g, r in zip(g_cam, radii, strict=True):
                    sel |= _sq_distances(self.flat, g, sq) <= np.float32(r * r)
            return self._accumulate(self._select(sel))
        lo, hi, slo, shi, members = self._block_boxes()
        sel = np.zeros(lo.shape[1], dtype=bool)
        reach2 = (np.asarray(radii, dtype=np.float64) + margin) ** 2
        kernels.blocks_near_balls(lo, hi, slo, shi, members, self.taken, np.ascontiguousarray(g_cam, dtype=np.float64),
                                  reach2, sel)
        return self._accumulate(self._select(sel))

    # -- voxel sums ------------------------------------------------------------------------

    def _accumulate(self, blocks: np.ndarray) -> int:
        """Add the points of the (ascending) blocks (unorganized: point indices) to the grid,
        range-cropped. Returns the number of points added."""
        grid = self.grid
        if blocks.size == 0:
            return 0
        if grid.voxel <= 0:  # no voxel grid: the points themselves
            idx = self._pix[blocks].ravel() if self.organized else blocks
            pts = self.flat.take(idx[idx >= 0], axis=0)
            with np.errstate(invalid="ignore", over="ignore"):
                pts = pts[self._in_range(pts)].astype(np.float64)
            grid.add_grid_columns(GRID_ROTATION @ (pts @ self.R.T + self.t).T)
            return pts.shape[0]
        w, h, b = (self.w, self.h, self.b) if self.organized else (self.flat.shape[0], 1, 1)
        return grid.accumulate_image_blocks(self.flat, w, h, b, blocks, self.A64, self.b64, self.c_cam,
                                            self.max_range ** 2)

    def _in_range(self, pts: np.ndarray) -> np.ndarray:
        return sq_norms(pts - self.c_cam.astype(np.float32)) <= np.float32(self.max_range ** 2)


def _sq_distances(pts: np.ndarray, g: np.ndarray, sq: np.ndarray | None = None) -> np.ndarray:
    """|p - g|^2 for every row of a float32 (N, 3) array as |p|^2 - 2 p.g + |g|^2 (matrix-vector
    products; broadcasting ``pts - g`` over rows of three is several times slower)."""
    g32 = np.asarray(g, dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):  # Inf points (no return) give NaN: never selected
        if sq is None:
            sq = sq_norms(pts)
        return sq - 2.0 * (pts @ g32) + np.float32(g32 @ g32)


class StaticCloud:
    """A W_s that is complete already (the reference pipeline, or a cloud downsampled elsewhere)."""

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.n_added = self.points.shape[0]

    def add_slabs(self, F: np.ndarray, distances: np.ndarray, half_width: float) -> None:
        """Nothing to add: W_s is complete."""

    def add_balls(self, centres: np.ndarray, radius: float | np.ndarray) -> None:
        """Nothing to add: W_s is complete."""

    def clearance_bound(self, points: np.ndarray) -> np.ndarray:
        """No bound needed: W_s is complete."""
        return np.full(np.atleast_2d(points).shape[0], np.inf)


class LazyVoxelCloud:
    """W_s of step 1, voxelised region by region from the full-resolution clouds (module docstring);
    ``expected``: about how many voxels it will hold (sizes the table once)."""

    def __init__(self, views: Sequence[CloudView], voxel: float, c: np.ndarray, max_range: float, block: int = 4,
                 margin: float = 0.05, expected: int = 0):
        self.voxel = voxel
        self.c = np.asarray(c, dtype=np.float64)
        self.margin = margin
        self.grid = VoxelGrid(voxel, self.c, max_range, expected)
        self.views = [_ViewBlocks(v, block, self.grid, max_range) for v in views]
        self.n_added = 0

    @property
    def points(self) -> np.ndarray:
        """The voxel centroids of everything added so far (W_s where it has been built)."""
        return self.grid.centroids

    def _add(self, added: list[int]) -> None:
        self.n_added += int(sum(added))

    def slab_growth(self, F: np.ndarray) -> float:
        """The extent of a voxel along F: a voxel whose centroid lies within ``half_width`` of a
        section plane holds points within ``half_width`` + this of it."""
        return max(self.voxel, 0.0) * float(np.abs(GRID_ROTATION @ np.asarray(F, dtype=float)).sum())

    def add_slabs(self, F: np.ndarray, distances: np.ndarray, half_width: float) -> None:
        """Every point that can share a voxel with a centroid within ``half_width`` of a plane
        (p - c) . F = D_i: within half_width + the voxel's extent along F."""
        half = half_width + self.slab_growth(F)
        self._add([v.take_slabs(F, np.asarray(distances), half, self.margin) for v in self.views])

    def clearance_bound(self, points: np.ndarray) -> np.ndarray:
        """An upper bound of each point's clearance to W_s: the distance to the nearest voxel
        centroid so far (every voxel holds real points of the cloud, and its final centroid lies
        in it) plus one voxel diagonal (inf while nothing was added). Building W_s within
        (bound) of a point is enough for its exact clearance."""
        queries = np.ascontiguousarray(np.atleast_2d(points), dtype=np.float64)
        d = kernels.nearest_distances(self.grid.centroids, queries)
        return d + np.sqrt(3.0) * max(self.voxel, 0.0)

    def add_balls(self, centres: np.ndarray, radius: float | np.ndarray) -> None:
        """Every point that can share a voxel with a centroid within ``radius`` (one, or one per
        centre) of a centre: within radius + one voxel diagonal."""
        centres = np.atleast_2d(centres)
        if centres.shape[0]:
            radii = np.broadcast_to(np.asarray(radius, dtype=float), centres.shape[:1]) + np.sqrt(3.0) * max(
                self.voxel, 0.0)
            self._add([v.take_balls(centres, radii, self.margin) for v in self.views])
