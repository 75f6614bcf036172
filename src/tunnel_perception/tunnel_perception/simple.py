"""The simple algorithm of Section 5.4.1, for vehicles with very little computing power.

On the downsampled cloud W_s, with the vehicle at c moving along V:

1. G_a: the mean of the ``k_nearest`` points nearest to c; i_a = G_a - c.
2. alpha, the angle between V and i_a, eq. (29).
3. i_b: V rotated by -alpha in the plane of V and i_a (the mirror of i_a about V);
   G_b: the gravity centre of the wall points *in the direction of* i_b.
4. G_c, G_d: the same for V rotated by +beta and -beta in that plane, beta = beta_ratio * alpha
   (beta < alpha, as the relation of Section 3 requires, so that G_c and G_d lie further ahead
   than G_a and G_b).
5. G1 = (G_a + G_b) / 2, G2 = (G_c + G_d) / 2, eq. (30).

"In the direction of u" is defined as a cone: the points p with angle(p - c, u) <= cone_deg
(within max_range, as the whole W_s). A cone is what a ray-like direction means for a depth
sensor: it collects the wall patch the direction points at, at whatever distance, while a slab
around the ray would need a length and would also collect the near walls it passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tunnel_common.geometry import angle_between, rotate_toward
from tunnel_perception.cloud_ops import sq_norms


@dataclass
class SimpleOutcome:
    g1: np.ndarray | None
    g2: np.ndarray | None
    ga: np.ndarray | None
    gb: np.ndarray | None
    gc: np.ndarray | None
    gd: np.ndarray | None
    alpha: float  # eq. (29), radians

    @property
    def valid(self) -> bool:
        return self.g1 is not None and self.g2 is not None


def nearest_mean(W: np.ndarray, c: np.ndarray, k: int) -> np.ndarray | None:
    """G_a: the mean of the k points of W nearest to c (None when W has fewer than k points)."""
    if W.shape[0] < k:
        return None
    d2 = sq_norms(W - c)
    idx = np.argpartition(d2, k - 1)[:k] if k < W.shape[0] else np.arange(W.shape[0])
    return W[idx].mean(axis=0)


def alpha_angle(i_a: np.ndarray, V: np.ndarray) -> float:
    """Eq. (29): alpha = acos(i_a . V / (|i_a| |V|))."""
    return angle_between(i_a, V)


def cone_centroid(W: np.ndarray, c: np.ndarray, u: np.ndarray, half_angle: float, min_points: int) -> np.ndarray | None:
    """Gravity centre of the points of W in the direction u from c (within the cone of the given
    half-angle), None if fewer than ``min_points`` are there."""
    rel = W - c
    dist = np.sqrt(sq_norms(rel))
    inside = rel @ u >= math.cos(half_angle) * dist
    inside &= dist > 1e-9
    if np.count_nonzero(inside) < min_points:
        return None
    return W[inside].mean(axis=0)


def simple_axis(W: np.ndarray, c: np.ndarray, V: np.ndarray, p: dict) -> SimpleOutcome:
    """Steps 1-5 above; G1/G2 are None when a gravity centre cannot be formed."""
    cone = math.radians(p["cone_deg"])
    m = p["min_section_points"]
    ga = nearest_mean(W, c, p["k_nearest"])
    if ga is None or np.linalg.norm(ga - c) < 1e-9:
        return SimpleOutcome(None, None, ga, None, None, None, math.nan)
    i_a = ga - c
    alpha = alpha_angle(i_a, V)
    beta = p["beta_ratio"] * alpha
    i_b = rotate_toward(V, i_a, -alpha)
    gb = cone_centroid(W, c, i_b, cone, m)
    gc = cone_centroid(W, c, rotate_toward(V, i_a, beta), cone, m)
    gd = cone_centroid(W, c, rotate_toward(V, i_a, -beta), cone, m)
    if gb is None or gc is None or gd is None:
        return SimpleOutcome(None, None, ga, gb, gc, gd, alpha)
    return SimpleOutcome(0.5 * (ga + gb), 0.5 * (gc + gd), ga, gb, gc, gd, alpha)
