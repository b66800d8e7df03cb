"""Predicted calibration accuracy of a survey plan, before it runs.

Linearised least squares at the nominal unit: the calibration (Eq. 51 against Eqs.
4-8, ``calibration.Problem``) has residual Jacobian J (2n x p) at the nominal
parameters for the plan's joint angles, and each sample's two tangent residuals carry
noise of covariance S_i from the peak-position estimator (the CRLB of the peaks,
``ppe.crlb``, times an efficiency factor, or a measured rms angle per sample) and from
the stage's repeatability (joint angles, 1 sigma).  The fit is unweighted, so the
parameter covariance is the sandwich

    C = (J^T J)^-1 J^T S J (J^T J)^-1.

The model error is what the calibrated sensor model makes of noiseless peaks: the
angle between the true s0 and Eqs. 4-8 with the calibrated construction parameters.
To first order it is G_k dtheta for direction k (G_k = ds0/dtheta, the five
construction parameters), so its expected square is trace(G_k C_cc G_k^T); its rms
over the field (Eq. 50 weights of a fine ring grid) is the predicted figure.  What it
leaves out: biases (an estimator's systematic peak errors, optics that differ from
the model, encoder errors), which no noise model predicts; and the outlier rejection
of a real calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .calibration import FD_STEP, N_PARAMS, PARAM_NAMES, SCALE, Problem, display_unit, params_vector
from .kinematics import LabParams, sun_vector_from_joints
from .optics import SensorParams, forward_peaks, peaks_on_array
from .survey import ring_grid

DEG = 180.0 / math.pi
STAGE_REPEATABILITY_DEG = 0.002  # the simulated table's 1 sigma (sim_backends.motion)
NLSQ_EFFICIENCY = 1.5  # rms of Gaussian NLSQ over the CRLB on paper-model images (sail-rig study estimators)


@dataclass(frozen=True)
class PredictedAccuracy:
    stderr: dict  # parameter -> predicted standard error, SI (0 for parameters held fixed)
    correlation: np.ndarray  # (12, 12), NaN for fixed
    model_rms_deg: float  # predicted rms model error over the field
    model_p90_deg: float  # 90th percentile over the field of the per-direction rms error
    model_max_deg: float  # largest per-direction rms error in the field
    field_deg: float
    n_samples: int  # plan samples used (visible, peaks on the array)
    noise: str  # what the per-sample noise was
    per_sample_rms_deg: float  # rms over the samples of the per-sample angle noise
    fixed: tuple = ()
    field_zeta_deg: np.ndarray = field(default=None, repr=False)
    field_rms_deg: np.ndarray = field(default=None, repr=False)

    def lines(self) -> list[str]:
        # the calibrate summary's units (calibration.display_unit), so the two can be compared
        se = ", ".join(f"{k} {self.stderr[k] * display_unit(k)[1]:.3g} {display_unit(k)[0]}"
                       for k in PARAM_NAMES if k not in self.fixed)
        return [f"predicted calibration: model error {self.model_rms_deg:.4f} deg rms over the {self.field_deg:g} deg "
                f"field (90% of directions below {self.model_p90_deg:.4f}, max {self.model_max_deg:.4f}); "
                f"{self.n_samples} samples, per-sample noise {self.per_sample_rms_deg:.4f} deg rms ({self.noise})",
                f"predicted standard errors: {se}"]

    def as_dict(self) -> dict:
        return {"model_rms_deg": self.model_rms_deg, "model_p90_deg": self.model_p90_deg,
                "model_max_deg": self.model_max_deg, "field_deg": self.field_deg, "n_samples": self.n_samples,
                "noise": self.noise, "per_sample_rms_deg": self.per_sample_rms_deg,
                "stderr": dict(self.stderr), "fixed": list(self.fixed)}


CRLB_BLOCK = 4096  # samples per block of the per-sample bound


def _sample_noise(problem: Problem, x0, peaks, joints_rad, base, noise, sigma_g, efficiency, joint_noise_deg):
    """Per-sample covariance (n, 2, 2) of the weighted tangent residuals, and a description."""
    n = peaks.shape[0]
    h = 1e-3  # px
    cov = np.zeros((n, 2, 2))
    if isinstance(noise, str):
        if noise != "crlb":
            raise ValueError(f"noise must be 'crlb' or a measured rms angle (deg), got {noise!r}")
        from .ppe import crlb

        s_nom = problem.measured(x0)[0]
        sg = base.sigma_g if sigma_g is None else float(sigma_g)
        # (n, 2, 2) px^2 of (m_x1, m_y1), in blocks: the bound renders n images and their derivatives
        # (a 100 000-point plan took 6.6 GB at once)
        pc = np.concatenate([crlb(base, s_nom[i:i + CRLB_BLOCK], sigma_g=sg).peak_cov
                             for i in range(0, n, CRLB_BLOCK)]) * efficiency**2
        d = np.empty((n, 2, 2))  # d residual_i / d (mx, my), weighted
        for a, cols in enumerate(((0, 1), (2, 3))):
            dp = np.zeros(4)
            dp[list(cols)] = h
            rp = Problem(peaks + dp, joints_rad, base).residuals(x0)[0].reshape(n, 2)
            rm = Problem(peaks - dp, joints_rad, base).residuals(x0)[0].reshape(n, 2)
            d[:, :, a] = (rp - rm) / (2 * h)
        cov += d @ pc @ np.swapaxes(d, 1, 2)
        desc = f"CRLB at sigma_G {sg:g} x {efficiency:g}"
    else:
        sig = math.radians(float(noise))
        if not (math.isfinite(sig) and sig >= 0):
            raise ValueError(f"a measured per-sample noise must be a finite rms angle >= 0 deg, got {noise!r}")
        cov += (sig**2 / 2) * np.eye(2) / n  # residuals carry sqrt(1/n) weights
        desc = f"measured {float(noise):.4g} deg rms per sample"
    if joint_noise_deg:
        hj = 1e-6
        for k in range(3):
            dj = np.zeros(3)
            dj[k] = hj
            rp = Problem(peaks, joints_rad + dj, base).residuals(x0)[0].reshape(n, 2)
            rm = Problem(peaks, joints_rad - dj, base).residuals(x0)[0].reshape(n, 2)
            dk = (rp - rm) / (2 * hj)
            cov += math.radians(joint_noise_deg) ** 2 * dk[:, :, None] * dk[:, None, :]
        desc += f", stage {joint_noise_deg:g} deg"
    per_sample = math.degrees(math.sqrt(float(np.mean(np.trace(cov, axis1=1, axis2=2)) * n)))
    return cov, desc, per_sample


def predict_calibration_accuracy(joints_deg, sensor: SensorParams = SensorParams(), lab: LabParams = LabParams(),
                                 noise="crlb", sigma_g: float | None = None, efficiency: float = NLSQ_EFFICIENCY,
                                 joint_noise_deg: float = STAGE_REPEATABILITY_DEG, field_deg: float = 70.0,
                                 fixed=(), n_field: int = 2000) -> PredictedAccuracy:
    """What a calibration from a survey at ``joints_deg`` (n, 3) should achieve (see the module).

    ``sensor``/``lab``: the nominal unit and mounting (the prior); ``noise``: "crlb" (the
    bound at ``sigma_g``, default ``sensor.sigma_g``, times ``efficiency``) or a measured
    rms angle per sample in degrees; ``field_deg``: the field the model error is averaged
    over (Eq. 50 weights).
    """
    joints = np.radians(np.asarray(joints_deg, dtype=float).reshape(-1, 3))
    s_nom = sun_vector_from_joints(joints, lab)
    peaks = forward_peaks(sensor, s_nom)
    use = (s_nom[:, 2] < -1e-6) & peaks_on_array(sensor, peaks) & np.all(np.isfinite(joints), axis=1)
    free = np.array([p not in fixed for p in PARAM_NAMES])
    unknown = set(fixed) - set(PARAM_NAMES)
    if unknown:
        raise ValueError(f"unknown parameter(s) to hold fixed: {', '.join(sorted(unknown))}")
    p = int(free.sum())
    if use.sum() * 2 < p + 1:
        raise ValueError(f"{int(use.sum())} usable samples cannot determine {p} parameters")
    peaks, joints = peaks[use], joints[use]
    x0 = params_vector(sensor, lab)
    prob = Problem(peaks, joints, sensor)
    _, jac = prob.jacobian(x0, free)  # (2n, p) per scaled unit
    cov_s, desc, per_sample = _sample_noise(prob, x0, peaks, joints, sensor, noise, sigma_g, efficiency,
                                            joint_noise_deg)
    n = peaks.shape[0]
    a = np.linalg.pinv(jac)  # (p, 2n) = (J^T J)^-1 J^T
    a3 = a.reshape(p, n, 2)
    cov_z = np.einsum("pni,nij,qnj->pq", a3, cov_s, a3)
    idx = np.flatnonzero(free)
    cov = np.zeros((N_PARAMS, N_PARAMS))
    cov[np.ix_(idx, idx)] = cov_z * np.outer(SCALE[idx], SCALE[idx])
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    corr = np.full((N_PARAMS, N_PARAMS), np.nan)
    d = np.where(se > 0, se, np.nan)
    corr[np.ix_(idx, idx)] = (cov / np.outer(d, d))[np.ix_(idx, idx)]
    # Model error over the field: s0 from the construction parameters for noiseless peaks.
    grid = ring_grid(n_field, field_deg)
    sf = grid.sun_vectors
    pf = Problem(forward_peaks(sensor, sf), np.zeros((grid.n, 3)), sensor)
    g = np.empty((grid.n, 3, 5))
    for i in range(5):
        dx = np.zeros(N_PARAMS)
        dx[i] = FD_STEP * SCALE[i]
        g[:, :, i] = (pf.measured(x0 + dx)[0] - pf.measured(x0 - dx)[0]) / (2 * dx[i])
    cc = cov[:5, :5]
    ms = np.einsum("nai,ij,naj->n", g, cc, g)  # E |ds0|^2 per direction, rad^2
    w = grid.weights
    rms_dir = np.sqrt(np.clip(ms, 0, None)) * DEG
    order = np.argsort(rms_dir)
    cw = np.cumsum(w[order]) / w.sum()
    p90 = float(rms_dir[order][np.searchsorted(cw, 0.9)])
    return PredictedAccuracy(stderr=dict(zip(PARAM_NAMES, map(float, se))), correlation=corr,
                             model_rms_deg=float(math.sqrt(np.sum(w * ms) / w.sum()) * DEG), model_p90_deg=p90,
                             model_max_deg=float(rms_dir.max()), field_deg=float(field_deg), n_samples=n,
                             noise=desc, per_sample_rms_deg=per_sample, fixed=tuple(fixed),
                             field_zeta_deg=np.degrees(grid.zeta), field_rms_deg=rms_dir)


def predict_for_plan(plan, sensor: SensorParams = SensorParams(), lab: LabParams = LabParams(), **kw) -> PredictedAccuracy:
    """``predict_calibration_accuracy`` for a ``sequences.plans.Plan`` (its joint targets)."""
    return predict_calibration_accuracy(plan.targets_deg(), sensor=sensor, lab=lab, **kw)


def model_error_deg(true_sensor: SensorParams, model_sensor: SensorParams, field_deg: float = 70.0,
                    n_field: int = 2000) -> np.ndarray:
    """Per direction of the field's ring grid: the angle (deg) between the true s0 and what
    ``model_sensor`` (Eqs. 4-8) makes of the true unit's noiseless peaks; and the grid's weights."""
    from .optics import angle_between, solve_sun_vector

    grid = ring_grid(n_field, field_deg)
    s = grid.sun_vectors
    est, ok = solve_sun_vector(model_sensor, forward_peaks(true_sensor, s))
    err = np.where(ok, angle_between(np.where(ok[:, None], est, s), s) * DEG, np.nan)
    return err, grid.weights
