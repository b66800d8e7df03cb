"""Calibration of Eq. 51: the 12 construction and laboratory parameters (Section IV B).

The fit minimises the rms angle between the sun vector from the image (peaks ->
Eqs. 4-8 with candidate construction parameters) and the sun vector from the
platform kinematics (Eq. 51 with candidate lab parameters and the logged joint
angles), over the samples used.

Residuals. Each sample contributes two numbers: the measured s0 projected on an
orthonormal tangent basis (e1, e2) at the kinematic s0.  The basis is the
minimal rotation of the sensor's x/y axes onto the kinematic direction, smooth
everywhere short of 180 deg from the boresight, so the residual is differentiable
at zero and its length is sin(angle).

Optimiser (nlopt).  Parameters are scaled to O(1) steps (``SCALE``).

1. A short bounded global stage (GN_CRS2_LM, a few hundred evaluations, the box
   ``HALF_WIDTH`` around the prior) seeds the fit.
2. A gradient polish with LD_LBFGS.  The gradient is exact for the residuals'
   central-difference Jacobian (all 2p perturbed parameter sets go through the
   vectorised residual in one call).  The polish runs in coordinates whitened by
   the SVD of the Jacobian at the seed (z = z_seed + V S^-1 y), where the
   Gauss-Newton Hessian is the identity: the strongly correlated parameters
   (|r| > 0.99) would otherwise leave L-BFGS crawling along narrow valleys.
   It is repeated (re-whitened) until a Gauss-Newton step from the result
   would move no parameter by more than a hundredth of its standard error.

Uncertainties: sigma^2 (J^T J)^-1 with sigma^2 the residual sum of squares over
(2 n - p) and J the Jacobian of the (tangent) residuals at the optimum.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field

import nlopt
import numpy as np

from .kinematics import LAB_FIELDS, LabParams, k_inverse
from .optics import CONSTRUCTION_FIELDS, IMAGE_MODEL_FIELDS, SensorParams, angle_between

PARAM_NAMES = CONSTRUCTION_FIELDS + LAB_FIELDS  # the 12 of docs/conventions.md section 7, in order
N_PARAMS = len(PARAM_NAMES)
# One scaled unit of each parameter (SI): steps of this size move s0 by ~1e-3 rad.
SCALE = np.array([1e-4, 1e-5, 1e-5, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
# Half-width of the global stage's box about the prior (SI).
HALF_WIDTH = np.array([3e-4, 3e-4, 3e-4, 0.03, 0.03, 0.035, 0.035, 0.03, 0.03, 0.03, 0.03, 0.03])
STRONG_CORRELATION = 0.99
FD_STEP = 1e-3  # central-difference step, scaled units
DEG = 180.0 / math.pi

# How each parameter is shown to a person (terminal, report, window): unit and factor from SI.
# One table for every place, so psi is in mrad everywhere (JSON stays SI).
DISPLAY_UNITS = {"h": ("mm", 1e3), "rho_x": ("µm", 1e6), "rho_y": ("µm", 1e6), "psi": ("mrad", 1e3),
                 "phi": ("mrad", 1e3), "eta1": ("deg", DEG), "eta2": ("deg", DEG)}
# r1_x, r1_y, r2_x, r2_y, r2_z are offsets over the lamp distance: the angle they subtend, in mrad
LAMP_DISTANCE_UNIT = ("mrad", 1e3)


def display_unit(name: str) -> tuple[str, float]:
    """(unit, factor from SI) in which parameter ``name`` is shown."""
    return DISPLAY_UNITS.get(name, LAMP_DISTANCE_UNIT)
CAL_FORMAT = "sail-rig-calibration"
CAL_FORMAT_VERSION = 1

# What strong correlations mean, for the operator (printed beside the pairs).
CORRELATION_NOTE = (
    "A pair correlated beyond |0.99| acts as one combination: the survey pins down the "
    "combination but hardly each alone, so their separate values and standard errors are not "
    "independent measurements and will move together from one calibration to the next. "
    "Typical pairs: h with r2_z (a thicker glass and an offset along the boresight both scale "
    "the boresight angle), rho_x with eta1 and rho_y with eta2 (a shifted detector and a tilted "
    "mount both turn the whole field). The sun directions the calibration predicts over the "
    "surveyed field are still good; outside it (e.g. beyond --zeta-max) they may not be. To "
    "separate a pair, survey the full 70 deg field or hold one member at a known value (--fix).")


class CalibrationError(ValueError):
    """The data cannot be calibrated (too few samples, no convergence, bad file)."""


def _is_number(v) -> bool:
    """A JSON number (not a string that looks like one, not true/false)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


# What a unit of this class can be (Table 1 within a factor of 2; rho within the array's length;
# a light source below 5 deg): a calibration file outside is not of this sensor, or is corrupt.
PLAUSIBLE_FACTOR = 2.0


def implausible_optics(sensor: SensorParams) -> str:
    """'' when ``sensor`` could be an SS-330-class unit, else which values are not and why."""
    nominal, out = SensorParams(), []
    for k in ("h", "w", "d_x", "d_y", "pixel_pitch", "lambda0"):
        v, v0 = getattr(sensor, k), getattr(nominal, k)
        if not v0 / PLAUSIBLE_FACTOR <= v <= v0 * PLAUSIBLE_FACTOR:
            out.append(f"{k} = {v:.4g} m (Table 1 {v0:.4g} m)")
    span = sensor.n_pixels * sensor.pixel_pitch
    for k in ("rho_x", "rho_y"):
        if abs(getattr(sensor, k)) > span:
            out.append(f"{k} = {getattr(sensor, k):.4g} m (beyond the array's length {span:.4g} m)")
    if not sensor.xi_max < math.radians(5.0):
        out.append(f"xi_max = {math.degrees(sensor.xi_max):.3g} deg (a light source below 5 deg)")
    if not sensor.n_glass <= 2.5:
        out.append(f"n_glass = {sensor.n_glass:g} (glass below 2.5)")
    if not out:
        return ""
    return (", ".join(out) + f": not a sensor of this class (each within a factor {PLAUSIBLE_FACTOR:g} of "
            "Table 1)")


