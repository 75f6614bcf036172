"""Compiled (numba) kernels of the robust pipeline: step 1's voxelisation
(:func:`accumulate_image_blocks`, :func:`voxel_centroids`; :mod:`tunnel_perception.voxel_cloud`),
the block selection of steps 3-7 (:func:`block_boxes`, :func:`blocks_near_slabs`,
:func:`blocks_near_balls`), the clearances of steps 5 and 7 (:func:`nearest_distances`) and
step 6's neighbours and normals (:func:`knn_in_ball`, :func:`oriented_normals`,
:func:`mean_normal_near`), step 4's angular centroid (:func:`sector_mean`), the empty angles around a section
(:func:`largest_empty_run`) and the part of W_s near
step 8's path (:func:`near_segments`), and the shortest path through free space round clutter
(:func:`free_shortest_path`).

The voxel grid lives in a table owned by :class:`~tunnel_perception.voxel_cloud.VoxelGrid`:

- ``tkeys`` (cap,) int64 and ``tidx`` (cap,) int64: an open-addressing hash (linear probing;
  -1 = empty slot) from a voxel key to the voxel's index;
- ``dkeys`` (cap // 2,) int64 and ``dacc`` (cap // 2, 4) float64: the voxels, dense, in the
  order they were first met: key, and the sums of the points' offsets from the voxel's corner
  (in voxels) and the point count. The first ``n`` are occupied; the hash is at most half full.

Dense voxels keep the sums that the hot loop adds to compact (a few hundred kB, in the L2
cache) while the hash's random slots are only probed once per voxel and cache line.

:func:`accumulate_image_blocks` is the hot loop: one pass, in memory order, over the pixels of
the selected blocks of a camera view, each point (float32 camera frame, any strides: PointCloud2
records are read in place) transformed in float64 to voxel units u = A p + b, range-cropped (|p - c|^2 <= r2, which
also drops NaN/Inf), floored to its voxel (every point in float64: the voxel is the one of the
float64 reference grid), and added to the table. It stops before blocks that could overfill
the table (load above one half) and returns where it stopped; the caller grows the table
(:func:`rehash`) and calls again from there.

Compilation: ``cache=True`` keeps the machine code in ``__pycache__`` beside this module, so
only the first process after a change compiles (~40 s on one core): ``make setup`` does that
ahead of time (``tools/precompile_kernels.py`` runs :func:`warm_up`). :func:`warm_up` (called
when an ``AxisEstimator`` is built) runs every kernel once on tiny inputs of the types the pipeline
passes, so no cycle ever pays JIT time.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable

import numba
import numpy as np

EMPTY = -1
#: Lines of :func:`accumulate_image_blocks`' voxel cache (a power of two; 512 x 48 B fits L1).
CACHE_LINES = 512


@numba.njit(cache=True, nogil=True, inline="always")
def _slot(tkeys, key, mask):
    """The slot of ``key``: where it is, or the empty slot where it goes."""
    h = key * np.int64(-7046029254386353131)  # Fibonacci hashing (wraps around)
    i = (h ^ (h >> 29)) & mask
    while True:
        k = tkeys[i]
        if k == key or k == EMPTY:  # noqa: SIM109 (plain compares in the compiled loop)
            return i
        i = (i + 1) & mask


@numba.njit(cache=True, nogil=True)
def accumulate_image_blocks(pts, w, h, bsz, blocks, start, A, b, c, r2, bits, tkeys, tidx, dkeys, dacc, n):
    """Add the points of the ``bsz`` x ``bsz`` pixel blocks ``blocks[start:]`` of an h x w image
    (block index = block row * ceil(w / bsz) + block column, ascending; pixels past the image
    edge skipped). An unorganized cloud of N points is a 1 x N image of 1 x 1 blocks.

    pts: (h * w, 3+) float32 points (camera frame, any strides); A (3, 3), b (3,): camera point
    -> voxel units relative to the grid origin; c (3,): range-crop centre (camera frame), r2:
    squared range; bits: bits per axis of a voxel key. Contract: every point within sqrt(r2) of
    c has u >= 0 (VoxelGrid's origin lies two voxels below its range sphere), so its voxel is
    int(u); coordinates past the grid are clamped into its border voxels.

    Stops before a block that could take the hash past a load of one half; returns (next
    block (== blocks.size when done), number of occupied voxels, number of points added)."""
    mask = tkeys.size - 1
    limit = tkeys.size // 2
    bw = (w + bsz - 1) // bsz
    top = (1 << bits) - 1
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = (A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2],
                                                   A[2, 0], A[2, 1], A[2, 2])
    b0, b1, b2 = b[0], b[1], b[2]
    c0, c1, c2 = c[0], c[1], c[2]
    # A direct-mapped cache (L1-sized) of the voxels met recently: (offset sums, count) per
    # line, added into the table's slot only when the line is taken by another voxel (or at
    # the end). Range noise scatters neighbouring pixels over 2-3 voxels, so runs of one voxel
    # are short; the cache keeps the table (megabytes, random slots) out of the per-pixel path.
    ckeys = np.full(CACHE_LINES, EMPTY, dtype=np.int64)
    cvox = np.zeros(CACHE_LINES, dtype=np.int64)  # the line's voxel index
    cacc = np.zeros(CACHE_LINES * 4)  # line l: sums at 4 l .. 4 l + 2, count at 4 l + 3
    added = 0
    j = start
    while j < blocks.size and n + bsz * bsz <= limit:
        first_row, first_col = (blocks[j] // bw) * bsz, (blocks[j] % bw) * bsz
        j += 1
        for row in range(first_row, min(first_row + bsz, h)):
            for p in range(row * w + first_col, row * w + min(first_col + bsz, w)):
                x = np.float64(pts[p, 0])
                y = np.float64(pts[p, 1])
                z = np.float64(pts[p, 2])
                dx, dy, dz = x - c0, y - c1, z - c2
                if not (dx * dx + dy * dy + dz * dz <= r2):  # also NaN / Inf
                    continue
                u0 = a00 * x + a01 * y + a02 * z + b0
                u1 = a10 * x + a11 * y + a12 * z + b1
                u2 = a20 * x + a21 * y + a22 * z + b2
                # u >= 0 within range (the contract), so truncation is floor (and ~12 % faster)
                i0 = min(max(np.int64(u0), 0), top)
                i1 = min(max(np.int64(u1), 0), top)
                i2 = min(max(np.int64(u2), 0), top)
                key = (i0 << (2 * bits)) | (i1 << bits) | i2
                line = (i0 * 7 + i1 * 3 + i2) & (CACHE_LINES - 1)  # neighbours on different lines
                if ckeys[line] != key:
                    if ckeys[line] != EMPTY:
                        _flush_line(cacc, cvox, line, dacc)
                    sl = _slot(tkeys, key, mask)
                    if tkeys[sl] == EMPTY:
                        tkeys[sl] = key
                        tidx[sl] = n
                        dkeys[n] = key
                        dacc[n, 0] = 0.0
                        dacc[n, 1] = 0.0
                        dacc[n, 2] = 0.0
                        dacc[n, 3] = 0.0
                        n += 1
                    ckeys[line] = key
                    cvox[line] = tidx[sl]
                q = 4 * line
                cacc[q] += u0 - np.float64(i0)
                cacc[q + 1] += u1 - np.float64(i1)
                cacc[q + 2] += u2 - np.float64(i2)
                cacc[q + 3] += 1.0
                added += 1
    for line in range(CACHE_LINES):
        if ckeys[line] != EMPTY:
            _flush_line(cacc, cvox, line, dacc)
    return j, n, added


@numba.njit(cache=True, nogil=True, inline="always")
def _flush_line(cacc, cvox, line, dacc):
    """Add a cache line's sums into its voxel and empty the line."""
    v = cvox[line]
    for k in range(4):
        dacc[v, k] += cacc[4 * line + k]
        cacc[4 * line + k] = 0.0


@numba.njit(cache=True, nogil=True)
def add_sums(keys, sums, counts, tkeys, tidx, dkeys, dacc, n):
    """Add partial voxels (keys (K,), (3, K) offset sums, (K,) counts); the table must have room
    for K more voxels. Returns the number of occupied voxels."""
    mask = tkeys.size - 1
    for j in range(keys.size):
        key = keys[j]
        s = _slot(tkeys, key, mask)
        if tkeys[s] == EMPTY:
            tkeys[s] = key
            tidx[s] = n
            dkeys[n] = key
            dacc[n, :] = 0.0
            n += 1
        v = tidx[s]
        dacc[v, 0] += sums[0, j]
        dacc[v, 1] += sums[1, j]
        dacc[v, 2] += sums[2, j]
        dacc[v, 3] += counts[j]
    return n


@numba.njit(cache=True, nogil=True)
def rehash(tkeys, tidx, dkeys, dacc, n, cap):
    """The table moved into ``cap`` (a power of two) slots (and cap // 2 voxels), order kept."""
    nkeys = np.full(cap, EMPTY, dtype=np.int64)
    nidx = np.empty(cap, dtype=np.int64)
    ndkeys = np.empty(cap // 2, dtype=np.int64)
    ndacc = np.empty((cap // 2, 4), dtype=np.float64)
    mask = cap - 1
    for v in range(n):
        key = dkeys[v]
        s = _slot(nkeys, key, mask)
        nkeys[s] = key
        nidx[s] = v
        ndkeys[v] = key
        for k in range(4):
            ndacc[v, k] = dacc[v, k]
    return nkeys, nidx, ndkeys, ndacc


@numba.njit(cache=True, nogil=True)
def knn_in_ball(points, around, at, k):
    """(len(at), k) indices of the k points of ``points`` ((N, 3) float64) nearest to each row of
    ``at`` (points near ``around``), nearest first; exact: the search ball around ``around`` is
    grown until it holds every query's k-nearest ball."""
    n = points.shape[0]
    k = min(k, n)
    d2 = np.empty(n)
    # the search ball starts at 4 times the distance of the (k+1)-th point nearest to ``around``,
    # kept by insertion while the distances are computed (one pass, no partition of all of them)
    nearest = np.full(min(k, n - 1) + 1, np.inf)
    last = nearest.size - 1
    for j in range(n):
        e0, e1, e2 = points[j, 0] - around[0], points[j, 1] - around[1], points[j, 2] - around[2]
        d = e0 * e0 + e1 * e1 + e2 * e2
        d2[j] = d
        if d < nearest[last]:
            p = last
            while p > 0 and nearest[p - 1] > d:
                nearest[p] = nearest[p - 1]
                p -= 1
            nearest[p] = d
    reach = 0.0
    for i in range(at.shape[0]):
        e0, e1, e2 = at[i, 0] - around[0], at[i, 1] - around[1], at[i, 2] - around[2]
        reach = max(reach, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
    radius = reach + 4.0 * np.sqrt(nearest[last])
    out = np.empty((at.shape[0], k), dtype=np.int64)
    best = np.empty(k)
    while True:
        local = np.flatnonzero(d2 <= radius * radius)
        done = local.size == n
        ok = True
        for i in range(at.shape[0]):
            m = 0  # the k smallest so far, sorted ascending (insertion: k is ~10)
            for j in local:
                e0, e1, e2 = points[j, 0] - at[i, 0], points[j, 1] - at[i, 1], points[j, 2] - at[i, 2]
                d = e0 * e0 + e1 * e1 + e2 * e2
                if m < k or d < best[m - 1]:
                    p = m if m < k else k - 1
                    while p > 0 and best[p - 1] > d:
                        best[p] = best[p - 1]
                        out[i, p] = out[i, p - 1]
                        p -= 1
                    best[p] = d
                    out[i, p] = j
                    m = min(m + 1, k)
            if m < k or reach + np.sqrt(best[k - 1]) > radius:
                ok = False
        if done or ok:
            return out
        radius *= 2.0


@numba.njit(cache=True, nogil=True, inline="always")
def _box_gap2(lo, hi, j, g0, g1, g2):
    """Squared distance from (g0, g1, g2) to box j of (3, m) lo/hi; inf for a box with NaN."""
    d = 0.0
    for a, g in ((0, g0), (1, g1), (2, g2)):
        low, high = np.float64(lo[a, j]), np.float64(hi[a, j])
        if not (low <= high):  # NaN: a block without any return
            return np.inf
        e = low - g if g < low else (g - high if g > high else 0.0)
        d += e * e
    return d


@numba.njit(cache=True, nogil=True)
def blocks_near_balls(lo, hi, slo, shi, members, taken, centres, reach2, sel):
    """Mark in ``sel`` every block not ``taken`` whose sample box ((3, blocks) lo/hi) comes within
    sqrt(reach2[b]) of centres[b] for some ball b; the boxes of superblocks ((3, superblocks)
    slo/shi; their blocks ``members``, -1 past the image edge) cull first. Boxes with NaN (no
    return at all) are never selected."""
    for b in range(centres.shape[0]):
        g0, g1, g2, r2 = centres[b, 0], centres[b, 1], centres[b, 2], reach2[b]
        for s in range(slo.shape[1]):
            if _box_gap2(slo, shi, s, g0, g1, g2) > r2:
                continue
            for t in range(members.shape[1]):
                blk = members[s, t]
                if blk >= 0 and not taken[blk] and not sel[blk] and _box_gap2(lo, hi, blk, g0, g1, g2) <= r2:
                    sel[blk] = True


@numba.njit(cache=True, nogil=True)
def gather_columns(pts, idx):
    """(3, n) float32 x, y, z of the points ``pts[idx]`` (the block samples), read in place."""
    out = np.empty((3, idx.size), dtype=np.float32)
    for j in range(idx.size):
        p = idx[j]
        out[0, j] = pts[p, 0]
        out[1, j] = pts[p, 1]
        out[2, j] = pts[p, 2]
    return out


@numba.njit(cache=True, nogil=True)
def voxel_centroids(dkeys, dacc, n, bits, origin, voxel, R):
    """Step 1's output W_s: the (n, 3) centroids of the first ``n`` voxels of a table, in
    base_link. Voxel (i, j, k) relative to ``origin`` with mean offset m (in voxels) has its
    centroid at q = (ijk + origin + m) * voxel in grid coordinates; R (3, 3): grid -> base_link."""
    top = (1 << bits) - 1
    out = np.empty((n, 3))
    for v in range(n):
        key = dkeys[v]
        inv = 1.0 / dacc[v, 3]
        q0 = (np.float64(key >> (2 * bits)) + origin[0] + dacc[v, 0] * inv) * voxel
        q1 = (np.float64((key >> bits) & top) + origin[1] + dacc[v, 1] * inv) * voxel
        q2 = (np.float64(key & top) + origin[2] + dacc[v, 2] * inv) * voxel
        for a in range(3):
            out[v, a] = R[a, 0] * q0 + R[a, 1] * q1 + R[a, 2] * q2
    return out


@numba.njit(cache=True, nogil=True)
def nearest_distances(points, queries):
    """Steps 5 and 7: the clearance d_g,i of each query ((m, 3) float64) to W_s ((N, 3) float64),
    i.e. the distance to its nearest point (inf when W_s is empty)."""
    out = np.full(queries.shape[0], np.inf)
    for i in range(queries.shape[0]):
        q0, q1, q2 = queries[i, 0], queries[i, 1], queries[i, 2]
        best = np.inf
        for j in range(points.shape[0]):
            e0, e1, e2 = points[j, 0] - q0, points[j, 1] - q1, points[j, 2] - q2
            d = e0 * e0 + e1 * e1 + e2 * e2
            if d < best:
                best = d
        out[i] = np.sqrt(best)
    return out


# -- the free-space grid (tunnel_perception.free_space) ---------------------------------------
#
# A cell is free when its centre keeps d_safe plus half a cell's diagonal (``need``) from every
# point. The points are sorted by cell of the grid padded by ``pad`` cells (bucket_points), and a
# cell is classified when the search first asks (``status``: 0 not yet, 1 free, 2 blocked) by one
# scan of the cells that come within need of its centre, nearest first (cell_free).


@numba.njit(cache=True, nogil=True)
def bucket_points(points, origin, shape, cell, reach):
    """The points within ``reach`` of the grid box (``origin``, ``shape`` cells of ``cell``), sorted
    by their cell of the grid padded by ``pad`` cells each side (every kept point falls in it):
    (sorted points (K, 3), the start of each padded cell's run (P + 1,), pad)."""
    pad = np.int64(np.ceil(reach / cell)) + 1
    b0, b1, b2 = shape[0] + 2 * pad, shape[1] + 2 * pad, shape[2] + 2 * pad
    lo0, lo1, lo2 = origin[0] - reach, origin[1] - reach, origin[2] - reach
    hi0 = origin[0] + shape[0] * cell + reach
    hi1 = origin[1] + shape[1] * cell + reach
    hi2 = origin[2] + shape[2] * cell + reach
    n = points.shape[0]
    key = np.empty(n, dtype=np.int64)
    start = np.zeros(b0 * b1 * b2 + 1, dtype=np.int64)
    m = 0
    for j in range(n):
        x, y, z = points[j, 0], points[j, 1], points[j, 2]
        if not (lo0 <= x <= hi0 and lo1 <= y <= hi1 and lo2 <= z <= hi2):  # NaN: not kept
            key[j] = -1
            continue
        i0 = min(max(np.int64(np.floor((x - origin[0]) / cell)) + pad, 0), b0 - 1)
        i1 = min(max(np.int64(np.floor((y - origin[1]) / cell)) + pad, 0), b1 - 1)
        i2 = min(max(np.int64(np.floor((z - origin[2]) / cell)) + pad, 0), b2 - 1)
        k = (i0 * b1 + i1) * b2 + i2
        key[j] = k
        start[k + 1] += 1
        m += 1
    for k in range(1, start.size):
        start[k] += start[k - 1]
    at = start[:-1].copy()
    out = np.empty((m, 3))
    for j in range(n):
        k = key[j]
        if k >= 0:
            out[at[k], 0], out[at[k], 1], out[at[k], 2] = points[j, 0], points[j, 1], points[j, 2]
            at[k] += 1
    return out, start, pad


@numba.njit(cache=True, nogil=True)
def free_offsets(cell, d_safe, pad):
    """The cell offsets (k, 3) whose cells come within need = d_safe + half a cell's diagonal of a
    cell's centre, nearest first (by centre distance), and their centre distances (k,)."""
    need = d_safe + 0.5 * np.sqrt(3.0) * cell
    r = np.int64(np.floor(need / cell + 0.5)) + 1
    if r > pad:
        raise ValueError("the points' padding is narrower than the clearance test's reach")
    cand = np.empty(((2 * r + 1) ** 3, 4))
    k = 0
    for a in range(-r, r + 1):
        for b in range(-r, r + 1):
            for c in range(-r, r + 1):
                # the nearest point of that cell's box to the centre
                x, y, z = max(abs(a) - 0.5, 0.0), max(abs(b) - 0.5, 0.0), max(abs(c) - 0.5, 0.0)
                if (x * x + y * y + z * z) * cell * cell <= need * need:
                    cand[k, 0], cand[k, 1], cand[k, 2] = a, b, c
                    cand[k, 3] = np.sqrt(np.float64(a * a + b * b + c * c)) * cell
                    k += 1
    order = np.argsort(cand[:k, 3], kind="mergesort")
    offsets = np.empty((k, 3), dtype=np.int64)
    dists = np.empty(k)
    for i in range(k):
        offsets[i, 0], offsets[i, 1], offsets[i, 2] = cand[order[i], 0], cand[order[i], 1], cand[order[i], 2]
        dists[i] = cand[order[i], 3]
    return offsets, dists


@numba.njit(cache=True, nogil=True)
def cell_free(bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, i0, i1, i2):
    """Whether grid cell (i0, i1, i2) is free: no point within need = d_safe + half a cell's
    diagonal of its centre (a cell whose centre is within need less half a diagonal holds only
    such points; the others' points are measured)."""
    b1, b2 = shape[1] + 2 * pad, shape[2] + 2 * pad
    half_diagonal = 0.5 * np.sqrt(3.0) * cell
    need = d_safe + half_diagonal
    r2 = need * need
    q0 = origin[0] + (i0 + 0.5) * cell
    q1 = origin[1] + (i1 + 0.5) * cell
    q2 = origin[2] + (i2 + 0.5) * cell
    for o in range(offsets.shape[0]):
        k = ((i0 + offsets[o, 0] + pad) * b1 + i1 + offsets[o, 1] + pad) * b2 + i2 + offsets[o, 2] + pad
        if start[k + 1] == start[k]:
            continue
        if dists[o] + half_diagonal <= need:
            return False
        for j in range(start[k], start[k + 1]):
            e0, e1, e2 = bpts[j, 0] - q0, bpts[j, 1] - q1, bpts[j, 2] - q2
            if e0 * e0 + e1 * e1 + e2 * e2 <= r2:
                return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def _is_free(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, i0, i1, i2):
    st = status[i0, i1, i2]
    if st == 0:
        st = 1 if cell_free(bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, i0, i1, i2) else 2
        status[i0, i1, i2] = st
    return st == 1


@numba.njit(cache=True, nogil=True)
def classify_cells(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists):
    """Every cell's status (free_space.FreeGrid.free): 1 free, 2 blocked."""
    for i0 in range(shape[0]):
        for i1 in range(shape[1]):
            for i2 in range(shape[2]):
                _is_free(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, i0, i1, i2)


@numba.njit(cache=True, nogil=True)
def nearest_free_cell(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, target):
    """The free cell whose centre is nearest ``target`` (ties: the first in C order), or (-1, -1,
    -1) when none is: searched in cubic shells around the target's cell, until a shell's cells
    cannot be nearer than the best found."""
    s0, s1, s2 = shape[0], shape[1], shape[2]
    t0 = min(max(np.int64(np.floor((target[0] - origin[0]) / cell)), 0), s0 - 1)
    t1 = min(max(np.int64(np.floor((target[1] - origin[1]) / cell)), 0), s1 - 1)
    t2 = min(max(np.int64(np.floor((target[2] - origin[2]) / cell)), 0), s2 - 1)
    best = np.inf
    best_key = -1
    out = np.full(3, -1, dtype=np.int64)
    top = max(s0, s1, s2)
    for ring in range(top + 1):
        # cells in this shell lie at least (ring - 1) cells from the target's cell's nearest face
        if best < np.inf and (ring - 1) * cell > best:
            break
        for a in range(max(t0 - ring, 0), min(t0 + ring, s0 - 1) + 1):
            for b in range(max(t1 - ring, 0), min(t1 + ring, s1 - 1) + 1):
                for c in range(max(t2 - ring, 0), min(t2 + ring, s2 - 1) + 1):
                    if max(abs(a - t0), abs(b - t1), abs(c - t2)) != ring:
                        continue
                    e0 = origin[0] + (a + 0.5) * cell - target[0]
                    e1 = origin[1] + (b + 0.5) * cell - target[1]
                    e2 = origin[2] + (c + 0.5) * cell - target[2]
                    d = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                    key = (a * s1 + b) * s2 + c
                    if d > best or (d == best and key > best_key):
                        continue
                    if _is_free(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, a, b, c):
                        best, best_key = d, key
                        out[0], out[1], out[2] = a, b, c
    return out


#: The free cells met from the goal before A* starts: a goal in a pocket of at most this many
#: cells that does not hold the vehicle's cell cannot be reached (A* would flood the whole grid to
#: find that out: 40 000 cells, 38 ms, on the mine flight's grids).
POCKET_CELLS = 512


@numba.njit(cache=True, nogil=True)
def _in_pocket(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, s, g, budget):
    """Whether the free cells 26-connected to cell index ``g`` are at most ``budget`` and exclude
    ``s``: a depth-first walk that stops as soon as it meets ``s`` or exceeds the budget."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    seen = np.zeros(nx * ny * nz, dtype=np.bool_)
    stack = np.empty(budget + 1, dtype=np.int64)
    stack[0] = g
    seen[g] = True
    top, count = 1, 1
    while top > 0:
        top -= 1
        k = stack[top]
        i, rem = divmod(k, ny * nz)
        j, q = divmod(rem, nz)
        for a in range(max(i - 1, 0), min(i + 2, nx)):
            for b in range(max(j - 1, 0), min(j + 2, ny)):
                for e in range(max(q - 1, 0), min(q + 2, nz)):
                    kk = (a * ny + b) * nz + e
                    if seen[kk] or not _is_free(status, bpts, start, pad, origin, shape, cell, d_safe, offsets,
                                                dists, a, b, e):
                        continue
                    if kk == s or count == budget:
                        return False
                    seen[kk] = True
                    count += 1
                    stack[top] = kk
                    top += 1
    return True


@numba.njit(cache=True, nogil=True)
def free_shortest_path(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, first,
                       goal):
    """A* over the 26-connected free cells (classified as met) from ``first`` to ``goal`` ((3,)
    int each; the heuristic is the straight distance): the cells of the path, start first ((M, 3)
    int64; empty when the goal cannot be reached, found at once for a goal in a small pocket:
    :data:`POCKET_CELLS`). The free-space way round clutter."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    s = (first[0] * ny + first[1]) * nz + first[2]
    g = (goal[0] * ny + goal[1]) * nz + goal[2]
    if s != g and _in_pocket(status, bpts, start, pad, origin, shape, cell, d_safe, offsets, dists, s, g,
                             POCKET_CELLS):
        return np.empty((0, 3), dtype=np.int64)
    dist = np.full(nx * ny * nz, np.inf)
    parent = np.full(nx * ny * nz, -1, dtype=np.int64)
    dist[s] = 0.0
    heap = [(0.0, s)]
    found = False
    while len(heap):
        f, k = heapq.heappop(heap)
        if k == g:
            found = True
            break
        d = dist[k]
        i, rem = divmod(k, ny * nz)
        j, q = divmod(rem, nz)
        if f > d + math.sqrt(float((i - goal[0]) ** 2 + (j - goal[1]) ** 2 + (q - goal[2]) ** 2)):
            continue  # pushed before a shorter way to k was found: that entry expands k
        for di in range(-1, 2):
            a = i + di
            if a < 0 or a >= nx:
                continue
            for dj in range(-1, 2):
                b = j + dj
                if b < 0 or b >= ny:
                    continue
                for dq in range(-1, 2):
                    e = q + dq
                    if e < 0 or e >= nz:
                        continue
                    m = abs(di) + abs(dj) + abs(dq)
                    if m == 0:
                        continue
                    step = 1.0 if m == 1 else (1.4142135623730951 if m == 2 else 1.7320508075688772)
                    kk = (a * ny + b) * nz + e
                    nd = d + step
                    if nd < dist[kk] and _is_free(status, bpts, start, pad, origin, shape, cell, d_safe, offsets,
                                                  dists, a, b, e):
                        dist[kk] = nd
                        parent[kk] = k
                        h = math.sqrt(float((a - goal[0]) ** 2 + (b - goal[1]) ** 2 + (e - goal[2]) ** 2))
                        heapq.heappush(heap, (nd + h, kk))
    if not found:
        return np.empty((0, 3), dtype=np.int64)
    m = 1
    k = g
    while k != s:
        k = parent[k]
        m += 1
    out = np.empty((m, 3), dtype=np.int64)
    k = g
    for r in range(m - 1, -1, -1):
        i, rem = divmod(k, ny * nz)
        out[r, 0] = i
        out[r, 1], out[r, 2] = divmod(rem, nz)
        k = parent[k]
    return out


@numba.njit(cache=True, nogil=True)
def bucket_nearest(bpts, start, pad, origin, shape, cell, queries, bound):
    """The distance from each query to its nearest bucketed point (:func:`bucket_points`), or inf
    when none is within ``bound``."""
    b0, b1, b2 = shape[0] + 2 * pad, shape[1] + 2 * pad, shape[2] + 2 * pad
    out = np.full(queries.shape[0], np.inf)
    r2 = bound * bound
    for i in range(queries.shape[0]):
        q0, q1, q2 = queries[i, 0], queries[i, 1], queries[i, 2]
        lo0 = max(np.int64(np.floor((q0 - bound - origin[0]) / cell)) + pad, 0)
        hi0 = min(np.int64(np.floor((q0 + bound - origin[0]) / cell)) + pad, b0 - 1)
        lo1 = max(np.int64(np.floor((q1 - bound - origin[1]) / cell)) + pad, 0)
        hi1 = min(np.int64(np.floor((q1 + bound - origin[1]) / cell)) + pad, b1 - 1)
        lo2 = max(np.int64(np.floor((q2 - bound - origin[2]) / cell)) + pad, 0)
        hi2 = min(np.int64(np.floor((q2 + bound - origin[2]) / cell)) + pad, b2 - 1)
        best = r2
        found = False
        for c0 in range(lo0, hi0 + 1):
            for c1 in range(lo1, hi1 + 1):
                for c2 in range(lo2, hi2 + 1):
                    k = (c0 * b1 + c1) * b2 + c2
                    for j in range(start[k], start[k + 1]):
                        e0, e1, e2 = bpts[j, 0] - q0, bpts[j, 1] - q1, bpts[j, 2] - q2
                        d = e0 * e0 + e1 * e1 + e2 * e2
                        if d <= best:
                            best = d
                            found = True
        if found:
            out[i] = np.sqrt(best)
    return out


@numba.njit(cache=True, nogil=True)
def near_segments(points, starts, ends, radius):
    """Which points ((N, 3) float64) lie within ``radius`` of any segment starts[j] - ends[j]
    ((m, 3) float64): the part of W_s a path's clearance can depend on (step 8's path check)."""
    n, m = points.shape[0], starts.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    r2 = radius * radius
    for j in range(m):
        a0, a1, a2 = starts[j, 0], starts[j, 1], starts[j, 2]
        d0, d1, d2 = ends[j, 0] - a0, ends[j, 1] - a1, ends[j, 2] - a2
        ll = max(d0 * d0 + d1 * d1 + d2 * d2, 1e-12)
        for i in range(n):
            if out[i]:
                continue
            e0, e1, e2 = points[i, 0] - a0, points[i, 1] - a1, points[i, 2] - a2
            f = min(max((e0 * d0 + e1 * d1 + e2 * d2) / ll, 0.0), 1.0)
            e0, e1, e2 = e0 - f * d0, e1 - f * d1, e2 - f * d2
            if e0 * e0 + e1 * e1 + e2 * e2 <= r2:
                out[i] = True
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _diamond(x, y):
    """A pseudo-angle of (x, y) in [0, 4), increasing with atan2(y, x) mod 2 pi (no trigonometry)."""
    if y >= 0.0:
        return y / (x + y) if x >= 0.0 else 1.0 - x / (y - x)
    return 2.0 - y / (-x - y) if x < 0.0 else 3.0 + x / (x - y)


@numba.njit(cache=True, nogil=True)
def _sector_bounds(bins):
    """The pseudo-angles (:func:`_diamond` of the direction opposite) where the ``bins`` equal sectors
    from angle -pi begin, and 4 at the end."""
    bounds = np.empty(bins + 1)
    for k in range(bins):
        a = 2.0 * np.pi * k / bins  # sector k starts at -pi + a: the direction (-cos a, -sin a)
        bounds[k] = _diamond(np.cos(a), np.sin(a))
    bounds[bins] = 4.0
    return bounds


@numba.njit(cache=True, nogil=True, inline="always")
def _sector(u, v, bounds, bins):
    """floor((atan2(v, u) + pi) / (2 pi) * bins) mod bins, by pseudo-angle (a few times faster; a point
    on a sector's bound may fall on its other side by rounding, as with atan2)."""
    if u == 0.0 and v == 0.0:
        return bins // 2  # atan2(0, 0) = 0
    d = _diamond(-u, -v)
    k = min(int(d * 0.25 * bins), bins - 1)  # the pseudo-angle is within a sector or two of the angle
    while k > 0 and bounds[k] > d:
        k -= 1
    while k < bins - 1 and bounds[k + 1] <= d:
        k += 1
    return k


@numba.njit(cache=True, nogil=True)
def sector_mean(pts, centre, e1, e2, bins, max_fill):
    """Step 4's angular centroid, one round: the mean of the mean points of the angular sectors
    (``bins`` equal sectors from angle -pi around the section's centre, in the plane e1, e2) of the
    points ((n, 3) float64). A run of at most ``max_fill`` empty sectors between two non-empty ones
    whose middle lies within 45 deg of up (+z: a roof the camera never saw) counts as points on the
    chord between their means, spread evenly; other runs (a floor, a branch's mouth to the side, a
    tunnel's open end) count as nothing."""
    bounds = _sector_bounds(bins)
    sums = np.zeros((bins, 3))
    counts = np.zeros(bins)
    for i in range(pts.shape[0]):
        r0, r1, r2 = pts[i, 0] - centre[0], pts[i, 1] - centre[1], pts[i, 2] - centre[2]
        k = _sector(r0 * e1[0] + r1 * e1[1] + r2 * e1[2], r0 * e2[0] + r1 * e2[1] + r2 * e2[2], bounds, bins)
        sums[k, 0] += pts[i, 0]
        sums[k, 1] += pts[i, 1]
        sums[k, 2] += pts[i, 2]
        counts[k] += 1.0
    out = np.zeros(3)
    used = 0
    first = -1
    for k in range(bins):
        if counts[k] > 0:
            sums[k] /= counts[k]
            out += sums[k]
            used += 1
            if first < 0:
                first = k
    if max_fill > 0 and 1 < used < bins:
        prev = first
        for step in range(1, bins + 1):  # each empty run after a non-empty sector, circularly
            k = (first + step) % bins
            if counts[k] == 0:
                continue
            run = (k - prev - 1) % bins
            # the run's middle direction within 45 deg of up (z): a roof above a level camera's view
            middle = -np.pi + (prev + 1 + 0.5 * run) * (2.0 * np.pi / bins)
            if 0 < run <= max_fill and np.cos(middle) * e1[2] + np.sin(middle) * e2[2] >= 0.7071:
                for j in range(1, run + 1):
                    out += sums[prev] + (sums[k] - sums[prev]) * (j / (run + 1))
                used += run
            prev = k
    return out / max(used, 1)


@numba.njit(cache=True, nogil=True)
def largest_empty_run(pts, point, e1, e2, bins):
    """The most consecutive empty sectors (circularly; ``bins`` equal sectors from angle -pi in the
    plane e1, e2 around ``point``) among the points ((n, 3) float64): bins when there are none."""
    bounds = _sector_bounds(bins)
    filled = np.zeros(bins, dtype=np.bool_)
    for i in range(pts.shape[0]):
        r0, r1, r2 = pts[i, 0] - point[0], pts[i, 1] - point[1], pts[i, 2] - point[2]
        filled[_sector(r0 * e1[0] + r1 * e1[1] + r2 * e1[2], r0 * e2[0] + r1 * e2[1] + r2 * e2[2], bounds,
                       bins)] = True
    run = best = 0
    for j in range(2 * bins):  # circular: twice round
        if filled[j % bins]:
            run = 0
        else:
            run += 1
            best = max(best, run)
    return min(best, bins)


@numba.njit(cache=True, nogil=True)
def oriented_normals(points, nb, viewpoint):
    """Step 6's surface normals: for each row of ``nb`` (indices of a neighbourhood in
    ``points``, (m, k)), the unit eigenvector of the smallest eigenvalue of the neighbourhood's
    covariance (the PCA normal of PCL and Open3D), flipped to point toward ``viewpoint`` (the
    sensor saw the surface from there: free space). The normal is at the neighbourhood's first
    point."""
    m, k = nb.shape
    out = np.empty((m, 3))
    cov = np.empty((3, 3))
    for i in range(m):
        c0 = c1 = c2 = 0.0
        for j in range(k):
            p = nb[i, j]
            c0 += points[p, 0]
            c1 += points[p, 1]
            c2 += points[p, 2]
        c0, c1, c2 = c0 / k, c1 / k, c2 / k
        cov[:, :] = 0.0
        for j in range(k):
            p = nb[i, j]
            e = (points[p, 0] - c0, points[p, 1] - c1, points[p, 2] - c2)
            for a in range(3):
                for b in range(a, 3):
                    cov[a, b] += e[a] * e[b]
        for a in range(3):
            for b in range(a):
                cov[a, b] = cov[b, a]
        _, vecs = np.linalg.eigh(cov)
        n0, n1, n2 = vecs[0, 0], vecs[1, 0], vecs[2, 0]
        p = nb[i, 0]
        if (n0 * (viewpoint[0] - points[p, 0]) + n1 * (viewpoint[1] - points[p, 1])
                + n2 * (viewpoint[2] - points[p, 2])) < 0:
            n0, n1, n2 = -n0, -n1, -n2
        out[i, 0], out[i, 1], out[i, 2] = n0, n1, n2
    return out


@numba.njit(cache=True, nogil=True)
def mean_normal_near(points, g, nearest_k, normal_k, viewpoint):
    """Step 6's direction at an invalid point g: the mean of the oriented PCA normals
    (:func:`oriented_normals`, ``normal_k`` neighbours each) of its ``nearest_k`` nearest points
    of W_s ((N, 3) float64, N >= 1), and the index of the nearest one."""
    q = np.empty((1, 3))
    q[0, 0], q[0, 1], q[0, 2] = g[0], g[1], g[2]
    idx = knn_in_ball(points, q[0], q, nearest_k)[0]
    at = np.empty((idx.size, 3))
    for i in range(idx.size):
        at[i, 0], at[i, 1], at[i, 2] = points[idx[i], 0], points[idx[i], 1], points[idx[i], 2]
    normals = oriented_normals(points, knn_in_ball(points, at[0], at, normal_k), viewpoint)
    mean = np.zeros(3)
    for i in range(idx.size):
        for a in range(3):
            mean[a] += normals[i, a]
    return mean / idx.size, idx[0]


@numba.njit(cache=True, nogil=True)
def block_boxes(corners, centres, members):
    """The sample boxes of steps 5-7's block selection: min and max per axis over each block's
    four corner samples ((3, bh+1, bw+1)) and centre sample ((3, bh, bw)), ignoring samples
    without a return (NaN only when all five are NaN), as (3, bh*bw) lo and hi; and the boxes of
    the superblocks (the blocks of each in ``members``, (superblocks, S*S), -1 past the edge),
    (3, superblocks) lo and hi (NaN for a superblock without any return)."""
    bh, bw = centres.shape[1], centres.shape[2]
    lo = np.empty((3, bh * bw), dtype=centres.dtype)
    hi = np.empty((3, bh * bw), dtype=centres.dtype)
    for a in range(3):
        for i in range(bh):
            for j in range(bw):
                mn, mx = np.inf, -np.inf
                for v in (corners[a, i, j], corners[a, i, j + 1], corners[a, i + 1, j], corners[a, i + 1, j + 1],
                          centres[a, i, j]):
                    if v < mn:  # NaN compares false: ignored
                        mn = v
                    if v > mx:
                        mx = v
                if mn > mx:
                    mn, mx = np.nan, np.nan
                lo[a, i * bw + j], hi[a, i * bw + j] = mn, mx
    ns = members.shape[0]
    slo = np.empty((3, ns), dtype=centres.dtype)
    shi = np.empty((3, ns), dtype=centres.dtype)
    for s in range(ns):
        for a in range(3):
            mn, mx = np.inf, -np.inf
            for t in range(members.shape[1]):
                blk = members[s, t]
                if blk >= 0:
                    if lo[a, blk] < mn:
                        mn = lo[a, blk]
                    if hi[a, blk] > mx:
                        mx = hi[a, blk]
            if mn > mx:
                mn, mx = np.nan, np.nan
            slo[a, s], shi[a, s] = mn, mx
    return lo, hi, slo, shi


@numba.njit(cache=True, nogil=True)
def blocks_near_slabs(corners, centres, f, intervals, margin, taken, sel):
    """Steps 3-4's block selection: mark in ``sel`` every block not ``taken`` whose five samples
    (corners (3, bh+1, bw+1), centres (3, bh, bw); NaN ignored) span distances s = p . f (camera
    frame) that come within ``margin`` of one of the ``intervals`` ((k, 2) lo, hi). A block
    without any return is never selected."""
    bh, bw = centres.shape[1], centres.shape[2]
    f0, f1, f2 = f[0], f[1], f[2]
    for i in range(bh):
        for j in range(bw):
            blk = i * bw + j
            if taken[blk]:
                continue
            mn, mx = np.inf, -np.inf
            for r, c, src in ((i, j, 0), (i, j + 1, 0), (i + 1, j, 0), (i + 1, j + 1, 0), (i, j, 1)):
                if src == 0:
                    s = corners[0, r, c] * f0 + corners[1, r, c] * f1 + corners[2, r, c] * f2
                else:
                    s = centres[0, r, c] * f0 + centres[1, r, c] * f1 + centres[2, r, c] * f2
                if s < mn:  # NaN compares false: ignored
                    mn = s
                if s > mx:
                    mx = s
            if mn > mx:
                continue
            for q in range(intervals.shape[0]):
                if mx >= intervals[q, 0] - margin and mn <= intervals[q, 1] + margin:
                    sel[blk] = True
                    break


def new_table(cap: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """An empty table of ``cap`` (a power of two) slots: (tkeys, tidx, dkeys, dacc)."""
    return (np.full(cap, EMPTY, dtype=np.int64), np.empty(cap, dtype=np.int64), np.empty(cap // 2, dtype=np.int64),
            np.empty((cap // 2, 4)))


_WARM: float | None = None
#: Every kernel (for the test that none compiles after :func:`warm_up`).
COMPILED = (accumulate_image_blocks, add_sums, rehash, knn_in_ball, blocks_near_balls, gather_columns, voxel_centroids,
            nearest_distances, oriented_normals, mean_normal_near, block_boxes, blocks_near_slabs, near_segments,
            sector_mean, largest_empty_run, bucket_points, free_offsets, cell_free, classify_cells, nearest_free_cell,
            free_shortest_path, bucket_nearest)


def compile_counts() -> tuple[int, int]:
    """(signatures compiled, signatures loaded from numba's cache) by this process so far, over
    every kernel of the pipeline (eq. (10)'s included once it exists)."""
    from tunnel_perception import sections

    kernels = (*COMPILED, *LOCAL_MAP_COMPILED, *((sections._KERNEL,) if sections._KERNEL is not None else ()))
    return (sum(len(k.stats.cache_misses) for k in kernels), sum(len(k.stats.cache_hits) for k in kernels))


def warm_up(say: Callable[[str], None] | None = None) -> float:
    """Run every kernel once on tiny inputs of the types the pipeline passes (PointCloud2 records
    read in place: float32, strided (padded points) or contiguous (point_step 12), read-only
    (a message's buffer) or writeable), so
    that they are compiled (or loaded from the cache) before the first cycle. Returns the
    seconds the first call took (0 afterwards).

    ``say`` (a node's or a command's progress line) hears, on the first call only, "loading the
    compiled kernels..." and then how long it took, or how many had to be compiled because numba's
    cache did not have them (a cold cache: ``make setup`` compiles them ahead of time,
    ``tools/precompile_kernels.py``)."""
    global _WARM
    if _WARM is not None:
        return 0.0
    if say is not None:
        say("loading the compiled kernels...")
    t0 = time.perf_counter()
    rec = np.zeros((4, 4), dtype=np.float32)
    rec[:, :3] = [[0.1, 0.2, 0.3], [np.nan, 0, 0], [np.inf, 0, 0], [1.0, 1.0, 1.0]]
    ro = rec.copy()
    ro.flags.writeable = False
    pix = np.arange(4, dtype=np.intp).reshape(2, 2)
    blocks = np.arange(2, dtype=np.intp)
    A, b, c = np.eye(3) * 10.0, np.full(3, 8.0), np.zeros(3)
    packed = np.ascontiguousarray(rec[:, :3])  # point_step 12: contiguous records
    packed_ro = packed.copy()
    packed_ro.flags.writeable = False
    for pts in (ro[:, :3], rec[:, :3], packed, packed_ro):
        gather_columns(pts, pix[0])
        accumulate_image_blocks(pts, 2, 2, 1, blocks, 0, A, b, c, 25.0, 10, *new_table(16), 0)
    corners = gather_columns(rec[:, :3], np.arange(4, dtype=np.intp)).reshape(3, 2, 2)  # one block
    centres = np.full((3, 1, 1), np.nan, dtype=np.float32)
    members = np.array([[0, -1]], dtype=np.intp)
    members.flags.writeable = False  # voxel_cloud's cached superblock table
    lo, hi, slo, shi = block_boxes(corners, centres, members)
    taken, sel = np.zeros(1, dtype=bool), np.zeros(1, dtype=bool)
    blocks_near_slabs(corners, centres, np.ones(3), np.array([[0.0, 1.0]]), 0.05, taken, sel)
    blocks_near_balls(lo, hi, slo, shi, members, taken, np.zeros((1, 3)), np.ones(1), sel)
    cloud = np.arange(12, dtype=np.float64).reshape(4, 3)
    nb = knn_in_ball(cloud, cloud[0], np.ascontiguousarray(cloud[:2]), 3)
    oriented_normals(cloud, nb, np.zeros(3))
    mean_normal_near(cloud, np.ascontiguousarray(cloud[1]), 3, 3, np.zeros(3))
    nearest_distances(cloud, np.ascontiguousarray(cloud[:2]))
    frozen = cloud.copy()
    frozen.flags.writeable = False  # the local map's W_s and its sections may be read-only views
    for pts in (cloud, frozen):
        near_segments(pts, np.ascontiguousarray(cloud[:2]), np.ascontiguousarray(cloud[1:3]), 1.0)
        sector_mean(pts, np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 36, 9)
        largest_empty_run(pts, np.zeros(3), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 72)
    shape = np.array([2, 2, 2], dtype=np.int64)
    buckets = bucket_points(cloud, np.zeros(3), shape, 0.5, 1.5)
    offsets = free_offsets(0.5, 0.45, buckets[2])
    status = np.zeros((2, 2, 2), dtype=np.int8)
    nearest_free_cell(status, *buckets, np.zeros(3), shape, 0.5, 0.45, *offsets, np.ones(3))
    free_shortest_path(status, *buckets, np.zeros(3), shape, 0.5, 0.45, *offsets,
                       np.zeros(3, dtype=np.int64), np.ones(3, dtype=np.int64))
    classify_cells(status, *buckets, np.zeros(3), shape, 0.5, 0.45, *offsets)
    bucket_nearest(*buckets, np.zeros(3), shape, 0.5, np.ascontiguousarray(cloud[:2]), 1.0)
    from tunnel_perception.sections import extract_sections  # steps 3-4 (compiled there, on first use)

    extract_sections(cloud, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([1.0, 2.0]), 0.5, 5.0)
    table = new_table(16)
    n = add_sums(np.arange(3, dtype=np.int64), np.ones((3, 3)), np.ones(3), *table, 0)
    voxel_centroids(table[2], table[3], n, 10, np.zeros(3), 0.05, np.eye(3))
    rehash(*table, n, 32)
    warm_up_local_map()  # the local map's kernels (tunnel_perception.local_map)
    _WARM = time.perf_counter() - t0
    if say is not None:
        compiled, loaded = compile_counts()
        say(f"compiled kernels loaded in {_WARM:.1f} s" if not compiled else
            f"{compiled} kernel signatures compiled in {_WARM:.1f} s ({loaded} loaded): numba's cache did not have "
            "them (`make setup` compiles them ahead of time)")
    return _WARM


# -- the rolling local map (tunnel_perception.local_map) ------------------------------------
#
# The map registers whole frames every cycle and deletes voxels (expiry, free space, the cap),
# so it keeps its voxels in bricks of BRICK^3 voxels (the voxel hashing of Niessner et al.,
# 2013): a lookup is one probe of a small hash of bricks (a few hundred kB, cache resident)
# and the voxels of a brick lie together, so the neighbouring voxels a camera row meets share
# cache lines, and whole bricks are culled by their bounds (range, band, view) in the sweeps.
# The table (``table`` tuple, all arrays sized for the caps at construction):
#
# - ``bslots`` (bcap, 2) int64: open-addressing hash brick key -> brick index (the hash of
#   :func:`_slot`, linear probing, EMPTY = -1, load <= 1/2, backward-shift deletion);
# - per brick (dense, the first ``state[0]``; a deleted brick takes the last one's place):
#   ``bkeys`` int64 key, ``bcount`` int32 occupied voxels, ``bmin`` int32 a lower bound of the
#   frames its voxels were last met in, ``blast`` int32 the last frame that met it, ``bmask``
#   int64 its occupied voxels (bit lv; the loops over a brick's voxels run over these bits
#   only: a test per slot mispredicts every other time);
# - per voxel: ``vsum`` (bricks, BRICK_VOXELS, 4) float32 offset sums (in voxels, from the
#   voxel's corner) and point count (0: empty), ``vframe`` (bricks, BRICK_VOXELS) int32 the
#   frame that last met it (its stamp: the map's ring of frame stamps).
#
# Keys are absolute: a voxel's grid index plus MAP_KEY_OFFSET, MAP_BITS bits per axis, so a
# voxel keeps its key wherever the vehicle goes; a brick is the index >> BRICK_BITS.
# ``state`` (2,) int64: bricks and voxels in use.

#: Bits per axis of a voxel index (offset by MAP_KEY_OFFSET: indices stay >= 0).
MAP_BITS = 21
MAP_KEY_OFFSET = 1 << (MAP_BITS - 1)
BRICK_BITS = 2
BRICK = 1 << BRICK_BITS
BRICK_VOXELS = BRICK ** 3
_BB = MAP_BITS - BRICK_BITS  # bits per axis of a brick key
_LOW = BRICK - 1
#: Direct-mapped cache of the bricks met recently in an insert (a power of two).
BRICK_CACHE = 64
#: Pixel tiles are interleaved over the frames of a cycle in blocks of PHASE_BLOCK x PHASE_BLOCK
#: tiles, so that most bricks project onto no block of the current phase (their free-space
#: test is passed over whole).
PHASE_BLOCK = 4
# the lowest set bit of an int64 by de Bruijn multiplication: _CTZ[((m & -m) * _DEBRUIJN) >> 58 & 63]
_DEBRUIJN = 0x03F79D71B4CB0A89
_CTZ = np.zeros(64, dtype=np.int64)
for _i in range(64):
    _CTZ[(((1 << _i) * _DEBRUIJN) & (2**64 - 1)) >> 58] = _i
assert sorted(_CTZ.tolist()) == list(range(64))


@numba.njit(cache=True, nogil=True, inline="always")
def _lowest_bit(m):
    """The index of the lowest set bit of the int64 m != 0."""
    return _CTZ[(((m & -m) * np.int64(_DEBRUIJN)) >> 58) & 63]


@numba.njit(cache=True, nogil=True, inline="always")
def _home(key, mask):
    """The slot where :func:`_slot`'s probe starts for ``key`` (the same hash)."""
    h = key * np.int64(-7046029254386353131)
    return (h ^ (h >> 29)) & mask


@numba.njit(cache=True, nogil=True, inline="always")
def _map_slot(slots, key, mask):
    """:func:`_slot` on (cap, 2) slots of key and index."""
    i = _home(key, mask)
    while True:
        k = slots[i, 0]
        if k == key or k == EMPTY:  # noqa: SIM109 (plain compares in the compiled loop)
            return i
        i = (i + 1) & mask


@numba.njit(cache=True, nogil=True)
def map_delete_brick(b, table, state):
    """Delete brick ``b`` and its voxels: its slot by backward-shift deletion (each later key of
    the probe run whose home allows it moves up), then the last brick moves into its place."""
    bslots, bkeys, bcount, bmin, blast, vsum, vframe, bmask = table
    mask = bslots.shape[0] - 1
    i = _map_slot(bslots, bkeys[b], mask)
    j = i
    while True:
        j = (j + 1) & mask
        k = bslots[j, 0]
        if k == EMPTY:
            break
        home = _home(k, mask)
        # the key at j may fill slot i unless its home lies cyclically in (i, j]
        if (j > i and (home <= i or home > j)) or (j < i and home <= i and home > j):
            bslots[i, 0] = k
            bslots[i, 1] = bslots[j, 1]
            i = j
    bslots[i, 0] = EMPTY
    state[1] -= bcount[b]
    last = state[0] - 1
    if b != last:
        key = bkeys[last]
        bslots[_map_slot(bslots, key, mask), 1] = b
        bkeys[b], bcount[b], bmin[b], blast[b], bmask[b] = key, bcount[last], bmin[last], blast[last], bmask[last]
        vsum[b] = vsum[last]
        vframe[b] = vframe[last]
    state[0] = last


@numba.njit(cache=True, nogil=True)
def map_insert_tiles(pts, w, h, tile, start, resume, max_stride, spacing, interleave, phase_r, phase_c, A, b, c, r2,
                     frame, cycle_start, table, state, max_voxels, depth, counts):
    """Register the points of an h x w image (camera frame, float32, any strides; an
    unorganized cloud is a 1 x N image with ``tile`` 1) into the local map, tile by tile
    (``tile`` x ``tile`` pixels, row-major, from tile ``start``, whose pixels before
    ``resume`` were registered already).

    Tiles: this frame takes the tiles (row, column) with row // PHASE_BLOCK = phase_r and
    column // PHASE_BLOCK = phase_c mod ``interleave`` (the interleave**2 phases of a cycle
    take every tile once). Sampling
    (organized): each tile gets a stride s, the largest power of two <= max_stride with
    s * d <= ``spacing`` (metres), d its pixel footprint measured from its four corner points
    (the largest corner-to-corner distance per pixel along a row or a column); s = 1 when a
    corner has no return; the tile's pixels (s // 2 + k s, s // 2 + l s) are registered.

    u = A p + b (voxel units, absolute: the key offset included). Points farther than sqrt(r2)
    from c (camera frame), NaN/Inf, or outside the key range are skipped and counted
    (counts[0]: not finite, counts[1]: out of range). A voxel met for the first time since
    frame ``cycle_start`` restarts its sums (the revisit rule of
    :mod:`tunnel_perception.local_map`); every voxel met takes this ``frame``.

    depth[tile] receives the smallest and largest depth (z) of the tile's finite corners and
    samples, at any range (NaN: none, or a tile of another phase), for the free-space test of
    :func:`map_sweep`; tile 1 (unorganized) records none.

    Stops at the first point that needs a brick or a voxel beyond the table or ``max_voxels``;
    returns (tile, pixel to resume at (0: the tile's start), points added)."""
    bslots, bkeys, bcount, bmin, blast, vsum, vframe, bmask = table
    mask = bslots.shape[0] - 1
    max_bricks = bkeys.size
    tw = (w + tile - 1) // tile
    n_tiles = tw * ((h + tile - 1) // tile)
    lim = np.float64(1 << MAP_BITS)
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = (A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2],
                                                   A[2, 0], A[2, 1], A[2, 2])
    b0, b1, b2 = b[0], b[1], b[2]
    c0, c1, c2 = c[0], c[1], c[2]
    fr = np.int32(frame)
    ckey = np.full(BRICK_CACHE, EMPTY, dtype=np.int64)
    cbrick = np.zeros(BRICK_CACHE, dtype=np.int64)
    nb, nv = state[0], state[1]
    added = 0
    j = start
    while j < n_tiles:
        r0, q0 = (j // tw) * tile, (j % tw) * tile
        skip = resume if j == start else 0
        j += 1
        if (j - 1) // tw // PHASE_BLOCK % interleave != phase_r or (j - 1) % tw // PHASE_BLOCK % interleave != phase_c:
            if tile > 1:
                depth[j - 1, 0] = np.nan
                depth[j - 1, 1] = np.nan
            continue
        s = 1
        zt, zlo = -np.inf, np.inf
        if tile > 1:
            r1, q1 = min(r0 + tile, h - 1), min(q0 + tile, w - 1)
            ok = True
            for p in (r0 * w + q0, r0 * w + q1, r1 * w + q0, r1 * w + q1):
                zc = np.float64(pts[p, 2])
                if np.isfinite(np.float64(pts[p, 0]) + np.float64(pts[p, 1]) + zc):
                    zt = max(zt, zc)
                    zlo = min(zlo, zc)
                else:
                    ok = False
            if ok:
                d = 0.0
                for pa, pb, steps in ((r0 * w + q0, r0 * w + q1, q1 - q0), (r1 * w + q0, r1 * w + q1, q1 - q0),
                                      (r0 * w + q0, r1 * w + q0, r1 - r0), (r0 * w + q1, r1 * w + q1, r1 - r0)):
                    if steps > 0:
                        e0 = np.float64(pts[pa, 0]) - np.float64(pts[pb, 0])
                        e1 = np.float64(pts[pa, 1]) - np.float64(pts[pb, 1])
                        e2 = np.float64(pts[pa, 2]) - np.float64(pts[pb, 2])
                        d = max(d, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2) / steps)
                s = max_stride
                while s > 1 and s * d > spacing:
                    s //= 2
        rows_end, cols_end = min(r0 + tile, h), min(q0 + tile, w)
        first_row, first_col = min(r0 + s // 2, rows_end - 1), min(q0 + s // 2, cols_end - 1)
        for row in range(first_row, rows_end, s):
            for p in range(row * w + first_col, row * w + cols_end, s):
                x = np.float64(pts[p, 0])
                y = np.float64(pts[p, 1])
                z = np.float64(pts[p, 2])
                if p < skip:  # registered before the last stop: only the tile's depths
                    if np.isfinite(x + y + z):
                        zt = max(zt, z)
                        zlo = min(zlo, z)
                    continue
                dx, dy, dz = x - c0, y - c1, z - c2
                d2 = dx * dx + dy * dy + dz * dz
                if not (d2 <= r2):  # NaN / Inf / far
                    if np.isfinite(d2):
                        counts[1] += 1
                        zt = max(zt, z)
                        zlo = min(zlo, z)
                    else:
                        counts[0] += 1
                    continue
                zt = max(zt, z)
                zlo = min(zlo, z)
                u0 = a00 * x + a01 * y + a02 * z + b0
                u1 = a10 * x + a11 * y + a12 * z + b1
                u2 = a20 * x + a21 * y + a22 * z + b2
                if not (0.0 <= u0 < lim and 0.0 <= u1 < lim and 0.0 <= u2 < lim):
                    counts[1] += 1
                    continue
                i0, i1, i2 = np.int64(u0), np.int64(u1), np.int64(u2)  # u >= 0: truncation is floor
                k0, k1, k2 = i0 >> BRICK_BITS, i1 >> BRICK_BITS, i2 >> BRICK_BITS
                key = (k0 << (2 * _BB)) | (k1 << _BB) | k2
                line = (k0 * 7 + k1 * 3 + k2) & (BRICK_CACHE - 1)
                if ckey[line] != key:
                    sl = _map_slot(bslots, key, mask)
                    if bslots[sl, 0] == EMPTY:
                        if nb >= max_bricks:  # full: resume here after an eviction
                            state[0], state[1] = nb, nv
                            return j - 1, p, added
                        bslots[sl, 0] = key
                        bslots[sl, 1] = nb
                        bkeys[nb] = key
                        bcount[nb] = 0
                        bmask[nb] = 0
                        bmin[nb] = fr
                        vsum[nb, :, 3] = 0.0
                        nb += 1
                    bi = bslots[sl, 1]
                    blast[bi] = fr
                    ckey[line] = key
                    cbrick[line] = bi
                bi = cbrick[line]
                lv = ((i0 & _LOW) << (2 * BRICK_BITS)) | ((i1 & _LOW) << BRICK_BITS) | (i2 & _LOW)
                if vsum[bi, lv, 3] == 0.0 or vframe[bi, lv] < cycle_start:
                    if vsum[bi, lv, 3] == 0.0:  # a new voxel
                        if nv >= max_voxels:
                            state[0], state[1] = nb, nv
                            return j - 1, p, added
                        bcount[bi] += 1
                        bmask[bi] |= np.int64(1) << lv
                        nv += 1
                    vsum[bi, lv, 0] = 0.0  # first met in this cycle: its points replace the old ones
                    vsum[bi, lv, 1] = 0.0
                    vsum[bi, lv, 2] = 0.0
                    vsum[bi, lv, 3] = 0.0
                vframe[bi, lv] = fr
                vsum[bi, lv, 0] += np.float32(u0 - np.float64(i0))
                vsum[bi, lv, 1] += np.float32(u1 - np.float64(i1))
                vsum[bi, lv, 2] += np.float32(u2 - np.float64(i2))
                vsum[bi, lv, 3] += np.float32(1.0)
                added += 1
        if tile > 1:
            ok = zlo > 0.0 and zt >= zlo
            depth[j - 1, 0] = zlo if ok else np.nan
            depth[j - 1, 1] = zt if ok else np.nan
    state[0], state[1] = nb, nv
    return j, 0, added


@numba.njit(cache=True, nogil=True, inline="always")
def _brick_corner(key, voxel):
    """Grid coordinates (metres) of a brick's lowest corner."""
    top = (1 << _BB) - 1
    return ((np.float64((key >> (2 * _BB)) << BRICK_BITS) - MAP_KEY_OFFSET) * voxel,
            (np.float64(((key >> _BB) & top) << BRICK_BITS) - MAP_KEY_OFFSET) * voxel,
            (np.float64((key & top) << BRICK_BITS) - MAP_KEY_OFFSET) * voxel)


@numba.njit(cache=True, nogil=True, inline="always")
def _voxel_centroid(vsum, bi, lv, g0, g1, g2, voxel):
    """Grid coordinates of voxel lv of brick bi (its corner at g)."""
    inv = 1.0 / np.float64(vsum[bi, lv, 3])
    return (g0 + (np.float64(lv >> (2 * BRICK_BITS)) + np.float64(vsum[bi, lv, 0]) * inv) * voxel,
            g1 + (np.float64((lv >> BRICK_BITS) & _LOW) + np.float64(vsum[bi, lv, 1]) * inv) * voxel,
            g2 + (np.float64(lv & _LOW) + np.float64(vsum[bi, lv, 2]) * inv) * voxel)


@numba.njit(cache=True, nogil=True, inline="always")
def _expired(f, frame, ring, now, horizon):
    """Whether a voxel last met in frame f is older than the horizon (ring: stamps by frame)."""
    if horizon == 0.0:
        return f != frame
    if frame - f >= ring.size:
        return True
    return now - ring[f & (ring.size - 1)] > horizon


@numba.njit(cache=True, nogil=True)
def map_sweep(frame, stale_frames, ring, now, horizon, centre, r2, voxel, G, P, intr, dims, depth, tol, max_sec, table,
              state, counts):
    """Expiry and free space after a frame was registered, over every voxel it did not meet:
    deleted when older than ``horizon`` seconds at ``now`` (``horizon`` 0: always; counts[0]),
    when its centroid lies farther than sqrt(r2) from ``centre`` (map; counts[1]), or when one
    of the frame's views shows that what it held is gone or was re-observed elsewhere
    (counts[2]): not met for ``stale_frames`` frames (a full sampling cycle) and, in view k,
    not deeper than the deepest return of the tile it projects onto plus ``tol`` /
    cos(incidence). The incidence comes from the tile's depth span: tan = (zmax - zmin) fx /
    (tile zmin), the secant capped at ``max_sec`` (a tile across a depth edge has a huge span).
    View k: P[k] (3, 4) maps grid coordinates to its optical frame, intr[k] = fx, fy, cx, cy,
    dims[k] = width, height, tiles across, tile size, interleave, phase_r, phase_c (the tiles
    registered this frame: :func:`map_insert_tiles`), depth[k] the tiles' (zmin, zmax) (NaN: no
    return or not registered this frame, no evidence). Deeper voxels are occluded and kept.
    G: grid -> map.

    Whole bricks are passed over when their bounds rule every test out (all within the
    radius, none older than the horizon (``bmin``), none unmet for a cycle or out of view)."""
    bkeys, bcount, bmin, vsum, vframe, bmask = table[1], table[2], table[3], table[5], table[6], table[7]
    fr = np.int32(frame)
    half = 0.5 * BRICK * voxel
    reach = np.sqrt(3.0) * half  # brick centre to corner
    radius = np.sqrt(r2)
    for bi in range(state[0] - 1, -1, -1):
        g0, g1, g2 = _brick_corner(bkeys[bi], voxel)
        m0, m1, m2 = g0 + half, g1 + half, g2 + half
        x = G[0, 0] * m0 + G[0, 1] * m1 + G[0, 2] * m2 - centre[0]
        y = G[1, 0] * m0 + G[1, 1] * m1 + G[1, 2] * m2 - centre[1]
        z = G[2, 0] * m0 + G[2, 1] * m1 + G[2, 2] * m2 - centre[2]
        dist = np.sqrt(x * x + y * y + z * z)
        if dist - reach > radius:
            counts[1] += bcount[bi]
            map_delete_brick(bi, table, state)
            continue
        far = dist + reach > radius
        old = _expired(bmin[bi], fr, ring, now, horizon)
        carve = False
        if fr - bmin[bi] >= stale_frames:
            for k in range(P.shape[0]):
                oz = P[k, 2, 0] * m0 + P[k, 2, 1] * m1 + P[k, 2, 2] * m2 + P[k, 2, 3]
                if oz + reach <= 0.0:
                    continue
                if oz - reach <= 1e-3:  # around the camera: maybe in view
                    carve = True
                    break
                ox = P[k, 0, 0] * m0 + P[k, 0, 1] * m1 + P[k, 0, 2] * m2 + P[k, 0, 3]
                oy = P[k, 1, 0] * m0 + P[k, 1, 1] * m1 + P[k, 1, 2] * m2 + P[k, 1, 3]
                u, v = intr[k, 0] * ox / oz + intr[k, 2], intr[k, 1] * oy / oz + intr[k, 3]
                ru, rv = intr[k, 0] * reach / (oz - reach), intr[k, 1] * reach / (oz - reach)
                if (u + ru >= -0.5 and u - ru <= dims[k, 0] - 0.5 and v + rv >= -0.5 and v - rv <= dims[k, 1] - 0.5
                        and _meets_phase(u - ru, u + ru, dims[k, 0], dims[k, 3], dims[k, 4], dims[k, 6])
                        and _meets_phase(v - rv, v + rv, dims[k, 1], dims[k, 3], dims[k, 4], dims[k, 5])):
                    carve = True
                    break
        if not (far or old or carve):
            continue
        low = fr
        bits = bmask[bi]
        while bits != 0:
            lv = _lowest_bit(bits)
            bits &= bits - 1
            f = vframe[bi, lv]
            if f == fr:
                continue
            if old and _expired(f, fr, ring, now, horizon):
                _delete_voxel(bi, lv, table, state)
                counts[0] += 1
                continue
            stale = carve and fr - f >= stale_frames
            if far or stale:
                q0, q1, q2 = _voxel_centroid(vsum, bi, lv, g0, g1, g2, voxel)
                if far:
                    x = G[0, 0] * q0 + G[0, 1] * q1 + G[0, 2] * q2 - centre[0]
                    y = G[1, 0] * q0 + G[1, 1] * q1 + G[1, 2] * q2 - centre[1]
                    z = G[2, 0] * q0 + G[2, 1] * q1 + G[2, 2] * q2 - centre[2]
                    if x * x + y * y + z * z > r2:
                        _delete_voxel(bi, lv, table, state)
                        counts[1] += 1
                        continue
                if stale and _seen_through(q0, q1, q2, P, intr, dims, depth, tol, max_sec):
                    _delete_voxel(bi, lv, table, state)
                    counts[2] += 1
                    continue
            low = min(low, f)
        bmin[bi] = low
        if bcount[bi] == 0:
            map_delete_brick(bi, table, state)


@numba.njit(cache=True, nogil=True, inline="always")
def _meets_phase(lo, hi, size, tile, interleave, phase):
    """Whether the pixels [lo, hi] (clipped to [0, size)) along one image axis meet a block of
    tiles of the current phase."""
    first = np.int64(max(lo + 0.5, 0.0)) // tile // PHASE_BLOCK
    last = np.int64(min(hi + 0.5, size - 1.0)) // tile // PHASE_BLOCK
    return last - first + 1 >= interleave or (phase - first) % interleave <= last - first


@numba.njit(cache=True, nogil=True, inline="always")
def _delete_voxel(bi, lv, table, state):
    table[5][bi, lv, 3] = 0.0
    table[2][bi] -= 1
    table[7][bi] &= ~(np.int64(1) << lv)
    state[1] -= 1


@numba.njit(cache=True, nogil=True, inline="always")
def _seen_through(q0, q1, q2, P, intr, dims, depth, tol, max_sec):
    """Whether a view shows grid point q not deeper than its surface there (:func:`map_sweep`)."""
    for k in range(P.shape[0]):
        oz = P[k, 2, 0] * q0 + P[k, 2, 1] * q1 + P[k, 2, 2] * q2 + P[k, 2, 3]
        if not oz > 0.0:
            continue
        ox = P[k, 0, 0] * q0 + P[k, 0, 1] * q1 + P[k, 0, 2] * q2 + P[k, 0, 3]
        oy = P[k, 1, 0] * q0 + P[k, 1, 1] * q1 + P[k, 1, 2] * q2 + P[k, 1, 3]
        col = np.floor(intr[k, 0] * ox / oz + intr[k, 2] + 0.5)
        row = np.floor(intr[k, 1] * oy / oz + intr[k, 3] + 0.5)
        if not (0.0 <= col < dims[k, 0] and 0.0 <= row < dims[k, 1]):
            continue
        tl = (np.int64(row) // dims[k, 3]) * dims[k, 2] + np.int64(col) // dims[k, 3]
        zlo, zhi = depth[k, tl, 0], depth[k, tl, 1]
        slope = (zhi - zlo) * intr[k, 0] / (dims[k, 3] * zlo)
        if oz <= zhi + tol * min(np.sqrt(1.0 + slope * slope), max_sec):  # NaN (no return): no evidence
            return True
    return False


@numba.njit(cache=True, nogil=True)
def map_evict(threshold, frame, count, table, state):
    """Delete up to ``count`` bricks not met by ``frame`` whose last frame (``blast``) is <=
    ``threshold``, older ones first: every one older than it, then as many at it as the count
    allows (the caller picks the threshold: the count-th oldest). Returns the voxels deleted."""
    blast = table[4]
    voxels = state[1]
    deleted = 0
    for at_threshold in (False, True):
        for bi in range(state[0] - 1, -1, -1):
            if deleted >= count:
                return voxels - state[1]
            f = blast[bi]
            if f != frame and (f == threshold if at_threshold else f < threshold):
                map_delete_brick(bi, table, state)
                deleted += 1
    return voxels - state[1]


@numba.njit(cache=True, nogil=True, inline="always")
def _brick_voxel(vsum, bi, lv, bx, by, bz, mv):
    """Voxel lv of brick bi at (brick corner b) + mv (local offset): its offset inside the brick is
    small (< BRICK voxels), rotated in float32 (mv: the rotation times the voxel) and added to
    the corner's position, rotated in float64 (1e-8 m)."""
    inv = np.float32(1.0) / vsum[bi, lv, 3]
    a0 = np.float32(lv >> (2 * BRICK_BITS)) + vsum[bi, lv, 0] * inv
    a1 = np.float32((lv >> BRICK_BITS) & _LOW) + vsum[bi, lv, 1] * inv
    a2 = np.float32(lv & _LOW) + vsum[bi, lv, 2] * inv
    return (bx + np.float64(mv[0, 0] * a0 + mv[0, 1] * a1 + mv[0, 2] * a2),
            by + np.float64(mv[1, 0] * a0 + mv[1, 1] * a1 + mv[1, 2] * a2),
            bz + np.float64(mv[2, 0] * a0 + mv[2, 1] * a1 + mv[2, 2] * a2))


@numba.njit(cache=True, nogil=True)
def map_query(table, state, voxel, M, o, max_range, F, lo, hi, band):
    """The (m, 3) voxel centroids p = M q + o (q: grid coordinates; M, o: grid -> base_link)
    with |p| <= max_range and, with ``band``, lo <= p . F <= hi. Bricks wholly outside are
    passed over, bricks wholly inside need no test per voxel; the output is allocated once for
    the voxels of the bricks met and the rows written returned (one pass over the voxels)."""
    bkeys, bcount, vsum, bmask = table[1], table[2], table[5], table[7]
    nb = state[0]
    half = 0.5 * BRICK * voxel
    reach = np.sqrt(3.0) * half
    r2 = max_range * max_range
    mv = (M * voxel).astype(np.float32)
    corner = np.empty((nb, 3))
    take = np.zeros(nb, dtype=np.int8)  # 0: no, 1: every voxel inside, 2: test each
    bound = 0
    for bi in range(nb):
        g0, g1, g2 = _brick_corner(bkeys[bi], voxel)
        bx = M[0, 0] * g0 + M[0, 1] * g1 + M[0, 2] * g2 + o[0]
        by = M[1, 0] * g0 + M[1, 1] * g1 + M[1, 2] * g2 + o[1]
        bz = M[2, 0] * g0 + M[2, 1] * g1 + M[2, 2] * g2 + o[2]
        corner[bi, 0], corner[bi, 1], corner[bi, 2] = bx, by, bz
        x = bx + M[0, 0] * half + M[0, 1] * half + M[0, 2] * half  # the brick's centre
        y = by + M[1, 0] * half + M[1, 1] * half + M[1, 2] * half
        z = bz + M[2, 0] * half + M[2, 1] * half + M[2, 2] * half
        dist = np.sqrt(x * x + y * y + z * z)
        if dist - reach > max_range:
            continue
        inside = dist + reach <= max_range
        if band:
            s = x * F[0] + y * F[1] + z * F[2]
            if s + reach < lo or s - reach > hi:
                continue
            inside = inside and lo <= s - reach and s + reach <= hi
        take[bi] = 1 if inside else 2
        bound += bcount[bi]
    out = np.empty((bound, 3))
    m = 0
    for bi in range(nb):
        if take[bi] == 0:
            continue
        bx, by, bz = corner[bi, 0], corner[bi, 1], corner[bi, 2]
        bits = bmask[bi]
        while bits != 0:
            lv = _lowest_bit(bits)
            bits &= bits - 1
            x, y, z = _brick_voxel(vsum, bi, lv, bx, by, bz, mv)
            if take[bi] == 2:
                s = x * F[0] + y * F[1] + z * F[2]
                if not (x * x + y * y + z * z <= r2 and (not band or (lo <= s and s <= hi))):
                    continue
            out[m, 0], out[m, 1], out[m, 2] = x, y, z
            m += 1
    return out[:m]


@numba.njit(cache=True, nogil=True)
def pinhole_residual(pts, w, h, intr, n):
    """The largest reprojection error (pixels) of an n x n lattice of an h x w image's finite
    points (float32, any strides) under the pinhole intr = fx, fy, cx, cy (0: none finite)."""
    worst = 0.0
    for i in range(n):
        row = (i * (h - 1)) // max(n - 1, 1)
        for j in range(n):
            col = (j * (w - 1)) // max(n - 1, 1)
            p = row * w + col
            x, y, z = np.float64(pts[p, 0]), np.float64(pts[p, 1]), np.float64(pts[p, 2])
            if np.isfinite(x + y + z) and z > 1e-6:
                worst = max(worst, abs(intr[0] * x / z + intr[2] - col), abs(intr[1] * y / z + intr[3] - row))
    return worst


@numba.njit(cache=True, nogil=True)
def map_stamp_span(table, state, frame, ring):
    """(oldest, newest) stamp of the voxels held (-inf for one older than the ring)."""
    vframe, bmask = table[6], table[7]
    lo, hi = np.inf, -np.inf
    for bi in range(state[0]):
        bits = bmask[bi]
        while bits != 0:
            f = vframe[bi, _lowest_bit(bits)]
            bits &= bits - 1
            st = ring[f & (ring.size - 1)] if frame - f < ring.size else -np.inf
            lo, hi = min(lo, st), max(hi, st)
    return lo, hi


#: The local map's kernels (for the test that none compiles after :func:`warm_up_local_map`).
LOCAL_MAP_COMPILED = (map_delete_brick, map_insert_tiles, map_sweep, map_evict, map_query, map_stamp_span,
                      pinhole_residual)
_WARM_MAP: float | None = None


def new_map_table(bricks: int) -> tuple[np.ndarray, ...]:
    """An empty local-map table for ``bricks`` bricks (module comment above)."""
    cap = 1 << (2 * bricks - 1).bit_length()
    return (np.full((cap, 2), EMPTY, dtype=np.int64), np.empty(bricks, dtype=np.int64),
            np.empty(bricks, dtype=np.int32), np.empty(bricks, dtype=np.int32), np.empty(bricks, dtype=np.int32),
            np.empty((bricks, BRICK_VOXELS, 4), dtype=np.float32), np.empty((bricks, BRICK_VOXELS), dtype=np.int32),
            np.empty(bricks, dtype=np.int64))


def warm_up_local_map() -> float:
    """Run the local map's kernels once on tiny inputs of the types
    :class:`~tunnel_perception.local_map.LocalMap` passes (the point layouts of :func:`warm_up`),
    so that no insert or query pays JIT time. Returns the seconds the first call took (0 after)."""
    global _WARM_MAP
    if _WARM_MAP is not None:
        return 0.0
    t0 = time.perf_counter()
    rec = np.zeros((4, 4), dtype=np.float32)
    rec[:, :3] = [[0.1, 0.2, 0.3], [np.nan, 0, 0], [np.inf, 0, 0], [1.0, 1.0, 1.0]]
    ro = rec.copy()
    ro.flags.writeable = False
    packed = np.ascontiguousarray(rec[:, :3])
    packed_ro = packed.copy()
    packed_ro.flags.writeable = False
    A, b, c = np.eye(3) * 10.0, np.full(3, float(MAP_KEY_OFFSET)), np.zeros(3)
    counts = np.zeros(3, dtype=np.int64)
    state = np.zeros(2, dtype=np.int64)
    table = new_map_table(8)
    for pts in (ro[:, :3], rec[:, :3], packed, packed_ro):
        for w, h, tile in ((2, 2, 2), (4, 1, 1)):
            table = new_map_table(8)
            state[:] = 0
            depth = np.empty((1, 2), dtype=np.float32)
            map_insert_tiles(pts, w, h, tile, 0, 0, 2, 0.05, 1, 0, 0, A, b, c, 25.0, 1, 1, table, state, 64, depth,
                             counts)
            pinhole_residual(pts, w, h, np.array([1.0, 1.0, 0.5, 0.5]), 5)
    P = np.zeros((1, 3, 4))
    P[0, :, :3] = np.eye(3)
    intr = np.array([[1.0, 1.0, 0.5, 0.5]])
    dims = np.array([[2, 2, 1, 2, 1, 0, 0]], dtype=np.int64)
    ring = np.zeros(16)
    zm = np.full((1, 1, 2), 2.0, dtype=np.float32)
    map_sweep(2, 1, ring, 1.0, 5.0, np.zeros(3), 100.0, 0.1, np.eye(3), P, intr, dims, zm, 0.1, 3.0, table, state,
              counts)
    map_query(table, state, 0.1, np.eye(3), np.zeros(3), 10.0, np.ones(3), 0.0, 1.0, True)
    map_stamp_span(table, state, 2, ring)
    map_evict(1, 2, 1, table, state)
    if state[0]:
        map_delete_brick(0, table, state)
    _WARM_MAP = time.perf_counter() - t0
    return _WARM_MAP
