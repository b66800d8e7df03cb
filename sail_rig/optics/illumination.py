"""The paper's illumination model (Eqs. 9-23), read as docs/conventions.md section 4 fixes it.

This is the direct reference evaluation: every pixel's trapezoid samples
(Eqs. 20-22) of every slit (Eqs. 13-14, 19) under every sun band (Eqs. 15-18)
evaluate the Fresnel slit pattern (Eq. 12, with the sign erratum), about
700,000 Fresnel integrals an image.  ``fast.py`` tabulates the same model.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.special import fresnel

from .params import SensorParams


def slit_pattern(u, fresnel_number: float) -> np.ndarray:
    """Eq. 12 (erratum applied): Goodman's single-slit intensity at nondimensional U.

    I_c(U) = 1/2 {[C(a) + C(b)]^2 + [S(a) + S(b)]^2},
    a = sqrt(2)(sqrt(N_F) - U), b = sqrt(2)(sqrt(N_F) + U).  Tends to 1 inside a wide slit.
    """
    u = np.asarray(u, dtype=float)
    rn = np.sqrt(fresnel_number)
    sa, ca = fresnel(np.sqrt(2.0) * (rn - u))
    sb, cb = fresnel(np.sqrt(2.0) * (rn + u))
    return 0.5 * ((ca + cb) ** 2 + (sa + sb) ** 2)


@lru_cache(maxsize=64)
def sun_bands(xi_max: float, p_max: int) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 16-17: band centres xi(p) (rad) and chord-area weights V(p), p = -p_max+1..p_max.

    The weights add up to half the disk's area (pi xi_max^2 / 2); V_S absorbs the scale.
    """
    dxi = xi_max / p_max
    p = np.arange(-p_max + 1, p_max + 1)
    xi = (p - 0.5) * dxi

    def area(x):
        x = np.clip(x, -xi_max, xi_max)
        return 0.5 * (x * np.sqrt(xi_max**2 - x**2) + xi_max**2 * np.arcsin(x / xi_max))

    weights = area(xi + dxi / 2) - area(xi - dxi / 2)
    xi.flags.writeable = False
    weights.flags.writeable = False
    return xi, weights


def _band_shifts_u(p: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    xi, v = sun_bands(p.xi_max, p.p_max)
    return xi * np.sqrt(p.h / p.lambda_r), v  # Eq. 15 shift in U


def sun_pattern_unnormalised(p: SensorParams, u) -> np.ndarray:
    """Eq. 18 without V_S: the sun-broadened single-slit pattern at U."""
    shifts, v = _band_shifts_u(p)
    u = np.asarray(u, dtype=float)
    return np.tensordot(slit_pattern(u[..., None] - shifts, p.fresnel_number), v, axes=([-1], [0]))


@lru_cache(maxsize=256)
def _vs_cached(h, n_glass, w, lambda0, xi_max, p_max) -> float:
    p = SensorParams(h=h, n_glass=n_glass, w=w, lambda0=lambda0, xi_max=xi_max, p_max=p_max)
    # The broadened pattern is symmetric; for the narrow slits of this sensor its maximum is at
    # U = 0.  A coarse look over the pattern confirms that (else, for a wide slit with a flat or
    # double top, the maximum is refined on a fine grid about the coarse one's).
    span = 3.0 * max(1.0, np.sqrt(p.fresnel_number))
    top = float(sun_pattern_unnormalised(p, np.array([0.0]))[0])
    u = np.linspace(-span, span, 601)
    coarse = sun_pattern_unnormalised(p, u)
    if coarse.max() > top * (1 + 1e-12):
        i = int(np.argmax(coarse))
        fine = np.linspace(u[max(i - 1, 0)], u[min(i + 1, u.size - 1)], 2001)
        top = max(top, float(np.max(sun_pattern_unnormalised(p, fine))))
    return 1.0 / top


def sun_scale(p: SensorParams) -> float:
    """V_S: normalises one slit's sun-broadened continuous pattern to peak 1."""
    return _vs_cached(p.h, p.n_glass, p.w, p.lambda0, p.xi_max, p.p_max)


def pixel_sample_offsets(p: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 21-22: sample offsets (pixels) i/M, i = -M/2..M/2, and trapezoid weights / M."""
    m = p.supersample
    i = np.arange(-m // 2, m // 2 + 1)
    wts = np.ones(i.size)
    wts[0] = wts[-1] = 0.5
    return i / m, wts / m


def pixel_indices(p: SensorParams) -> np.ndarray:
    lo, hi = p.pixel_range
    return np.arange(lo, hi)


def render_peaks_direct(p: SensorParams, m, amplitudes=None) -> np.ndarray:
    """Eqs. 19-22 evaluated directly: noiseless pixel image for peaks m (..., 4).

    ``amplitudes`` (..., 4) scales each slit (default: ``p.slit_amplitudes``, 1 in the
    paper's model).
    """
    m = np.asarray(m, dtype=float)
    batch = m.shape[:-1]
    m2 = m.reshape(-1, 4)
    amp = (np.broadcast_to(np.asarray(p.slit_amplitudes), m2.shape) if amplitudes is None
           else np.broadcast_to(amplitudes, m.shape).reshape(-1, 4))
    n = pixel_indices(p)
    off, wts = pixel_sample_offsets(p)
    shifts, v = _band_shifts_u(p)
    vs = sun_scale(p)
    k = p.pixel_pitch / p.u_scale  # U per pixel
    out = np.empty((m2.shape[0], n.size))
    x = n[:, None] + off[None, :]  # (N, M+1) pixel sample positions in pixels
    for j in range(m2.shape[0]):
        u = (x[None, :, :] - m2[j][:, None, None]) * k  # (4, N, M+1)
        ic = slit_pattern(u[..., None] - shifts, p.fresnel_number)  # (4, N, M+1, bands)
        inet = vs * np.einsum("snib,b,s->ni", ic, v, amp[j])
        out[j] = inet @ wts
    return out.reshape(batch + (n.size,))
