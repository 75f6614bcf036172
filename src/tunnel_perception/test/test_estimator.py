"""AxisEstimator: parameters, heading (7), step 9's counter, the simple algorithm's (29)-(30),
camera transforms, and agreement with the straightforward Open3D pipeline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tunnel_common.errors import ParameterError
from tunnel_common.geometry import rotate_toward
from tunnel_perception.cloud_ops import CloudView
from tunnel_perception.pipeline import (
    MODE_NONE,
    MODE_TERMINATED,
    PERCEPTION_PARAMS,
    AxisEstimator,
    heading_from,
)
from tunnel_perception.robust import (
    VALID,
    Candidate,
    path_samples,
    search_clear_offset,
    step2_section_distances,
    step8_clear_path,
    step8_closest_two,
    step9_counter,
)
from tunnel_perception.simple import alpha_angle, simple_axis
from tunnel_perception.voxel_cloud import StaticCloud, voxel_downsample


def _pipe(radius: float = 1.2, length: float = 6.0, n: int = 40000, seed: int = 0) -> np.ndarray:
    """Points on a straight circular pipe along base_link x, axis through (0, 0.2, -0.1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.2, length, n)
    a = rng.uniform(0, 2 * math.pi, n)
    return np.stack([x, 0.2 + radius * np.cos(a), -0.1 + radius * np.sin(a)], axis=1)


@pytest.mark.parametrize("values, words", [
    ({"d1": 2.0, "d2": 1.5}, "d2"),
    ({"distances": [1.5, 1.25, 1.75]}, "strictly increasing"),
    ({"distances": [1.5, 1.5]}, "strictly increasing"),
    ({"d_safe": 0.0}, "d_safe"),
    ({"d_safe": -0.3}, "d_safe"),
    ({"epsilon": 0}, "epsilon"),
    ({"max_range": 1.0}, "max_range"),
    ({"algorithm": "fancy"}, "algorithm"),
    ({"n_sections": 1}, "n_sections"),
    ({"k": 0}, "'k'"),
])
def test_impossible_parameters_are_refused_with_one_line(values, words):
    with pytest.raises(ParameterError, match=words) as err:
        AxisEstimator(values)
    assert "\n" not in str(err.value)


def test_section_distances_follow_the_papers_experiments():
    p = PERCEPTION_PARAMS.validate()
    np.testing.assert_allclose(step2_section_distances(p["d1"], p["d2"], p["n_sections"]), [1.25, 1.5, 1.75])
    np.testing.assert_allclose(step2_section_distances(1, 2, 3, [1.0, 1.7]), [1.0, 1.7])
    assert (p["epsilon"], p["d_safe"]) == (0.1, 0.45)


def test_heading_is_the_velocity_or_the_body_x_axis():
    np.testing.assert_allclose(heading_from(np.array([0.0, 0.5, 0.0]), 0.1), [0, 1, 0])
    for slow in (None, np.zeros(3), np.array([0.05, 0.0, 0.0]), np.array([np.nan, 1.0, 0.0])):
        np.testing.assert_allclose(heading_from(slow, 0.1), [1, 0, 0])


def test_full_pipe_gives_valid_g1_g2_on_the_axis():
    r = AxisEstimator().estimate(_pipe(), np.array([1.0, 0.0, 0.0]))
    assert r.valid and r.mode == "direct" and r.counter == 0
    for g, D in ((r.g1, 1.25), (r.g2, 1.5)):
        assert abs(g[0] - D) < 0.02 and np.hypot(g[1] - 0.2, g[2] + 0.1) < 0.03
    assert {c.status for c in r.candidates} == {"valid"}
    assert r.section_points.shape[0] == r.section_labels.size > 0


def test_velocity_turns_the_sections():
    v = np.array([1.0, 0.3, 0.0])
    r = AxisEstimator().estimate(_pipe(length=8.0), v)
    np.testing.assert_allclose(r.heading, v / np.linalg.norm(v))
    assert abs(float(r.g1 @ r.heading) - 1.25) < 0.1  # G1 lies in the first section plane


def test_step8_takes_two_distinct_points_for_the_axis():
    c = np.zeros(3)
    at = lambda x, i: Candidate(np.array([x, 0.0, 0.0]), i, VALID, 1.0)  # noqa: E731
    # two adjustments landed on one point: G2 is the next valid point, not the same one again
    g1, g2 = step8_closest_two([at(1.0, 0), at(1.0, 1), at(2.0, 2)], c)
    assert g1.position[0] == 1.0 and g2.position[0] == 2.0
    # only one distinct point: no axis this cycle (step 9 counts it)
    assert step8_closest_two([at(1.0, 0), at(1.0 + 1e-9, 1)], c) is None


