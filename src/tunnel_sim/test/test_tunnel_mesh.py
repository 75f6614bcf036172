import math

import numpy as np
import pytest

from tunnel_sim import tunnel_mesh as tm


def test_circle_sweep_is_a_tube_of_the_given_radius():
    axis = tm.sample_curve(lambda t: np.stack([10 * np.cos(t), 10 * np.sin(t), t], axis=1), 0, 3.0, 0.2)
    v, t = tm.sweep(axis, tm.circle(2.0), up="transport")
    assert t.max() < v.shape[0]
    from tunnel_sim.scoring import AxisTrack

    _, r = AxisTrack(axis).project(v)
    assert np.allclose(r, 2.0, atol=0.02)


def test_sharp_corner_rings_lie_in_the_bisector_plane():
    corners = [(0, 0, 0), (10, 0, 0), (10 + 10 * math.cos(1.0), 10 * math.sin(1.0), 0)]
    axis = tm.densify(corners, 1.0)
    k = 24
    v, _ = tm.sweep(axis, tm.circle(2.0, k), up="gravity")
    corner = int(np.flatnonzero(np.all(np.isclose(axis, corners[1]), axis=1))[0])
    ring = v[corner * k:(corner + 1) * k]
    t_in, t_out = np.array([1.0, 0, 0]), np.array([math.cos(1.0), math.sin(1.0), 0])
    n = (t_in + t_out) / np.linalg.norm(t_in + t_out)
    assert np.allclose((ring - corners[1]) @ n, 0.0, atol=1e-9)
    # and the mitre keeps the incoming pipe's radius: ring points are 2 m from the incoming axis line
    rel = ring - corners[1]
    assert np.allclose(np.linalg.norm(rel - np.outer(rel @ t_in, t_in), axis=1), 2.0, atol=1e-9)


def test_fillets_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="do not fit"):
        tm.rounded_polyline([(0, 0, 0), (5, 0, 0), (5, 5, 0), (10, 5, 0)], [4.0, 4.0])
    axis = tm.rounded_polyline([(0, 0, 0), (20, 0, 0), (20, 20, 0)], [5.0])
    steps = np.linalg.norm(np.diff(axis, axis=0), axis=1)
    assert steps.max() < 0.26 and steps.min() > 1e-6


def test_profiles_keep_their_size():
    r = tm.rectangle(5.0, 4.0, 40)
    assert r.shape == (40, 2)
    assert np.allclose(r.min(axis=0), [-2.5, -2.0]) and np.allclose(r.max(axis=0), [2.5, 2.0])
    a = tm.arch(4.0, 2.0, 48, floor_below=1.0)
    assert a[:, 1].min() == pytest.approx(-1.0) and a[:, 1].max() == pytest.approx(3.0)


def test_surface_sampling_is_uniform_and_deterministic():
    axis = tm.densify([(0, 0, 0), (20, 0, 0)], 0.25)
    v, t = tm.sweep(axis, tm.circle(2.0, 40), up="gravity")
    p1 = tm.sample_surface(v, t, 100.0, seed=3)
    p2 = tm.sample_surface(v, t, 100.0, seed=3)
    assert np.array_equal(p1, p2)
    area = 2 * math.pi * 2.0 * 20.0
    assert p1.shape[0] == pytest.approx(area * 100.0, rel=0.02)
    # equal counts in equal slabs: the density does not depend on the position along the pipe
    counts = np.histogram(p1[:, 0], bins=10, range=(0, 20))[0]
    assert counts.std() / counts.mean() < 0.03


def test_plane_sections_cut_the_walls_where_they_are():
    axis = tm.densify([(0, 0, 1.0), (10, 0, 1.0)], 0.5)
    v, t = tm.sweep(axis, tm.circle(2.0, 64), up="gravity")
    plan = tm.horizontal_section(v, t, 1.0)  # through the axis: the two side walls
    assert plan.shape[1:] == (2, 3) and plan.shape[0] > 0
    np.testing.assert_allclose(np.abs(plan[..., 1]), 2.0, atol=0.01)
    np.testing.assert_allclose(plan[..., 2], 1.0)
    ring = tm.plane_section(v, t, np.array([5.0, 0, 0]), np.array([1.0, 0, 0]))  # across: the circle
    np.testing.assert_allclose(ring[..., 0], 5.0, atol=1e-9)
    np.testing.assert_allclose(np.hypot(ring[..., 1], ring[..., 2] - 1.0), 2.0, atol=0.01)
    assert tm.horizontal_section(v, t, 5.0).shape[0] == 0  # above the roof: nothing
