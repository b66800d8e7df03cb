"""Calibration on the simulated sensor with its realism effects (sim_backends.sensor_physics):
per-slit amplitudes, dark current and slope, subarray gain step, scatter, shot and read
noise, auto-exposure, 12-bit counts."""

import numpy as np

from sail_rig.calibration import calibrate
from sail_rig.estimation import TEMPLATE, estimate_peaks, ppe_available
from sail_rig.kinematics import sun_vector_from_joints
from sail_rig.optics import angle_between, forward_peaks, solve_sun_vector
from sail_rig.survey import weighted_stats
from sim_backends.sensor_physics import Realism, SensorPhysics

from _calib_data import TRUE_SENSOR, survey

METHOD = "nlsq" if ppe_available() else TEMPLATE


def _images(s, phys):
    return np.stack([phys.expose(v, s.rng).image for v in s.sun_vector])


def test_realism_images_calibrate_within_0p025_deg():
    phys = SensorPhysics(TRUE_SENSOR, Realism())
    cs = survey(0.0, seed=21)
    img = _images(cs, phys)
    assert img.dtype == np.uint16 and img.max() <= 4095
    cal = calibrate(cs.joints_deg, img, method=METHOD, weights=cs.grid.weights)
    assert cal.converged and cal.n_used >= 380  # a few overlapped-peak images are outliers
    ev = survey(0.5, seed=22)  # other points
    img2 = _images(ev, phys)
    prior = forward_peaks(cal.sensor, sun_vector_from_joints(np.radians(ev.joints_deg), cal.lab))
    pk = estimate_peaks(img2, cal.sensor, METHOD, prior_peaks=prior if METHOD == TEMPLATE else None)
    s_est, ok = solve_sun_vector(cal.sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    st = weighted_stats(np.degrees(angle_between(s_est, ev.sun_vector)), ev.grid.weights, ok & pk.valid)
    assert st.n_valid >= 395
    assert st.rms <= 0.025
