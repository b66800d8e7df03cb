"""Fast renderer: the paper's model through a tabulated single-slit pixel response.

Every slit's contribution to pixel ``n`` is the same function of the distance
``d = n - m`` (pixels) between the pixel centre and the slit's peak: the
sun-broadened pattern (Eq. 18, V_S applied) averaged over the pixel by the
trapezoid of Eqs. 20-22.  ``SlitResponse`` tabulates that function once on a
grid of 1/(M k) pixel (k sub-steps between trapezoid samples), so that the
trapezoid sum is exact on the grid, and interpolates linearly between grid
points; an image is then four table look-ups a pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import fft as sfft

from .illumination import pixel_indices, slit_pattern, sun_bands, sun_scale
from .params import SensorParams


@dataclass(frozen=True)
class SlitResponse:
    """Tabulated pixel response G(d) of one slit, peak of the continuous pattern = 1."""

    step_px: float
    half_range_px: float
    values: np.ndarray  # G at d_j = -half_range + j * step
    slopes: np.ndarray  # (G[j+1] - G[j]) / step, for interpolation and derivatives

    def _locate(self, d):
        t = (np.clip(d, -self.half_range_px, self.half_range_px) + self.half_range_px) / self.step_px
        j = np.minimum(t.astype(np.intp), self.values.size - 2)
        return j, t - j

    def __call__(self, d) -> np.ndarray:
        """G(d) for d in pixels (pixel centre minus peak position)."""
        j, f = self._locate(np.asarray(d, dtype=float))
        return self.values[j] + f * (self.slopes[j] * self.step_px)

    def derivative(self, d) -> np.ndarray:
        """dG/dd, from the tabulated slopes (interpolated between grid intervals)."""
        d = np.asarray(d, dtype=float)
        # Slope of interval j is centred at its middle; interpolate slopes there.
        j, f = self._locate(d - 0.5 * self.step_px)
        j1 = np.minimum(j + 1, self.slopes.size - 1)
        return self.slopes[j] + f * (self.slopes[j1] - self.slopes[j])

    def sigma_px(self) -> float:
        """RMS width of the core (|d| < 3 px), for a Gaussian of equal second moment."""
        d = -self.half_range_px + self.step_px * np.arange(self.values.size)
        core = np.abs(d) < 3.0
        g = self.values[core]
        return float(np.sqrt(np.sum(g * d[core] ** 2) / np.sum(g)))


def continuous_pattern(p: SensorParams, x_px: np.ndarray, margin_px: float = 16.0) -> np.ndarray:
    """Eq. 18 with V_S: the sun-broadened single-slit pattern at x_px = 0, step, 2 step, ... pixels.

    The sum over the sun bands (Eq. 15: band b shifts the point-source pattern of Eq. 12 by
    ``xi_b h / dT`` pixels) is a convolution: evaluated in the Fourier domain on a periodic grid
    reaching ``margin_px`` beyond ``x_px`` (the shifts are below a pixel), where shifting a
    pattern this finely sampled is exact (within 1e-15 of evaluating every band directly).
    """
    step = float(x_px[1] - x_px[0])
    _, v = sun_bands(p.xi_max, p.p_max)
    tau = p.xi_max / p.p_max * p.h / p.pixel_pitch  # band spacing in pixels; band b at (b - 1/2) tau
    k = p.pixel_pitch / p.u_scale  # U per pixel
    n = sfft.next_fast_len(2 * int(np.ceil((x_px[-1] + margin_px) / step)), real=True)
    half = slit_pattern(step * np.arange(n // 2 + 1) * k, p.fresnel_number)  # the pattern is even
    f = np.concatenate([half, half[1:(n + 1) // 2][::-1]])  # periodic grid, x = 0 at index 0
    freq = sfft.rfftfreq(n, d=step)
    # The bands are symmetric about the slit axis, so the kernel's transform is real:
    # 2 sum_b V_b cos((b - 1/2) phi), phi = 2 pi f tau, by the Chebyshev recurrence in b.
    phi = 2 * np.pi * freq * tau
    c2 = 2 * np.cos(phi)
    prev = cur = np.cos(0.5 * phi)
    kernel = np.zeros(freq.size)
    for vb in v[p.p_max:]:
        kernel += 2 * vb * cur
        prev, cur = cur, c2 * cur - prev
    return sun_scale(p) * sfft.irfft(sfft.rfft(f) * kernel, n)[:x_px.size]


def _build(p: SensorParams, substeps: int, half_range_px: float) -> SlitResponse:
    m = p.supersample
    step = 1.0 / (m * substeps)
    n_half = int(np.ceil(half_range_px / step))
    half_range = n_half * step
    # Continuous pattern on the fine grid, reaching half a pixel past the range;
    # it is symmetric, so evaluate x >= 0 and mirror.
    n_ext = n_half + (m // 2) * substeps
    x_pos = step * np.arange(n_ext + 1)
    cont_pos = continuous_pattern(p, x_pos)
    cont = np.concatenate([cont_pos[:0:-1], cont_pos])  # index n_ext is x = 0
    # Trapezoid over the pixel (Eqs. 21-22): samples at d + i/M, i = -M/2..M/2.
    size = 2 * n_half + 1
    g = np.zeros(size)
    centre = n_ext - n_half  # cont index of d = -half_range
    for i in range(-m // 2, m // 2 + 1):
        w = (0.5 if abs(i) == m // 2 else 1.0) / m
        start = centre + i * substeps
        g += w * cont[start:start + size]
    g.flags.writeable = False
    slopes = np.diff(g) / step
    slopes.flags.writeable = False
    return SlitResponse(step_px=step, half_range_px=half_range, values=g, slopes=slopes)


@lru_cache(maxsize=32)
def _cached(h, n_glass, w, lambda0, pixel_pitch, xi_max, p_max, supersample, substeps, half_range_px):
    p = SensorParams(h=h, n_glass=n_glass, w=w, lambda0=lambda0, pixel_pitch=pixel_pitch,
                     xi_max=xi_max, p_max=p_max, supersample=supersample)
    return _build(p, substeps, half_range_px)


def slit_response(p: SensorParams, substeps: int = 16, half_range_px: float | None = None) -> SlitResponse:
    """The tabulated response for the optics of ``p`` (cached per optical parameters).

    ``half_range_px`` defaults to 1.5 array lengths (every pixel-peak distance of
    a peak on the array or up to half an array off it): beyond it the response
    is below 1e-6 of the peak and is held at its end value.
    """
    if half_range_px is None:
        half_range_px = 1.5 * p.n_pixels
    return _cached(p.h, p.n_glass, p.w, p.lambda0, p.pixel_pitch, p.xi_max, p.p_max,
                   p.supersample, int(substeps), float(half_range_px))


def render_peaks_fast(p: SensorParams, m, amplitudes=None, response: SlitResponse | None = None) -> np.ndarray:
    """Noiseless image (..., N) for peaks m (..., 4) by table look-up.

    ``amplitudes`` (..., 4) scale the slits; by default ``p.slit_amplitudes`` (the paper's
    1 for Table 1 parameters).
    """
    m = np.asarray(m, dtype=float)
    resp = response or slit_response(p)
    n = pixel_indices(p).astype(float)
    d = n - m[..., :, None]  # (..., 4, N)
    g = resp(d)
    if amplitudes is None:
        if p.equal_slits:
            return g.sum(axis=-2)
        return np.einsum("...sn,s->...n", g, np.asarray(p.slit_amplitudes))
    a = np.asarray(amplitudes, dtype=float)
    return np.einsum("...sn,...s->...n", g, np.broadcast_to(a, m.shape))


def slit_width_gains(p: SensorParams, widths) -> np.ndarray:
    """Peak intensity (4,) of slits of half-width ``w * widths[s]`` relative to one of ``w``: a wider
    slit passes more light (the unnormalised Eq. 18 peak, the ratio of the V_S)."""
    f = np.asarray(widths, dtype=float)
    if np.all(f == 1.0):
        return np.ones(f.shape)
    vs0 = sun_scale(p)
    return np.array([vs0 / sun_scale(p.replace(w=p.w * float(x))) for x in f])


def render_peaks_slits(p: SensorParams, m, widths, amplitudes=None) -> np.ndarray:
    """Noiseless image (..., N) for peaks m (..., 4) whose slits differ in width: slit s's pattern
    from its own half-width ``w * widths[s]`` and brighter as it is wider (``slit_width_gains``),
    times ``amplitudes`` (..., 4) (default ``p.slit_amplitudes``)."""
    m = np.asarray(m, dtype=float)
    f = np.asarray(widths, dtype=float)
    if f.shape != (4,) or not np.all((f > 0.5) & (f < 2.0)):
        raise ValueError(f"slit widths must be 4 factors of w in (0.5, 2), got {widths!r}")
    amp = np.broadcast_to(np.asarray(p.slit_amplitudes if amplitudes is None else amplitudes, dtype=float), m.shape)
    amp = amp * slit_width_gains(p, f)
    n = pixel_indices(p).astype(float)
    out = np.zeros(m.shape[:-1] + (n.size,))
    for s in range(4):
        resp = slit_response(p.replace(w=p.w * float(f[s])))
        out += amp[..., s, None] * resp(n - m[..., s, None])
    return out
