"""Wall sections ahead of the vehicle and their gravity centres (paper Section 4, eq. 7-10).

The same slicing serves the kinematic law (two planes at d1, d2) and step 3 of the robust
perception pipeline (N planes at D1 < ... < DN, 5.4.2), in any frame: the vehicle position c
and heading F are given in the frame of the points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def heading_from_velocity(V_prev: np.ndarray) -> np.ndarray:
    """Eq. (7): F(k delta) = V((k-1) delta) / ||V((k-1) delta)||."""
    n = float(np.linalg.norm(V_prev))
    if n < 1e-12:
        raise ValueError("the previous velocity is zero: no heading")
    return np.asarray(V_prev, dtype=float) / n


def section_origins(c: np.ndarray, F: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Eq. (8): O_i = c + D_i F, one row per distance."""
    return np.asarray(c, dtype=float)[None, :] + np.asarray(distances, dtype=float)[:, None] * F[None, :]


@dataclass(frozen=True)
class Sections:
    """Eq. (10) applied to one cloud: which points lie in which section, and the centroids."""

    distances: np.ndarray  # (N,) D_i
    origins: np.ndarray  # (N, 3) O_i
    labels: np.ndarray  # (M,) section index of each returned point
    points: np.ndarray  # (M, 3) the points of all sections, grouped by label in label order
    counts: np.ndarray  # (N,) points per section
    centroids: np.ndarray  # (N, 3) g_i; NaN where the section is empty

    def section(self, i: int) -> np.ndarray:
        """The points of O_i: a slice, the points being grouped by label in label order."""
        end = int(np.sum(self.counts[: i + 1]))
        return self.points[end - int(self.counts[i]):end]


def extract_sections(
    points: np.ndarray,
    c: np.ndarray,
    F: np.ndarray,
    distances: np.ndarray | list[float],
    epsilon: float,
    d_sensing: float | None = None,
) -> Sections:
    """Eq. (9)-(10): O_i = {p in W_s : |<p - O_i, F>| <= epsilon}, with
    W_s = {p : ||p - c|| <= d_sensing} (all points when d_sensing is None), and the
    gravity centre of each O_i. F must be a unit vector. A point may belong to two sections
    when they are closer than 2 epsilon; it is then counted in both.
    """
    distances = np.asarray(distances, dtype=float).reshape(-1)
    c = np.asarray(c, dtype=float).reshape(3)
    F = np.asarray(F, dtype=float).reshape(3)
    pts = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    r2 = np.inf if d_sensing is None else float(d_sensing) ** 2
    members, labels, counts, sums = _kernel()(pts, c, F, distances, float(epsilon), r2)
    centroids = np.full((distances.size, 3), np.nan)
    ok = counts > 0
    centroids[ok] = sums[ok] / counts[ok, None]
    return Sections(distances, section_origins(c, F, distances), labels, members, counts, centroids)


_KERNEL = None
#: Up to this many planes every band point is tested against each; more (the sizer's ladder) are
#: searched for the few near a point.
SCAN_ALL = 6


