"""Predicted calibration accuracy against what calibrations achieve."""

from __future__ import annotations

import numpy as np
import pytest

from sail_rig.calibration import PARAM_NAMES, calibrate
from sail_rig.predicted_accuracy import model_error_deg, predict_calibration_accuracy, predict_for_plan
from sequences.plans import ring_survey

from _calib_data import TRUE_SENSOR, survey


def test_predicted_stderr_matches_the_calibrations_own():
    """With the per-sample noise the fit then shows, the prediction at the nominal unit gives
    the standard errors the calibration reports at the true one (both linearised)."""
    s = survey(seed=2)
    cal = calibrate(s.joints_deg, s.images(), name="synthetic")
    pred = predict_calibration_accuracy(s.joints_deg, noise=cal.rms_error_deg, joint_noise_deg=0.0)
    ratio = np.array([pred.stderr[p] / cal.stderr[p] for p in PARAM_NAMES])
    assert np.all((ratio > 0.8) & (ratio < 1.25)), dict(zip(PARAM_NAMES, ratio.round(3)))
    # and the model error it predicts is the size of the one achieved (one unit: a loose check)
    err, w = model_error_deg(TRUE_SENSOR, cal.sensor)
    achieved = np.sqrt(np.sum(w * err**2) / w.sum())
    assert 1 / 3 < achieved / pred.model_rms_deg < 3


def test_prediction_scales_with_points_noise_and_coverage():
    base = predict_for_plan(ring_survey(400), noise=0.01, joint_noise_deg=0.0)
    quarter = predict_for_plan(ring_survey(100), noise=0.01, joint_noise_deg=0.0)
    double = predict_for_plan(ring_survey(400), noise=0.02, joint_noise_deg=0.0)
    assert quarter.model_rms_deg / base.model_rms_deg == pytest.approx(2.0, rel=0.15)
    assert double.model_rms_deg / base.model_rms_deg == pytest.approx(2.0, rel=1e-6)
    narrow = predict_for_plan(ring_survey(400, zeta_max_deg=40.0), noise=0.01, joint_noise_deg=0.0)
    assert narrow.model_rms_deg > 3 * base.model_rms_deg  # extrapolating to 70 deg costs
    assert base.model_p90_deg <= base.model_max_deg
    crlb = predict_for_plan(ring_survey(400))
    assert "CRLB at sigma_G 0.01" in crlb.lines()[0] and crlb.n_samples == 400
    fixed = predict_for_plan(ring_survey(400), noise=0.01, fixed=("r2_z",))
    assert fixed.stderr["r2_z"] == 0.0 and fixed.stderr["h"] < base.stderr["h"]


def test_prediction_refuses_what_cannot_be_calibrated():
    with pytest.raises(ValueError, match="cannot determine"):
        predict_calibration_accuracy(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="unknown parameter"):
        predict_for_plan(ring_survey(100), fixed=("colour",))
    with pytest.raises(ValueError, match="noise must be 'crlb'"):
        predict_for_plan(ring_survey(100), noise="guess")
