"""Nonlinear least squares (Eqs. 37-47, Table 2): batched Gauss-Newton.

Model (Eq. 37): ``a_x1 g(n - m_x1) + a_x2 g(n - m_x1 - S_x) + a_y1 g(n - m_y1)
+ a_y2 g(n - m_y1 - S_y)`` with the signed pair spacings ``S`` in pixels
(the Eq. 38 erratum, docs/conventions.md section 5) and parameters ``[a1, a2, b1, b2, m_x1, m_y1]``
(Eq. 41). The template g is either the paper's Gaussian (Eq. 39, sigma in
pixels) or, beyond the paper, the tabulated pixel response of the
illumination model itself (``optics.slit_response``).

Table 2: in a three-peak image the two overlapping logical peaks share one
amplitude, so H^T H stays full rank (in the ratio of the calibrated slit
amplitudes when an image-model calibration gave them; 1:1 in the paper). Every class is solved as one (B, 6, 6)
system: the amplitudes are ``a = T alpha`` with a per-class tie matrix T, and
a class with a tie pins its unused sixth parameter with a unit diagonal.

Exit rules (Eq. 47 text): a fixed iteration count (deterministic timing) or a
tolerance on the position update (rows stop updating once converged).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..optics import SensorParams, slit_response

ITERATIONS = 4  # default fixed iteration count (from centroid starts: within 1e-3 px of convergence)
TOL_PX = 1e-5  # tolerance exit: largest position update, pixels
MAX_ITER = 30
STEP_MAX_PX = 1.0  # largest position step per iteration
DIVERGE_PX = 3.0  # a fit that wanders this far from its start has diverged
FIT_HALF_WIDTH = 5.0  # pixels about each starting peak that the fit uses

# T[class] (4 slit amplitudes x 4 free amplitudes); class 1-4 tie per Table 2.
_T = np.zeros((5, 4, 4))
_T[0] = np.eye(4)
for _c, _pairs in {1: [0, 1, 0, 2], 2: [0, 1, 1, 2], 3: [0, 1, 2, 0], 4: [0, 1, 2, 1]}.items():
    for _s, _f in enumerate(_pairs):
        _T[_c, _s, _f] = 1.0
_DUMMY = np.zeros((5, 6))
_DUMMY[1:, 3] = 1.0  # the fourth free amplitude is unused when two slits share one
_T.flags.writeable = False
_DUMMY.flags.writeable = False


class GaussianTemplate:
    """Eq. 39: g(d) = exp(-d^2 / (2 sigma^2)), sigma in pixels."""

    def __init__(self, sigma: float):
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"Gaussian sigma must be a positive number of pixels, got {sigma!r}")
        self.sigma = float(sigma)

    def __call__(self, d):
        u = d * (1.0 / self.sigma)
        g = np.exp(-0.5 * u * u)
        return g, g * u * (-1.0 / self.sigma)


class ModelTemplate:
    """The illumination model's own tabulated single-slit pixel response G(d)."""

    def __init__(self, params: SensorParams):
        self.response = slit_response(params)

    def __call__(self, d):
        return self.response(d), self.response.derivative(d)


def _fit_params(params: SensorParams) -> tuple:
    return (params.h, params.n_glass, params.w, params.lambda0, params.pixel_pitch,
            params.xi_max, params.p_max, params.supersample, params.psi, params.d_x, params.d_y)


def _params_from(key) -> SensorParams:
    names = ("h", "n_glass", "w", "lambda0", "pixel_pitch", "xi_max", "p_max", "supersample", "psi", "d_x", "d_y")
    return SensorParams(**dict(zip(names, key)))


@lru_cache(maxsize=32)
def _sigma_fit(key, half_width: float) -> float:
    """Least-squares Gaussian (a, sigma) to the model's pixel response over |d| <= half_width."""
    resp = slit_response(_params_from(key))
    d = np.linspace(-half_width, half_width, 4001)
    gv = resp(d)
    a, s = float(gv.max()), float(resp.sigma_px())
    for _ in range(50):
        e = np.exp(-0.5 * (d / s) ** 2)
        r = gv - a * e
        j = np.stack([e, a * e * d**2 / s**3], axis=1)
        step = np.linalg.lstsq(j, r, rcond=None)[0]
        a, s = a + step[0], s + step[1]
        if abs(step[1]) < 1e-12:
            break
    return float(s)


