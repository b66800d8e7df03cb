"""Error budget and identifiability of a calibration (issue 13).

Error budget.  The calibration of Eq. 51 holds some optics fixed (the glass index
and the pixel pitch always; with the image model off also the slit half-width,
the slit separations and the source radius).  A unit whose fixed optic is off by
its stated tolerance shows other peaks for the same sun directions; the
calibration then absorbs what it can into the 12 parameters and leaves a model
error.  For each fixed optic this module computes, at the calibration's own
optimum and survey:

1. the peaks such a unit would show (``dm``): the geometry of Eqs. 1-3 for n_glass
   and the pixel pitch; for the optics that shape the image or set the pair spacing
   the estimators assume (w, xi_max, d_x, d_y) the change of the calibration's own
   peak estimates on noiseless images rendered with the optic moved (the template
   or the tied spacing no longer fits);
2. the re-calibration, linearised: ``dx = -(J^T J)^-1 J^T dr`` with J the
   Jacobian of the residuals in the 12 parameters and ``dr`` the residual change
   the moved peaks cause at the optimum;
3. the model error over the surveyed field: the angle between the sun vector the
   re-calibrated model gives for the moved peaks and the true one, per sample;
   reported as the solid-angle-weighted rms and the max (deg), with the
   parameters that absorbed it (their shift in standard errors) and how much of it
   still shows in the residuals.

Two entries are not single optics and nothing fits them, so they are always in the budget: the
slits' widths about their mean (each +-1 %; the image model fits the mean as w), in the worst of
the three zero-mean sign patterns, and the lamp's irradiance gradient (0.3 %/mm, which lights the
four slits differently as the table turns the sensor), along lab x or y, whichever is worse.  Both
act through the estimators, like the image-shape optics: noise-free images with the widths or the
gradient, against the calibration's own.  They are not in the identifiability (not parameters).

Identifiability.  The Jacobian of the residuals in the 12 parameters and the fixed
optics together, whitened (residuals by their noise, each parameter by its prior
scale: the global stage's half-width for the 12, the tolerance for an optic): its
singular values are the information along each combination (right singular
vector), 1/s the combination's standard error in prior scales.  A combination with
1/s near or above 1 is one the survey cannot separate; the report names its
largest members.
"""

from __future__ import annotations

import math

import numpy as np

from .calibration import HALF_WIDTH, PARAM_NAMES, SCALE, Calibration, Problem
from .optics import SensorParams, angle_between, forward_peaks, render_peaks, solve_sun_vector

DEG = 180.0 / math.pi
NOMINAL = SensorParams()
# Stated manufacturing tolerances (SI, +-): the simulator draws its units within them
# (sim_backends.unit.Tolerances) and the budget moves each optic by them.
OPTICS_TOLERANCES = {
    "n_glass": 2e-4,
    "pixel_pitch": NOMINAL.pixel_pitch * 2e-4,
    "w": NOMINAL.w * 0.02,
    "d_x": 1e-6,
    "d_y": 1e-6,
    "xi_max": math.radians(0.03),  # a lamp's apparent radius, set by an iris (about 10 %)
    # not single optics: never fitted, in the budget always
    "slit_widths": 0.01,  # each slit's half-width about the unit's w (relative)
    "lamp_gradient": 0.003,  # the lamp's irradiance gradient across the beam, fraction per mm
}
GEOMETRIC = ("n_glass", "pixel_pitch")  # move the pair means (Eqs. 1-3)
SHAPE = ("w", "xi_max", "d_x", "d_y")  # act through the estimators (template shape, tied pair spacing)
# Act through the estimators too, but are patterns rather than one number: the slits' widths about
# their mean (which the image model fits as w), in the worst of the zero-mean sign patterns; and the
# lamp's gradient, which lights the four slits differently as the table turns, along lab x or y.
UNFITTED = ("slit_widths", "lamp_gradient")
SLIT_WIDTH_PATTERNS = ((1, 1, -1, -1), (1, -1, 1, -1), (1, -1, -1, 1))  # x pair vs y pair; within each pair
GRADIENT_DIRECTIONS = ((1.0, 0.0), (0.0, 1.0))
UNSEPARABLE_SIGMA = 0.5  # a combination known no better than this many prior scales is "not separable"
ABSORB_SIGMA = 1.0  # a parameter moved by more standard errors than this "absorbs" the optic


def fixed_optics(cal: Calibration) -> tuple[str, ...]:
    """The optics the calibration held fixed (the image model, when it ran, fitted the rest), and
    the per-slit widths and the lamp's gradient, which nothing fits."""
    if image_model_fitted(cal):
        return ("n_glass", "pixel_pitch") + (() if cal.image_model.get("fit_sun_radius") else ("xi_max",)) + UNFITTED
    return ("n_glass", "pixel_pitch", "w", "d_x", "d_y", "xi_max") + UNFITTED


