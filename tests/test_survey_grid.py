import numpy as np
import pytest

from sail_rig.survey import largest_remainder, ring_grid, total_solid_angle, weighted_stats


def test_default_grid():
    g = ring_grid()
    assert g.n == 400
    assert np.degrees(g.zeta.max()) == pytest.approx(70.0)
    assert g.count.sum() == 400 and len(g.count) == 13
    assert g.weights.sum() == pytest.approx(total_solid_angle(np.radians(70)), rel=1e-12)
    share = (np.cos(g.zeta_lo) - np.cos(g.zeta_hi)) / (1 - np.cos(g.zeta_max)) * 400
    assert np.all(np.abs(g.count - share) <= 1.0)
    # Each sample is a distinct direction.
    s = g.sun_vectors
    assert np.allclose(np.linalg.norm(s, axis=1), 1)
    assert len(np.unique(np.round(s, 9), axis=0)) == 400


@pytest.mark.parametrize("n, zmax, k", [(100, 45.0, 7), (1000, 80.0, 20), (400, 70.0, 13)])
def test_grid_parameters(n, zmax, k):
    g = ring_grid(n, zmax, k)
    assert g.n == n and len(g.count) == k and np.all(g.count >= 1)
    assert g.weights.sum() == pytest.approx(2 * np.pi * (1 - np.cos(np.radians(zmax))))


def test_half_step_offset_gives_different_points():
    a, b = ring_grid(), ring_grid(az_offset=0.5)
    ang = np.arccos(np.clip(a.sun_vectors @ b.sun_vectors.T, -1, 1))
    # Only the boresight sample coincides.
    assert np.sum(np.min(ang, axis=1) < 1e-9) == 1


def test_largest_remainder_exact_total():
    c = largest_remainder([0.001, 1, 2, 3.5], 50)
    assert c.sum() == 50 and c.min() >= 1


def test_weighted_stats_eq50():
    w = np.array([1.0, 3.0])
    s = weighted_stats([2.0, 4.0], w)
    assert s.mean == pytest.approx(3.5) and s.rms == pytest.approx(np.sqrt(13.0)) and s.n_valid == 2
    s = weighted_stats([2.0, np.nan], w)
    assert s.mean == 2.0 and s.n_valid == 1
    s = weighted_stats([2.0, 4.0], w, valid=[False, False])
    assert s.n_valid == 0 and np.isnan(s.mean)
