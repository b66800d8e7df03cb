"""Calibration core (fast form: peaks from the forward model plus noise)."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from sail_rig import calibration as C
from sail_rig.kinematics import LabParams
from sail_rig.optics import SensorParams, angle_between, forward_peaks, solve_sun_vector
from sail_rig.survey import weighted_stats

from _calib_data import TRUE_LAB, TRUE_SENSOR, survey

TRUTH = C.params_vector(TRUE_SENSOR, TRUE_LAB)
NOISE_PX = 0.01


@pytest.fixture(scope="module")
def cal_survey():
    return survey(0.0, seed=1)


@pytest.fixture(scope="module")
def fitted(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    res, use, rej = C.calibrate_peaks(pk, cal_survey.joints_deg)
    return pk, res, use, rej


def test_recovers_known_parameters(fitted):
    _, res, use, rej = fitted
    assert res.converged and use.all() and rej == {}
    z = (res.x - TRUTH) / res.stderr
    assert np.all(np.abs(z) < 4.5), dict(zip(C.PARAM_NAMES, np.round(z, 2)))
    # The prior (Table 1, nominal lab) is far off in standard errors: the fit did move.
    z0 = (C.params_vector(SensorParams(), LabParams()) - TRUTH) / res.stderr
    assert np.max(np.abs(z0)) > 100
    assert res.evaluations["global"] > 0 and res.evaluations["local"] > 0


def test_calibrated_model_accurate_on_another_survey(fitted):
    _, res, _, _ = fitted
    sensor, _ = C.split_vector(res.x, SensorParams())
    ev = survey(0.5, seed=7)  # different points: half a step in azimuth
    s_est, ok = solve_sun_vector(sensor, forward_peaks(TRUE_SENSOR, ev.sun_vector))
    st = weighted_stats(np.degrees(angle_between(s_est, ev.sun_vector)), ev.grid.weights, ok)
    assert st.n_valid == 400 and st.rms < 0.012


def test_standard_errors_agree_with_scipy_least_squares(fitted, cal_survey):
    # An independent optimiser (MINPACK's Levenberg-Marquardt) from the same prior as the fit
    # (Table 1, nominal mounting), not from the truth: it must find the same minimum.
    pk, res, _, _ = fitted
    prob = C.Problem(pk, np.radians(cal_survey.joints_deg), SensorParams())
    prior = C.params_vector(SensorParams(), LabParams())

    def fun(z):
        return prob.residuals(prior + z * C.SCALE)[0]

    ls = least_squares(fun, np.zeros(12), method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14, max_nfev=20000)
    assert ls.success, ls.message
    x_ls = prior + ls.x * C.SCALE
    assert np.max(np.abs(prior - res.x) / res.stderr) > 100  # it had far to go
    assert np.all(np.abs(x_ls - res.x) < 0.05 * res.stderr), dict(zip(C.PARAM_NAMES, (x_ls - res.x) / res.stderr))
    # sigma^2 (J^T J)^-1 from scipy's Jacobian, in true (unweighted) residual units.
    jac = ls.jac * np.sqrt(prob.n) / C.SCALE
    sigma2 = np.sum((ls.fun * np.sqrt(prob.n)) ** 2) / (ls.fun.size - 12)
    se = np.sqrt(np.diag(sigma2 * np.linalg.inv(jac.T @ jac)))
    np.testing.assert_allclose(res.stderr, se, rtol=0.02)
    corr = res.correlation
    assert np.allclose(np.diag(corr), 1.0) and np.allclose(corr, corr.T)


def test_held_fixed_parameters_stay_fixed(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    prior_s = TRUE_SENSOR.replace(h=4.30e-3)  # a wrong value, held
    res, _, _ = C.calibrate_peaks(pk, cal_survey.joints_deg, base=prior_s, fixed=("h", "r2_z"))
    assert res.x[0] == 4.30e-3 and res.x[11] == 0.0
    assert res.stderr[0] == 0.0 and res.stderr[11] == 0.0 and not res.free[0]
    assert np.all(np.isnan(res.correlation[0])) and res.converged
    # The others still fit (and absorb what they can of the wrong h).
    assert abs(res.x[3] - TRUE_SENSOR.psi) < 1e-3


def test_zeta_max_uses_fewer_samples(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    res, use, rej = C.calibrate_peaks(pk, cal_survey.joints_deg, zeta_max_deg=45.0)
    expected = np.count_nonzero(np.degrees(cal_survey.grid.zeta) <= 45.0 + 1e-9)
    assert use.sum() == expected < 400
    assert rej == {"beyond 45 deg": 400 - expected}
    assert np.all(np.isnan(res.angles[~use])) and res.converged


def test_outliers_rejected(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    bad = np.array([3, 50, 120, 250, 390])
    pk[bad, 0:2] += 3.0  # a mis-assigned pair
    res, use, rej = C.calibrate_peaks(pk, cal_survey.joints_deg)
    assert not use[bad].any() and use.sum() == 395 and rej == {"outlier": 5}
    assert np.all(np.abs(res.x - TRUTH) < 4.5 * res.stderr)


def test_too_few_samples_is_a_clear_error(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    valid = np.zeros(400, dtype=bool)
    valid[:20] = True
    with pytest.raises(C.CalibrationError, match=r"20 usable samples of 400 are too few .* 12 parameters"):
        C.calibrate_peaks(pk, cal_survey.joints_deg, valid=valid, name="x.h5")


def test_unconverged_fit_is_flagged(cal_survey):
    pk = cal_survey.peaks(NOISE_PX)
    res, _, _ = C.calibrate_peaks(pk, cal_survey.joints_deg, global_evals=0, local_evals=2, max_rounds=1)
    assert not res.converged and res.gn_step_sigma > 0.01


def test_save_load_round_trip_and_no_overwrite(tmp_path, fitted):
    _, res, use, _ = fitted
    sensor, lab = C.split_vector(res.x, SensorParams())
    cal = C.Calibration(sensor=sensor, lab=lab, stderr=dict(zip(C.PARAM_NAMES, res.stderr)),
                        correlation=res.correlation, fixed=(), rms_error_deg=np.degrees(res.rms),
                        n_used=int(use.sum()), converged=True)
    path = tmp_path / "unit.cal.json"
    C.save(cal, path)
    back = C.load(path)
    np.testing.assert_array_equal(back.vector, cal.vector)
    assert back.sensor == cal.sensor and back.lab == cal.lab and back.n_used == 400
    np.testing.assert_allclose(back.correlation, cal.correlation)
    assert set(back.to_dict()["params"]) == set(C.PARAM_NAMES)
    with pytest.raises(FileExistsError, match="--overwrite"):
        C.save(cal, path)
    C.save(cal, path, force=True)
    (tmp_path / "bad.json").write_text('{"params": {"h": 1}}')
    with pytest.raises(C.CalibrationError, match=r"bad.json: \"params\" lacks rho_x"):
        C.load(tmp_path / "bad.json")


def test_strong_pairs_reported_for_narrow_field(cal_survey, fitted):
    # Samples within 25 deg only: the boresight-angle scale (h) and the offset along the
    # boresight (r2_z) can hardly be told apart.
    pk = cal_survey.peaks(NOISE_PX)
    res, _, _ = C.calibrate_peaks(pk, cal_survey.joints_deg, zeta_max_deg=25.0)
    pairs = C.strong_pairs(res.correlation)
    assert pairs and all(abs(r) > 0.99 for _, _, r in pairs)
    names = {frozenset((a, b)) for a, b, _ in pairs}
    assert frozenset(("h", "r2_z")) in names and frozenset(("rho_x", "eta1")) in names
    # Over the full 70 deg field no pair is that strongly correlated.
    _, res70, _, _ = fitted
    assert C.strong_pairs(res70.correlation) == []