def test_sections_beyond_max_range_are_refused_unless_the_range_follows_them():
    with pytest.raises(ParameterError, match="max_range"):
        AxisEstimator({"d1": 2.0, "d2": 5.0, "max_range": 5.0})
    # under the core's section sizing the range follows the sections (world g's d2 = 5 m)
    AxisEstimator({"d1": 2.0, "d2": 5.0, "max_range": 5.0, "section_sizing": "auto"})


def test_step9_counter_terminates_after_k_empty_cycles_and_resets():
    assert step9_counter(0, 1, 3) == (1, False)
    assert step9_counter(2, 0, 3) == (3, True)
    assert step9_counter(5, 2, 3) == (0, False)
    est = AxisEstimator({"k": 3})
    nothing = np.empty((0, 3))
    modes = [est.estimate(nothing).mode for _ in range(4)]
    assert modes == [MODE_NONE, MODE_NONE, MODE_TERMINATED, MODE_TERMINATED]
    r = est.estimate(_pipe(), np.array([1.0, 0.0, 0.0]))
    assert r.valid and r.counter == 0 and not r.terminated


def test_nan_and_far_points_are_ignored():
    pts = np.concatenate([_pipe(), np.full((500, 3), np.nan), np.array([[50.0, 0.0, 0.0], [np.inf, 0, 0]])])
    r = AxisEstimator().estimate(pts, np.array([1.0, 0.0, 0.0]))
    assert r.valid