def image_model_fitted(cal: Calibration) -> bool:
    im = cal.image_model
    return bool(im and im.get("fitted", True))


def _moved_peaks_geometric(sensor: SensorParams, s_true, name: str, delta: float):
    return forward_peaks(sensor.replace(**{name: getattr(sensor, name) + delta}), s_true)


def _moved_by_images(sensor: SensorParams, s_true, peaks, images, method: str, cache: dict):
    """The calibration's peaks moved by the change of their estimates on ``images`` (noise-free,
    of a unit with something moved) against the sensor's own noise-free images."""
    from .ppe import estimate_batch

    if "est0" not in cache:
        cache["est0"] = estimate_batch(render_peaks(sensor, forward_peaks(sensor, s_true)), sensor, method)
    est0 = cache["est0"]
    est1 = estimate_batch(images, sensor, method)
    ok = est0.valid & est1.valid
    dm = np.where(ok[:, None], est1.peaks - est0.peaks, 0.0)
    return peaks + dm, ok


def _moved_peaks_shape(sensor: SensorParams, s_true, peaks, name: str, delta: float, method: str, cache: dict):
    """The calibration's peaks moved by the change of their estimates when the images are
    rendered with the optic moved (at the peaks a unit with it would show)."""
    moved = sensor.replace(**{name: getattr(sensor, name) + delta})
    return _moved_by_images(sensor, s_true, peaks, render_peaks(moved, forward_peaks(moved, s_true)), method, cache)


def _unfitted_variants(cal: Calibration, sensor: SensorParams, s_true, joints_deg, name: str, delta: float):
    """(label, noise-free images) of a unit like ``sensor`` but for ``name`` moved by ``delta``:
    each slit-width sign pattern (brightness as the widths make it; with the image model, the
    slits' brightness is what it fitted, so only the shapes differ), or the gradient along lab x
    and y at each sample's joints."""
    from .optics import render_peaks_slits, slit_width_gains

    m = forward_peaks(sensor, s_true)
    out = []
    if name == "slit_widths":
        for pat in SLIT_WIDTH_PATTERNS:
            f = 1.0 + delta * np.asarray(pat, dtype=float)
            amp = np.asarray(sensor.slit_amplitudes, dtype=float)
            if image_model_fitted(cal):
                amp = amp / slit_width_gains(sensor, f)
            out.append(("widths " + " ".join(f"{v:+d}" for v in pat), render_peaks_slits(sensor, m, f, amp)))
    elif name == "lamp_gradient":
        from .kinematics import lamp_slit_gains

        for gx, gy in GRADIENT_DIRECTIONS:
            g = lamp_slit_gains(sensor, cal.lab, joints_deg, delta * gx, delta * gy)
            out.append(("along lab " + ("x" if gx else "y"),
                        render_peaks(sensor, m, amplitudes=np.asarray(sensor.slit_amplitudes) * g)))
    else:  # pragma: no cover - the callers name only UNFITTED
        raise ValueError(f"{name!r} is not an unfitted optic ({', '.join(UNFITTED)})")
    return out


