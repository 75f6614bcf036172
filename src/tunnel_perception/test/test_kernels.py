"""The compiled voxelisation kernel against a straightforward numpy reference (no timings)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tunnel_perception import kernels
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.pointcloud2 import decode_view, encode, layout_of, xyz_image
from tunnel_perception.voxel_cloud import GRID_ROTATION, LazyVoxelCloud, VoxelGrid


def block_pixels(w, h, bsz, blocks):
    """The pixel indices of the ``bsz`` x ``bsz`` blocks of an h x w image (inside the image)."""
    bw = -(-w // bsz)
    out = []
    for blk in blocks:
        r0, c0 = (blk // bw) * bsz, (blk % bw) * bsz
        out += [r * w + c for r in range(r0, min(r0 + bsz, h)) for c in range(c0, min(c0 + bsz, w))]
    return np.array(out, dtype=np.intp)


def reference_sums(pts, idx, A, b, c, r2, bits):
    """{key: (offset sums (3,), count)} of the points pts[idx], in float64 numpy."""
    p = np.asarray(pts, dtype=np.float64)[idx][:, :3]
    with np.errstate(invalid="ignore", over="ignore"):
        d = p - c
        keep = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] <= r2
    p = p[keep]
    # the same operation order as the kernel: (A0 x + A1 y) + A2 z + b, per axis
    u = np.stack([A[j, 0] * p[:, 0] + A[j, 1] * p[:, 1] + A[j, 2] * p[:, 2] + b[j] for j in range(3)])
    cell = np.floor(u)
    ijk = np.clip(cell.astype(np.int64), 0, (1 << bits) - 1)
    key = (ijk[0] << (2 * bits)) | (ijk[1] << bits) | ijk[2]
    off = u - cell
    out: dict[int, list] = {}
    for k in np.unique(key):
        m = key == k
        out[int(k)] = [off[:, m].sum(axis=1), int(m.sum())]
    return out


def kernel_sums(pts, w, h, bsz, blocks, A, b, c, r2, bits, cap=16):
    """The same through :func:`kernels.accumulate_image_blocks`, with a deliberately tiny table
    so that it stops and is grown (:func:`kernels.rehash`) several times."""
    table, n, start, added = kernels.new_table(cap), 0, 0, 0
    while start < blocks.size:
        if 2 * (n + bsz * bsz) > table[0].size:
            table = kernels.rehash(*table, n, 4 * table[0].size)
        start, n, k = kernels.accumulate_image_blocks(pts, w, h, bsz, blocks, start, A, b, c, r2, bits, *table, n)
        added += k
    tkeys, tidx, dkeys, dacc = table
    assert np.count_nonzero(tkeys >= 0) == n and len(set(dkeys[:n].tolist())) == n
    assert np.all(dkeys[tidx[tkeys >= 0]] == tkeys[tkeys >= 0])  # the hash finds every voxel
    return {int(dkeys[v]): [dacc[v, :3], dacc[v, 3]] for v in range(n)}, added


def assert_same(ours, ref):
    """The same voxels with the same counts (exact) and sums (up to the order of additions)."""
    assert ours.keys() == ref.keys()
    for k, (s, n) in ref.items():
        assert ours[k][1] == n
        np.testing.assert_allclose(ours[k][0], s, rtol=0, atol=1e-12)


def random_cloud(rng, n, rec=3, dtype=np.float32):
    """(n, rec) records whose first three values are points: ~10% NaN, some Inf, some points
    exactly on voxel faces (integer coordinates in voxel units for A = identity)."""
    P = np.zeros((n, rec), dtype=dtype)
    P[:, :3] = rng.uniform(-6, 6, (n, 3))
    faces = rng.random(n) < 0.2
    P[faces, :3] = np.round(P[faces, :3])  # exactly on faces (and edges, corners)
    P[rng.random(n) < 0.1, rng.integers(0, 3)] = np.nan
    P[rng.random(n) < 0.02, 0] = np.inf
    P[rng.random(n) < 0.02, 2] = -np.inf
    if rec > 3:
        P[:, 3:] = 123.0  # padding never read
    return P


@pytest.mark.parametrize(("rec", "w", "h", "bsz"), [(3, 100, 50, 4), (4, 97, 51, 4), (8, 100, 50, 3),
                                                   (4, 5000, 1, 1)])
def test_kernel_matches_numpy_on_faces_nan_inf(rec, w, h, bsz):
    """Images whose size is not a multiple of the block (edge blocks are partial), and an
    unorganized cloud (a 1 x N image of 1 x 1 blocks)."""
    rng = np.random.default_rng(7)
    P = random_cloud(rng, w * h, rec)
    pts = P[:, :3]  # strided view into the records, like a PointCloud2
    n_blocks = -(-w // bsz) * -(-h // bsz)
    blocks = np.sort(rng.choice(n_blocks, int(0.7 * n_blocks), replace=False)).astype(np.intp)
    A, b, c = np.eye(3), np.full(3, 10.0), np.array([0.5, -0.25, 0.0])
    ref = reference_sums(pts, block_pixels(w, h, bsz, blocks), A, b, c, 25.0, 8)
    ours, added = kernel_sums(pts, w, h, bsz, blocks, A, b, c, 25.0, 8)
    assert added == sum(n for _, n in ref.values())
    assert_same(ours, ref)
    on_face = [k for k, (s, _) in ref.items() if np.any(s == 0.0)]
    assert on_face  # points exactly on faces were there, and went to the upper voxel like floor()


def test_kernel_matches_numpy_with_a_camera_transform_and_readonly_float64_records():
    rng = np.random.default_rng(11)
    P = random_cloud(rng, 8000, 4)
    ro = P.copy()
    ro.flags.writeable = False  # a PointCloud2 buffer
    voxel = 0.05
    grid = VoxelGrid(voxel, np.zeros(3), 5.0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t = np.array([0.1, -0.2, 0.3])
    A = GRID_ROTATION @ R / voxel
    b = GRID_ROTATION @ t / voxel - grid.origin
    blocks = np.arange(8000, dtype=np.intp)
    ref = reference_sums(ro[:, :3], blocks, A, b, np.zeros(3), 25.0, grid.bits)
    ours, _ = kernel_sums(ro[:, :3], 8000, 1, 1, blocks, A, b, np.zeros(3), 25.0, grid.bits)
    assert_same(ours, ref)
    # float64 records (FLOAT64 PointCloud2 fields): the kernel reads them in float64 too
    P64 = random_cloud(rng, 3000, 5, np.float64)
    blocks64 = np.arange(3000, dtype=np.intp)
    assert_same(kernel_sums(P64[:, :3], 3000, 1, 1, blocks64, A, b, np.zeros(3), 25.0, grid.bits)[0],
                reference_sums(P64[:, :3], blocks64, A, b, np.zeros(3), 25.0, grid.bits))


def test_voxels_evicted_from_the_kernel_cache_and_met_again_add_up():
    """Points of one voxel far apart in the pixel order, with many other voxels between them
    (more than the kernel's cache lines), still sum into one voxel."""
    n_vox = 4 * kernels.CACHE_LINES
    centres = np.stack(np.unravel_index(np.arange(n_vox), (16, 16, n_vox // 256)), axis=1) + 0.5
    pts = np.concatenate([centres - 0.2, centres + 0.1, centres]).astype(np.float32)  # each voxel 3 times
    blocks = np.arange(pts.shape[0], dtype=np.intp)
    A, b, c = np.eye(3), np.zeros(3), np.zeros(3)
    ours, added = kernel_sums(pts, pts.shape[0], 1, 1, blocks, A, b, c, 1e6, 8)
    assert added == pts.shape[0] and len(ours) == n_vox
    assert all(n == 3 for _, n in ours.values())
    assert_same(ours, reference_sums(pts, blocks, A, b, c, 1e6, 8))


def test_grid_through_the_kernel_equals_the_grid_of_all_points():
    """A padded organized PointCloud2 added block set by block set (repeated blocks skipped)
    gives the centroids of VoxelGrid.add on the same points (base_link, range-cropped)."""
    rng = np.random.default_rng(3)
    img = rng.uniform(-3, 3, (48, 64, 3)).astype(np.float32)
    img[rng.random((48, 64)) < 0.1] = np.nan
    img[0, 0] = [np.inf, 0, 0]
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t = np.array([0.2, 0.0, -0.1])
    view = CloudView(decode_view(encode(img, "cam", extra={"i": np.zeros((48, 64), np.float32)})), R, t)
    lazy = LazyVoxelCloud([view], 0.1, np.zeros(3), 4.0, 4)
    lazy.add_slabs(np.array([1.0, 0.0, 0.0]), np.array([0.5, 1.5]), 0.3)
    lazy.add_balls(np.array([[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]]), 0.6)
    lazy.add_slabs(np.array([0.0, 0.0, 1.0]), np.array([-20.0, 20.0]), 100.0)  # everything else
    pts = img.reshape(-1, 3).astype(np.float64) @ R.T + t
    pts = pts[np.isfinite(pts).all(axis=1)]
    pts = pts[np.linalg.norm(pts, axis=1) <= 4.0]
    assert lazy.n_added == pts.shape[0]
    whole = VoxelGrid(0.1, np.zeros(3), 4.0)
    whole.add(pts)
    a, b = lazy.points, whole.centroids
    assert a.shape == b.shape
    np.testing.assert_allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-9)


def test_warm_up_is_idempotent():
    kernels.warm_up()
    assert kernels.warm_up() == 0.0


@pytest.mark.parametrize("padded", [False, True])
@pytest.mark.parametrize("organized", [True, False])
@pytest.mark.parametrize("as_bytes", [False, True])
def test_no_kernel_compiles_in_a_cycle_after_warm_up(padded, organized, as_bytes):
    """Every layout a PointCloud2 decodes to (point_step 12 or padded, a read-only message
    buffer or a writeable array, organized or not) runs on kernels compiled by warm_up: a
    compile in a cycle would stall the first frame for seconds."""
    from tunnel_perception.pipeline import AxisEstimator

    kernels.warm_up()
    from tunnel_perception.sections import _kernel as sections_kernel

    compiled = (*kernels.COMPILED, sections_kernel())
    before = {k: len(k.signatures) for k in compiled}
    rng = np.random.default_rng(5)
    img = np.stack(np.meshgrid(np.linspace(-1, 1, 32), np.linspace(-1, 1, 24)), axis=-1)
    img = np.concatenate([img, np.ones((24, 32, 1))], axis=-1).astype(np.float32) * np.float32(1.5)
    img[rng.random((24, 32)) < 0.1] = np.nan
    pts = img if organized else img.reshape(-1, 3)
    msg = encode(pts, "cam", extra={"i": np.zeros(pts.shape[:-1], np.float32)} if padded else None)
    # a deserialised message's read-only buffer, or a writeable one
    xyz = xyz_image(bytes(msg.data), layout_of(msg)) if as_bytes else decode_view(msg)
    assert xyz.flags.writeable != as_bytes
    view = CloudView(xyz, np.eye(3), np.zeros(3))
    AxisEstimator({"algorithm": "robust"}).estimate_views([view], np.array([0.0, 0.0, 1.0]))
    assert {k: len(k.signatures) for k in compiled} == before


@pytest.mark.parametrize(("n", "k", "spread"), [(5000, 10, 0.05), (5000, 12, 2.0), (7, 10, 0.1), (300, 1, 0.5)])
def test_knn_in_ball_is_the_exact_k_nearest(n, k, spread):
    """Against a full sort, for queries near ``around`` (the ball starts small enough to need
    growing when they are spread out) and a cloud smaller than k."""
    rng = np.random.default_rng(n + k)
    pts = rng.normal(size=(n, 3))
    around = pts[0] + 0.01
    at = around + rng.normal(scale=spread, size=(9, 3))
    got = kernels.knn_in_ball(pts, around, at, k)
    assert got.shape == (9, min(k, n))
    for q, row in zip(at, got, strict=True):
        d = np.linalg.norm(pts - q, axis=1)
        want = np.argsort(d)[: min(k, n)]
        assert list(row) == list(want)  # the same points, nearest first


def test_nearest_distances_and_oriented_normals_against_numpy():
    rng = np.random.default_rng(11)
    pts = rng.normal(size=(500, 3))
    q = rng.normal(size=(7, 3))
    want = np.linalg.norm(pts[None] - q[:, None], axis=2).min(axis=1)
    np.testing.assert_allclose(kernels.nearest_distances(pts, q), want, rtol=1e-12)
    assert np.all(np.isinf(kernels.nearest_distances(np.empty((0, 3)), q)))
    # noisy planes z = a x + b y: the PCA normal is (-a, -b, 1) up to noise, oriented to the viewpoint
    plane = np.column_stack([rng.uniform(-1, 1, (500, 2)), np.zeros(500)])
    plane[:, 2] = 0.3 * plane[:, 0] - 0.2 * plane[:, 1] + rng.normal(scale=1e-3, size=500)
    nb = np.argsort(np.linalg.norm(plane[None] - plane[:20, None], axis=2), axis=1)[:, :12]
    for view, sign in ((np.array([0.0, 0.0, 5.0]), 1.0), (np.array([0.0, 0.0, -5.0]), -1.0)):
        got = kernels.oriented_normals(plane, nb, view)
        centred = plane[nb] - plane[nb].mean(axis=1, keepdims=True)
        ref = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))[1][:, :, 0]
        np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", got, ref)), 1.0, atol=1e-9)
        true = sign * np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
        np.testing.assert_allclose(got, np.broadcast_to(true, got.shape), atol=0.02)


def test_block_boxes_and_slab_selection_against_numpy():
    """The sample boxes of every block and superblock, and the blocks whose samples reach a slab,
    against min/max over the five samples in numpy (NaN samples ignored, all-NaN blocks never
    selected)."""
    from tunnel_perception.voxel_cloud import _superblocks

    rng = np.random.default_rng(3)
    bh, bw = 19, 21  # not multiples of the superblock
    corners = rng.uniform(0, 4, (3, bh + 1, bw + 1)).astype(np.float32)
    corners[:, rng.random((bh + 1, bw + 1)) < 0.3] = np.nan
    centres = rng.uniform(0, 4, (3, bh, bw)).astype(np.float32)
    centres[:, rng.random((bh, bw)) < 0.3] = np.nan
    corners[:, :3, :3] = np.nan  # a block (0, 0) without any return
    centres[:, 0, 0] = np.nan
    five = np.stack([corners[:, :-1, :-1], corners[:, :-1, 1:], corners[:, 1:, :-1], corners[:, 1:, 1:], centres])
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        want_lo, want_hi = np.nanmin(five, axis=0).reshape(3, -1), np.nanmax(five, axis=0).reshape(3, -1)
    members, _, _ = _superblocks(bh, bw)
    lo, hi, slo, shi = kernels.block_boxes(corners, centres, members)
    np.testing.assert_array_equal(lo, want_lo)
    np.testing.assert_array_equal(hi, want_hi)
    for s, row in enumerate(members):
        blocks = row[row >= 0]
        np.testing.assert_array_equal(slo[:, s], np.nanmin(want_lo[:, blocks], axis=1))
        np.testing.assert_array_equal(shi[:, s], np.nanmax(want_hi[:, blocks], axis=1))
    f = np.array([0.6, 0.0, 0.8])
    intervals = np.array([[1.0, 1.3], [2.5, 2.6]])
    taken = rng.random(bh * bw) < 0.2
    sel = np.zeros(bh * bw, dtype=bool)
    kernels.blocks_near_slabs(corners, centres, f, intervals, 0.05, taken, sel)
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning):
        s = np.tensordot(f, five.astype(np.float64), axes=([0], [1]))
        s_lo, s_hi = np.nanmin(s, axis=0).ravel(), np.nanmax(s, axis=0).ravel()
    want = np.zeros(bh * bw, dtype=bool)
    for a, b in intervals:
        want |= (s_hi >= a - 0.05) & (s_lo <= b + 0.05)
    want &= ~taken
    assert not want[0] and want.sum() > 10
    np.testing.assert_array_equal(sel, want)