# ---------------------------------------------------------------------------
# Residuals
# ---------------------------------------------------------------------------

def params_vector(sensor: SensorParams, lab: LabParams) -> np.ndarray:
    """The 12 parameters in their order (docs/conventions.md section 7), SI."""
    return np.concatenate([np.asarray(sensor.construction_vector(), dtype=float), lab.vector()])


def split_vector(x, base: SensorParams) -> tuple[SensorParams, LabParams]:
    x = np.asarray(x, dtype=float)
    return base.with_construction(x[:5]), LabParams.from_vector(x[5:])


def tangent_basis(u) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (e1, e2) perpendicular to unit vectors u (..., 3); smooth for u_z > -1."""
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    k = 1.0 / (1.0 + uz)
    e1 = np.stack([1.0 - ux * ux * k, -ux * uy * k, -ux], axis=-1)
    e2 = np.stack([-ux * uy * k, 1.0 - uy * uy * k, -uy], axis=-1)
    return e1, e2


class Problem:
    """Residuals of Eq. 51 against Eqs. 4-8 for fixed peaks and joint angles.

    ``peaks`` (n, 4) pixels, ``joints_rad`` (n, 3); the optics not calibrated
    (n_glass, pixel pitch, D_x, D_y, ...) come from ``base``.
    """

    def __init__(self, peaks, joints_rad, base: SensorParams, weights=None):
        peaks = np.asarray(peaks, dtype=float)
        joints = np.asarray(joints_rad, dtype=float)
        if peaks.ndim != 2 or peaks.shape[1] != 4:
            raise ValueError(f"peaks must have shape (n, 4), got {peaks.shape}")
        if joints.shape != (peaks.shape[0], 3):
            raise ValueError(f"joint angles must have shape ({peaks.shape[0]}, 3), got {joints.shape}")
        self.n = peaks.shape[0]
        self.base = base
        self.mx = 0.5 * (peaks[:, 0] + peaks[:, 1])
        self.my = 0.5 * (peaks[:, 2] + peaks[:, 3])
        self.kinv = k_inverse(joints)  # (n, 3, 3), fixed by the data
        w = np.ones(self.n) if weights is None else np.asarray(weights, dtype=float)
        self.sqrt_w = np.sqrt(w / w.sum())
        self.calls = 0  # parameter sets evaluated

    # -- the two sun vectors, vectorised over parameter sets X (k, 12) -------
    def measured(self, x) -> np.ndarray:
        """s0 from Eqs. 4-8 with Eq. 1 undone, (k, n, 3) for x (k, 12) SI."""
        x = np.atleast_2d(x)
        h, rho_x, rho_y, psi, phi = (x[:, i:i + 1] for i in range(5))
        dt, ng = self.base.pixel_pitch, self.base.n_glass
        a = dt * np.cos(psi) * self.mx + rho_y
        b = dt * np.sin(psi) * self.my + rho_x
        q = np.sqrt(a * a + b * b + h * h)
        sx, sy = a / q, b / q
        c, s = np.cos(phi), np.sin(phi)
        s0x = ng * (c * sx - s * sy)
        s0y = ng * (s * sx + c * sy)
        # Beyond the critical angle (never at the survey's angles) keep the residual
        # finite and large rather than NaN, so the optimiser turns back.
        s0z = -np.sqrt(np.maximum(1.0 - s0x * s0x - s0y * s0y, 1e-12))
        return np.stack([s0x, s0y, s0z], axis=-1)

    def kinematic(self, x) -> np.ndarray:
        """s0 from Eq. 51, (k, n, 3)."""
        x = np.atleast_2d(x)
        eta1, eta2, r1x, r1y, r2x, r2y, r2z = (x[:, 5 + i, None, None] for i in range(7))
        v = (self.kinv[None, :, :, 0] * r1x + self.kinv[None, :, :, 1] * r1y + self.kinv[None, :, :, 2]
             + np.concatenate([r2x, r2y, r2z], axis=-1))  # (k, n, 3)
        c1, s1 = np.cos(eta1[..., 0]), np.sin(eta1[..., 0])
        c2, s2 = np.cos(eta2[..., 0]), np.sin(eta2[..., 0])
        # R_x(eta1) R_y(eta2) v, with the frame rotations of docs/conventions.md section 7.
        vx = c2 * v[..., 0] - s2 * v[..., 2]
        vy = v[..., 1]
        vz = s2 * v[..., 0] + c2 * v[..., 2]
        wx = vx
        wy = c1 * vy + s1 * vz
        wz = -s1 * vy + c1 * vz
        w = np.stack([wx, wy, wz], axis=-1)
        return -w / np.linalg.norm(w, axis=-1, keepdims=True)

    def residuals(self, x) -> np.ndarray:
        """Weighted tangent residuals (k, 2 n) (rad x sqrt(w / W)); sum of squares = mean sin^2."""
        x = np.atleast_2d(x)
        self.calls += x.shape[0]
        sm = self.measured(x)
        u = -self.kinematic(x)
        e1, e2 = tangent_basis(u)
        r = np.stack([np.sum(sm * e1, axis=-1), np.sum(sm * e2, axis=-1)], axis=-1)  # (k, n, 2)
        return (r * self.sqrt_w[None, :, None]).reshape(x.shape[0], -1)

    def angles(self, x) -> np.ndarray:
        """Angle (rad) between measured and kinematic s0 per sample, (n,)."""
        x = np.asarray(x, dtype=float)
        return angle_between(self.measured(x)[0], self.kinematic(x)[0])

    def jacobian(self, x, free) -> tuple[np.ndarray, np.ndarray]:
        """(residual (2n,), J (2n, p_free) per scaled unit) by central differences."""
        x = np.asarray(x, dtype=float)
        idx = np.flatnonzero(free)
        xs = np.repeat(x[None, :], 2 * idx.size + 1, axis=0)
        for j, i in enumerate(idx):
            xs[1 + 2 * j, i] += FD_STEP * SCALE[i]
            xs[2 + 2 * j, i] -= FD_STEP * SCALE[i]
        r = self.residuals(xs)
        jac = (r[1::2] - r[2::2]).T / (2 * FD_STEP)
        return r[0], jac


# ---------------------------------------------------------------------------
# The fit
# ---------------------------------------------------------------------------

@dataclass
class FitResult:
    x: np.ndarray  # (12,) SI
    free: np.ndarray  # (12,) bool
    stderr: np.ndarray  # (12,) SI, 0 for fixed
    correlation: np.ndarray  # (12, 12), NaN rows/columns for fixed
    angles: np.ndarray  # (n,) rad, per sample of the problem
    rms: float  # rad, over samples (weights of the problem)
    evaluations: dict
    converged: bool
    message: str
    gn_step_sigma: float  # largest Gauss-Newton step left, in standard errors
    reasons: np.ndarray | None = None  # (n,) why each sample of the data was not used ("" if used)


def _objective_scale(rms_guess: float) -> float:
    return 1.0 / max(rms_guess, 1e-9) ** 2


class _Best:
    """Keeps the best point an nlopt run evaluated (nlopt's Python exceptions lose it)."""

    def __init__(self):
        self.f, self.x = float("inf"), None

    def see(self, x, f):
        if f < self.f:
            self.f, self.x = f, np.array(x, dtype=float)


def _run_nlopt(opt: nlopt.opt, y0, best: _Best) -> tuple[np.ndarray, int, str]:
    """Run ``opt`` from y0: (best point, result code, message); a failed run returns the
    best point its objective saw (or None)."""
    try:
        y = opt.optimize(np.asarray(y0, dtype=float))
        code = opt.last_optimize_result()
        if best.x is not None and best.f < opt.last_optimum_value():
            y = best.x
        return y, code, _NLOPT_CODES.get(code, str(code))
    except nlopt.RoundoffLimited:
        return best.x, nlopt.ROUNDOFF_LIMITED, "roundoff limited"
    except (nlopt.runtime_error, RuntimeError, ValueError) as exc:  # nlopt.runtime_error is its own class
        return best.x, nlopt.FAILURE, f"nlopt failure ({opt.get_errmsg() or exc})"


_NLOPT_CODES = {nlopt.SUCCESS: "success", nlopt.STOPVAL_REACHED: "stopval reached",
                nlopt.FTOL_REACHED: "ftol reached", nlopt.XTOL_REACHED: "xtol reached",
                nlopt.MAXEVAL_REACHED: "maxeval reached", nlopt.MAXTIME_REACHED: "maxtime reached"}


def fit(problem: Problem, x0, fixed=(), global_evals: int = 300, local_evals: int = 400,
        max_rounds: int = 4, seed: int = 0) -> FitResult:
    """Minimise the rms angle of ``problem`` from the prior ``x0`` (12, SI)."""
    x0 = np.asarray(x0, dtype=float).copy()
    free = np.ones(N_PARAMS, dtype=bool)
    for name in fixed:
        if name not in PARAM_NAMES:
            raise ValueError(f"unknown parameter {name!r} to hold fixed (choose from {', '.join(PARAM_NAMES)})")
        free[PARAM_NAMES.index(name)] = False
    idx = np.flatnonzero(free)
    p = idx.size
    if p == 0:
        raise ValueError("every parameter is held fixed: nothing to calibrate")
    evals = {"global": 0, "local": 0, "local_rounds": 0, "jacobians": 0, "residual_sets": 0}
    calls0 = problem.calls

    def x_of(z):
        x = x0.copy()
        x[idx] += z * SCALE[idx]
        return x

    f_scale = _objective_scale(float(np.sqrt(np.sum(problem.residuals(x0) ** 2))))

    # Stage 1: bounded global search for a seed (derivative-free, short).
    z_seed = np.zeros(p)
    best = float(np.sum(problem.residuals(x0) ** 2))
    if global_evals > 0:
        nlopt.srand(seed)
        opt = nlopt.opt(nlopt.GN_CRS2_LM, p)
        half = HALF_WIDTH[idx] / SCALE[idx]
        opt.set_lower_bounds(-half)
        opt.set_upper_bounds(half)
        opt.set_maxeval(int(global_evals))

        best_g = _Best()

        def f_global(z, grad):
            evals["global"] += 1
            f = float(np.sum(problem.residuals(x_of(z)) ** 2) * f_scale)
            best_g.see(z, f)
            return f

        opt.set_min_objective(f_global)
        z, code, _ = _run_nlopt(opt, z_seed, best_g)
        if z is not None:
            fz = float(np.sum(problem.residuals(x_of(z)) ** 2))
            if fz < best:
                z_seed, best = np.asarray(z), fz

    # Stage 2: L-BFGS in whitened coordinates, re-whitened until the GN step vanishes.
    z = z_seed
    message, converged, step_sigma = "", False, float("inf")
    for _ in range(max_rounds):
        r, jac = problem.jacobian(x_of(z), free)
        evals["jacobians"] += 1
        _, s_, vt = np.linalg.svd(jac, full_matrices=False)
        s_ = np.maximum(s_, s_[0] * 1e-12)
        tmat = vt.T / s_  # z = z_c + tmat @ y
        z_c = z.copy()
        f_scale = _objective_scale(float(np.sqrt(np.sum(r ** 2))))

        best_l = _Best()

        def f_local(y, grad, z_c=z_c, tmat=tmat, f_scale=f_scale, best_l=best_l):
            evals["local"] += 1
            zz = z_c + tmat @ y
            rr, jj = problem.jacobian(x_of(zz), free)
            if grad.size > 0:
                grad[:] = 2.0 * f_scale * (tmat.T @ (jj.T @ rr))
            f = float(np.sum(rr ** 2) * f_scale)
            best_l.see(y, f)
            return f

        opt = nlopt.opt(nlopt.LD_LBFGS, p)
        opt.set_min_objective(f_local)
        opt.set_maxeval(int(local_evals))
        opt.set_ftol_rel(1e-14)
        opt.set_xtol_abs(1e-7)  # y units: relative change of the residual norm
        y, code, message = _run_nlopt(opt, np.zeros(p), best_l)
        evals["local_rounds"] += 1
        if y is not None:
            z_new = z_c + tmat @ y
            if np.sum(problem.residuals(x_of(z_new)) ** 2) <= np.sum(r ** 2):
                z = z_new
        # Convergence: the Gauss-Newton step from here, in standard errors.
        r, jac = problem.jacobian(x_of(z), free)
        evals["jacobians"] += 1
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        dof = max(r.size - p, 1)
        sigma2 = float(np.sum(r ** 2)) * problem.n / dof  # residuals carry 1/n weights
        cov = sigma2 / problem.n * np.linalg.pinv(jac.T @ jac)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        step_sigma = float(np.max(np.abs(step) / np.maximum(se, 1e-300)))
        if step_sigma < 0.01:
            converged = True
            break
    x = x_of(z)
    stderr = np.zeros(N_PARAMS)
    stderr[idx] = se * SCALE[idx]
    corr = np.full((N_PARAMS, N_PARAMS), np.nan)
    d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr[np.ix_(idx, idx)] = cov / np.outer(d, d)
    angles = problem.angles(x)
    rms = float(np.sqrt(np.sum(problem.sqrt_w ** 2 * angles ** 2)))
    evals["residual_sets"] = problem.calls - calls0  # parameter sets through the vectorised residual
    return FitResult(x=x, free=free, stderr=stderr, correlation=corr, angles=angles, rms=rms,
                     evaluations=evals, converged=converged, message=message, gn_step_sigma=step_sigma)


def strong_pairs(correlation, threshold: float = STRONG_CORRELATION) -> list[tuple[str, str, float]]:
    out = []
    c = np.asarray(correlation)
    for i in range(N_PARAMS):
        for j in range(i + 1, N_PARAMS):
            if np.isfinite(c[i, j]) and abs(c[i, j]) > threshold:
                out.append((PARAM_NAMES[i], PARAM_NAMES[j], float(c[i, j])))
    return sorted(out, key=lambda t: -abs(t[2]))


# ---------------------------------------------------------------------------
# A calibration: the result the rest of the project loads
# ---------------------------------------------------------------------------

@dataclass
class Calibration:
    """The calibrated sensor and lab parameters with their uncertainties and fit record."""

    sensor: SensorParams
    lab: LabParams
    stderr: dict  # name -> SI standard error (0.0 for parameters held fixed)
    correlation: np.ndarray  # (12, 12), NaN for parameters held fixed
    fixed: tuple = ()
    rms_error_deg: float = float("nan")
    max_error_deg: float = float("nan")
    mean_error_deg: float = float("nan")  # solid-angle weighted (Eq. 50) over samples used
    n_used: int = 0
    n_rejected: int = 0
    rejected: dict = field(default_factory=dict)  # reason -> count
    evaluations: dict = field(default_factory=dict)
    converged: bool = False
    message: str = ""
    iterations: int = 0  # peak re-estimation rounds
    gn_step_sigma: float = float("nan")  # largest Gauss-Newton step left at the optimum, in std errors
    method: str = "nlsq"
    zeta_max_deg: float | None = None
    source: str = ""
    created: str = ""
    wall_time_s: float = float("nan")
    image_model: dict | None = None  # the image-model fit's record (sail_rig.image_model), None when off
    budget: dict | None = None  # error budget and identifiability (sail_rig.budget), None when not computed
    # The last round's data (not saved): peaks (n, 4), samples used (n,), residual angles (n,) rad.
    peaks: np.ndarray | None = field(default=None, repr=False, compare=False)
    used: np.ndarray | None = field(default=None, repr=False, compare=False)
    residual_angles: np.ndarray | None = field(default=None, repr=False, compare=False)
    rejected_reason: np.ndarray | None = field(default=None, repr=False, compare=False)  # (n,), "" if used

    @property
    def vector(self) -> np.ndarray:
        return params_vector(self.sensor, self.lab)

    @property
    def params(self) -> dict:
        """The 12 parameters of Eq. 51 (SI), in the order of docs/conventions.md section 7."""
        return dict(zip(PARAM_NAMES, (float(v) for v in self.vector)))

    @property
    def optics(self) -> dict:
        """The optics the image model fitted (SensorParams names, SI); empty when it was off."""
        if not self.image_model:
            return {}
        return {k: float(getattr(self.sensor, k)) for k in IMAGE_MODEL_FIELDS}

    @property
    def strong_pairs(self) -> list[tuple[str, str, float]]:
        return strong_pairs(self.correlation)

    def to_dict(self) -> dict:
        """The calibrate --json object of docs/conventions.md section 9 (params, rms_error_deg, n_used) and more."""
        base = dataclasses.asdict(self.sensor)
        for f in CONSTRUCTION_FIELDS:
            base.pop(f)
        corr = [[None if not np.isfinite(c) else float(c) for c in row] for row in self.correlation]
        out = {
            "format": CAL_FORMAT, "format_version": CAL_FORMAT_VERSION,
            "params": {**self.params, **self.optics},  # fitted optics beside the 12 (docs/conventions.md section 9)
            "rms_error_deg": self.rms_error_deg, "max_error_deg": self.max_error_deg,
            "mean_error_deg": self.mean_error_deg,
            "n_used": self.n_used, "n_rejected": self.n_rejected, "rejected": dict(self.rejected),
            "stderr": {k: float(self.stderr.get(k, 0.0)) for k in PARAM_NAMES},
            "param_names": list(PARAM_NAMES), "correlation": corr,
            "strong_pairs": [{"a": a, "b": b, "r": r} for a, b, r in self.strong_pairs],
            "strong_pairs_note": CORRELATION_NOTE if self.strong_pairs else "",
            "fixed": list(self.fixed), "converged": bool(self.converged), "message": self.message,
            "evaluations": dict(self.evaluations), "iterations": self.iterations,
            "gn_step_sigma": self.gn_step_sigma,
            "method": self.method, "zeta_max_deg": self.zeta_max_deg, "source": self.source,
            "created": self.created, "wall_time_s": self.wall_time_s,
            "sensor_fixed": base,  # the optics the calibration did not adjust (SI)
        }
        if self.image_model is not None:
            out["image_model"] = self.image_model
        if self.budget is not None:
            out["error_budget"] = self.budget.get("error_budget")
            out["identifiability"] = self.budget.get("identifiability")
        return out

    @classmethod
    def from_dict(cls, d: dict, name: str = "calibration") -> "Calibration":
        """A Calibration from its JSON object; CalibrationError, naming the key, for anything unusable.
        Keys it does not know are ignored (docs/conventions.md section 9)."""
        if not isinstance(d, dict) or not isinstance(d.get("params"), dict):
            raise CalibrationError(f"{name}: not a sail-rig calibration (no \"params\" object)")
        if d.get("format", CAL_FORMAT) != CAL_FORMAT:
            raise CalibrationError(f"{name}: format is {d.get('format')!r}, expected {CAL_FORMAT!r}")
        version = d.get("format_version", CAL_FORMAT_VERSION)
        if not _is_number(version) or version > CAL_FORMAT_VERSION:
            raise CalibrationError(f"{name}: has format_version {version!r}, newer than this sail-rig reads "
                                   f"({CAL_FORMAT_VERSION}): update sail-rig")
        params = d["params"]
        missing = [k for k in PARAM_NAMES if k not in params]
        if missing:
            raise CalibrationError(f"{name}: \"params\" lacks {', '.join(missing)}")
        bad = {k: params[k] for k in PARAM_NAMES if not (_is_number(params[k]) and math.isfinite(params[k]))}
        if bad:
            raise CalibrationError(f"{name}: not a usable calibration: parameter(s) "
                                   + ", ".join(f"{k} = {v!r}" for k, v in bad.items()) + " not finite numbers")
        known = {f.name for f in dataclasses.fields(SensorParams)} - set(CONSTRUCTION_FIELDS)
        optics = {k: params[k] for k in params if k in known}
        fixed_optics = d.get("sensor_fixed") or {}
        if not isinstance(fixed_optics, dict):
            raise CalibrationError(f"{name}: \"sensor_fixed\" is malformed (expected an object)")
        bad = [f"{k} = {v!r}" for k, v in {**fixed_optics, **optics}.items()
               if k in known and not (_is_number(v) and math.isfinite(v))]
        if bad:
            raise CalibrationError(f"{name}: not a usable calibration: optics {', '.join(bad)} not finite numbers")
        try:
            x = np.array([float(params[k]) for k in PARAM_NAMES])
            base = SensorParams(**{k: v for k, v in fixed_optics.items() if k in known})
            # Optics in "params" under SensorParams names (docs/conventions.md section 9) win over sensor_fixed.
            if optics:
                base = base.replace(**{k: (int(v) if isinstance(getattr(base, k), int) else float(v))
                                       for k, v in optics.items()})
            sensor, lab = split_vector(x, base)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{name}: not a usable calibration: {exc}") from None
        implausible = implausible_optics(sensor)
        if implausible:
            raise CalibrationError(f"{name}: not a usable calibration: {implausible}")

        def opt(key, conv, default):
            v = d.get(key)
            if v is None:
                return default
            try:
                return conv(v)
            except (TypeError, ValueError, AttributeError):
                raise CalibrationError(f"{name}: \"{key}\" is malformed ({type(v).__name__} "
                                       f"{str(v)[:40]!r})") from None

        corr = opt("correlation", lambda c: np.array([[np.nan if x is None else float(x) for x in row]
                                                     for row in c], dtype=float), None)
        if corr is None:
            corr = np.full((N_PARAMS, N_PARAMS), np.nan)
        if corr.shape != (N_PARAMS, N_PARAMS):
            raise CalibrationError(f"{name}: correlation matrix has shape {corr.shape}, expected (12, 12)")
        nan = float("nan")
        return cls(sensor=sensor, lab=lab, stderr=opt("stderr", lambda v: {str(k): float(x) for k, x in v.items()}, {}),
                   correlation=corr, fixed=opt("fixed", lambda v: tuple(str(x) for x in v), ()),
                   rms_error_deg=opt("rms_error_deg", float, nan), max_error_deg=opt("max_error_deg", float, nan),
                   mean_error_deg=opt("mean_error_deg", float, nan),
                   n_used=opt("n_used", int, 0), n_rejected=opt("n_rejected", int, 0),
                   rejected=opt("rejected", dict, {}), evaluations=opt("evaluations", dict, {}),
                   converged=opt("converged", bool, True), message=opt("message", str, ""),
                   iterations=opt("iterations", int, 0), method=opt("method", str, ""),
                   gn_step_sigma=opt("gn_step_sigma", float, nan),
                   zeta_max_deg=opt("zeta_max_deg", float, None), source=opt("source", str, ""),
                   created=opt("created", str, ""), wall_time_s=opt("wall_time_s", float, nan),
                   image_model=d.get("image_model") if isinstance(d.get("image_model"), dict) else None,
                   budget=({"error_budget": d.get("error_budget"), "identifiability": d.get("identifiability")}
                           if d.get("error_budget") is not None or d.get("identifiability") is not None else None))

    def summary(self) -> str:
        """Human-readable table: parameters, standard errors, fit quality, strong pairs."""
        lines = [f"Calibration of {self.source or 'run'} ({self.method} peaks"
                 + (f", samples to {self.zeta_max_deg:g} deg" if self.zeta_max_deg else "") + ")",
                 f"  {'param':8s} {'value':>14s} {'std err':>12s}  unit"]
        for k, v in self.params.items():
            unit, f = display_unit(k)
            se = self.stderr.get(k, 0.0)
            se_s = "fixed" if k in self.fixed else f"{se * f:.3g}"
            lines.append(f"  {k:8s} {v * f:14.6f} {se_s:>12s}  {unit}")
        lines.append("  (std err: one standard error of the fit, from its Jacobian at the optimum)")
        lines.append(f"  residual angle: rms {self.rms_error_deg:.4f} deg, max {self.max_error_deg:.4f} deg, "
                     f"weighted mean {self.mean_error_deg:.4f} deg")
        rej = ", ".join(f"{v} {k}" for k, v in self.rejected.items()) or "none"
        lines.append(f"  samples: {self.n_used} used, {self.n_rejected} rejected ({rej})")
        ev = self.evaluations
        lines.append(f"  convergence: {'converged' if self.converged else 'NOT CONVERGED'} ({self.message}); "
                     f"{self.iterations} peak round(s); evaluations: global {ev.get('global', 0)}, "
                     f"local {ev.get('local', 0)} (+{ev.get('jacobians', 0)} Jacobians; "
                     f"{ev.get('residual_sets', 0)} residual evaluations in all), "
                     f"wall {self.wall_time_s:.2f} s; Gauss-Newton step left {self.gn_step_sigma:.1e} std. errors")
        pairs = self.strong_pairs
        if pairs:
            lines.append("  strongly correlated pairs (|r| > 0.99): "
                         + ", ".join(f"{a}/{b} {r:+.4f}" for a, b, r in pairs))
            lines.append("  " + CORRELATION_NOTE)
        else:
            c = np.where(np.isfinite(self.correlation), np.abs(self.correlation), 0) - np.eye(N_PARAMS)
            i, j = np.unravel_index(np.argmax(c), c.shape)
            lines.append(f"  no pair correlated beyond |0.99| (largest {PARAM_NAMES[i]}/{PARAM_NAMES[j]} "
                         f"{self.correlation[i, j]:+.3f})")
        lines.extend(self._image_model_lines())
        if self.budget:
            from .budget import summary_lines

            lines.extend(summary_lines(self.budget))
        return "\n".join(lines)

    def _image_model_lines(self) -> list[str]:
        im = self.image_model
        if im is None:
            return ["  image model: off (optics as Table 1 / the prior)"]
        if not im.get("fitted", True):
            return [f"  image model: NOT fitted ({im.get('message', '')}); optics as the prior"]
        o, se, nom = self.optics, im.get("stderr", {}), SensorParams()

        def um(k):
            return f"{k} {o[k] * 1e6:.3f} um (+-{se.get(k, 0.0) * 1e6:.3f}; Table 1 {getattr(nom, k) * 1e6:g})"

        xi = (f"source radius {math.degrees(o['xi_max']):.4f} deg (+-{math.degrees(se.get('xi_max', 0.0)):.4f})"
              if im.get("fit_sun_radius") else f"source radius {math.degrees(o['xi_max']):.4f} deg (held)")
        return [f"  image model: {im.get('n_images', 0)} images with four separated peaks, rms misfit "
                f"{100 * im.get('rms_residual', float('nan')):.2f}% of the peak, {im.get('rounds', 1)} round(s), "
                f"{im.get('table_builds', 0)} response tables, {im.get('wall_time_s', 0.0):.2f} s",
                f"    {um('w')}, {um('d_x')}, {um('d_y')}, {xi}",
                f"    slit amplitudes x1 {o['amp_x1']:.3f} x2 {o['amp_x2']:.3f} y1 {o['amp_y1']:.3f} "
                f"y2 {o['amp_y2']:.3f}; background {100 * o['background']:.2f}% of the peak"]


def check_usable(cal: Calibration, name: str = "calibration") -> None:
    """CalibrationError naming every non-finite parameter of ``cal`` (its 12 and the optics)."""
    bad = [k for k, v in zip(PARAM_NAMES, cal.vector) if not np.isfinite(v)]
    if bad:
        raise CalibrationError(f"{name}: not a usable calibration: {', '.join(bad)} not finite")


def json_clean(obj):
    """Plain JSON types, NaN and infinities as null (strict JSON for other tools)."""
    if isinstance(obj, dict):
        return {str(k): json_clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


def save(cal: Calibration, path, force: bool = False) -> None:
    """Write ``cal`` as JSON; refuses to replace an existing file unless ``force``."""
    path = os.fspath(path)
    if os.path.exists(path) and not force:
        raise FileExistsError(f"{path} exists; not overwriting a calibration (use --overwrite)")
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(json_clean(cal.to_dict()), fh, indent=1)
        fh.write("\n")
    os.replace(tmp, path)


def load(path) -> Calibration:
    path = os.fspath(path)
    try:
        with open(path) as fh:
            d = json.load(fh)
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not a JSON calibration file ({exc})") from None
    return Calibration.from_dict(d, name=path)


# ---------------------------------------------------------------------------
# Calibrating survey data
# ---------------------------------------------------------------------------

OUTLIER_FACTOR = 8.0  # residuals beyond this times the (robust) rms are rejected, and the fit repeated
OUTLIER_FLOOR_DEG = 0.01
MAX_OUTLIER_ROUNDS = 5


def calibrate_peaks(peaks, joints_deg, valid=None, base: SensorParams = SensorParams(),
                    lab: LabParams = LabParams(), zeta_max_deg=None, fixed=(),
                    global_evals: int = 300, local_evals: int = 400, max_rounds: int = 4,
                    x0=None, rejected=None, name: str = "run", zeta_lab: LabParams | None = None,
                    reasons=None) -> tuple[FitResult, np.ndarray, dict]:
    """Fit the 12 parameters to given peaks (n, 4) and logged joints (n, 3, deg).

    Returns (fit, used mask (n,), rejected counts by reason).  ``base``/``lab`` are
    the prior (and the optics held as given); ``x0`` overrides the start.  Samples
    beyond ``zeta_max_deg`` are selected by Eq. 51 with ``zeta_lab`` (default
    ``lab``): the planned boresight angle, so that the selection stays put while
    the fit moves.  ``reasons`` (n,): why the caller marked samples invalid ("" for valid);
    the fit's ``reasons`` say, per sample, why it was not used ("" if used).
    """
    peaks = np.asarray(peaks, dtype=float)
    joints = np.radians(np.asarray(joints_deg, dtype=float))
    n = peaks.shape[0]
    given = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).copy()
    joints_ok = np.all(np.isfinite(joints), axis=1)
    peaks_ok = np.all(np.isfinite(peaks), axis=1)
    use = given & peaks_ok & joints_ok
    # Why each sample is not used: the caller's reasons (``reasons``, or only counts in
    # ``rejected``) for the samples it marked invalid; for the others, a non-finite joint
    # angle is named as such (it is not a peak problem), then non-finite peaks.
    rejected = dict(rejected or {})
    why = np.full(n, "", dtype=object)
    if reasons is not None:
        r = np.asarray(reasons, dtype=object)
        why[~given] = np.where(r[~given] == "", "no valid peaks", r[~given])
    else:
        why[~given] = "no valid peaks"
        unexplained = int(np.count_nonzero(~given)) - sum(rejected.values())
        if unexplained > 0:
            rejected["no valid peaks"] = rejected.get("no valid peaks", 0) + unexplained
    for mask, reason in ((given & ~joints_ok, "non-finite joint angles"), (given & joints_ok & ~peaks_ok,
                                                                           "no valid peaks")):
        k = int(np.count_nonzero(mask))
        if k:
            why[mask] = reason
            rejected[reason] = rejected.get(reason, 0) + k
    if reasons is not None:
        rejected = {}
        for r in why[why != ""]:
            rejected[r] = rejected.get(r, 0) + 1
    x_start = params_vector(base, lab) if x0 is None else np.asarray(x0, dtype=float)
    if zeta_max_deg is not None:
        from .kinematics import sun_vector_from_joints_v
        sel_lab = (zeta_lab or lab).vector()
        s_nom = sun_vector_from_joints_v(np.where(np.isfinite(joints), joints, 0.0), sel_lab)
        beyond = np.degrees(np.arccos(np.clip(-s_nom[:, 2], -1, 1))) > zeta_max_deg
        k = int(np.count_nonzero(beyond & use))
        if k:
            rejected[f"beyond {zeta_max_deg:g} deg"] = k
            why[beyond & use] = f"beyond {zeta_max_deg:g} deg"
        use &= ~beyond
    p_free = N_PARAMS - len(set(fixed))
    result = None
    evals = {"global": 0, "local": 0, "local_rounds": 0, "jacobians": 0, "residual_sets": 0}
    for round_ in range(MAX_OUTLIER_ROUNDS):
        n_use = int(use.sum())
        if n_use < 2 * p_free:
            counts = ", ".join(f"{v} {k}" for k, v in rejected.items()) or "none rejected"
            raise CalibrationError(f"{name}: {n_use} usable samples of {n} are too few to calibrate "
                                   f"{p_free} parameters (need at least {2 * p_free}; {counts})")
        prob = Problem(peaks[use], joints[use], base, None)
        result = fit(prob, x_start, fixed=fixed, global_evals=global_evals if round_ == 0 else 0,
                     local_evals=local_evals, max_rounds=max_rounds)
        for k in evals:
            evals[k] += result.evaluations[k]
        x_start = result.x
        # Outliers: mis-assigned or merged peaks give residuals far beyond the rest.  The
        # scale is robust (the median of a 2-D Gaussian error's length is 0.8326 of its rms),
        # so that the outliers do not hide themselves and rejection does not cascade.
        robust_rms = float(np.median(result.angles)) / 0.8326
        limit = max(OUTLIER_FACTOR * robust_rms, np.radians(OUTLIER_FLOOR_DEG))
        out = result.angles > limit
        if not np.any(out) or round_ == MAX_OUTLIER_ROUNDS - 1:
            break
        idx = np.flatnonzero(use)
        use[idx[out]] = False
        why[idx[out]] = "outlier"
        rejected["outlier"] = rejected.get("outlier", 0) + int(out.sum())
    result.evaluations = evals
    result.reasons = why
    full = np.full(n, np.nan)
    full[use] = result.angles
    result.angles = full
    return result, use, rejected


def _weighted(values, weights):
    w = np.asarray(weights, dtype=float)
    return float(np.sum(w * values) / np.sum(w))


def calibrate(joints_deg, images, base: SensorParams = SensorParams(), lab: LabParams = LabParams(),
              method: str = "nlsq", zeta_max_deg=None, fixed=(), weights=None,
              global_evals: int = 300, local_evals: int = 400, max_rounds: int = 4,
              max_iterations: int | None = None, name: str = "run", image_model: bool = True,
              fit_sun_radius: bool = True, budget: bool = True) -> Calibration:
    """Peaks by ``method`` for every image, then the 12 parameters; with ``image_model`` the
    optics that shape the image (``sail_rig.image_model``: w, d_x, d_y, the source radius when
    ``fit_sun_radius``, slit amplitudes, background) are fitted to the images at the calibrated
    directions.  The peaks are re-estimated with the calibrated sensor (psi and the optics set
    the pair spacing and the templates) and both fits repeated until no parameter moves by more
    than a tenth of its standard error.

    ``joints_deg`` (n, 3) logged joint angles, ``images`` (n, N) as read; ``base`` and
    ``lab`` are the prior (and ``base`` holds the optics not calibrated); ``fixed`` names
    parameters held at the prior; ``zeta_max_deg`` keeps samples whose planned boresight
    angle is within it.  The fit minimises the plain rms angle over the samples used
    (docs/conventions.md section 7); ``weights`` (Eq. 48) only weight the reported mean.  ``budget``
    adds the error budget and identifiability (``sail_rig.budget``).  Raises CalibrationError (with
    ``name``) when the data cannot be calibrated; a fit that stops short comes back with
    ``converged`` False and the reason in ``message``.
    """
    from .kinematics import sun_vector_from_joints
    from .optics import forward_peaks
    from .ppe import METHODS, estimate_batch

    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"unknown peak method {method!r} (choose from {', '.join(METHODS)})")
    joints_deg = np.asarray(joints_deg, dtype=float)
    images = np.asarray(images)
    n = joints_deg.shape[0]
    if joints_deg.ndim != 2 or joints_deg.shape[1] != 3:
        raise CalibrationError(f"{name}: joint angles have shape {joints_deg.shape}, expected (n, 3)")
    if images.shape != (n, base.n_pixels):
        raise CalibrationError(f"{name}: images have shape {images.shape}, expected ({n}, {base.n_pixels})")
    bad = [k for k, v in zip(PARAM_NAMES, params_vector(base, lab)) if not np.isfinite(v)]
    if bad:
        raise CalibrationError(f"{name}: the prior is not usable: {', '.join(bad)} not finite")
    if max_iterations is None:
        max_iterations = 6 if image_model else 4
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    joints_ok = np.all(np.isfinite(joints_deg), axis=1)
    sensor, lab_cur = base, lab
    x_prev, o_prev, result, total = None, None, None, {"global": 0, "local": 0, "local_rounds": 0, "jacobians": 0,
                                                       "residual_sets": 0, "peak_estimates": 0}
    settled, failed_round, kept_pk, optics_moved = False, "", None, False
    im_fit, im_fail, family, im_rounds, im_time, im_builds = None, "", None, 0, 0.0, 0
    for it in range(1, max_iterations + 1):
        try:
            pk = estimate_batch(images, sensor, method)
        except ValueError as exc:
            raise CalibrationError(f"{name}: {exc}") from None
        total["peak_estimates"] += n
        # Why each sample cannot be used: a non-finite joint angle first (whatever the image
        # gave, there is no kinematic direction to fit it to), then the peak estimator's reason.
        reasons = np.where(joints_ok, np.asarray(pk.reason, dtype=object), "non-finite joint angles")
        reasons = np.where(pk.valid & joints_ok, "", np.where(reasons == "", "invalid", reasons))
        peaks = np.where(pk.valid[:, None], pk.peaks, np.nan)
        try:
            fitted = calibrate_peaks(
                peaks, joints_deg, pk.valid & joints_ok, base=sensor, lab=lab_cur, zeta_max_deg=zeta_max_deg,
                fixed=fixed, global_evals=global_evals if it == 1 else 0, local_evals=local_evals,
                max_rounds=max_rounds, x0=None if x_prev is None else x_prev, name=name,
                zeta_lab=lab, reasons=reasons)
        except CalibrationError as exc:
            if result is None:
                raise
            # The peaks re-estimated with the calibrated parameters are worse than before:
            # keep the last fit, and say that it did not settle.
            failed_round = str(exc)
            break
        result, use, rejected = fitted
        kept_pk = pk
        for k in result.evaluations:
            total[k] += result.evaluations[k]
        sensor, lab_cur = split_vector(result.x, sensor)
        if im_fit is not None:  # keep the pair spacings the images show under the new psi (Eq. 26)
            from .image_model import separations

            sensor = sensor.replace(**separations(im_fit.spacing_px, sensor))
        if x_prev is not None and not optics_moved:
            se = np.where(result.free, result.stderr, np.inf)
            if np.all(np.abs(result.x - x_prev) <= 0.1 * np.maximum(se, 1e-300)):
                settled = True  # the peaks of this round came from optics that had settled too
                break
        x_prev = result.x
        optics_moved = False
        if image_model and result.converged:  # (an unconverged fit's directions would seed it badly)
            from .image_model import ImageModelError, fit_image_model

            s_kin = sun_vector_from_joints(np.radians(np.where(joints_ok[:, None], joints_deg, 0.0)), lab_cur)
            visible = joints_ok & (s_kin[:, 2] < 0)
            seed = np.where(visible[:, None], forward_peaks(sensor, np.where(visible[:, None], s_kin, [0, 0, -1.0])),
                            np.nan)
            try:
                im_new = fit_image_model(images, sensor, seed, fit_xi=fit_sun_radius, family=family)
            except ImageModelError as exc:
                im_fail = str(exc)
                image_model = False  # the 12 parameters stand; the optics stay the last fitted (or the prior's)
            else:
                im_fit = im_new
                family, im_rounds, im_time = im_fit.family, im_rounds + 1, im_time + im_fit.wall_time_s
                im_builds += im_fit.table_builds
                o_new = np.array([im_fit.w, *im_fit.spacing_px, im_fit.xi_max])
                se_o = np.array([im_fit.stderr[k] for k in ("w", "spacing_x_px", "spacing_y_px", "xi_max")])
                # (0.3 standard errors: the fitted pixels follow the seeds, which move a little per round)
                optics_moved = o_prev is None or bool(
                    np.any(np.abs(o_new - o_prev) > 0.3 * np.where(se_o > 0, se_o, np.inf)))
                o_prev = o_new
                sensor = im_fit.apply(sensor)
    pk = kept_pk
    im_record = None
    if im_fit is not None:
        im_record = {"fitted": True, **im_fit.to_dict(), "rounds": im_rounds, "wall_time_s": im_time,
                     "table_builds": im_builds}
        if im_fail:
            im_record["message"] += f"; a later round failed ({im_fail})"
    elif im_fail:
        im_record = {"fitted": False, "message": im_fail, "fit_sun_radius": fit_sun_radius}
    ang = result.angles[use]
    converged = bool(result.converged and settled)
    msg = result.message + ("" if settled else f"; peaks not settled after {it} rounds")
    if failed_round:
        msg += f"; round {it} with re-estimated peaks failed ({failed_round})"
    if not result.converged:
        msg += f"; Gauss-Newton step left {result.gn_step_sigma:.3g} standard errors"
    cal = Calibration(
        sensor=sensor, lab=lab_cur, stderr=dict(zip(PARAM_NAMES, map(float, result.stderr))),
        correlation=result.correlation, fixed=tuple(fixed), rms_error_deg=float(np.degrees(np.sqrt(np.mean(ang ** 2)))),
        max_error_deg=float(np.degrees(ang.max())), mean_error_deg=float(np.degrees(_weighted(ang, w[use]))),
        n_used=int(use.sum()), n_rejected=int(n - use.sum()), rejected=rejected, evaluations=total,
        converged=converged, message=msg, iterations=it, gn_step_sigma=result.gn_step_sigma,
        method=method, zeta_max_deg=zeta_max_deg,
        source=name, created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        wall_time_s=float("nan"), peaks=np.where(pk.valid[:, None], pk.peaks, np.nan), used=use,
        residual_angles=result.angles, rejected_reason=result.reasons, image_model=im_record)
    if budget and converged:
        from .budget import error_budget

        cal.budget = error_budget(cal, joints_deg, weights=w)
    cal.wall_time_s = time.perf_counter() - t0
    return cal
