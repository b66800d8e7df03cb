"""Evaluation: Table 3 statistics, fidelity, cumulative error (Fig. 11)."""

import numpy as np
import pytest

from sail_rig.calibration import Calibration, N_PARAMS
from sail_rig.ppe import METHODS as PPE_METHODS
from sail_rig.evaluation import (cumulative_error, error_vectors, evaluate, image_fidelity,
                                 reference_sun_vectors)
from sail_rig.optics import angle_between, render, sun_from_angles
from sail_rig.survey import weighted_stats

from _calib_data import TRUE_LAB, TRUE_SENSOR, survey


def _true_cal():
    return Calibration(sensor=TRUE_SENSOR, lab=TRUE_LAB, stderr={}, correlation=np.eye(N_PARAMS), converged=True)


def test_cumulative_error_by_ring():
    err = np.array([1.0, 2.0, 3.0, 4.0, np.nan])
    w = np.array([1.0, 1.0, 2.0, 2.0, 2.0])
    ring = np.array([0, 1, 1, 2, 2])
    valid = np.array([True, True, True, True, False])
    mean, rms = cumulative_error(err, w, valid, ring, 3)
    assert mean[0] == 1.0
    assert mean[1] == pytest.approx((1 + 2 + 6) / 4)
    assert mean[2] == pytest.approx((1 + 2 + 6 + 8) / 6)  # the invalid sample is not averaged in
    assert rms[2] == pytest.approx(np.sqrt((1 + 4 + 18 + 32) / 6))


def test_error_vectors_length_is_sine_of_angle():
    s_ref = sun_from_angles(np.radians([0.0, 30.0, 65.0]), np.radians([0.0, 100.0, -170.0]))
    s_est = sun_from_angles(np.radians([0.05, 30.02, 64.9]), np.radians([40.0, 100.3, -170.1]))
    v = error_vectors(s_est, s_ref)
    np.testing.assert_allclose(np.hypot(*v.T), np.sin(angle_between(s_est, s_ref)), rtol=1e-12)


def test_image_fidelity():
    cal = _true_cal()
    s = survey(0.0, seed=3, n=40)
    s_ref = reference_sun_vectors(s.joints_deg, cal)
    clean = render(TRUE_SENSOR, s_ref)
    np.testing.assert_allclose(image_fidelity(clean, s_ref, cal), 0.0, atol=1e-12)
    noisy = clean + 0.01 * np.random.default_rng(0).standard_normal(clean.shape)
    f = image_fidelity(noisy, s_ref, cal)
    assert np.all(np.abs(f - 0.01) < 0.002)
    # Raw counts (integer) are prepared: minimum subtracted, maximum scaled to 1.
    counts = np.round(clean * 3000 + 150).astype(np.uint16)
    assert np.all(image_fidelity(counts, s_ref, cal) < 0.002)  # only the 1-count rounding


def test_evaluate_table_against_known_truth():
    cal = _true_cal()
    s = survey(0.5, seed=4, n=400)
    images = s.images()
    methods = ("nlsq", "peak")
    ev = evaluate(s.joints_deg, images, cal, s.grid.ring, s.grid.weights, np.degrees(s.grid.zeta_hi),
                  methods=methods, truth_sun_vectors=s.sun_vector)
    for m in methods:
        r = ev.real[m]
        st = weighted_stats(r.errors_deg, s.grid.weights, r.valid)
        assert r.stats == st and st.n_valid >= 395
        assert ev.truth[m].stats.n_valid == st.n_valid
    t = ev.real["nlsq"].stats
    # Errors are measured against Eq. 51 with the logged joints: 0.002 deg joint noise
    # plus the peak estimates (paper-model noise sigma_g).
    assert 0.001 < t.rms < 0.02 and ev.synthetic["nlsq"].stats.rms < 0.02
    d = ev.to_dict()
    assert d["n"] == 400 and set(PPE_METHODS) <= set(d["methods"])
    cum = ev.cumulative("real")["nlsq"]
    assert cum["mean_deg"][-1] == pytest.approx(t.mean)
    assert 0.8 < d["fidelity"]["weighted_mean_percent"] < 1.2
    assert d["methods"]["peak"]["performance_index"] == pytest.approx(1.0)
    assert {"mean_error_deg", "rms_error_deg", "max_error_deg", "n_valid"} <= set(d["methods"]["nlsq"])
    # A method not run is listed as such, never silently dropped.
    assert d["methods"]["linear_phase"]["available"] is False and "not run" in d["methods"]["linear_phase"]["reason"]