def test_rotated_camera_gives_the_same_estimate_in_base_link():
    """A camera frame rotated and shifted against base_link: the estimator applies the transform."""
    pts = _pipe()
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]) @ np.array(
        [[math.cos(0.4), 0, math.sin(0.4)], [0, 1, 0], [-math.sin(0.4), 0, math.cos(0.4)]])
    t = np.array([0.1, -0.05, 0.03])
    cam = (pts - t) @ R  # the same points in the camera frame
    a = AxisEstimator().estimate(pts, np.array([1.0, 0.0, 0.0]))
    b = AxisEstimator().estimate_views([CloudView(cam, R, t)], np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(a.g1, b.g1, atol=1e-4)
    np.testing.assert_allclose(a.g2, b.g2, atol=1e-4)


def test_simple_algorithm_equations_29_30_between_two_walls():
    """Two vertical walls y = +1 and y = -1.4: the vehicle (origin) is nearer to the left one."""
    rng = np.random.default_rng(1)
    n = 30000
    x = rng.uniform(-1.0, 8.0, n)
    z = rng.uniform(-1.0, 1.0, n)
    side = rng.random(n) < 0.5
    W = np.stack([x, np.where(side, 1.0, -1.4), z], axis=1)
    p = PERCEPTION_PARAMS.validate({"algorithm": "simple"})
    out = simple_axis(voxel_downsample(W, p["voxel_size"]), np.zeros(3), np.array([1.0, 0.0, 0.0]), p)
    assert out.valid
    i_a = out.ga
    assert i_a[1] > 0.8  # the nearest points are on the left wall
    assert out.alpha == pytest.approx(alpha_angle(i_a, np.array([1.0, 0, 0])))
    i_b = rotate_toward(np.array([1.0, 0, 0]), i_a, -out.alpha)
    assert i_b[1] < 0  # mirrored about V: toward the right wall
    np.testing.assert_allclose(out.g1, 0.5 * (out.ga + out.gb))  # (30)
    np.testing.assert_allclose(out.g2, 0.5 * (out.gc + out.gd))
    assert abs(out.g1[1] + 0.2) < 0.1 and abs(out.g2[1] + 0.2) < 0.1  # on the mid-line y = -0.2
    assert out.g2[0] > out.g1[0]


def _bars_across(x: float, heights: tuple[float, ...], radius: float = 0.1, half_length: float = 3.0) -> np.ndarray:
    """Points on horizontal bars (pipes, ducts) across the path at x, along y, at the given heights."""
    y, a = np.meshgrid(np.arange(-half_length, half_length, 0.03), np.linspace(0, 2 * math.pi, 16, endpoint=False))
    bars = [np.stack([x + radius * np.cos(a).ravel(), y.ravel(), z + radius * np.sin(a).ravel()], axis=1)
            for z in heights]
    return np.vstack(bars)


def _path_clearance(W: np.ndarray, c: np.ndarray, g1: np.ndarray, g2: np.ndarray) -> float:
    q = path_samples(c, g1, g2, 0.05)
    return float(np.min(np.linalg.norm(q[:, None, :] - W[None, :, :], axis=2)))


def test_a_path_between_two_bars_too_close_is_searched_around_them():
    """A duct 0.3 m above and a pipe 0.3 m below the path: one push off the nearer one meets the other
    (no path), the search finds one above or below both, and the path then keeps d_safe."""
    W = _bars_across(1.5, (0.3, -0.3))
    c, g1, g2 = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    d_safe = 0.45
    *_, clear = step8_clear_path(StaticCloud(W), c, g1, g2, d_safe, 0.1, 0.05, tries=1)
    assert not clear
    h1, h2, moved, clear = step8_clear_path(StaticCloud(W), c, g1, g2, d_safe, 0.1, 0.05, tries=1,
                                             search_reach=1.0)
    assert clear and moved
    assert _path_clearance(W, c, h1, h2) > d_safe
    assert np.allclose(h2 - h1, g2 - g1)  # shifted, the axis direction kept
    assert abs(h1[2]) > 0.3 + 0.1 + d_safe - 0.05  # over or under both bars


def test_the_search_takes_the_smallest_clear_shift_and_none_when_the_section_is_closed():
    c, g1, g2 = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    one = _bars_across(1.5, (0.35,))  # a duct 0.35 m above the path: one ring (0.225 m) down clears it
    shift = search_clear_offset(one, c, g1, g2, 0.45, 0.05, 1.0)
    assert shift is not None and np.linalg.norm(shift) == pytest.approx(0.225) and shift[2] < 0
    assert _path_clearance(one, c, g1 + shift, g2 + shift) > 0.45
    y, z = np.meshgrid(np.arange(-3, 3, 0.05), np.arange(-3, 3, 0.05))
    face = np.stack([np.full(y.size, 1.5), y.ravel(), z.ravel()], axis=1)  # the tunnel ends ahead
    assert search_clear_offset(face, c, g1, g2, 0.45, 0.05, 1.0) is None


def test_the_path_is_checked_only_lookahead_metres_ahead():
    """A duct across the leg to G2 1.5 m past G1 blocks the whole path, not the part the next cycles
    fly before they check again; nor does one near a G1 sized out far ahead."""
    W = _bars_across(2.5, (0.2,))
    c, g1, g2 = np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0])
    *_, clear = step8_clear_path(StaticCloud(W), c, g1, g2, 0.45, 0.1, 0.05, tries=0)
    assert not clear
    h1, h2, moved, clear = step8_clear_path(StaticCloud(W), c, g1, g2, 0.45, 0.1, 0.05, tries=0, lookahead=1.5)
    assert clear and not moved and np.array_equal(h1, g1) and np.array_equal(h2, g2)
    far1, far2 = np.array([3.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0])
    *_, clear = step8_clear_path(StaticCloud(W), c, far1, far2, 0.45, 0.1, 0.05, tries=0, lookahead=1.5)
    assert clear
    *_, clear = step8_clear_path(StaticCloud(W), c, far1, far2, 0.45, 0.1, 0.05, tries=0, lookahead=2.5)
    assert not clear


def test_centroids_selected_beyond_a_wall_give_way_to_the_sections_own():
    """A junction's straight corridor that runs into a wall (a sharp bend taken for a junction): the
    selected points lie outside the pipe, far from every point, so each is "valid", but the path to
    them crosses the wall. Steps 5-8 then run on step 4's own centroids, and the result says so."""
    W = voxel_downsample(_pipe(), 0.05)
    X = np.array([1.0, 0.0, 0.0])
    beyond = AxisEstimator().estimate_cloud(W, X, select=lambda sec, g: g + np.array([0.0, 3.0, 0.0]))
    assert beyond.valid and beyond.corridor_closed
    assert np.hypot(beyond.g1[1] - 0.2, beyond.g1[2] + 0.1) < 0.05  # on the pipe's axis
    inside = AxisEstimator().estimate_cloud(W, X, select=lambda sec, g: g + np.array([0.0, 0.1, 0.0]))
    assert inside.valid and not inside.corridor_closed
    assert inside.g1[1] == pytest.approx(0.3, abs=0.05)  # the selection, its path clear
    plain = AxisEstimator().estimate_cloud(W, X)
    assert plain.valid and not plain.corridor_closed
