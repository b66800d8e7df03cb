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


def _eq51_by_hand(joints_deg, lab):
    """Eq. 51 (docs/conventions.md section 7) written out here, independently of sail_rig.kinematics."""
    def r1(a):
        c, s_ = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0], [0, c, s_], [0, -s_, c]])

    def r2(a):
        c, s_ = np.cos(a), np.sin(a)
        return np.array([[c, 0, -s_], [0, 1, 0], [s_, 0, c]])

    def r3(a):
        c, s_ = np.cos(a), np.sin(a)
        return np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1]])

    out = []
    for t1, t2, t3 in np.radians(joints_deg):
        kinv = r3(t3) @ r2(t2) @ r1(t1)
        r = r1(lab.eta1) @ r2(lab.eta2) @ (kinv @ np.array([lab.r1_x, lab.r1_y, 1.0])
                                            + np.array([lab.r2_x, lab.r2_y, lab.r2_z]))
        out.append(-r / np.linalg.norm(r))
    return np.array(out)


def _eq50_by_hand(err_deg, ok, grid):
    """Eq. 48 weights from the ring bounds and counts, Eq. 50 mean and rms over the valid samples."""
    w_ring = 2 * np.pi / grid.count * (np.cos(grid.zeta_lo) - np.cos(grid.zeta_hi))
    w = w_ring[grid.ring][ok]
    e = err_deg[ok]
    return np.sum(w * e) / np.sum(w), np.sqrt(np.sum(w * e ** 2) / np.sum(w))


def _errors_by_hand(images, s_ref, cal, method):
    from sail_rig.optics import inverse_sun_vector
    from sail_rig.ppe import estimate_batch

    pk = estimate_batch(images, cal.sensor, method)
    s_est = inverse_sun_vector(cal.sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    ok = pk.valid & np.all(np.isfinite(s_est), axis=1)
    err = np.degrees(np.arccos(np.clip(np.sum(np.where(ok[:, None], s_est, s_ref) * s_ref, axis=1), -1, 1)))
    return err, ok, s_est


def test_evaluate_table_against_known_truth():
    cal = _true_cal()
    s = survey(0.5, seed=4, n=400)
    images = s.images()
    methods = ("nlsq", "peak")
    ev = evaluate(s.joints_deg, images, cal, s.grid.ring, s.grid.weights, np.degrees(s.grid.zeta_hi),
                  methods=methods, truth_sun_vectors=s.sun_vector, seed=11)
    s_ref = _eq51_by_hand(s.joints_deg, TRUE_LAB)
    syn_images = render(cal.sensor, s_ref, rng=np.random.default_rng(11))
    means = {}
    for m in methods:
        err, ok, s_est = _errors_by_hand(images, s_ref, cal, m)
        mean, rms = _eq50_by_hand(err, ok, s.grid)
        st = ev.real[m].stats
        assert st.n_valid == ok.sum() >= 395
        assert st.mean == pytest.approx(mean, rel=1e-6) and st.rms == pytest.approx(rms, rel=1e-6)
        assert st.max == pytest.approx(err[ok].max(), rel=1e-6)
        means[m] = mean
        # Against the simulator's truth: the same estimates, another reference.
        t_err = np.degrees(np.arccos(np.clip(np.sum(np.where(ok[:, None], s_est, 0) * s.sun_vector, axis=1), -1, 1)))
        t_mean, _ = _eq50_by_hand(t_err, ok, s.grid)
        assert ev.truth[m].stats.mean == pytest.approx(t_mean, rel=1e-6)
        # Synthetic images: paper-model images of the reference directions with the same noise seed.
        y_err, y_ok, _ = _errors_by_hand(syn_images, s_ref, cal, m)
        y_mean, _ = _eq50_by_hand(y_err, y_ok, s.grid)
        assert ev.synthetic[m].stats.mean == pytest.approx(y_mean, rel=1e-6)
    t = ev.real["nlsq"].stats
    # Errors are measured against Eq. 51 with the logged joints: 0.002 deg joint noise
    # plus the peak estimates (paper-model noise sigma_g).
    assert 0.001 < t.rms < 0.02 and ev.synthetic["nlsq"].stats.rms < 0.02
    d = ev.to_dict()
    assert d["n"] == 400 and set(PPE_METHODS) <= set(d["methods"])
    assert d["usable"]["n_valid"] >= 395 and d["usable"]["n_planned"] == 400
    cum = ev.cumulative("real")["nlsq"]
    inner = s.grid.ring <= 6  # Fig. 11 at ring 6: the samples of rings 0..6 only
    err, ok, _ = _errors_by_hand(images, s_ref, cal, "nlsq")
    w_ring = 2 * np.pi / s.grid.count * (np.cos(s.grid.zeta_lo) - np.cos(s.grid.zeta_hi))
    w = w_ring[s.grid.ring]
    assert cum["mean_deg"][6] == pytest.approx(np.sum((w * err)[inner & ok]) / np.sum(w[inner & ok]), rel=1e-6)
    assert cum["mean_deg"][-1] == pytest.approx(means["nlsq"], rel=1e-6)
    assert 0.8 < d["fidelity"]["weighted_mean_percent"] < 1.2
    assert d["methods"]["nlsq"]["performance_index"] == pytest.approx(means["peak"] / means["nlsq"], rel=1e-6)
    assert d["methods"]["nlsq"]["performance_index"] > 2  # NLSQ well ahead of peak detection
    # A method not run is listed as such, never silently dropped.
    assert d["methods"]["linear_phase"]["available"] is False


def test_unusable_samples_are_invalid_with_their_reason():
    cal = _true_cal()
    s = survey(0.5, seed=5, n=120)
    images = s.images()
    joints = s.joints_deg.copy()
    joints[[3, 40]] = np.nan
    joints[77, 1] = np.inf
    images[[5, 6]] = 0.0  # no signal
    images[9, 100] = np.nan
    ev = evaluate(joints, images, cal, s.grid.ring, s.grid.weights, np.degrees(s.grid.zeta_hi),
                  methods=("nlsq",), synthetic=True, n_planned=150)
    r = ev.real["nlsq"]
    assert not r.valid[[3, 40, 77, 5, 6, 9]].any()
    assert list(r.reason[[3, 40, 77]]) == ["non-finite joint angles"] * 3
    assert list(r.reason[[5, 6]]) == ["no signal (flat image)"] * 2 and r.reason[9] == "non-finite pixels"
    assert np.isnan(ev.fidelity[[3, 5, 9]]).all() and np.isfinite(ev.fidelity[0])
    assert not ev.synthetic["nlsq"].valid[[3, 40, 77]].any() and ev.synthetic["nlsq"].valid[[5, 6]].all()
    u = ev.usability
    assert (u.n_planned, u.n_recorded) == (150, 120) and u.n_valid == r.valid.sum() <= 114
    assert u.not_valid["not recorded"] == 30 and u.not_valid["non-finite joint angles"] == 3
    assert u.refusal(0.9) is not None and u.refusal(0.7) is None
    assert "planned samples valid" in ev.table().splitlines()[0]
    assert np.isfinite(r.stats.mean)
