"""The sensor model: geometry (Eqs. 1-8), illumination (Eqs. 9-23), fast renderer.

    from sail_rig.optics import SensorParams, forward_peaks, inverse_sun_vector, render
"""

from __future__ import annotations

import numpy as np

from .fast import SlitResponse, render_peaks_fast, render_peaks_slits, slit_response, slit_width_gains
from .geometry import (
    InvalidPeaks,
    angle_between,
    boresight_azimuth,
    check_sun_vector,
    forward_peaks,
    forward_peaks_checked,
    inverse_sun_vector,
    peaks_on_array,
    refract,
    solve_sun_vector,
    sun_from_angles,
)
from .illumination import render_peaks_direct, slit_pattern, sun_bands, sun_scale
from .params import AMPLITUDE_FIELDS, CONSTRUCTION_FIELDS, IMAGE_MODEL_FIELDS, SensorParams

__all__ = [
    "AMPLITUDE_FIELDS", "CONSTRUCTION_FIELDS", "IMAGE_MODEL_FIELDS", "InvalidPeaks", "SensorParams", "SlitResponse", "add_noise",
    "angle_between", "boresight_azimuth", "check_sun_vector", "forward_peaks", "forward_peaks_checked",
    "inverse_sun_vector", "peaks_on_array", "refract", "render", "render_peaks",
    "render_peaks_direct", "render_peaks_fast", "render_peaks_slits", "slit_pattern", "slit_response",
    "slit_width_gains",
    "solve_sun_vector", "sun_bands", "sun_from_angles", "sun_scale",
]


def add_noise(p: SensorParams, image, rng: np.random.Generator | None) -> np.ndarray:
    """Eq. 23: add white Gaussian noise of sigma_g (only when a Generator is given)."""
    image = np.asarray(image, dtype=float)
    if rng is None:
        return image
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    return image + rng.normal(0.0, p.sigma_g, size=image.shape)


def render_peaks(p: SensorParams, m, rng=None, amplitudes=None, method: str = "fast") -> np.ndarray:
    """Image (..., N) of slits whose peaks sit at m (..., 4) pixels.

    The paper's model for Table 1 parameters; a calibrated ``p`` scales the slits by its
    slit amplitudes (``amplitudes`` given: by those instead)."""
    if method == "fast":
        img = render_peaks_fast(p, m, amplitudes)
    elif method == "direct":
        img = render_peaks_direct(p, m, amplitudes)
    else:
        raise ValueError(f"unknown render method {method!r} (use 'fast' or 'direct')")
    return add_noise(p, img, rng)


def render(p: SensorParams, s0, rng=None, method: str = "fast") -> np.ndarray:
    """The model image (..., 256) for sun vectors s0 (..., 3); noise only with ``rng``.

    With Table 1 (default) parameters this is the paper's model exactly."""
    return render_peaks(p, forward_peaks(p, s0), rng=rng, method=method)
