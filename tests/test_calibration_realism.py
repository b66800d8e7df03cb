"""Calibration of the imperfect simulated unit (sim_backends.unit.TrueUnit(): optics off Table 1
by manufacturing tolerances, per-slit widths and amplitudes, dark current, gain step, scatter,
shot and read noise, encoder errors, a lamp that is not the sun), with the image model: the
optics it recovers and the accuracy on a second survey at other points, against the truth."""

import math

import numpy as np
import pytest

from sail_rig.calibration import calibrate
from sail_rig.optics import SensorParams, angle_between
from sail_rig.ppe import estimate_batch
from sail_rig.survey import weighted_stats
from sim_backends.survey_sim import simulate_survey
from sim_backends.unit import Tolerances, TrueUnit

UNIT = TrueUnit()
TOL = Tolerances()


@pytest.fixture(scope="module")
def surveys():
    return simulate_survey(UNIT, seed=21), simulate_survey(UNIT, az_offset=0.5, seed=22)


@pytest.fixture(scope="module")
def calibrations(surveys):
    cs, _ = surveys
    on = calibrate(cs.joints_deg, cs.images, weights=cs.weights)
    off = calibrate(cs.joints_deg, cs.images, weights=cs.weights, image_model=False, budget=False)
    return on, off


def _mean_error(sensor, survey, method):
    r = estimate_batch(survey.images, sensor, method)
    st = weighted_stats(np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, survey.sun_vector),
                                                 survey.sun_vector)), survey.weights, r.valid)
    return st


def test_unit_is_off_table_1_and_its_images_are_counts(surveys):
    cs, _ = surveys
    nom = SensorParams()
    assert cs.images.dtype == np.uint16 and cs.images.max() <= 4095
    assert UNIT.params.w != nom.w and UNIT.params.n_glass != nom.n_glass and UNIT.params.d_x != nom.d_x
    # the logged joints are the encoders': off the true ones by a few millidegrees
    d = np.abs(cs.joints_deg - cs.true_joints_deg)
    assert 2e-4 < d.mean() < 0.005


def test_image_model_recovers_the_optics_within_a_fraction_of_their_tolerance(calibrations):
    on, _ = calibrations
    im = on.image_model
    assert on.converged and im["fitted"] and im["n_images"] > 200
    truth = UNIT.params
    # w within 15 % of its +-2 % tolerance (over survey seeds 0.0002-0.018 um of the 0.176 um); the
    # slit separations within 15 % of their +-1 um (they come out in units of the nominal pixel
    # pitch, which is off by 1e-4 here: 0.075 um of d_x).
    assert abs(on.sensor.w - truth.w) < 0.15 * TOL.w_rel * SensorParams().w
    assert abs(on.sensor.d_x - truth.d_x) < 0.15 * TOL.d_x
    assert abs(on.sensor.d_y - truth.d_y) < 0.15 * TOL.d_y
    # The pair spacings the estimators use (Eq. 26, pixels) are the true ones to 0.005 px.
    np.testing.assert_allclose(on.sensor.pair_spacing_px, truth.pair_spacing_px, atol=0.005)
    # The lamp's apparent radius (0.285 deg, not the sun's 0.26): within 0.02 deg (the fit
    # also absorbs the scatter halo and the slits' own width differences).
    assert abs(math.degrees(on.sensor.xi_max) - math.degrees(truth.xi_max)) < 0.02
    true_amp = np.asarray(UNIT.true_optics().slit_amplitudes)
    assert np.max(np.abs(np.asarray(on.sensor.slit_amplitudes) - true_amp)) < 0.02
    # one family of response tables for the whole calibration (no table per evaluation)
    assert im["table_builds"] <= 6


def test_second_survey_more_accurate_with_the_image_model(calibrations, surveys):
    on, off = calibrations
    _, ev = surveys
    # (limits with room for the spread between calibration surveys of this unit: over four survey
    # seeds the image-model calibration gave LP 0.013-0.017, NLSQ 0.011-0.015, template 0.010-0.014)
    for method, limit in (("linear_phase", 0.018), ("nlsq", 0.016), ("nlsq_model", 0.015)):
        st_on, st_off = _mean_error(on.sensor, ev, method), _mean_error(off.sensor, ev, method)
        assert st_on.n_valid >= 395
        assert st_on.mean <= limit, (method, st_on.mean)
        assert st_on.mean < st_off.mean, (method, st_on.mean, st_off.mean)


def test_error_budget_names_the_glass_index_and_h(calibrations):
    on, _ = calibrations
    eb = on.budget["error_budget"]
    assert set(eb) == {"n_glass", "pixel_pitch", "slit_widths", "lamp_gradient"}
    # what nothing fits (the slits' widths about their mean, the lamp's gradient) is in the budget,
    # well below the glass index's share
    for k in ("slit_widths", "lamp_gradient"):
        assert 0 < eb[k]["model_error_rms_deg"] < 0.5 * eb["n_glass"]["model_error_rms_deg"], (k, eb[k])
    ng = eb["n_glass"]
    assert 0.002 < ng["model_error_rms_deg"] < 0.01
    assert ng["absorbed_by"][0]["param"] == "h"
    assert abs(ng["residual_rms_change_deg"]) < 1e-4  # the residuals do not show it
    # the pixel pitch scales every peak like h: absorbed exactly, no model error
    assert eb["pixel_pitch"]["model_error_rms_deg"] < 1e-5
    ident = on.budget["identifiability"]["optics"]
    assert not ident["n_glass"]["separable"] and ident["n_glass"]["correlations"][0]["param"] in ("h", "r2_z")
