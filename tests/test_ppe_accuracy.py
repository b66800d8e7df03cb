"""PPE accuracy on paper-model images against the forward-model truth."""

import numpy as np
import pytest

from sail_rig.optics import SensorParams, angle_between, forward_peaks, render, sun_from_angles
from sail_rig.ppe import METHODS, crlb, estimate, estimate_batch

P = SensorParams()


def uniform_directions(n, seed, zeta_max_deg=70.0):
    """Sun directions uniform in solid angle out to zeta_max."""
    rng = np.random.default_rng(seed)
    cz = rng.uniform(np.cos(np.radians(zeta_max_deg)), 1.0, n)
    return sun_from_angles(np.arccos(cz), rng.uniform(0, 2 * np.pi, n))


@pytest.fixture(scope="module")
def survey():
    s0 = uniform_directions(300, seed=11)
    imgs = render(P, s0, np.random.default_rng(12))
    results = {m: estimate_batch(imgs, P, m) for m in METHODS}
    return s0, imgs, results


# mean-error bounds (deg) with some room for a 300-sample random survey
MEAN_LIMIT = {"peak": (0.20, 0.30), "centroid": (0.070, 0.100), "linear_phase": (0.0, 0.015),
              "nlsq": (0.0, 0.015), "nlsq_model": (0.0, 0.0095)}
MAX_LIMIT = {"peak": 2.0, "centroid": 2.0, "linear_phase": 0.1, "nlsq": 0.1, "nlsq_model": 0.1}


@pytest.mark.parametrize("method", METHODS)
def test_survey_accuracy(survey, method):
    s0, _, results = survey
    r = results[method]
    assert r.valid.all(), set(r.reason[~r.valid])
    assert np.all(r.reason == "")
    err = np.degrees(angle_between(r.sun_vector, s0))
    lo, hi = MEAN_LIMIT[method]
    assert lo <= err.mean() <= hi
    assert err.max() < MAX_LIMIT[method]
    assert np.allclose(np.linalg.norm(r.sun_vector, axis=1), 1.0)


def test_fitted_peaks_match_forward_model(survey):
    s0, _, results = survey
    truth = forward_peaks(P, s0)
    bound = crlb(P, s0).peak_std
    for method, limit in (("linear_phase", 0.05), ("nlsq", 0.05), ("nlsq_model", 0.05)):
        e = results[method].peaks - truth
        assert np.sqrt(np.mean(e**2)) < limit * 0.5, method
        assert np.abs(e).max() < limit * 3, method
    # the model-template fit is efficient: its scatter is close to the bound
    e = results["nlsq_model"].peaks - truth
    ratio = np.sqrt(np.mean(e**2) / np.mean(bound**2))
    assert 0.8 < ratio < 1.2


def test_peak_method_gives_integer_pixels(survey):
    _, _, results = survey
    pk = results["peak"].peaks
    assert np.array_equal(pk, np.round(pk))


def test_model_nlsq_near_crlb_on_angle(survey):
    s0, _, results = survey
    err = np.degrees(angle_between(results["nlsq_model"].sun_vector, s0))
    bound = np.degrees(crlb(P, s0).angle_mean)
    assert err.mean() < 1.2 * bound.mean()
    assert err.mean() > 0.8 * bound.mean()  # no estimator beats the bound by much


def test_noiseless_images_are_nearly_exact():
    s0 = uniform_directions(60, seed=3)
    imgs = render(P, s0)
    truth = forward_peaks(P, s0)
    for method, tol in (("nlsq_model", 2e-3), ("linear_phase", 5e-3), ("nlsq", 0.05)):
        r = estimate_batch(imgs, P, method)
        assert r.valid.all()
        assert np.abs(r.peaks - truth).max() < tol, method


def test_single_and_batch_agree(survey):
    s0, imgs, results = survey
    for method in METHODS:
        for i in (0, 17, 123):
            r = estimate(imgs[i], P, method)
            b = results[method]
            assert r.valid == b.valid[i] and r.image_class == b.image_class[i]
            assert np.allclose(r.peaks, b.peaks[i], atol=1e-9)
            assert np.allclose(r.sun_vector, b.sun_vector[i], atol=1e-12)
            assert r.method == method


def test_calibrated_params_drive_the_spacings():
    # A unit with a different psi and offsets: estimating with its own params is accurate.
    q = P.replace(psi=-0.74, rho_x=2e-5, rho_y=-3e-5, phi=0.01, h=4.3e-3)
    s0 = uniform_directions(80, seed=5, zeta_max_deg=60)
    imgs = render(q, s0, np.random.default_rng(6))
    r = estimate_batch(imgs, q, "nlsq")
    assert r.valid.all()
    assert np.degrees(angle_between(r.sun_vector, s0)).max() < 0.1
    assert np.abs(r.peaks - forward_peaks(q, s0)).max() < 0.1


def test_integer_images_are_prepared():
    s0 = uniform_directions(40, seed=8)
    imgs = render(P, s0, np.random.default_rng(9))
    counts = np.clip(np.round(200 + 2000 * imgs), 0, 4095).astype(np.uint16)
    assert counts.max() < 4095  # not clipped
    r = estimate_batch(counts, P, "nlsq_model")
    assert r.valid.all()
    assert np.degrees(angle_between(r.sun_vector, s0)).max() < 0.05


def test_diagonal_band_overlaps():
    # Directions where the x pair straddles a y peak (the paper's poor band).
    sx, sy = P.pair_spacing_px
    m1 = np.linspace(-40, 40, 41)
    rows = []
    for off in (-sx / 2, 0.0, sx / 2, sx, -sx):
        rows.append(np.stack([m1, m1 + sx, m1 + off - sy * 0, m1 + off + sy], axis=1))
    from sail_rig.optics import render_peaks, solve_sun_vector
    m = np.concatenate(rows)
    s0, ok = solve_sun_vector(P, m)
    assert ok.all()
    imgs = render_peaks(P, m, np.random.default_rng(2))
    for method in METHODS:
        r = estimate_batch(imgs, P, method)
        assert r.valid.all(), (method, set(r.reason[~r.valid]))
        err = np.degrees(angle_between(r.sun_vector, s0))
        assert err.max() < MAX_LIMIT[method], method
