"""The one place where calibration and evaluation get peak positions from images.

``estimate_peaks`` uses ``sail_rig.ppe.estimate_batch`` (the paper's four methods and the
model-template NLSQ) when that package is importable.  Besides it there is the
"template" method: a Gauss-Newton fit of the paper-model slit response (the fast
renderer's table) with four positions, four amplitudes and an offset, started
from peaks predicted from the logged joint angles.  It needs that prior, so it is
a calibration aid for survey data, not a sensor-alone estimator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .optics import SensorParams, slit_response
from .optics.illumination import pixel_indices

PPE_METHODS = ("peak", "centroid", "linear_phase", "nlsq", "nlsq_model")
TEMPLATE = "template"


@dataclass(frozen=True)
class Peaks:
    peaks: np.ndarray  # (B, 4) pixels, NaN where not valid
    valid: np.ndarray  # (B,) bool
    reason: np.ndarray  # (B,) str, "" when valid
    method: str


def ppe_available() -> bool:
    try:
        import sail_rig.ppe as ppe  # noqa: F401
    except ImportError:
        return False
    return hasattr(ppe, "estimate_batch")


def available_methods() -> tuple[str, ...]:
    return (PPE_METHODS if ppe_available() else ()) + (TEMPLATE,)


def prepare_images(images) -> np.ndarray:
    """Integer images are raw counts (docs/conventions.md section 5) (subtract the minimum, divide by the maximum)."""
    a = np.asarray(images)
    if np.issubdtype(a.dtype, np.integer):
        x = a.astype(float)
        x -= x.min(axis=-1, keepdims=True)
        top = x.max(axis=-1, keepdims=True)
        return np.divide(x, top, out=np.zeros_like(x), where=top > 0)
    return a.astype(float)


def estimate_peaks(images, params: SensorParams, method: str = "nlsq", prior_peaks=None) -> Peaks:
    """Peaks (B, 4) of images (B, N) by ``method``; ``prior_peaks`` seeds the template fit."""
    images = np.asarray(images)
    if images.ndim != 2 or images.shape[1] != params.n_pixels:
        raise ValueError(f"images must have shape (B, {params.n_pixels}), got {images.shape}")
    if method == TEMPLATE:
        if prior_peaks is None:
            raise ValueError("the template method needs prior peak positions (from the joint angles)")
        return template_fit(prepare_images(images), params, prior_peaks)
    if method not in PPE_METHODS:
        raise ValueError(f"unknown peak method {method!r} (choose from {', '.join(PPE_METHODS + (TEMPLATE,))})")
    if not ppe_available():
        raise ValueError(f"peak method {method!r} needs sail_rig.ppe, which is not installed in this "
                         f"build; use --method {TEMPLATE}")
    from sail_rig.ppe import estimate_batch

    r = estimate_batch(images, params, method)
    valid = np.asarray(r.valid, dtype=bool)
    peaks = np.where(valid[:, None], np.asarray(r.peaks, dtype=float), np.nan)
    reason = np.asarray(getattr(r, "reason", np.where(valid, "", "invalid")), dtype=object)
    return Peaks(peaks=peaks, valid=valid, reason=reason, method=method)


def template_fit(x: np.ndarray, params: SensorParams, prior_peaks, iterations: int = 12,
                 tol_px: float = 1e-5) -> Peaks:
    """Damped Gauss-Newton fit of sum_k a_k G(n - m_k) + c to prepared images x (B, N).

    As in the paper's NLSQ (Eqs. 37-47), the second peak of each pair sits at the
    first plus the pair spacing of Eq. 26 (from ``params.psi``): the unknowns are
    m_x1, m_y1, four amplitudes and an offset.
    """
    x = np.asarray(x, dtype=float)
    b = x.shape[0]
    prior = np.array(prior_peaks, dtype=float).reshape(b, 4)
    sx, sy = params.pair_spacing_px
    spacing = np.array([-0.5 * sx, 0.5 * sx, -0.5 * sy, 0.5 * sy])
    sel = np.array([[1, 0], [1, 0], [0, 1], [0, 1]], dtype=float)  # dm_k / d(centre_x, centre_y)
    ok = np.all(np.isfinite(prior), axis=1) & np.all(np.isfinite(x), axis=1)
    x = np.where(ok[:, None], x, 0.0)  # rows flagged below; a NaN must not reach the table lookup
    centre = np.where(ok[:, None], np.stack([prior[:, :2].mean(axis=1), prior[:, 2:].mean(axis=1)], axis=1), 0.0)
    resp = slit_response(params)
    n = pixel_indices(params).astype(float)
    a = np.ones((b, 4))
    c = np.zeros(b)
    lam = np.full(b, 1e-3)

    def model(centre, a, c):
        m = centre @ sel.T + spacing
        d = n[None, None, :] - m[:, :, None]
        g = resp(d)
        return np.einsum("bkn,bk->bn", g, a) + c[:, None], g, d

    f, g, d = model(centre, a, c)
    cost = np.sum((x - f) ** 2, axis=1)
    npar = 7
    eye = np.eye(npar)
    ridge = np.zeros(npar)
    ridge[2:6] = 1e-3  # keeps coincident peaks (one amplitude for two) solvable
    for _ in range(iterations):
        dg = -(a[:, :, None] * resp.derivative(d))  # d f / d m_k, (B, 4, N)
        jac = np.concatenate([np.einsum("bkn,kj->bjn", dg, sel), g, np.ones((b, 1, n.size))], axis=1)
        jtj = np.einsum("bin,bjn->bij", jac, jac)
        jtr = np.einsum("bin,bn->bi", jac, x - f)
        diag = np.einsum("bii->bi", jtj)
        mat = jtj + (lam[:, None] * diag + ridge + 1e-12)[:, :, None] * eye
        step = np.linalg.solve(mat, jtr[..., None])[..., 0]
        step[:, :2] = np.clip(step[:, :2], -2.0, 2.0)
        c_new = centre + step[:, :2]
        a_new, o_new = a + step[:, 2:6], c + step[:, 6]
        f_new, g_new, d_new = model(c_new, a_new, o_new)
        cost_new = np.sum((x - f_new) ** 2, axis=1)
        better = cost_new < cost
        centre = np.where(better[:, None], c_new, centre)
        a = np.where(better[:, None], a_new, a)
        c = np.where(better, o_new, c)
        f = np.where(better[:, None], f_new, f)
        g = np.where(better[:, None, None], g_new, g)
        d = np.where(better[:, None, None], d_new, d)
        cost = np.where(better, cost_new, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if np.all(np.abs(np.where(better[:, None], step[:, :2], 0.0)) < tol_px):
            break
    m = centre @ sel.T + spacing
    lo, hi = params.pixel_range
    rms = np.sqrt(cost / n.size)
    reason = np.full(b, "", dtype=object)
    reason[~ok] = "non-finite image or prior"
    off = np.any((m < lo - 0.5) | (m > hi - 0.5), axis=1) & (reason == "")
    reason[off] = "peak off array"
    weak = np.any(a < 0.2, axis=1) & (reason == "")
    reason[weak] = "peak not found near its predicted position"
    bad_fit = (rms > 0.1) & (reason == "")
    reason[bad_fit] = "model does not fit the image"
    valid = reason == ""
    return Peaks(peaks=np.where(valid[:, None], m, np.nan), valid=valid, reason=reason, method=TEMPLATE)
