import numpy as np
import pytest

from sail_rig.optics import (
    InvalidPeaks, SensorParams, forward_peaks, forward_peaks_checked, inverse_sun_vector, peaks_on_array,
    solve_sun_vector, sun_from_angles,
)
from sail_rig.survey import ring_grid


def fov_directions(n=2000, zeta_max_deg=70.0, seed=0):
    rng = np.random.default_rng(seed)
    cz = 1 - rng.random(n) * (1 - np.cos(np.radians(zeta_max_deg)))
    return sun_from_angles(np.arccos(cz), rng.random(n) * 2 * np.pi)


@pytest.mark.parametrize("params", [
    SensorParams(),
    SensorParams(h=4.1e-3, rho_x=40e-6, rho_y=-25e-6, psi=-0.78, phi=0.01),
])
def test_forward_inverse_round_trip(params):
    s0 = np.concatenate([fov_directions(), ring_grid().sun_vectors])
    back = inverse_sun_vector(params, forward_peaks(params, s0))
    assert np.max(np.abs(back - s0)) < 1e-12


def test_pair_spacing_independent_of_sun_direction():
    p = SensorParams(rho_x=1e-4, phi=0.02)
    m = forward_peaks(p, fov_directions())
    sx, sy = p.pair_spacing_px
    np.testing.assert_allclose(m[:, 1] - m[:, 0], sx, atol=1e-9)
    np.testing.assert_allclose(m[:, 3] - m[:, 2], sy, atol=1e-9)
    lx, ly = p.half_spacing
    assert lx == pytest.approx(p.d_y / np.cos(p.psi))
    assert ly == pytest.approx(p.d_x / np.sin(p.psi))
    # psi < 0: the y pair is reversed on the array.
    assert sy < 0 < sx


def test_boresight_peaks_symmetric_about_pixel_zero():
    m = forward_peaks(SensorParams(), np.array([0.0, 0.0, -1.0]))
    assert m[0] == pytest.approx(-m[1])
    assert m[2] == pytest.approx(-m[3])


def test_field_of_view_stays_on_array():
    p = SensorParams()
    assert np.all(peaks_on_array(p, forward_peaks(p, fov_directions())))


def test_peaks_that_leave_the_array_are_flagged():
    # With Table 1 the critical angle keeps every peak on the array; a thicker filter does not.
    p = SensorParams(h=8.0e-3)
    s0 = sun_from_angles(np.radians([30.0, 80.0, 60.0]), np.radians([0.0, 90.0, 90.0]))
    m, valid = forward_peaks_checked(p, s0)
    assert valid.tolist() == [True, False, False]
    assert np.all(np.isfinite(m))


@pytest.mark.parametrize("bad, match", [
    ([0.0, 0.0, -2.0], "unit length"),
    ([1.0, 0.0], "shape"),
    ([0.0, 0.6, 0.8], "90 deg"),
    ([np.nan, 0.0, -1.0], "NaN"),
])
def test_bad_sun_vectors_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        forward_peaks(SensorParams(), np.array(bad))


def test_peaks_beyond_critical_angle_are_flagged_not_nan():
    p = SensorParams()
    m = np.array([[300.0, 311.2, -300.0, -333.3], [0.0, 11.2, 16.6, -16.6]])
    s0, valid = solve_sun_vector(p, m)
    assert valid.tolist() == [False, True]
    assert np.all(np.isfinite(s0[1]))
    with pytest.raises(InvalidPeaks, match="1 of 2"):
        inverse_sun_vector(p, m)


@pytest.mark.parametrize("field, value", [("h", 0.0), ("h", -1e-3), ("w", 0.0), ("n_glass", 0.9),
                                          ("psi", 0.0), ("supersample", 3), ("h", float("nan"))])
def test_impossible_parameters_refused(field, value):
    with pytest.raises(ValueError, match=field):
        SensorParams(**{field: value})