@lru_cache(maxsize=32)
def _sigma_unbiased(key, n_phase: int = 24) -> float:
    """Sigma that minimises the rms position error of the Gaussian NLSQ on the model's own
    noiseless four-peak images over a range of sub-pixel phases (the pixel-phase S-curve)."""
    from scipy.optimize import minimize_scalar

    p = _params_from(key)
    resp = slit_response(p)
    sx, sy = p.pair_spacing_px
    lo, hi = p.pixel_range
    pixels = np.arange(lo, hi, dtype=float)
    ph = (np.arange(n_phase) + 0.5) / n_phase
    # well separated peaks: x pair left of centre, y pair right, sub-pixel phases swept
    m1 = np.stack([-40.0 + ph, 30.0 + ph[::-1] + (max(0.0, -sy))], axis=1)
    ms = _slit_positions(m1, sx, sy)
    x = (resp(pixels[None, None, :] - ms[:, :, None])).sum(axis=1)
    cls = np.zeros(n_phase, dtype=int)

    def cost(sigma):
        fit = gauss_newton(x, pixels, np.round(m1), cls, (sx, sy), GaussianTemplate(sigma), iterations=8)
        return float(np.mean((fit.m1 - m1) ** 2))

    s0 = _sigma_fit(key, 3.0)
    res = minimize_scalar(cost, bounds=(0.7 * s0, 1.4 * s0), method="bounded", options={"xatol": 1e-3})
    return float(res.x)


def gaussian_sigma(params: SensorParams, how: str = "unbiased", half_width: float = 3.0) -> float:
    """Sigma (pixels) of the Gaussian template, found from the model's own noiseless pattern.

    ``"unbiased"`` (default): the sigma whose NLSQ fits to the model's noiseless
    images have the least position error over sub-pixel phases. ``"fit"``: the
    least-squares Gaussian to the pixel response over ``|d| <= half_width``.
    """
    key = _fit_params(params)
    if how == "unbiased":
        return _sigma_unbiased(key)
    if how == "fit":
        return _sigma_fit(key, float(half_width))
    raise ValueError(f"how must be 'unbiased' or 'fit', got {how!r}")


@dataclass(frozen=True)
class FitResult:
    m1: np.ndarray  # (B, 2) m_x1, m_y1
    amplitudes: np.ndarray  # (B, 4) per slit
    iterations: np.ndarray  # (B,)
    residual: np.ndarray  # (B,) rms of image minus model over the fitted pixels
    diverged: np.ndarray  # (B,)


def _slit_positions(m1, sx, sy):
    return np.stack([m1[:, 0], m1[:, 0] + sx, m1[:, 1], m1[:, 1] + sy], axis=1)


def fit_pixels(x: np.ndarray, pixels: np.ndarray, m_start: np.ndarray, half_width: float | None):
    """The pixels the fit uses: those within ``half_width`` of a starting peak (all when None).

    Returns (coordinates (B, P), data (B, P), mask (B, P)) with rows padded to a common P.
    """
    b, n = x.shape
    if half_width is None:
        return np.broadcast_to(pixels, (b, n)), x, np.ones((b, n), dtype=bool)
    near = np.any(np.abs(pixels[None, None, :] - m_start[:, :, None]) <= half_width, axis=1)
    p = max(int(near.sum(axis=1).max()), 1)
    idx = np.argsort(~near, axis=1, kind="stable")[:, :p]
    mask = np.take_along_axis(near, idx, axis=1)
    return pixels[idx], np.take_along_axis(x, idx, axis=1) * mask, mask


def tie_matrices(image_class: np.ndarray, slit_amplitudes=None) -> np.ndarray:
    """T (B, 4, 4): slit amplitudes = T @ free amplitudes per Table 2 class.  A shared free
    amplitude is that of the first slot using it; the other slot scales it by the ratio
    of their ``slit_amplitudes`` (1 in the paper)."""
    cls = np.clip(np.asarray(image_class, dtype=int), 0, 4)
    t = _T[cls].copy()
    if slit_amplitudes is None or tuple(slit_amplitudes) == (1.0, 1.0, 1.0, 1.0):
        return t
    amp = np.asarray(slit_amplitudes, dtype=float)
    for c in range(1, 5):
        hit = cls == c
        if not hit.any():
            continue
        tc = _T[c].copy()
        for f in range(4):
            slots = np.flatnonzero(tc[:, f])
            if slots.size > 1:
                tc[slots, f] = amp[slots] / amp[slots[0]]
        t[hit] = tc
    return t


