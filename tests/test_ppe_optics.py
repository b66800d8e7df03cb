"""The estimators use the optics a calibration carries in its SensorParams: slit width and source
radius (templates), slit separations (tied pair spacing), slit amplitudes (linear phase's
reference pair, NLSQ's Table 2 ties) and the pedestal of prepared raw counts."""

import numpy as np
import pytest

from sail_rig.optics import SensorParams, angle_between, forward_peaks, render, render_peaks, sun_from_angles
from sail_rig.ppe import estimate, estimate_batch
from sail_rig.ppe.nlsq import tie_matrices

P = SensorParams()


def _directions(n, seed):
    rng = np.random.default_rng(seed)
    cz = rng.uniform(np.cos(np.radians(70.0)), 1.0, n)
    return sun_from_angles(np.arccos(cz), rng.uniform(0, 2 * np.pi, n))


def _mean_err(images, params, s0, method):
    r = estimate_batch(images, params, method)
    assert r.valid.all()
    return np.degrees(angle_between(r.sun_vector, s0)).mean()


def test_other_optics_need_their_own_parameters():
    # A unit 3 % wider slits, 1 um off separations, under a 0.30 deg lamp: estimating with its
    # optics is more accurate than with Table 1's, for every template method.
    q = P.replace(w=P.w * 1.03, d_x=P.d_x + 1e-6, d_y=P.d_y - 1e-6, xi_max=np.radians(0.30))
    s0 = _directions(150, 4)
    imgs = render(q, s0)  # noiseless: only the model mismatch
    # (the Gaussian template keeps a bias of its own on noiseless images: about 0.0036 deg here)
    for method, ratio in (("linear_phase", 0.5), ("nlsq", 0.8), ("nlsq_model", 0.2)):
        own, table1 = _mean_err(imgs, q, s0, method), _mean_err(imgs, P, s0, method)
        assert own < ratio * table1, (method, own, table1)


def test_slit_amplitudes_enter_linear_phase_and_the_nlsq_ties():
    q = P.replace(amp_x1=1.06, amp_x2=0.94, amp_y1=1.05, amp_y2=0.95)
    s0 = _directions(300, 5)
    imgs = render(q, s0)
    np.testing.assert_allclose(imgs, render_peaks(P, forward_peaks(P, s0), amplitudes=q.slit_amplitudes))
    # (medians: over every bin below Nyquist the reference's amplitude ratio moves a typical image's
    # estimate by ~2e-4 deg, while a few images, alike either way, carry most of the mean)
    lp_own, lp_eq = (np.median(np.degrees(angle_between(estimate_batch(imgs, p, "linear_phase").sun_vector, s0)))
                     for p in (q, P))
    assert lp_own < 0.5 * lp_eq
    # the model template is exact on its own noiseless images once the overlap ties follow the ratio
    assert _mean_err(imgs, q, s0, "nlsq_model") < 1e-6 < _mean_err(imgs, P, s0, "nlsq_model")
    # Table 2 ties in the ratio of the calibrated amplitudes: class 1 ties y1 to x1
    t = tie_matrices(np.array([0, 1]), q.slit_amplitudes)
    assert np.array_equal(t[0], np.eye(4)) and t[1, 2, 0] == pytest.approx(1.05 / 1.06) and t[1, 0, 0] == 1.0
    assert np.array_equal(tie_matrices(np.array([1]))[0][:, 0], [1, 0, 1, 0])


def test_pedestal_is_removed_from_raw_counts_only():
    q = P.replace(background=0.04)
    s0 = _directions(1, 6)[0]
    clean = render(P, s0)
    counts = np.round(200 + 3000 * (clean + 0.04 * (1 - clean))).astype(np.uint16)
    r_q, r_p = estimate(counts, q, "centroid"), estimate(counts, P, "centroid")
    truth = forward_peaks(P, s0)
    assert np.abs(r_q.peaks - truth).max() <= np.abs(r_p.peaks - truth).max() + 1e-12
    # the Gaussian NLSQ keeps it (its template is no model of the pattern; see ppe.estimate)
    np.testing.assert_array_equal(estimate(counts, q, "nlsq").peaks, estimate(counts, P, "nlsq").peaks)
    # a float image is taken as the model's own units: the pedestal is not subtracted from it
    f_q, f_p = estimate(clean, q, "nlsq"), estimate(clean, P, "nlsq")
    np.testing.assert_array_equal(f_q.peaks, f_p.peaks)


def test_amplitudes_and_background_are_checked():
    with pytest.raises(ValueError, match="amp_y1"):
        P.replace(amp_y1=0.0)
    with pytest.raises(ValueError, match="background"):
        P.replace(background=0.9)
    with pytest.raises(ValueError, match="amp_x2"):
        P.replace(amp_x2=float("nan"))