def error_budget(cal: Calibration, joints_deg, weights=None, optics=None, tolerances=None) -> dict:
    """{"error_budget": {optic: {...}}, "identifiability": {...}} for a calibration with its peaks."""
    if cal.peaks is None or cal.used is None:
        raise ValueError("the error budget needs the calibration's peaks and samples (a fresh calibrate())")
    tol = dict(OPTICS_TOLERANCES, **(tolerances or {}))
    optics = tuple(optics) if optics is not None else fixed_optics(cal)
    use = np.asarray(cal.used, dtype=bool)
    peaks = np.asarray(cal.peaks, dtype=float)[use]
    joints_deg_used = np.asarray(joints_deg, dtype=float)[use]
    joints = np.radians(joints_deg_used)
    w = np.ones(use.sum()) if weights is None else np.asarray(weights, dtype=float)[use]
    sensor = cal.sensor
    x = cal.vector
    free = np.array([k not in cal.fixed for k in PARAM_NAMES])
    prob = Problem(peaks, joints, sensor)
    r0, jac = prob.jacobian(x, free)  # per SCALE unit
    jtj_inv = np.linalg.pinv(jac.T @ jac)
    s_true, ok_true = solve_sun_vector(sensor, peaks)  # the calibrated model's directions: the truth here
    se = np.array([cal.stderr.get(k, 0.0) for k in PARAM_NAMES])
    budget = {}
    d_res = {}
    s_safe = np.where(ok_true[:, None], s_true, [0.0, 0.0, -1.0])
    cache: dict = {}
    method = cal.method or "nlsq"

    def recalibrated(moved, ok):
        """The linearised re-calibration's model error for peaks ``moved`` (valid where ``ok``)."""
        moved = np.where(ok[:, None], moved, peaks)
        pm = Problem(moved, joints, sensor)
        dr = pm.residuals(x)[0] - r0
        dz = -jtj_inv @ (jac.T @ dr)
        dx = np.zeros(len(PARAM_NAMES))
        dx[free] = dz * SCALE[free]
        s_cal, ok_cal = solve_sun_vector(sensor.with_construction((x + dx)[:5]), moved)
        good = ok & ok_cal
        err = np.where(good, angle_between(np.where(good[:, None], s_cal, s_true),
                                           np.where(good[:, None], s_true, s_cal)), np.nan) * DEG
        ww = w[good]
        rms = float(np.sqrt(np.sum(ww * err[good] ** 2) / np.sum(ww))) if good.any() else float("nan")
        mx = float(np.nanmax(err)) if good.any() else float("nan")
        shift_se = np.where(se > 0, dx / np.where(se > 0, se, 1.0), 0.0)
        order = np.argsort(-np.abs(shift_se))
        absorbed = [{"param": PARAM_NAMES[i], "shift": float(dx[i]), "shift_stderr": float(shift_se[i])}
                    for i in order[:4] if abs(shift_se[i]) >= ABSORB_SIGMA]
        r_new = pm.residuals(x + dx)[0]
        res_rms = float(np.degrees(np.sqrt(np.sum(r_new ** 2))))
        res_rms0 = float(np.degrees(np.sqrt(np.sum(r0 ** 2))))
        return dr, {"model_error_rms_deg": rms, "model_error_max_deg": mx, "absorbed_by": absorbed,
                    "residual_rms_change_deg": res_rms - res_rms0, "n": int(good.sum())}

    for name in optics:
        delta = tol[name]
        if name in UNFITTED:
            worst = None
            for label, images in _unfitted_variants(cal, sensor, s_safe, joints_deg_used, name, delta):
                moved, ok = _moved_by_images(sensor, s_safe, peaks, images, method, cache)
                _, e = recalibrated(moved, ok & ok_true)
                e["pattern"] = label
                if worst is None or e["model_error_rms_deg"] > worst["model_error_rms_deg"]:
                    worst = e
            budget[name] = {"tolerance": delta, **worst, "route": "image shape (not fitted)"}
            continue
        if name in GEOMETRIC:
            moved, ok = _moved_peaks_geometric(sensor, s_safe, name, delta), ok_true
        else:
            moved, ok = _moved_peaks_shape(sensor, s_safe, peaks, name, delta, method, cache)
            ok = ok & ok_true
        d_res[name], e = recalibrated(moved, ok)
        budget[name] = {"tolerance": delta, **e, "route": "geometry" if name in GEOMETRIC else "image shape"}
    ident = identifiability(cal, jac, r0, d_res, free, tol)
    return {"error_budget": budget, "identifiability": ident}


def identifiability(cal: Calibration, jac, r0, d_res: dict, free, tol: dict) -> dict:
    """Singular values of the whitened Jacobian of the free parameters and the fixed optics.

    Whitening: residuals by their noise; each of the 12 by its prior scale (the global stage's
    half-width), each optic by its tolerance.  Also, per optic, its standard error (in
    tolerances) and strongest correlations were it fitted beside the 12 alone.
    """
    names12 = [k for k, f in zip(PARAM_NAMES, free) if f]
    optics = list(d_res)
    names = names12 + optics
    dof = max(r0.size - len(names), 1)
    noise = math.sqrt(float(np.sum(r0 ** 2)) / dof) if np.any(r0) else 1e-12
    prior = np.concatenate([HALF_WIDTH[free] / SCALE[free], np.ones(len(optics))])
    cols = np.concatenate([jac] + [d_res[k][:, None] for k in optics], axis=1) if optics else jac
    jw = cols * prior[None, :] / max(noise, 1e-300)
    _, s, vt = np.linalg.svd(jw, full_matrices=False)
    sigma = 1.0 / np.maximum(s, 1e-300)
    combos = []
    for k in np.argsort(s)[:3]:
        v = vt[k] * np.sign(vt[k][np.argmax(np.abs(vt[k]))])
        members = [(names[i], float(v[i])) for i in np.argsort(-np.abs(v)) if abs(v[i]) >= 0.05][:5]
        combos.append({"sigma_prior_scales": float(sigma[k]), "separable": bool(sigma[k] < UNSEPARABLE_SIGMA),
                       "members": [{"param": a, "weight": b} for a, b in members]})
    per_optic = {}
    p12 = len(names12)
    for j, k in enumerate(optics):
        sub = jw[:, list(range(p12)) + [p12 + j]]
        cov = np.linalg.pinv(sub.T @ sub)
        d = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        c = cov[-1, :-1] / (d[-1] * d[:-1])
        top = np.argsort(-np.abs(c))[:2]
        se_tol = float(d[-1])
        per_optic[k] = {"stderr_tolerances": se_tol, "separable": bool(se_tol < UNSEPARABLE_SIGMA),
                        "correlations": [{"param": names12[i], "r": float(c[i])} for i in top]}
    return {"parameters": names,
            "prior_scales": {k: float(v) for k, v in zip(names, np.concatenate([HALF_WIDTH[free], [tol[k] for k in optics]]))},
            "singular_values": [float(v) for v in np.sort(s)[::-1]], "weakest": combos, "optics": per_optic,
            "note": ("Whitened: residuals by their noise, parameters by their prior scale (the global stage's "
                     "half-width for the 12, the tolerance for a fixed optic); 1/s is a combination's standard "
                     f"error in prior scales, and one above {UNSEPARABLE_SIGMA} is not separated by this survey. "
                     "Per optic: its standard error (in tolerances) were it fitted beside the 12, and the "
                     "parameters it is most correlated with.")}


