"""The complete & robust algorithm of Section 5.4.2, steps 2-9 (step 1, the downsampled cloud
W_s, comes from a :class:`WsSource`: :mod:`tunnel_perception.voxel_cloud`). Every function is one step.

All vectors are in one frame (base_link in perception_node) with the vehicle at ``c`` moving
along the unit heading ``F`` (eq. 7).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from tunnel_common.geometry import axes_across, unit
from tunnel_perception import free_space, kernels
from tunnel_perception.neighbours import BruteForceIndex, MeanNormalFn
from tunnel_perception.sections import Sections, extract_sections

#: Candidate status, coloured as the markers of the paper's Fig. 14.
VALID = "valid"  # a centroid of step 4 with clearance > d_safe (yellow)
INVALID = "invalid"  # a centroid of step 4 closer than d_safe to W_s (red)
ADJUSTED = "adjusted"  # moved by step 6 and valid in step 7 (orange)
ADJUSTED_INVALID = "adjusted_invalid"  # moved by step 6 and still invalid (blue)
STATUSES = (VALID, INVALID, ADJUSTED, ADJUSTED_INVALID)


@dataclass
class Candidate:
    """A point of the list L: a section centroid g_i or its adjustment."""

    position: np.ndarray
    section: int  # i of O_i
    status: str
    clearance: float  # d_g,i to W_s, metres

    @property
    def valid(self) -> bool:
        return self.status in (VALID, ADJUSTED)


@dataclass
class RobustOutcome:
    candidates: list[Candidate]  # the list L after step 7
    sections: Sections  # step 3 (eq. 10)
    g1: np.ndarray | None  # step 8
    g2: np.ndarray | None
    adjusted_used: bool  # G1 or G2 comes from step 6 (or was moved off clutter beside the path)
    path_blocked: bool = False  # step 8 found two points but no clear path to them
    corridor_closed: bool = False  # the selected centroids' path was blocked: these are step 4's own
    free_space: bool = False  # G1, G2 lie on the free-space path round clutter (tunnel_perception.free_space)


def step2_section_distances(d1: float, d2: float, n_sections: int, distances: Sequence[float] = ()) -> np.ndarray:
    """D_1 < ... < D_N: ``distances`` when given, else N distances evenly from d1 to d2
    (the paper's experiments: 1.25, 1.5, 1.75 m). The points O_i = c + D_i F follow (8)."""
    if len(distances):
        return np.asarray(distances, dtype=float)
    return np.linspace(d1, d2, n_sections)


#: Step 4's centroid: of the points (the paper), or of the section's angular sectors around its
#: centre (each sector's mean point weighs the same, so a wall seen densely from close by and a
#: roof seen sparsely from afar pull alike: the middle between the walls, whatever the sampling).
CENTROIDS = ("points", "angular")
ANGULAR_BINS = 36
#: Empty angles up to this wide between two seen walls, above the centre, count as the chord between
#: them (degrees).
ANGULAR_FILL_DEG = 90.0


def angular_centroids(sections: Sections, c: np.ndarray, F: np.ndarray, bins: int = ANGULAR_BINS,
                      rounds: int = 3, fill_deg: float = ANGULAR_FILL_DEG) -> np.ndarray:
    """(N, 3) per section the mean of the mean points of its angular sectors around the section's
    centre (along F), the centre found by iterating from the points' centroid; NaN for an empty
    section. A ring sampled evenly gives its centroid; one sampled densely on one side and sparsely
    on the other gives the middle between its walls. Empty sectors up to ``fill_deg`` between seen
    ones above the centre (a roof above the camera's view) count as the chord across them: without
    it the centre of a section seen without its roof sinks toward the floor."""
    fill = int(fill_deg / (360.0 / bins) + 1e-9)
    out = np.full((sections.counts.size, 3), np.nan)
    e1, e2 = axes_across(F)
    for i in range(sections.counts.size):
        pts = np.ascontiguousarray(sections.section(i), dtype=np.float64)
        if len(pts) == 0:
            continue
        centre = pts.mean(axis=0)
        for _ in range(rounds):
            centre = kernels.sector_mean(pts, centre, e1, e2, bins, fill)
        out[i] = centre
    return out


def step3_4_sections(W: np.ndarray, c: np.ndarray, F: np.ndarray, D: np.ndarray, epsilon: float,
                     max_range: float, min_points: int, centroid: str = "points",
                     fill_deg: float = ANGULAR_FILL_DEG) -> tuple[Sections, np.ndarray]:
    """Step 3: the sections O_i of W_s by (10) with tolerance epsilon; step 4: their centroids
    g_i (the list L; ``centroid``: see :data:`CENTROIDS`). A section with fewer than ``min_points``
    points has no centroid (NaN)."""
    sections = extract_sections(W, c, F, D, epsilon, max_range)
    g = sections.centroids.copy() if centroid == "points" else angular_centroids(sections, c, F, fill_deg=fill_deg)
    g[sections.counts < min_points] = np.nan
    return sections, g


def step5_validate(points: np.ndarray, index: BruteForceIndex, d_safe: float) -> tuple[np.ndarray, np.ndarray]:
    """Step 5: d_g,i = the distance from each point to W_s; valid when d_g,i > d_safe."""
    d = index.clearance(points)
    return d, d > d_safe


def step6_adjust(g: np.ndarray, d_g: float, c: np.ndarray, index: BruteForceIndex, mean_normal: MeanNormalFn,
                 nearest_k: int, d_safe: float, push_margin: float) -> np.ndarray:
    """Step 6: move an invalid point away from its ``nearest_k`` nearest neighbours in W_s along
    the mean of their surface normals (oriented toward free space, i.e. the vehicle) by
    d_safe - d_g,i + push_margin, i.e. by more than d_safe - d_g,i.

    If the normals cancel out (a point between two facing walls), the direction away from the
    nearest neighbour is used, and toward the vehicle if the point sits on it."""
    n, nearest = mean_normal(g, nearest_k)
    norm = float(np.linalg.norm(n))
    if norm < 0.2:
        away = g - index.points[nearest]
        if np.linalg.norm(away) < 1e-9:
            away = c - g
        n, norm = away, float(np.linalg.norm(away))
    if norm < 1e-12:
        return g.copy()
    return g + (n / norm) * (d_safe - d_g + push_margin)


#: Step 8's G2 lies at least this far from G1: two adjustments (step 6) may land on one point, and
#: the axis direction G1 -> G2 (what navigation steers by) needs two distinct points.
MIN_AXIS_SEPARATION = 0.05  # m


def steps6_7_adjust(invalid: Sequence[Candidate], cloud: WsSource, c: np.ndarray, p: dict,
                    normals_for: Callable[[BruteForceIndex], MeanNormalFn]) -> list[Candidate]:
    """Steps 6-7 on the invalid points of L: push each (step 6) and validate the result (step 7);
    a point still invalid is pushed again from where it landed, up to ``adjust_rounds`` pushes in
    all (1: the paper). Returns the adjusted points, ADJUSTED or ADJUSTED_INVALID (the last push)."""
    out: list[Candidate] = []
    pending = list(invalid)
    rounds = int(p.get("adjust_rounds", 1))
    for round_ in range(rounds):
        if not pending:
            break
        # the neighbourhoods step 6 uses around the points still invalid
        cloud.add_balls(np.array([x.position for x in pending]),
                        np.array([x.clearance for x in pending]) + neighbourhood_reach(p["voxel_size"]))
        index = BruteForceIndex(cloud.points)
        if not len(index):
            break
        mean_normal = normals_for(index)
        moved = np.array([step6_adjust(x.position, x.clearance, c, index, mean_normal, p["nearest_k"], p["d_safe"],
                                       p["push_margin"]) for x in pending])
        cloud.add_balls(moved, np.minimum(p["d_safe"], cloud.clearance_bound(moved)))
        d_a, ok_a = step5_validate(moved, BruteForceIndex(cloud.points), p["d_safe"])
        last = round_ == rounds - 1
        still = []
        for x, m, dist, good in zip(pending, moved, d_a, ok_a, strict=True):
            cand = Candidate(m, x.section, ADJUSTED if good else ADJUSTED_INVALID, float(dist))
            if good or last:
                out.append(cand)
            else:
                still.append(cand)
        pending = still
    return out


def step8_closest_two(candidates: Sequence[Candidate], c: np.ndarray) -> tuple[Candidate, Candidate] | None:
    """Step 8: the two valid points of L closest to the vehicle, nearer first (G1, G2); G2 the
    nearest valid point at least :data:`MIN_AXIS_SEPARATION` from G1."""
    valid = sorted((x for x in candidates if x.valid), key=lambda x: float(np.linalg.norm(x.position - c)))
    if not valid:
        return None
    first = valid[0]
    second = next((x for x in valid[1:] if np.linalg.norm(x.position - first.position) >= MIN_AXIS_SEPARATION), None)
    return None if second is None else (first, second)


def path_samples(c: np.ndarray, g1: np.ndarray, g2: np.ndarray, spacing: float,
                 lengths: tuple[float, float] | None = None) -> np.ndarray:
    """Points every ``spacing`` along the path the vehicle flies: from a third of the way to G1
    (nearer, the vehicle's own clearance decides) to G1, then on to G2 (as many samples as for
    legs of ``lengths`` when given: paths compared sample by sample)."""
    out = []
    for leg, (a, b, start) in enumerate(((c, g1, 1.0 / 3.0), (g1, g2, 0.0))):
        length = np.linalg.norm(b - a) if lengths is None else lengths[leg]
        n = max(2, int(np.ceil(length / spacing)) + 1)
        f = np.linspace(start, 1.0, n)
        out.append(a[None, :] + f[:, None] * (b - a)[None, :])
    return np.vstack(out)


#: Directions around the path that :func:`search_clear_offset` tries on each ring.
SEARCH_DIRECTIONS = 12


def _near_path(points: np.ndarray, knots: Sequence[np.ndarray], radius: float) -> np.ndarray:
    """The points within ``radius`` of the polyline through ``knots``: all a path check reads."""
    k = np.ascontiguousarray(np.array(knots, dtype=np.float64))
    pts = np.ascontiguousarray(points, dtype=np.float64)
    return pts[kernels.near_segments(pts, k[:-1], k[1:], radius)]


def search_clear_offset(points: np.ndarray, c: np.ndarray, g1: np.ndarray, g2: np.ndarray, d_safe: float,
                        spacing: float, reach: float) -> np.ndarray | None:
    """The smallest shift of G1, G2 perpendicular to the path (rings d_safe / 2 apart, out to ``reach``,
    :data:`SEARCH_DIRECTIONS` directions each) whose whole path keeps d_safe from W_s; on the first ring
    with clear paths, the one with the most clearance. None: no clear path within reach (clutter
    across the whole section). (Preferring a way round in the open to the smallest shift pulled the
    vehicle into every cross-cut: the open space there is the branch.)"""
    e1, e2 = axes_across(g2 - c)
    # samples d_safe / 3 apart, each clear by sqrt(d_safe^2 + (spacing / 2)^2): clear in between too
    spacing = max(spacing, d_safe / 3.0)
    need = math.hypot(d_safe, 0.5 * spacing)
    near = _near_path(points, (c, g1, g2), reach + d_safe + spacing)  # a shift s moves the path by <= |s|
    if not len(near):
        return np.zeros(3)
    tree = cKDTree(near)
    a = 2.0 * np.pi * np.arange(SEARCH_DIRECTIONS) / SEARCH_DIRECTIONS
    dirs = np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2
    step = 0.5 * d_safe
    for ring in range(1, int(np.floor(reach / step + 1e-9)) + 1):
        shifts = ring * step * dirs
        legs = (float(np.linalg.norm(g1 - c)) + ring * step, float(np.linalg.norm(g2 - g1)))
        paths = np.stack([path_samples(c, g1 + s, g2 + s, spacing, legs) for s in shifts])
        d, _ = tree.query(paths.reshape(-1, 3), distance_upper_bound=2.0 * d_safe)
        worst = d.reshape(len(shifts), -1).min(axis=1)
        best = int(np.argmax(worst))
        if worst[best] > need:
            return shifts[best]
    return None


def _pushed_clear(cloud: WsSource, c: np.ndarray, g1: np.ndarray, end: np.ndarray, d_safe: float,
                  push_margin: float, spacing: float, tries: int) -> tuple[np.ndarray, bool]:
    """The shift (pushes off the nearest point of W_s at the worst sample, perpendicular to the path,
    up to ``tries``) after which the path to G1 and on to ``end`` keeps d_safe; and whether it does."""
    shift = np.zeros(3)
    for _ in range(tries + 1):
        a, b = g1 + shift, end + shift
        samples = path_samples(c, a, b, spacing)
        cloud.add_balls(samples, d_safe)
        index = BruteForceIndex(_near_path(cloud.points, (samples[0], a, b), d_safe + spacing))
        if not len(index):
            return shift, True
        d = index.clearance(samples)
        worst = int(np.argmin(d))
        if d[worst] > d_safe:
            return shift, True
        _, nearest = index.nearest(samples[worst], 1)
        away = samples[worst] - index.points[nearest[0]]
        along = unit(b - c)
        away = away - float(np.dot(away, along)) * along
        norm = float(np.linalg.norm(away))
        if norm < 1e-9:
            break
        shift = shift + away / norm * (d_safe - float(d[worst]) + push_margin)
    return shift, False


def _searched(cloud: WsSource, c: np.ndarray, g1: np.ndarray, end: np.ndarray, d_safe: float, spacing: float,
              reach: float) -> np.ndarray | None:
    span = reach + d_safe + spacing
    cloud.add_balls(path_samples(c, g1, end, max(spacing, 0.5 * span)), 1.5 * span)
    return search_clear_offset(cloud.points, c, g1, end, d_safe, spacing, reach)


def _path_start(c: np.ndarray, g1: np.ndarray, g2: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """The first ``length`` metres of the path c -> G1 -> G2, as its two legs' ends."""
    first = float(np.linalg.norm(g1 - c))
    if first >= length:
        a = c + (g1 - c) * (length / first)
        return a, a
    leg = float(np.linalg.norm(g2 - g1))
    rest = length - first
    return g1, (g1 + (g2 - g1) * (rest / leg) if leg > rest else g2)


def step8_clear_path(cloud: WsSource, c: np.ndarray, g1: np.ndarray, g2: np.ndarray, d_safe: float,
                     push_margin: float, spacing: float, tries: int = 3, search_reach: float = 0.0,
                     lookahead: float = np.inf) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """After step 8, the path the vehicle flies keeps d_safe from every point of W_s: clutter beside it
    (a machine at the wall, a block on the floor, a duct under the roof) moves G1 and G2 alike,
    perpendicular to the path. Returns (G1, G2, moved, clear).

    - The near path, the first ``lookahead`` metres toward G1 and on toward G2 (every cycle checks
      again), must be clear: pushes off the nearest point at the worst sample (d_safe - d + push_margin, up to
      ``tries``), then, when they end between two obstacles, :func:`search_clear_offset` up to
      ``search_reach`` around the estimate; else the cycle has no estimate.
    - Clutter farther along the path is met by the cycles that come nearer to it. (Shifting the
      estimate off clutter 2-5 m ahead as well drifted the vehicle toward the mine's walls.)"""
    near_g1, end = _path_start(c, g1, g2, lookahead)
    shift, clear = _pushed_clear(cloud, c, near_g1, end, d_safe, push_margin, spacing, tries)
    if not clear:
        offset = _searched(cloud, c, near_g1, end, d_safe, spacing, search_reach) if search_reach > 0 else None
        if offset is None:
            return g1 + shift, g2 + shift, bool(np.any(shift)), False
        shift = offset
    return g1 + shift, g2 + shift, bool(np.any(shift)), True


def step9_counter(counter: int, n_valid: int, k: int) -> tuple[int, bool]:
    """Step 9: increment the counter i when L has fewer than 2 valid points, else reset it to 0;
    terminate when it reaches k."""
    counter = counter + 1 if n_valid < 2 else 0
    return counter, counter >= k


class WsSource(Protocol):
    """Where W_s comes from: complete (:class:`tunnel_perception.voxel_cloud.StaticCloud`) or
    built on demand around what the steps look at (:class:`~tunnel_perception.voxel_cloud.LazyVoxelCloud`)."""

    points: np.ndarray

    def add_slabs(self, F: np.ndarray, distances: np.ndarray, half_width: float) -> None: ...

    def add_balls(self, centres: np.ndarray, radius: float | np.ndarray) -> None: ...

    def clearance_bound(self, points: np.ndarray) -> np.ndarray: ...


def neighbourhood_reach(voxel: float) -> float:
    """How far beyond its clearance d_g,i step 6 looks around an invalid point: its nearest
    neighbours and their normal neighbourhoods (four voxels, at least 0.1 m)."""
    return max(0.1, 4.0 * voxel)


#: Step 4's list L replaced before validation: (sections, centroids g) -> the centroids to use
#: (N, 3; NaN: none). Mode M3 restricts a junction's sections to the route's corridor this way.
CentroidSelector = Callable[[Sections, np.ndarray], np.ndarray]


def robust_axis(cloud: WsSource, c: np.ndarray, F: np.ndarray, p: dict,
                normals_for: Callable[[BruteForceIndex], MeanNormalFn],
                select: CentroidSelector | None = None) -> RobustOutcome:
    """Steps 2-8. W_s is read from ``cloud`` after asking it for the regions each step uses:
    the slabs (steps 3-4), the neighbourhoods of the centroids (steps 5-6) and of the adjusted
    points (step 7). ``normals_for(index)`` gives step 6's mean normal near a point of W_s;
    ``select`` may replace step 4's centroids (junctions) before steps 5-8 validate them. When the
    path to the selected ones is blocked (a junction's straight corridor that meets a wall: a
    sharp bend taken for a junction), steps 5-8 run again on step 4's own centroids and the
    outcome says ``corridor_closed``."""
    D = step2_section_distances(p["d1"], p["d2"], p["n_sections"], p["distances"])
    cloud.add_slabs(F, D, p["epsilon"])
    sections, g = step3_4_sections(cloud.points, c, F, D, p["epsilon"], p["max_range"], p["min_section_points"],
                                   p.get("centroid", "points"), p.get("centroid_fill", ANGULAR_FILL_DEG))
    chosen = g if select is None else select(sections, g)
    out = steps5_8(cloud, sections, chosen, c, p, normals_for)
    if out.path_blocked and not np.array_equal(chosen, g, equal_nan=True):
        out = steps5_8(cloud, sections, g, c, p, normals_for)
        out.corridor_closed = True
    return _free_way(out, cloud, c, D, p) if out.g1 is None else out


def _free_way(out: RobustOutcome, cloud: WsSource, c: np.ndarray, D: np.ndarray, p: dict) -> RobustOutcome:
    """No estimate though two sections or more hold the tunnel (clutter: step 8's path to its two
    valid points is blocked, or fewer than two points are valid): G1, G2 on the free-space path
    (:func:`~tunnel_perception.free_space.goals_on_the_way`, ``free_space_path`` on) toward the
    farther of the two valid points, else toward the point of L of the farthest section. A path
    that ends nearer than D_1 is no way on (a dead end: the sections past it empty, step 9 ends
    the flight)."""
    if not p.get("free_space_path", False) or len({x.section for x in out.candidates}) < 2:
        return out  # one section or none: the tunnel's end (step 9 ends the flight there)
    pick = step8_closest_two(out.candidates, c)
    if pick is not None:
        target = pick[1].position
    else:
        target = max(out.candidates, key=lambda x: (x.section, x.valid, x.clearance)).position
    d_safe = float(p["d_safe"])
    radius = float(p.get("tunnel_radius") or 1.0)
    cell = free_space.grid_cell(radius, float(p["voxel_size"]))
    margin = max(1.0, radius) + d_safe + 2.0 * cell  # a way round within the tunnel, and its walls
    box = max(float(D[-1]), float(np.linalg.norm(target - c))) + math.sqrt(3.0) * margin
    cloud.add_balls(c[None, :], box + d_safe + 2.0 * cell)
    goals = free_space.goals_on_the_way(cloud.points, c, target, float(D[0]), float(D[-1]), d_safe, cell, margin)
    if goals is None or float(np.linalg.norm(goals[1] - c)) < float(D[0]):
        return out
    return RobustOutcome(out.candidates, out.sections, goals[0], goals[1], True, corridor_closed=out.corridor_closed,
                         free_space=True)


def steps5_8(cloud: WsSource, sections: Sections, g: np.ndarray, c: np.ndarray, p: dict,
             normals_for: Callable[[BruteForceIndex], MeanNormalFn]) -> RobustOutcome:
    """Steps 5-8 on the centroids g (N, 3; NaN: none) of the sections: validate, adjust, pick G1
    and G2, and keep the path to them clear."""
    present = np.flatnonzero(np.isfinite(g[:, 0]))
    candidates: list[Candidate] = []
    if present.size:
        # W_s within min(d_safe, an upper bound of d_g,i): the exact d_g,i, or that it exceeds d_safe
        cloud.add_balls(g[present], np.minimum(p["d_safe"], cloud.clearance_bound(g[present])))
        d_g, ok = step5_validate(g[present], BruteForceIndex(cloud.points), p["d_safe"])
        for i, dist, good in zip(present, d_g, ok, strict=True):
            candidates.append(Candidate(g[i], int(i), VALID if good else INVALID, float(dist)))
        candidates += steps6_7_adjust([x for x in candidates if x.status == INVALID], cloud, c, p, normals_for)
    pick = step8_closest_two(candidates, c)
    if pick is None:
        return RobustOutcome(candidates, sections, None, None, False)
    a, b = pick
    g1, g2 = a.position.copy(), b.position.copy()
    adjusted = ADJUSTED in (a.status, b.status)
    if p["path_clearance"]:
        g1, g2, moved, clear = step8_clear_path(cloud, c, g1, g2, p["d_safe"], p["push_margin"],
                                                max(p["voxel_size"], 0.05),
                                                search_reach=float(p.get("path_search_reach", 0.0))
                                                * float(p.get("tunnel_radius") or 1.0),
                                                lookahead=float(p.get("path_lookahead", np.inf)))
        if not clear:  # no clear path to the axis estimate: this cycle has none
            return RobustOutcome(candidates, sections, None, None, False, path_blocked=True)
        adjusted = adjusted or moved
    return RobustOutcome(candidates, sections, g1, g2, adjusted)