def _atan2_sectors(pts, centre, e1, e2, bins):
    rel = pts - centre
    return np.floor((np.arctan2(rel @ e2, rel @ e1) + np.pi) / (2 * np.pi) * bins).astype(np.int64) % bins


@pytest.mark.parametrize("bins", [12, 36, 72])
def test_sector_kernels_bin_by_angle_exactly_as_atan2(bins):
    """sector_mean and largest_empty_run use a pseudo-angle; their sectors are atan2's (points on a
    sector's bound may fall on either side by rounding, in both)."""
    rng = np.random.default_rng(bins)
    e1, e2 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    centre = np.array([1.0, 0.3, -0.2])
    for n in (1, 7, 500):
        pts = centre + rng.normal(size=(n, 3)) * [0.1, 1.0, 2.0]
        # points just either side of every sector's bound
        a = np.concatenate([np.linspace(-np.pi, np.pi, bins + 1)[:-1] + side for side in (-1e-9, 1e-9)])
        edge = centre + np.stack([np.zeros(a.size), np.cos(a), np.sin(a)], axis=1) * 1.3
        pts = np.ascontiguousarray(np.vstack([pts, edge]))
        sector = _atan2_sectors(pts, centre, e1, e2, bins)
        counts = np.bincount(sector, minlength=bins)
        means = np.stack([np.bincount(sector, weights=pts[:, k], minlength=bins) for k in range(3)], axis=1)
        want = (means[counts > 0] / counts[counts > 0, None]).mean(axis=0)
        assert np.allclose(kernels.sector_mean(pts, centre, e1, e2, bins, 0), want, atol=1e-9)
        filled = np.concatenate([counts > 0] * 2)
        runs = [len(r) for r in "".join("x" if f else "." for f in filled).split("x")]
        assert kernels.largest_empty_run(pts, centre, e1, e2, bins) == min(max(runs), bins)


