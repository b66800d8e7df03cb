"""Error budget: its linearised figure for a fixed optic agrees with really re-calibrating a unit
whose optic is off by the tolerance; identifiability names what the survey cannot separate."""

import numpy as np
import pytest

from sail_rig import calibration as C
from sail_rig.budget import OPTICS_TOLERANCES, error_budget
from sail_rig.optics import SensorParams, angle_between, forward_peaks, solve_sun_vector

from _calib_data import TRUE_SENSOR, survey

NOISE_PX = 0.003


def _calibration(peaks, joints_deg, weights):
    res, use, _ = C.calibrate_peaks(peaks, joints_deg)
    sensor, lab = C.split_vector(res.x, SensorParams())
    return C.Calibration(sensor=sensor, lab=lab, stderr=dict(zip(C.PARAM_NAMES, res.stderr)),
                         correlation=res.correlation, converged=res.converged, n_used=int(use.sum()),
                         peaks=peaks, used=use, method="nlsq")


@pytest.fixture(scope="module")
def case():
    s = survey(0.0, seed=3)
    noise = NOISE_PX * s.rng.standard_normal((s.grid.n, 4))
    m0 = forward_peaks(TRUE_SENSOR, s.sun_vector) + noise  # a unit with Table 1's glass
    cal0 = _calibration(m0, s.joints_deg, s.grid.weights)
    return s, noise, cal0


@pytest.mark.parametrize("name", ["n_glass", "pixel_pitch"])
def test_budget_agrees_with_recalibrating_a_unit_with_the_optic_moved(case, name):
    s, noise, cal0 = case
    b = error_budget(cal0, s.joints_deg, weights=s.grid.weights, optics=(name,))["error_budget"][name]
    delta = OPTICS_TOLERANCES[name]
    moved = TRUE_SENSOR.replace(**{name: getattr(TRUE_SENSOR, name) + delta})
    m1 = forward_peaks(moved, s.sun_vector) + noise  # the same survey of a unit with the optic off
    cal1 = _calibration(m1, s.joints_deg, s.grid.weights)  # calibrated, as always, with Table 1's optic
    m0 = cal0.peaks
    s0, _ = solve_sun_vector(cal0.sensor, m0)
    s1, _ = solve_sun_vector(cal1.sensor, m1)
    err = np.degrees(angle_between(s1, s0))  # what the moved optic did to the calibrated model
    w = s.grid.weights
    rms = np.sqrt(np.sum(w * err**2) / w.sum())
    if name == "n_glass":
        # 2e-4 of glass index: about 0.005 deg over the 70 deg field, hidden in h
        assert 0.002 < rms < 0.01
        assert b["model_error_rms_deg"] == pytest.approx(rms, rel=0.1)
        assert b["model_error_max_deg"] == pytest.approx(err.max(), rel=0.15)
        ab = b["absorbed_by"][0]
        assert ab["param"] == "h"
        assert ab["shift"] == pytest.approx(cal1.sensor.h - cal0.sensor.h, rel=0.1)
    else:
        # the pixel pitch scales every peak like h does: h absorbs it exactly
        assert rms < 1e-5 and b["model_error_rms_deg"] < 1e-5
        assert b["absorbed_by"][0]["param"] == "h"
    # the residuals do not tell (as the issue says of the glass index)
    r1 = np.degrees(C.Problem(m1, np.radians(s.joints_deg), SensorParams()).angles(cal1.vector))
    r0 = np.degrees(C.Problem(m0, np.radians(s.joints_deg), SensorParams()).angles(cal0.vector))
    assert abs(np.sqrt(np.mean(r1**2)) - np.sqrt(np.mean(r0**2))) < 2e-4


def test_identifiability_names_glass_index_with_h(case):
    s, _, cal0 = case
    ident = error_budget(cal0, s.joints_deg, weights=s.grid.weights, optics=("n_glass",))["identifiability"]
    ng = ident["optics"]["n_glass"]
    assert not ng["separable"] and ng["stderr_tolerances"] > 0.5
    assert ng["correlations"][0]["param"] == "h" and abs(ng["correlations"][0]["r"]) > 0.9
    weakest = ident["weakest"][0]
    assert not weakest["separable"] and weakest["members"][0]["param"] == "n_glass"
    assert len(ident["singular_values"]) == 13


@pytest.mark.parametrize("name", ["slit_widths", "lamp_gradient"])
def test_unfitted_entries_agree_with_recalibrating_a_unit_that_has_them(name):
    # What nothing fits, through the images: noise-free images of a unit whose slits differ in width
    # (or under a lamp with a gradient), their NLSQ peaks calibrated as always, against the same unit
    # without; the budget's linearised figure for its worst pattern says the same.
    from sail_rig.budget import GRADIENT_DIRECTIONS, SLIT_WIDTH_PATTERNS
    from sail_rig.kinematics import lamp_slit_gains
    from sail_rig.optics import render_peaks, render_peaks_slits
    from sail_rig.ppe import estimate_batch

    s = survey(0.0, seed=5)
    m = forward_peaks(TRUE_SENSOR, s.sun_vector)

    def calibrated(images):
        pk = estimate_batch(images, TRUE_SENSOR, "nlsq")
        res, use, _ = C.calibrate_peaks(np.where(pk.valid[:, None], pk.peaks, np.nan), s.joints_deg, pk.valid)
        sensor, lab = C.split_vector(res.x, SensorParams())
        cal = C.Calibration(sensor=sensor, lab=lab, stderr=dict(zip(C.PARAM_NAMES, res.stderr)),
                            correlation=res.correlation, converged=res.converged, n_used=int(use.sum()),
                            peaks=np.where(use[:, None], pk.peaks, np.nan), used=use, method="nlsq")
        return cal, solve_sun_vector(sensor, np.where(use[:, None], pk.peaks, 0.0))[0], use

    cal0, s0, use0 = calibrated(render_peaks(TRUE_SENSOR, m))
    b = error_budget(cal0, s.joints_deg, weights=s.grid.weights, optics=(name,))["error_budget"][name]
    tol = OPTICS_TOLERANCES[name]
    if name == "slit_widths":
        variants = {"widths " + " ".join(f"{v:+d}" for v in pat):
                    render_peaks_slits(TRUE_SENSOR, m, 1 + tol * np.array(pat, dtype=float)) for pat in SLIT_WIDTH_PATTERNS}
    else:
        variants = {"along lab " + ("x" if gx else "y"): render_peaks(TRUE_SENSOR, m, amplitudes=lamp_slit_gains(
            TRUE_SENSOR, cal0.lab, s.joints_deg, tol * gx, tol * gy)) for gx, gy in GRADIENT_DIRECTIONS}
    w = s.grid.weights
    actual = {}
    for label, images in variants.items():
        _, s1, use1 = calibrated(images)
        ok = use0 & use1
        err = np.degrees(angle_between(s1[ok], s0[ok]))
        actual[label] = np.sqrt(np.sum(w[ok] * err**2) / w[ok].sum())
    worst = max(actual, key=actual.get)
    assert b["pattern"] == worst, (b, actual)
    assert b["model_error_rms_deg"] == pytest.approx(actual[worst], rel=0.2)
    # small against the glass index's 0.005 deg: worth a line in the budget, not four fitted widths
    assert b["model_error_rms_deg"] < 0.003 and b["route"].startswith("image shape")
