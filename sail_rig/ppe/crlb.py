"""Cramer-Rao bound for the peak positions and the sun-vector angle.

The noiseless image model (the paper's, through ``optics.slit_response``) with
white Gaussian noise ``sigma_g`` gives the Fisher information of the two
position parameters m_x1, m_y1 (the pair spacings are known, as the inverse
model uses only the pair means). With ``amplitudes="free"`` (default) the four
slit amplitudes are nuisance parameters, estimated alongside the positions as
every fitting estimator here does; ``"known"`` fixes them at the model's 1.
The position covariance is carried to the sun vector through the Jacobian of
Eqs. 4-8 (finite differences), giving per direction the rms angle error
``sqrt(trace(C_s))`` and the expected mean angle error of that 2-D Gaussian.

Where two logical peaks overlap, the NLSQ of Table 2 ties their amplitudes
(exact for the paper model), which is information the free-amplitude bound
does not assume: there a fit can come in below it (about 0.9x on the overlap
classes of the Table 1 survey; 0.99x on four-peak images).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optics import SensorParams, forward_peaks, slit_response, solve_sun_vector

_THETA = (np.arange(256) + 0.5) * (2 * np.pi / 256)


@dataclass(frozen=True)
class CRLBResult:
    """Per-direction bounds (arrays with the leading shape of s0)."""

    peak_std: np.ndarray  # (..., 4) std of m_x1, m_x2, m_y1, m_y2, pixels
    peak_cov: np.ndarray  # (..., 2, 2) covariance of (m_x1, m_y1), pixels^2
    angle_rms: np.ndarray  # (...,) rms angle error, rad
    angle_mean: np.ndarray  # (...,) expected mean angle error, rad (compare with a mean error)


def crlb(params: SensorParams, s0, sigma_g: float | None = None, amplitudes: str = "free",
         step_px: float = 1e-3) -> CRLBResult:
    """The bound for sun vectors s0 (..., 3) at noise ``sigma_g`` (default ``params.sigma_g``)."""
    if amplitudes not in ("free", "known"):
        raise ValueError(f"amplitudes must be 'free' or 'known', got {amplitudes!r}")
    sigma = params.sigma_g if sigma_g is None else float(sigma_g)
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma_g must be > 0, got {sigma_g!r}")
    s0 = np.asarray(s0, dtype=float)
    shape = s0.shape[:-1]
    m = forward_peaks(params, s0).reshape(-1, 4)
    b = m.shape[0]
    resp = slit_response(params)
    lo, hi = params.pixel_range
    d = np.arange(lo, hi, dtype=float)[None, None, :] - m[:, :, None]
    g, dg = resp(d), resp.derivative(d)
    jm = np.stack([-(dg[:, 0] + dg[:, 1]), -(dg[:, 2] + dg[:, 3])], axis=2)  # (B, N, 2)
    fmm = np.einsum("bnk,bnl->bkl", jm, jm)
    if amplitudes == "free":
        ja = np.moveaxis(g, 1, 2)  # (B, N, 4)
        faa = np.einsum("bnk,bnl->bkl", ja, ja)
        fam = np.einsum("bnk,bnl->bkl", ja, jm)
        fmm = fmm - np.swapaxes(fam, 1, 2) @ np.linalg.pinv(faa, hermitian=True) @ fam
    cov = sigma**2 * np.linalg.inv(fmm)
    # d s0 / d (m_x1, m_y1), moving a pair together (its spacing is known)
    js = np.empty((b, 3, 2))
    for a, cols in enumerate(((0, 1), (2, 3))):
        dm = np.zeros(4)
        dm[list(cols)] = step_px
        sp, _ = solve_sun_vector(params, m + dm)
        sm, _ = solve_sun_vector(params, m - dm)
        js[:, :, a] = (sp - sm) / (2 * step_px)
    cs = js @ cov @ np.swapaxes(js, 1, 2)
    ev = np.clip(np.linalg.eigvalsh(cs), 0.0, None)[:, 1:]  # the two nonzero (s0 stays unit)
    rms = np.sqrt(ev.sum(axis=1))
    c2, s2 = np.cos(_THETA) ** 2, np.sin(_THETA) ** 2
    mean = np.sqrt(np.pi / 2) * np.mean(np.sqrt(ev[:, 1, None] * c2 + ev[:, 0, None] * s2), axis=1)
    std = np.sqrt(np.stack([cov[:, 0, 0], cov[:, 0, 0], cov[:, 1, 1], cov[:, 1, 1]], axis=1))
    return CRLBResult(peak_std=std.reshape(shape + (4,)), peak_cov=cov.reshape(shape + (2, 2)),
                      angle_rms=rms.reshape(shape), angle_mean=mean.reshape(shape))