def _fmt_shift(a: dict) -> str:
    from .calibration import display_unit

    k, v, z = a["param"], a["shift"], a["shift_stderr"]
    unit, f = display_unit(k)
    return f"{k} {v * f:+.3g} {unit} ({z:+.1f} se)"


def budget_lines(eb: dict) -> list[str]:
    """The error budget, one line per optic."""
    if not eb:
        return []
    out = ["  error budget: model error over the surveyed field after re-calibration, each fixed optic "
           "moved by its tolerance"]
    units = {"n_glass": ("", 1.0), "pixel_pitch": ("um", 1e6), "w": ("um", 1e6), "d_x": ("um", 1e6),
             "d_y": ("um", 1e6), "xi_max": ("deg", DEG), "slit_widths": ("% per slit", 100.0),
             "lamp_gradient": ("%/mm", 100.0)}
    for k, e in eb.items():
        u, f = units.get(k, ("", 1.0))
        ab = ", ".join(_fmt_shift(a) for a in e["absorbed_by"]) or "nothing (not absorbed)"
        how = f" (worst: {e['pattern']}; not fitted)" if e.get("pattern") else ""
        out.append(f"    {k:11s} +-{e['tolerance'] * f:.3g}{(' ' + u) if u else ''}{how}: rms "
                   f"{e['model_error_rms_deg']:.4f} deg, max {e['model_error_max_deg']:.4f} deg; absorbed by {ab}; "
                   f"residual rms {e['residual_rms_change_deg']:+.5f} deg")
    return out


def identifiability_lines(ident: dict, eb: dict | None = None) -> list[str]:
    """The smallest singular values, the weakest combinations, and each fixed optic's verdict."""
    if not ident:
        return []
    eb = eb or {}
    sv = ident.get("singular_values", [])
    out = ["  identifiability (whitened Jacobian, 1/s = standard error in prior scales): smallest singular "
           "values " + ", ".join(f"{v:.3g}" for v in sv[-3:][::-1])]
    for c in ident.get("weakest", []):
        mem = " ".join(f"{m['weight']:+.2f} {m['param']}" for m in c["members"])
        tag = "separable" if c["separable"] else "NOT separable by this survey"
        out.append(f"    {mem}: 1/s = {c['sigma_prior_scales']:.3g} ({tag})")
    for k, o in (ident.get("optics") or {}).items():
        cor = ", ".join(f"{c['param']} {c['r']:+.3f}" for c in o["correlations"])
        e = eb.get(k, {})
        harmless = bool(e) and e.get("model_error_rms_deg", 1.0) < 1e-5
        verdict = ("separable" if o["separable"] else
                   "not separable, and harmless: the 12 absorb it exactly" if harmless else
                   "NOT separable: its model error stays hidden in the residuals")
        out.append(f"    {k} fitted beside the 12: standard error {o['stderr_tolerances']:.3g} tolerances "
                   f"(correlated with {cor}): {verdict}")
    return out


def summary_lines(b: dict) -> list[str]:
    """The budget and identifiability for ``Calibration.summary``."""
    eb = b.get("error_budget") or {}
    return budget_lines(eb) + identifiability_lines(b.get("identifiability") or {}, eb)
