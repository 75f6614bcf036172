import numpy as np
import pytest

from tunnel_perception.sections import extract_sections, heading_from_velocity, section_origins, slab_candidates


def ring_cloud(radius=2.0, length=20.0, spacing=0.02, per_ring=120):
    s = np.arange(0.0, length, spacing)
    a = np.linspace(0, 2 * np.pi, per_ring, endpoint=False)
    S, A = np.meshgrid(s, a, indexing="ij")
    return np.stack([S.ravel(), radius * np.cos(A).ravel(), radius * np.sin(A).ravel()], axis=1)


def test_heading_and_origins():
    F = heading_from_velocity(np.array([0.0, 3.0, 4.0]))
    assert np.allclose(F, [0, 0.6, 0.8])
    origins = section_origins(np.array([1.0, 0, 0]), F, np.array([1.0, 2.0]))
    assert np.allclose(origins, [[1, 0.6, 0.8], [1, 1.2, 1.6]])
    with pytest.raises(ValueError):
        heading_from_velocity(np.zeros(3))


def test_centroids_on_the_axis_of_a_straight_pipe():
    pts = ring_cloud()
    c = np.array([5.01, 0.3, -0.2])  # slab edges between rings: symmetric sections
    F = np.array([1.0, 0.0, 0.0])
    sec = extract_sections(pts, c, F, [1.0, 3.0], 0.1, 20.0)
    assert np.all(sec.counts > 100)
    assert np.allclose(sec.centroids, [[6.01, 0, 0], [8.01, 0, 0]], atol=1e-3)
    # every point of a section lies within epsilon of its plane (eq. 10)
    for i, D in enumerate([1.0, 3.0]):
        assert np.all(np.abs((sec.section(i) - c) @ F - D) <= 0.1 + 1e-12)


def test_oblique_heading_still_centres_on_the_axis():
    pts = ring_cloud()
    c = np.array([5.0, 0.0, 0.0])
    F = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    sec = extract_sections(pts, c, F, [1.0, 3.0], 0.1, 20.0)
    # the plane section of a cylinder is an ellipse centred on the axis
    assert np.allclose(sec.centroids[:, 1:], 0.0, atol=0.02)


def test_sensing_range_and_empty_sections():
    pts = ring_cloud(length=10.0)
    c = np.array([9.5, 0.0, 0.0])
    sec = extract_sections(pts, c, np.array([1.0, 0, 0]), [1.0, 3.0], 0.1, 20.0)
    assert sec.counts.tolist() == [0, 0]
    assert np.all(np.isnan(sec.centroids))
    sec = extract_sections(pts, np.array([2.0, 0, 0]), np.array([1.0, 0, 0]), [1.0, 3.0], 0.1, 2.5)
    assert sec.counts[0] > 0 and sec.counts[1] == 0  # the second plane's wall is 3.6 m away


def test_slab_candidates_is_a_superset():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-10, 10, size=(20000, 3))
    c, F = np.zeros(3), np.array([0.0, 0.6, 0.8])
    idx = slab_candidates(pts, c, F, [1.0, 3.0], 0.5, 8.0)
    sec = extract_sections(pts[idx], c, F, [1.0, 3.0], 0.1, 8.0)
    full = extract_sections(pts, c, F, [1.0, 3.0], 0.1, 8.0)
    assert np.array_equal(sec.counts, full.counts)
    assert np.allclose(sec.centroids, full.centroids)


def _eq10(pts, c, F, D, eps, d_sensing):
    """Eq. (10) read literally: per plane, the points within eps of it (and of d_sensing)."""
    rel = pts - c
    s = rel @ F
    near = np.einsum("ij,ij->i", rel, rel) <= d_sensing**2
    return [pts[near & (np.abs(s - d) <= eps)] for d in D]


@pytest.mark.parametrize("distances", [
    [1.0, 3.0],  # the robust pipeline's few planes (every point tested against each)
    np.arange(0.5, 6.0, 0.25).tolist(),  # the sizer's ladder: planes closer than 2 epsilon
    [4.0, 0.7, 2.2, 2.25, 5.9, 1.1, 3.3, 0.72, 2.9],  # unsorted, uneven, nearly coincident
])
def test_sections_are_eq10_point_for_point(distances):
    rng = np.random.default_rng(7)
    pts = rng.uniform(-8, 8, size=(30000, 3))
    pts[:5000, 0] = np.round(pts[:5000, 0] * 20) / 20  # points on the slab edges
    c, F = np.zeros(3), np.array([1.0, 0.0, 0.0])
    for eps in (0.05, 0.1, 0.3):
        sec = extract_sections(pts, c, F, distances, eps, 7.0)
        want = _eq10(pts, c, F, np.asarray(distances), eps, 7.0)
        assert sec.counts.tolist() == [len(w) for w in want]
        for i, w in enumerate(want):
            assert np.array_equal(sec.section(i), w)  # the same points, in the cloud's order
            assert np.all(sec.labels[np.sum(sec.counts[:i]):np.sum(sec.counts[:i + 1])] == i)
            if len(w):
                assert np.allclose(sec.centroids[i], w.mean(axis=0), atol=1e-12)