def gauss_newton(x: np.ndarray, pixels: np.ndarray, m1: np.ndarray, image_class: np.ndarray,
                 spacing: tuple[float, float], template, slit_amplitudes=None, iterations: int | None = ITERATIONS,
                 tol: float | None = None, max_iter: int = MAX_ITER,
                 step_max: float = STEP_MAX_PX, half_width: float | None = FIT_HALF_WIDTH) -> FitResult:
    """Fit Eq. 37 to images x (B, N) at pixel coordinates ``pixels`` (N,).

    ``m1`` (B, 2) starts m_x1, m_y1; ``image_class`` (B,) picks the Table 2 ties
    (overlapping slits in the ratio of ``slit_amplitudes``, default 1:1).
    Give ``iterations`` for a fixed count, or ``tol`` (pixels) with ``max_iter``.
    The fit uses the pixels within ``half_width`` of a starting peak (None: all);
    the reported residual is the rms misfit over those pixels.
    """
    x = np.asarray(x, dtype=float)
    b = x.shape[0]
    sx, sy = spacing
    cls = np.clip(np.asarray(image_class, dtype=int), 0, 4)
    t = tie_matrices(cls, slit_amplitudes)  # (B, 4, 4)
    tt = np.swapaxes(t, 1, 2)
    dummy = _DUMMY[cls]  # (B, 6)
    m1 = np.array(m1, dtype=float, copy=True)
    start = m1.copy()
    if tol is None:
        n_iter = int(iterations if iterations is not None else ITERATIONS)
        if n_iter < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations!r}")
    else:
        if not tol > 0:
            raise ValueError(f"tol must be > 0, got {tol!r}")
        n_iter = int(max_iter)
    diag = np.arange(6)
    pix, data, mask = fit_pixels(x, pixels, _slit_positions(m1, sx, sy), half_width)
    maskf = mask[:, None, :].astype(float)

    def evaluate(m1):
        ms = _slit_positions(m1, sx, sy)
        g, dg = template(pix[:, None, :] - ms[:, :, None])  # (B, 4, P)
        return g * maskf, dg * maskf

    # Amplitudes first: a linear least-squares solve at the starting positions.
    g, dg = evaluate(m1)
    ga = tt @ g  # (B, 4, P)
    aa = ga @ np.swapaxes(ga, 1, 2)
    aa[:, diag[:4], diag[:4]] += dummy[:, :4] + 1e-12
    alpha = np.linalg.solve(aa, (ga @ data[:, :, None]))[..., 0]

    iters = np.zeros(b, dtype=int)
    active = np.ones(b, dtype=bool)
    for _ in range(n_iter):
        if tol is not None and not active.any():
            break
        a = (t @ alpha[:, :, None])[..., 0]  # (B, 4)
        ga = tt @ g
        r = data - (a[:, None, :] @ g)[:, 0]
        jx = -(a[:, 0, None] * dg[:, 0] + a[:, 1, None] * dg[:, 1])
        jy = -(a[:, 2, None] * dg[:, 2] + a[:, 3, None] * dg[:, 3])
        j = np.concatenate([ga, jx[:, None], jy[:, None]], axis=1)  # (B, 6, P)
        h = j @ np.swapaxes(j, 1, 2)
        h[:, diag, diag] += dummy + 1e-12
        step = np.linalg.solve(h, j @ r[:, :, None])[..., 0]
        step = np.where(np.isfinite(step), step, 0.0)
        dm = np.clip(step[:, 4:], -step_max, step_max)
        if tol is not None:
            dm = dm * active[:, None]
            step = step * active[:, None]
        alpha = alpha + step[:, :4]
        m1 = m1 + dm
        iters += active
        if tol is not None:
            active &= np.max(np.abs(dm), axis=1) >= tol
        g, dg = evaluate(m1)
    a = (t @ alpha[:, :, None])[..., 0]
    model = (a[:, None, :] @ g)[:, 0]
    resid = np.sqrt(np.sum((data - model) ** 2, axis=1) / np.maximum(mask.sum(axis=1), 1))
    diverged = (~np.all(np.isfinite(m1), axis=1) | ~np.all(np.isfinite(a), axis=1)
                | np.any(np.abs(m1 - start) > DIVERGE_PX, axis=1) | np.any(a <= 0, axis=1)
                | ~np.isfinite(resid))
    if tol is not None:
        diverged |= active  # never converged
    return FitResult(m1=m1, amplitudes=a, iterations=iters, residual=resid, diverged=diverged)
