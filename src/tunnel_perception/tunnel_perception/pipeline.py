"""Depth clouds in, G1 and G2 out: the perception pipelines of Section 5.4 without ROS.

:class:`AxisEstimator` is stateful (the counter i of step 9) and runs either algorithm on the
newest cloud(s) of the cameras, all in base_link with the vehicle at the origin:

    est = AxisEstimator({"algorithm": "robust"})
    result = est.estimate(points_base_link, velocity_base_link)          # one (N, 3) cloud
    result = est.estimate_views([CloudView(img, R_base_cam, t_base_cam)], velocity_base_link)

Step 1 (downsampling, W_s): lattice samples of each organized cloud (see
:mod:`tunnel_perception.cloud_ops`), merged in base_link, cropped to ``max_range``, and for the
robust algorithm also to the band of distances along F that steps 3-7 can reach (the sections
+- epsilon, plus two d_safe for the clearance of adjusted points and a normal neighbourhood),
then voxel-downsampled to ``voxel_size``.

Heading F (eq. 7): the vehicle velocity in base_link when it is at least ``min_speed``, else
the body x axis (forward): the vehicle is hovering or its velocity is unknown.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tunnel_common.params import Param, ParamSet, require, strictly_increasing
from tunnel_perception import kernels
from tunnel_perception.cloud_ops import CloudView, auto_stride, select_points
from tunnel_perception.neighbours import NormalsFn, lazy_mean_normal, mean_normal_from
from tunnel_perception.robust import (
    ANGULAR_FILL_DEG,
    CENTROIDS,
    Candidate,
    CentroidSelector,
    robust_axis,
    step2_section_distances,
    step9_counter,
)
from tunnel_perception.simple import simple_axis
from tunnel_perception.voxel_cloud import LazyVoxelCloud, StaticCloud, voxel_downsample

ALGORITHMS = ("robust", "simple")
#: AxisResult.mode: how G1/G2 were obtained this cycle.
MODE_DIRECT = "direct"  # from the gravity centres directly (robust: step 4 valid, Fig. 14a; simple: eq. 30)
MODE_ADJUSTED = "adjusted"  # G1 or G2 is a point moved by step 6 (Fig. 14b-d)
MODE_NONE = "none"  # fewer than two valid points: no estimate, counter i incremented
MODE_TERMINATED = "terminated"  # the counter reached k (step 9)
FORWARD = np.array([1.0, 0.0, 0.0])  # base_link x


def _distances_ok(p: Mapping[str, Any]) -> str | None:
    D = p["distances"]
    if not D:
        return None
    if not strictly_increasing(D):
        return f"parameter 'distances' = {D} must be strictly increasing (D1 < D2 < ... < DN)"
    if D[0] < 0:
        return f"parameter 'distances' = {D} must be >= 0"
    if p["algorithm"] == "robust" and len(D) < 2:
        return "parameter 'distances' needs at least 2 values for the robust algorithm"
    return None


def _range_ok(p: Mapping[str, Any]) -> str | None:
    if p.get("section_sizing") == "auto":  # the range follows the sections (tunnel_perception.sizing)
        return None
    far = max(p["distances"]) if p["distances"] else p["d2"]
    return require(p["max_range"] > far + p["epsilon"],
                   f"max_range ({p['max_range']:g}) must exceed the farthest section D_N + epsilon "
                   f"({far + p['epsilon']:g})")


PERCEPTION_PARAMS = ParamSet(
    "perception",
    (
        Param("algorithm", "robust", "which pipeline: 'robust' (5.4.2, steps 1-9) or 'simple' (5.4.1)",
              choices=ALGORITHMS),
        Param("d1", 1.25, "distance of the first section ahead, D1 (8)", "m", at_least=0.0),
        Param("d2", 1.75, "distance of the last section ahead, DN (8)", "m", greater_than=0.0),
        Param("n_sections", 3, "number N of sections, evenly spaced from d1 to d2 (robust)", at_least=2),
        Param("distances", [], "explicit D1 < ... < DN (overrides d1, d2, n_sections; empty: even spacing)", "m"),
        Param("epsilon", 0.1, "half-thickness of a section slab (10)", "m", greater_than=0.0),
        Param("d_safe", 0.45, "a point of L is valid when its clearance d_g,i to W_s exceeds d_safe (step 5)", "m",
              greater_than=0.0),
        Param("voxel_size", 0.05, "voxel grid of step 1 (0 = no downsampling)", "m", at_least=0.0),
        Param("max_range", 5.0, "points farther than this from the vehicle are dropped (Section 6.1: 5 m)", "m",
              greater_than=0.0),
        Param("k", 10, "step 9: terminate after k consecutive cycles with fewer than 2 valid points", at_least=1),
        Param("min_section_points", 5, "fewer (downsampled) points make a section or a direction empty",
              at_least=1),
        Param("nearest_k", 10, "step 6: nearest neighbours of an invalid point whose normals are averaged",
              at_least=1),
        Param("normal_k", 12, "points of the neighbourhood whose PCA gives a surface normal", at_least=3),
        Param("push_margin", 0.1, "step 6 moves an invalid point by d_safe - d_g,i + push_margin", "m",
              greater_than=0.0),
        Param("adjust_rounds", 3, "steps 6-7 are repeated on a point still invalid after its push, up to this many "
              "pushes (clutter beside clutter: a duct over a machine); 1: the paper's single push", at_least=1),
        Param("centroid", "angular", "step 4's centroid: 'points' (the paper's gravity centre) or 'angular' (the "
              "mean of the section's 10 deg sectors around the heading line: the middle between the walls, however "
              "unevenly they were sampled)", choices=CENTROIDS),
        Param("centroid_fill", ANGULAR_FILL_DEG, "angular centroid: an empty angle up to this wide between two "
              "seen walls, above the centre (a roof above the camera's view), counts as the chord between them; 0: "
              "only the seen sectors", "deg", at_least=0.0, at_most=180.0),
        Param("path_clearance", True, "the path to G1 and G2, not only the two points, keeps d_safe from W_s: "
              "clutter beside it moves the estimate sideways (false: the paper's steps 5-8 only)"),
        Param("path_lookahead", 2.0, "path_clearance: the first this many metres of the path toward G1 and on "
              "toward G2 must be clear (each cycle checks again: clutter near a goal sized out far ahead, or past a "
              "bend, is no obstacle yet)", "m", greater_than=0.0),
        Param("path_search_reach", 1.0, "path_clearance: a clear path is searched up to this many tunnel radii "
              "around the estimate (1 m before the radius is measured; rings d_safe/2 apart; 0: no search) when "
              "pushing it off clutter fails, or clutter blocks the path to G2", at_least=0.0),
        Param("free_space_path", True, "path_clearance: when two sections or more hold the tunnel but clutter leaves "
              "no clear path to their valid points (or fewer than two valid), G1 and G2 lie on the shortest path "
              "through the free space of W_s toward the farthest (false: the cycle has no estimate)"),
        Param("pixel_stride", 0, "simple: organized clouds are sampled every n-th row/column before voxelising "
              "(0 = auto from sample_columns, 1 = every pixel)", at_least=0),
        Param("sample_columns", 160, "simple, auto pixel_stride: about this many lattice columns per image",
              at_least=8),
        Param("block_columns", 80, "robust: organized clouds are cut into square pixel blocks, about this many "
              "across the image (D435 640 px: 8 px blocks); whole blocks go into W_s", at_least=1),
        Param("min_speed", 0.1, "below this speed the heading F is the body x axis instead of the velocity", "m/s",
              at_least=0.0),
        Param("heading_max_angle", 60.0, "a velocity farther than this from the body x axis (the take-off's climb, a "
              "drift in a hover) is no flight along the tunnel: F is the body x axis (180: always the velocity, "
              "eq. 7)", "deg", greater_than=0.0, at_most=180.0),
        Param("k_nearest", 30, "simple: points nearest to c averaged into G_a", at_least=1),
        Param("cone_deg", 10.0, "simple: half-angle of the cone 'in the direction of' i_b, +-beta", "deg",
              greater_than=0.0, less_than=90.0),
        Param("beta_ratio", 0.5, "simple: beta = beta_ratio * alpha", greater_than=0.0, less_than=1.0),
    ),
    relations=(
        lambda p: require(p["d2"] > p["d1"], f"d2 ({p['d2']:g}) must be greater than d1 ({p['d1']:g})"),
        _distances_ok,
        _range_ok,
    ),
)


@dataclass
class AxisResult:
    """One estimate, in the frame of the input (base_link)."""

    g1: np.ndarray | None
    g2: np.ndarray | None
    valid: bool
    mode: str
    counter: int  # step 9's i after this cycle
    terminated: bool
    algorithm: str
    heading: np.ndarray  # F used for the sections
    candidates: list[Candidate] = field(default_factory=list)  # robust: the list L with flags
    section_points: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))  # robust: points of O_i
    section_labels: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int32))  # section index i
    gravity_centres: dict[str, np.ndarray | None] = field(default_factory=dict)  # simple: ga, gb, gc, gd
    n_points: int = 0  # points of W_s
    latency_s: float = 0.0
    corridor_closed: bool = False  # robust: the route's corridor was blocked, step 4's own centroids used
    free_space: bool = False  # robust: G1, G2 on the free-space path round clutter (tunnel_perception.free_space)

    @property
    def n_valid(self) -> int:
        if self.algorithm == "simple":
            return 2 if self.g1 is not None else 0
        return sum(1 for c in self.candidates if c.valid)

    def to_json(self) -> dict[str, Any]:
        """The ``tunnelnav perceive --json`` fields (plus diagnostics)."""
        out: dict[str, Any] = {
            "g1": None if self.g1 is None else [round(float(x), 6) for x in self.g1],
            "g2": None if self.g2 is None else [round(float(x), 6) for x in self.g2],
            "valid": self.valid, "mode": self.mode, "algorithm": self.algorithm, "counter": self.counter,
            "terminated": self.terminated, "heading": [round(float(x), 6) for x in self.heading],
            "n_points": self.n_points,
        }
        if self.algorithm == "robust":
            out["candidates"] = [{"position": [round(float(x), 6) for x in c.position], "section": c.section,
                                  "status": c.status, "clearance": round(c.clearance, 6)} for c in self.candidates]
        return out


def heading_from(velocity: np.ndarray | None, min_speed: float, max_angle: float = math.pi) -> np.ndarray:
    """F of eq. (7) in base_link: the unit velocity, or the body x axis when the speed is below
    ``min_speed`` or unknown (None / non-finite), or when the velocity points farther than
    ``max_angle`` (radians) from the body x axis: a climb after the take-off or a sideways drift in a
    hover is no flight along the tunnel, and sections across it would cut the tunnel lengthwise."""
    if velocity is None:
        return FORWARD.copy()
    v = np.asarray(velocity, dtype=float).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < max(min_speed, 1e-9):
        return FORWARD.copy()
    if float(v[0]) / n < math.cos(max_angle) - 1e-12:
        return FORWARD.copy()
    return v / n


class AxisEstimator:
    """Stateful G1/G2 estimator (the counter i of step 9 persists across calls)."""

    def __init__(self, params: Mapping[str, Any] | None = None):
        # other names are the callers' (PerceptionCore's sizing: section_sizing decides the range check)
        self.p = PERCEPTION_PARAMS.validate(params or {}, allow_unknown=True)
        self.counter = 0
        self.c = np.zeros(3)  # the vehicle (base_link origin)
        self._voxels = 0  # voxels of the last robust W_s: the next one is about as large
        kernels.warm_up()  # compile (or load from the cache) now, never in a cycle

    def reset(self) -> None:
        self.counter = 0

    @property
    def section_distances(self) -> np.ndarray:
        p = self.p
        return step2_section_distances(p["d1"], p["d2"], p["n_sections"], p["distances"])

    def estimate(self, points: np.ndarray, velocity: np.ndarray | None = None) -> AxisResult:
        """One cycle on a cloud in base_link ((N, 3), or (H, W, 3) organized); NaN rows are ignored."""
        return self.estimate_views([CloudView.identity(np.asarray(points))], velocity)

    def estimate_views(self, views: Sequence[CloudView], velocity: np.ndarray | None = None, *,
                       heading: np.ndarray | None = None, geometry: Any = None,
                       select: CentroidSelector | None = None) -> AxisResult:
        """One cycle on the newest cloud of each camera (each in its own frame + its transform).
        ``heading`` overrides F (a turn into a branch), ``geometry`` (a
        :class:`tunnel_perception.sizing.SectionGeometry`) the section distances and the range of
        this cycle, ``select`` step 4's centroids (junctions, :func:`robust_axis`)."""
        t0 = time.perf_counter()
        p = self._cycle_params(geometry)
        F = self.heading(velocity, p) if heading is None else heading_from(heading, 0.0)
        if p["algorithm"] == "robust":
            width = max((v.points.shape[1] for v in views if v.points.ndim == 3 and v.points.shape[0] > 1), default=1)
            block = auto_stride(width, p["block_columns"])
            source: Any = LazyVoxelCloud(views, p["voxel_size"], self.c, p["max_range"], block,
                                         expected=self._voxels)
        else:
            source = StaticCloud(self.lattice_downsampled(views, p["max_range"]))
        result = self._run(source, F, lambda index: lazy_mean_normal(index, p["normal_k"], self.c), p, select)
        self._voxels = result.n_points
        result.latency_s = time.perf_counter() - t0
        return result

    def estimate_cloud(self, W: np.ndarray, velocity: np.ndarray | None = None, *, heading: np.ndarray | None = None,
                       geometry: Any = None, select: CentroidSelector | None = None) -> AxisResult:
        """One cycle on a W_s downsampled elsewhere (base_link, the vehicle at the origin): the local
        map's voxel centroids. The same options as :meth:`estimate_views`."""
        t0 = time.perf_counter()
        p = self._cycle_params(geometry)
        F = self.heading(velocity, p) if heading is None else heading_from(heading, 0.0)
        result = self._run(StaticCloud(W), F, lambda index: lazy_mean_normal(index, p["normal_k"], self.c), p,
                           select)
        result.latency_s = time.perf_counter() - t0
        return result

    def heading(self, velocity: np.ndarray | None, p: Mapping[str, Any] | None = None) -> np.ndarray:
        """F of this cycle from the velocity in base_link (:func:`heading_from` with the parameters)."""
        p = self.p if p is None else p
        return heading_from(velocity, p["min_speed"], math.radians(p["heading_max_angle"]))

    def _cycle_params(self, geometry: Any) -> dict[str, Any]:
        """The parameters of one cycle: the sizer's distances and range replace d1, d2, max_range."""
        if geometry is None:
            return self.p
        D = [float(x) for x in geometry.distances]
        return {**self.p, "distances": D, "d1": D[0], "d2": D[-1], "max_range": float(geometry.max_range),
                "tunnel_radius": geometry.radius}

    def estimate_downsampled(self, W: np.ndarray, F: np.ndarray, normals: NormalsFn | None = None) -> AxisResult:
        """Steps 2-9 on an already downsampled cloud W_s (the reference pipeline's entry).
        ``normals`` gives oriented normals of W_s points by index (default: computed lazily)."""
        t0 = time.perf_counter()
        result = self._run(StaticCloud(W), F, (lambda index: mean_normal_from(index, normals)) if normals is not None
                           else (lambda index: lazy_mean_normal(index, self.p["normal_k"], self.c)))
        result.latency_s = time.perf_counter() - t0
        return result

    def lattice_downsampled(self, views: Sequence[CloudView], max_range: float | None = None) -> np.ndarray:
        """W_s of the simple algorithm: voxel grid of the lattice samples (every ``pixel_stride``-th
        pixel) of all views within max_range."""
        p = self.p
        pts = select_points(views, self.c, p["max_range"] if max_range is None else max_range, p["pixel_stride"],
                            p["sample_columns"])
        return voxel_downsample(pts, p["voxel_size"])

    def _run(self, source: Any, F: np.ndarray, normals_for: Any, p: Mapping[str, Any] | None = None,
             select: CentroidSelector | None = None) -> AxisResult:
        p = self.p if p is None else p
        if p["algorithm"] == "simple":
            out = simple_axis(source.points, self.c, F, p)
            g1, g2 = out.g1, out.g2
            extra: dict[str, Any] = {"gravity_centres": {"ga": out.ga, "gb": out.gb, "gc": out.gc, "gd": out.gd}}
            n_valid, adjusted = (2 if out.valid else 0), False
        else:
            rob = robust_axis(source, self.c, F, p, normals_for, select)
            g1, g2 = rob.g1, rob.g2
            extra = {"candidates": rob.candidates, "section_points": rob.sections.points,
                     "section_labels": rob.sections.labels, "corridor_closed": rob.corridor_closed,
                     "free_space": rob.free_space}
            # a blocked path counts as no estimate for step 9: a tunnel blocked ahead ends the mission
            # (the free-space path is an estimate however few points of L were valid)
            n_valid = 2 if rob.free_space else 0 if rob.path_blocked else sum(1 for x in rob.candidates if x.valid)
            adjusted = rob.adjusted_used
        self.counter, terminated = step9_counter(self.counter, n_valid, p["k"])
        valid = g1 is not None and g2 is not None
        if terminated:
            mode = MODE_TERMINATED
        elif not valid:
            mode = MODE_NONE
        else:
            mode = MODE_ADJUSTED if adjusted else MODE_DIRECT
        return AxisResult(g1=g1, g2=g2, valid=valid, mode=mode, counter=self.counter, terminated=terminated,
                          algorithm=p["algorithm"], heading=F, n_points=int(source.points.shape[0]), **extra)
