import numpy as np
import pytest
from scipy.signal import find_peaks

from sail_rig.optics import (
    SensorParams, forward_peaks, render, render_peaks_direct, render_peaks_fast, slit_pattern,
    sun_bands, sun_from_angles, sun_scale,
)
from sail_rig.optics.illumination import sun_pattern_unnormalised
from sail_rig.survey import ring_grid


def test_slit_pattern_symmetric_and_brightest_at_centre():
    nf = SensorParams().fresnel_number
    u = np.linspace(-6, 6, 2401)
    i = slit_pattern(u, nf)
    np.testing.assert_allclose(i, i[::-1], atol=1e-14)
    assert np.argmax(i) == u.size // 2
    assert np.all(i >= 0)


def test_slit_pattern_tends_to_one_for_wide_slit():
    # The Eq. 12 erratum: with the terms subtracted the centre would be dark.
    # Edge ripples decay like 1/sqrt(N_F); their mean over the slit's interior is 1.
    for nf in (50.0, 400.0, 5000.0):
        centre = slit_pattern(np.array([0.0]), nf)[0]
        assert centre == pytest.approx(1.0, abs=1.5 / np.sqrt(nf))
        inside = slit_pattern(np.linspace(-0.5, 0.5, 2001) * np.sqrt(nf), nf)
        assert inside.mean() == pytest.approx(1.0, abs=0.3 / np.sqrt(nf))
    # Deep inside a very wide slit the intensity is close to one, far outside close to zero.
    nf = 400.0
    assert slit_pattern(np.array([0.5 * np.sqrt(nf)]), nf)[0] == pytest.approx(1.0, abs=0.05)
    assert slit_pattern(np.array([3 * np.sqrt(nf)]), nf)[0] < 1e-3


def test_fresnel_number_follows_eq_10():
    p = SensorParams()
    assert p.fresnel_number == pytest.approx(0.0382, abs=2e-4)
    assert SensorParams(h=4.0e-3).fresnel_number == pytest.approx(0.0418, abs=2e-4)


def test_sun_bands_cover_half_the_disk_symmetrically():
    p = SensorParams()
    xi, v = sun_bands(p.xi_max, p.p_max)
    assert xi.size == 2 * p.p_max
    np.testing.assert_allclose(xi, -xi[::-1])
    assert np.all(np.abs(xi) < p.xi_max)
    assert v.sum() == pytest.approx(np.pi * p.xi_max**2 / 2, rel=1e-12)


def test_sun_scale_normalises_continuous_peak_to_one():
    p = SensorParams()
    u = np.linspace(-2, 2, 4001)
    assert np.max(sun_scale(p) * sun_pattern_unnormalised(p, u)) == pytest.approx(1.0, abs=1e-12)


def _test_directions():
    grid = ring_grid()
    idx = np.linspace(0, grid.n - 1, 24).astype(int)
    s0 = grid.sun_vectors[idx]
    p = SensorParams()
    # Add directions where peaks of the two pairs overlap (the diagonal band).
    extra = []
    for zeta in np.radians(np.linspace(5, 68, 40)):
        for az in np.radians(np.arange(0, 360, 3)):
            s = sun_from_angles(zeta, az)
            m = forward_peaks(p, s)
            if np.min(np.abs(m[:2, None] - m[None, 2:])) < 1.0:
                extra.append(s)
                break
    return np.concatenate([s0, np.array(extra[:8])])


def test_fast_renderer_matches_direct():
    p = SensorParams()
    s0 = _test_directions()
    m = forward_peaks(p, s0)
    overlaps = np.min(np.abs(m[:, :2, None] - m[:, None, 2:]), axis=(1, 2)) < 1.0
    assert overlaps.sum() >= 4
    direct = render_peaks_direct(p, m)
    fast = render_peaks_fast(p, m)
    assert np.max(np.abs(fast - direct)) < 1e-5


def test_fast_renderer_matches_direct_for_other_optics():
    p = SensorParams(h=4.0e-3, w=10e-6)
    m = forward_peaks(p, sun_from_angles(np.radians([0.0, 33.0, 69.0]), np.radians([0.0, 100.0, 250.0])))
    assert np.max(np.abs(render_peaks_fast(p, m) - render_peaks_direct(p, m))) < 1e-5


def test_rendered_peaks_sit_at_forward_peaks():
    p = SensorParams()
    grid = ring_grid()
    img = render(p, grid.sun_vectors)
    m = forward_peaks(p, grid.sun_vectors)
    n0 = p.n_pixels // 2
    for image, peaks in zip(img, m):
        sep = np.min(np.abs(np.subtract.outer(peaks, peaks))[~np.eye(4, dtype=bool)])
        if sep < 6:  # overlapping or touching peaks do not give four maxima
            continue
        found, _ = find_peaks(image, height=0.3, distance=3)
        top = found[np.argsort(image[found])[-4:]] - n0
        assert np.all(np.min(np.abs(top[:, None] - peaks[None, :]), axis=0) <= 1.0)


def test_noise_needs_an_explicit_generator():
    p = SensorParams()
    s0 = np.array([0.0, 0.0, -1.0])
    clean = render(p, s0)
    a = render(p, s0, rng=np.random.default_rng(5))
    b = render(p, s0, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert np.std(a - clean) == pytest.approx(p.sigma_g, rel=0.15)
    with pytest.raises(TypeError):
        render(p, s0, rng=5)


def test_render_is_batched():
    p = SensorParams()
    s0 = ring_grid().sun_vectors.reshape(20, 20, 3)
    assert render(p, s0).shape == (20, 20, 256)
