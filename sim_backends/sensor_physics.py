"""The simulated SS-330's image formation: the paper's model plus what real images have.

The estimation model (``sail_rig.optics``) is the paper's: equal slits, no
background, Gaussian noise.  Real images (the paper's Section II.C.5) also
show per-slit amplitude differences of several percent, dark current with an
offset and a slope along the array, a gain step between the two 128-pixel
subarrays, a low scattered-light floor between the peaks, exposure control and
12-bit counts.  ``Realism`` holds those effects, and the slits' own widths
(each slit's diffraction pattern from its own width, brighter as it is wider);
``Realism.paper()`` turns them all off (the image is then the paper's, scaled
to counts), for reproducing Table 3's synthetic column through the device path.

Noise: read noise and shot noise.  The defaults put the read noise alone at the
paper's sigma_G = 1 % of the auto-exposure target (32 of 3200 counts) and the
shot noise on top (about 1.2 % at a peak): no image is kinder than the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sail_rig.optics import SensorParams, forward_peaks, peaks_on_array, render_peaks_fast, slit_response

FULL_SCALE = 4095  # 12-bit converter


@dataclass(frozen=True)
class Realism:
    """Detector and optics effects beyond the paper's model (counts are 12-bit ADU)."""

    slit_amplitudes: tuple[float, float, float, float] = (1.0, 0.955, 1.035, 0.97)  # x1, x2, y1, y2 transmission
    slit_widths: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # each slit's width / the unit's w
    dark_offset: float = 55.0  # counts at the reference exposure
    dark_slope: float = 0.12  # counts per pixel along the array, at the reference exposure
    gain_step: float = 1.035  # gain of the second 128-pixel subarray relative to the first
    scatter_fraction: float = 0.012  # broad scattered-light halo, fraction of a peak
    scatter_width_px: float = 25.0
    floor_fraction: float = 0.003  # uniform stray light, fraction of a peak
    read_noise: float = 32.0  # counts rms: 1 % of the target brightness (the paper's sigma_G)
    electrons_per_count: float = 8.0  # shot noise: variance = signal / this (1.2 % at a peak with the read noise)
    target_brightness: float = 3200.0  # auto-exposure aims the brightest pixel here
    exposure_min_us: float = 20.0
    exposure_max_us: float = 20000.0
    exposure_ref_us: float = 1000.0
    counts_per_us: float = 4.0  # peak counts per microsecond of exposure at normal incidence
    paper_noise_sigma: float | None = None  # if set: the paper's additive Gaussian noise only

    @classmethod
    def paper(cls, sigma_g: float = 0.01) -> "Realism":
        """The paper's model: equal slits, no dark current, no gain step, no scatter, Gaussian noise."""
        return cls(slit_amplitudes=(1.0, 1.0, 1.0, 1.0), slit_widths=(1.0, 1.0, 1.0, 1.0), dark_offset=200.0, dark_slope=0.0, gain_step=1.0,
                   scatter_fraction=0.0, floor_fraction=0.0, read_noise=0.0, electrons_per_count=np.inf,
                   paper_noise_sigma=sigma_g)


@dataclass(frozen=True)
class Exposure:
    image: np.ndarray  # (256,) uint16 counts
    exposure_us: float
    min_brightness: int
    max_brightness: int
    integrated_brightness: int
    target_brightness: int
    peaks_px: np.ndarray  # true peak positions (4,)
    peaks_on_array: bool


@dataclass
class SensorPhysics:
    """Renders the simulated unit's counts for a true sun direction in its own frame."""

    params: SensorParams = field(default_factory=SensorParams)
    realism: Realism = field(default_factory=Realism)

    def __post_init__(self):
        r = self.realism
        if len(r.slit_widths) != 4 or not all(0.5 < f < 2.0 for f in r.slit_widths):
            raise ValueError(f"Realism.slit_widths must be 4 factors near 1, got {r.slit_widths!r}")
        self._response = slit_response(self.params)
        if all(f == 1.0 for f in r.slit_widths):
            self._responses = (self._response,) * 4
            gains = np.ones(4)
        else:
            from .unit import width_gains

            self._responses = tuple(slit_response(self.params.replace(w=self.params.w * f)) for f in r.slit_widths)
            gains = np.asarray(width_gains(self.params, r))
        self._slit_scale = np.asarray(r.slit_amplitudes, dtype=float) * gains
        n = np.arange(self.params.n_pixels)
        self._dark_shape = self.realism.dark_offset + self.realism.dark_slope * n
        self._gain = np.where(n >= self.params.n_pixels // 2, self.realism.gain_step, 1.0)

    def signal_shape(self, s0, slit_gains=None) -> tuple[np.ndarray, np.ndarray]:
        """Relative illumination (peak ~1) for s0 (..., 3), and the true peaks (..., 4).

        ``slit_gains`` (4,): the lamp's irradiance at each slit (default uniform)."""
        r = self.realism
        p = self.params
        m = forward_peaks(p, s0)
        amp = self._slit_scale if slit_gains is None else self._slit_scale * np.asarray(slit_gains, dtype=float)
        if all(x is self._response for x in self._responses):
            img = render_peaks_fast(p, m, amplitudes=amp, response=self._response)
        else:
            n = np.arange(p.pixel_range[0], p.pixel_range[1], dtype=float)
            img = sum(amp[k] * self._responses[k](n - m[..., k, None]) for k in range(4))
        if r.scatter_fraction > 0:
            n = np.arange(p.pixel_range[0], p.pixel_range[1], dtype=float)
            d = np.abs(n - m[..., :, None]) / r.scatter_width_px
            halo = r.scatter_fraction * np.exp(-d) * amp[:, None]
            img = img + halo.sum(axis=-2)
        return img + r.floor_fraction, m

    def expose(self, s0, rng: np.random.Generator, lamp_on: bool = True, lamp_intensity: float = 1.0,
               slit_gains=None) -> Exposure:
        """One frame: auto-exposed, dark current, gain step, noise, 12-bit quantisation."""
        r = self.realism
        s0 = np.asarray(s0, dtype=float)
        cos_zeta = max(float(-s0[2]), 0.0)
        shape, m = self.signal_shape(s0, slit_gains)
        flux = r.counts_per_us * lamp_intensity * cos_zeta if lamp_on else 0.0  # peak counts per us
        # Auto-exposure: the brightest pixel near the target, within the exposure range.
        peak = float(np.max(shape * self._gain)) * flux
        exposure = r.exposure_max_us if peak <= 0 else float(np.clip(r.target_brightness / peak,
                                                                      r.exposure_min_us, r.exposure_max_us))
        signal = shape * self._gain * flux * exposure
        dark = self._dark_shape * (exposure / r.exposure_ref_us) if r.dark_offset or r.dark_slope else 0.0
        if r.paper_noise_sigma is not None:
            counts = signal + r.dark_offset + rng.normal(0.0, r.paper_noise_sigma * r.target_brightness, signal.shape)
        else:
            var = r.read_noise**2 + np.maximum(signal + dark, 0.0) / r.electrons_per_count
            counts = signal + dark + rng.normal(0.0, 1.0, signal.shape) * np.sqrt(var)
        image = np.clip(np.rint(counts), 0, FULL_SCALE).astype(np.uint16)
        return Exposure(image=image, exposure_us=exposure, min_brightness=int(image.min()),
                        max_brightness=int(image.max()), integrated_brightness=int(image.sum(dtype=np.int64)),
                        target_brightness=int(r.target_brightness), peaks_px=m,
                        peaks_on_array=bool(peaks_on_array(self.params, m)))
