"""NLSQ exit rules and template options, linear-phase options, centroid window, the CRLB."""

import numpy as np
import pytest

from sail_rig.optics import SensorParams, angle_between, forward_peaks, render, render_peaks, sun_from_angles
from sail_rig.ppe import crlb, estimate, estimate_batch
from sail_rig.ppe.nlsq import gaussian_sigma
from sail_rig.survey import ring_grid, weighted_stats

P = SensorParams()
SX, SY = P.pair_spacing_px


@pytest.fixture(scope="module")
def batch():
    rng = np.random.default_rng(21)
    cz = rng.uniform(np.cos(np.radians(70)), 1, 120)
    s0 = sun_from_angles(np.arccos(cz), rng.uniform(0, 2 * np.pi, 120))
    return s0, render(P, s0, np.random.default_rng(22)), render(P, s0)


@pytest.mark.parametrize("method", ["nlsq", "nlsq_model"])
def test_fixed_iteration_count(batch, method):
    s0, imgs, _ = batch
    for k in (0, 1, 3):
        r = estimate_batch(imgs, P, method, iterations=k)
        assert np.all(r.iterations == k)
    start = estimate_batch(imgs, P, method, iterations=0)
    done = estimate_batch(imgs, P, method, iterations=4)
    e0 = np.degrees(angle_between(start.sun_vector, s0)).mean()
    e4 = np.degrees(angle_between(done.sun_vector, s0)).mean()
    assert e4 < 0.5 * e0  # iterating improves on the centroid start


@pytest.mark.parametrize("method", ["nlsq", "nlsq_model"])
def test_tolerance_exit(batch, method):
    _, imgs, _ = batch
    fixed = estimate_batch(imgs, P, method, iterations=12)
    tol = estimate_batch(imgs, P, method, tol=1e-7, max_iter=30)
    assert tol.valid.all()
    assert np.all(tol.iterations < 30) and np.all(tol.iterations >= 1)
    assert tol.iterations.mean() < 8  # converged early, unlike the fixed count
    assert np.abs(tol.peaks - fixed.peaks).max() < 1e-5
    # a tolerance it cannot meet in one step: the fit is not reported converged
    one = estimate_batch(imgs, P, method, tol=1e-12, max_iter=1)
    assert not one.valid.any() and set(one.reason) == {"fit diverged"}


def test_residual_is_the_noise_for_the_model_template(batch):
    _, imgs, clean = batch
    r = estimate_batch(imgs, P, "nlsq_model")
    assert 0.008 < np.median(r.residual) < 0.012  # sigma_g = 0.01
    assert np.median(estimate_batch(clean, P, "nlsq_model").residual) < 1e-3


def test_gaussian_sigma_from_the_model():
    s_fit = gaussian_sigma(P, "fit")
    s_unb = gaussian_sigma(P)
    assert 0.5 < s_fit < 1.0 and 0.5 < s_unb < 1.1
    m = np.array([-40.37, -40.37 + SX, 30.81, 30.81 + SY])
    clean = render_peaks(P, m)
    errs = {s: np.abs(estimate(clean, P, "nlsq", sigma=s).peaks - m).max() for s in (s_unb, 0.6, 1.1)}
    assert errs[s_unb] < 0.02 and errs[s_unb] < errs[0.6] and errs[s_unb] < errs[1.1]
    for bad in (-1.0, 0.0, np.nan):
        with pytest.raises(ValueError):
            estimate(clean, P, "nlsq", sigma=bad)


def test_linear_phase_options(batch):
    s0, imgs, clean = batch
    paper = estimate_batch(imgs, P, "linear_phase", iterations=1)  # the paper's single pass
    assert paper.valid.all() and np.degrees(angle_between(paper.sun_vector, s0)).mean() < 0.02
    refined = estimate_batch(clean, P, "linear_phase", iterations=3)
    single = estimate_batch(clean, P, "linear_phase", iterations=1)
    truth = forward_peaks(P, s0)
    assert np.abs(refined.peaks - truth).max() <= np.abs(single.peaks - truth).max()
    assert np.all(refined.iterations == 3)
    with pytest.raises(ValueError):
        estimate_batch(imgs, P, "linear_phase", half_window=0)


def test_centroid_window(batch):
    s0, imgs, _ = batch
    e = {q: np.degrees(angle_between(estimate_batch(imgs, P, "centroid", q=q).sun_vector, s0)).mean()
         for q in (1, 2, 3)}
    assert len(set(np.round(list(e.values()), 6))) == 3  # q matters
    with pytest.raises(ValueError):
        estimate_batch(imgs, P, "centroid", q=0)


def test_crlb_scales_with_noise_and_is_per_sample():
    g = ring_grid(100)
    a = crlb(P, g.sun_vectors)
    b = crlb(P, g.sun_vectors, sigma_g=0.02)
    assert a.angle_mean.shape == (100,) and a.peak_std.shape == (100, 4) and a.peak_cov.shape == (100, 2, 2)
    assert np.allclose(b.angle_rms, 2 * a.angle_rms) and np.allclose(b.peak_std, 2 * a.peak_std)
    known = crlb(P, g.sun_vectors, amplitudes="known")
    assert np.all(known.angle_rms <= a.angle_rms * (1 + 1e-9))
    assert np.all(a.angle_mean < a.angle_rms) and np.all(a.angle_mean > 0.7 * a.angle_rms)
    st = weighted_stats(np.degrees(a.angle_mean), g.weights)
    assert 0.005 < st.mean < 0.01 and st.n_valid == 100
    with pytest.raises(ValueError):
        crlb(P, g.sun_vectors, sigma_g=0.0)


@pytest.mark.parametrize("zeta_deg, az_deg", [(20.0, 30.0), (55.0, 200.0)])
def test_crlb_matches_monte_carlo(zeta_deg, az_deg):
    s0 = sun_from_angles(np.radians(zeta_deg), np.radians(az_deg))
    bound = crlb(P, s0)
    n = 400
    imgs = render(P, np.broadcast_to(s0, (n, 3)), np.random.default_rng(int(zeta_deg)))
    r = estimate_batch(imgs, P, "nlsq_model")
    assert r.valid.all()
    e = r.peaks - forward_peaks(P, s0)
    std = e.std(axis=0)
    assert np.allclose(std, bound.peak_std, rtol=0.15)
    ang = angle_between(r.sun_vector, s0)
    assert ang.mean() == pytest.approx(bound.angle_mean, rel=0.15)
    assert np.sqrt(np.mean(ang**2)) == pytest.approx(bound.angle_rms, rel=0.15)