def _kernel():
    """The compiled eq. (10) (numba, imported on first use: nodes that never slice load no
    JIT): ``section_members(points, c, F, D, epsilon, r2)`` -> (the points of the sections,
    grouped by section and in input order within one; their section labels; points per
    section; (N, 3) sums), in one pass over the points and one over those in the band
    D_1 - epsilon .. D_N + epsilon."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def section_members(points, c, F, D, eps, r2):
            n, k = points.shape[0], D.size
            if k == 0:
                return np.empty((0, 3)), np.empty(0, dtype=np.int32), np.zeros(0, dtype=np.int64), np.zeros((0, 3))
            order = np.argsort(D, kind="mergesort")
            Ds = D[order]
            lo, hi = Ds[0] - eps, Ds[k - 1] + eps
            near = np.empty(n, dtype=np.int64)
            s_near = np.empty(n)
            m = 0
            for j in range(n):
                e0, e1, e2 = points[j, 0] - c[0], points[j, 1] - c[1], points[j, 2] - c[2]
                s = e0 * F[0] + e1 * F[1] + e2 * F[2]  # signed distance ahead of c along F
                if lo <= s <= hi and e0 * e0 + e1 * e1 + e2 * e2 <= r2:
                    near[m], s_near[m] = j, s
                    m += 1
            if k <= SCAN_ALL:  # each plane against every band point: a scan the compiler vectorises
                counts = np.zeros(k, dtype=np.int64)
                for i in range(k):
                    for q in range(m):
                        counts[i] += abs(s_near[q] - D[i]) <= eps
                out = np.empty((counts.sum(), 3))
                out_labels = np.empty(out.shape[0], dtype=np.int32)
                sums = np.zeros((k, 3))
                at = 0
                for i in range(k):
                    for q in range(m):
                        if abs(s_near[q] - D[i]) <= eps:
                            j = near[q]
                            out[at, 0], out[at, 1], out[at, 2] = points[j, 0], points[j, 1], points[j, 2]
                            out_labels[at] = i
                            sums[i, 0] += points[j, 0]
                            sums[i, 1] += points[j, 1]
                            sums[i, 2] += points[j, 2]
                            at += 1
                return out, out_labels, counts, sums
            # many planes (the sizer's ladder): a point can meet a window of `span` sorted planes
            # from first[q], its start found from where evenly spaced planes would put it (one
            # early, for rounding) and walked to the first within eps (any spacing). Each pair is
            # tested exactly as eq. (10) reads, without a branch: (plane, point) pairs are written
            # always and kept by the test, then grouped by plane in point order.
            span = 1
            for i in range(k):
                e = i
                while e < k and Ds[e] <= Ds[i] + 2.0 * eps * (1.0 + 1e-9) + 1e-12:
                    e += 1
                span = max(span, e - i + 1)
            span = min(span, k)
            inv_step = (k - 1) / (Ds[k - 1] - Ds[0]) if Ds[k - 1] > Ds[0] else 0.0
            pair_plane = np.empty(m * span + 1, dtype=np.int64)
            pair_point = np.empty(m * span + 1, dtype=np.int64)
            n_pairs = 0
            counts = np.zeros(k, dtype=np.int64)
            for q in range(m):
                s, t = s_near[q], s_near[q] - eps
                a = min(max(int((t - Ds[0]) * inv_step), 0), k - 1)
                while a > 0 and Ds[a - 1] >= t:
                    a -= 1
                while a < k and Ds[a] < t:
                    a += 1
                a0 = min(max(a - 1, 0), k - span)
                for a in range(a0, a0 + span):
                    i = order[a]
                    pair_plane[n_pairs], pair_point[n_pairs] = i, near[q]
                    inside = abs(s - Ds[a]) <= eps
                    counts[i] += inside
                    n_pairs += inside
            at = np.zeros(k, dtype=np.int64)
            for i in range(1, k):
                at[i] = at[i - 1] + counts[i - 1]
            out = np.empty((n_pairs, 3))
            out_labels = np.empty(n_pairs, dtype=np.int32)
            sums = np.zeros((k, 3))
            for e in range(n_pairs):  # in point order: so within a section, and summed in that order
                i, j = pair_plane[e], pair_point[e]
                x, y, z = points[j, 0], points[j, 1], points[j, 2]
                out[at[i], 0], out[at[i], 1], out[at[i], 2] = x, y, z
                out_labels[at[i]] = i
                at[i] += 1
                sums[i, 0] += x
                sums[i, 1] += y
                sums[i, 2] += z
            return out, out_labels, counts, sums

        _KERNEL = section_members
    return _KERNEL


def slab_candidates(
    points: np.ndarray,
    c: np.ndarray,
    F: np.ndarray,
    distances: np.ndarray | list[float],
    margin: float,
    d_sensing: float | None = None,
) -> np.ndarray:
    """Indices of the points within ``margin`` of any section plane (and within
    d_sensing + margin of c): a superset of eq. (10) for points that are later perturbed by
    at most ``margin - epsilon`` (e.g. simulated sensor noise)."""
    distances = np.asarray(distances, dtype=float)
    rel = points - np.asarray(c, dtype=float)
    s = rel @ F
    keep = np.zeros(points.shape[0], dtype=bool)
    for D in distances:
        keep |= np.abs(s - D) <= margin
    idx = np.flatnonzero(keep)
    if d_sensing is not None and idx.size:
        r2 = np.einsum("ij,ij->i", rel[idx], rel[idx])
        idx = idx[r2 <= (d_sensing + margin) ** 2]
    return idx