def test_largest_empty_run_of_a_half_ring_and_of_nothing():
    a = np.linspace(0.01, np.pi - 0.01, 200)  # the upper half only
    ring = np.ascontiguousarray(np.stack([np.zeros_like(a), np.cos(a), np.sin(a)], axis=1))
    e1, e2 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    assert kernels.largest_empty_run(ring, np.zeros(3), e1, e2, 72) == 36
    assert kernels.largest_empty_run(np.zeros((0, 3)), np.zeros(3), e1, e2, 72) == 72


def test_near_segments_against_numpy():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, size=(2000, 3))
    knots = np.array([[0.0, 0, 0], [1.0, 0.5, 0], [1.5, -0.5, 0.3]])
    want = np.zeros(len(pts), dtype=bool)
    for a, b in itertools.pairwise(knots):
        f = np.clip((pts - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        want |= np.linalg.norm(pts - a - f[:, None] * (b - a), axis=1) <= 0.4
    got = kernels.near_segments(pts, np.ascontiguousarray(knots[:-1]), np.ascontiguousarray(knots[1:]), 0.4)
    assert np.array_equal(got, want) and want.any() and not want.all()


def test_the_angular_centroid_bridges_an_unseen_roof_with_its_chord():
    """A circle of radius 1 seen without its top 60 deg: the seen sectors alone put the centre
    ~0.16 m low; their chord across the gap brings it within 0.03 m. A gap wider than max_fill
    counts as nothing (the seen sectors' mean), as does max_fill 0, and so does a gap to the side
    (a branch's mouth) or below (a floor: not a roof above the camera's view)."""
    a = np.radians(np.arange(0.0, 360.0, 0.5))
    up = np.degrees(np.abs(np.angle(np.exp(1j * (a - np.pi / 2))))) < 30.0
    ring = np.stack([np.zeros(a.size), np.cos(a), np.sin(a)], axis=1)[~up]
    e1, e2 = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    centre = np.zeros(3)
    seen = kernels.sector_mean(ring, centre, e1, e2, 36, 0)
    bridged = kernels.sector_mean(ring, centre, e1, e2, 36, 9)
    assert seen[2] < -0.1 and abs(bridged[2]) < 0.03 and abs(bridged[1]) < 0.02
    narrow = kernels.sector_mean(ring, centre, e1, e2, 36, 3)  # a 60 deg gap is 6 sectors > 3
    np.testing.assert_allclose(narrow, seen, atol=1e-12)
    mouth = np.degrees(np.abs(np.angle(np.exp(1j * a)))) < 30.0  # the same gap to the side: a branch
    side = np.stack([np.zeros(a.size), np.cos(a), np.sin(a)], axis=1)[~mouth]
    np.testing.assert_allclose(kernels.sector_mean(side, centre, e1, e2, 36, 9),
                               kernels.sector_mean(side, centre, e1, e2, 36, 0), atol=1e-12)
    floor = np.stack([np.zeros(a.size), np.cos(a), -np.sin(a)], axis=1)[~up]  # the same gap below
    np.testing.assert_allclose(kernels.sector_mean(floor, centre, e1, e2, 36, 9),
                               kernels.sector_mean(floor, centre, e1, e2, 36, 0), atol=1e-12)
