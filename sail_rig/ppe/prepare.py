"""Input checks and image preparation (integer images are raw counts: docs/conventions.md section 5)."""

from __future__ import annotations

import numpy as np

from ..optics import SensorParams
from .result import NO_SIGNAL, NON_FINITE, OUT_OF_RANGE, SATURATED

# Below this peak-to-noise ratio (image maximum over a robust noise estimate) an image
# holds no sun: the lamp is off, or the image is dark counts stretched to [0, 1].
MIN_SNR = 8.0
# A flat top: this many pixels at the image maximum, or three in a row.
SAT_COUNT = 4
# A normalised image has a peak about 1; far outside this the arithmetic would overflow.
MAX_ABS = 1e100
MIN_PEAK = 1e-100


def _check_dtype(a: np.ndarray) -> None:
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise TypeError(f"image must be a real integer or floating array, got dtype {a.dtype}")


def as_image_batch(images, params: SensorParams) -> np.ndarray:
    """Validate a (B, N) batch (no conversion beyond ``np.asarray``): raises on wrong shape or dtype."""
    a = np.asarray(images)
    _check_dtype(a)
    n = params.n_pixels
    if a.ndim != 2 or a.shape[1] != n:
        raise ValueError(f"image batch must have shape (B, {n}), got {a.shape}")
    return a


def as_image(image, params: SensorParams) -> np.ndarray:
    """Validate one image of N pixels: raises on wrong length or dtype."""
    a = np.asarray(image)
    _check_dtype(a)
    n = params.n_pixels
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"image must have {n} pixels (shape ({n},)), got shape {a.shape}")
    return a


def prepare_image(image) -> np.ndarray:
    """The estimator's input from an image as read, shape (..., N).

    Integer dtypes are raw detector counts: subtract the minimum and divide by the
    (new) maximum, as the paper prepares laboratory images. Floating images are
    already normalised (peak about 1) and are returned as float64 unchanged. A
    constant integer image comes back all zero (an estimator reports "no signal").
    """
    a = np.asarray(image)
    _check_dtype(a)
    if np.issubdtype(a.dtype, np.integer):
        x = a.astype(np.float64)
        x = x - x.min(axis=-1, keepdims=True)
        top = x.max(axis=-1, keepdims=True)
        return np.divide(x, top, out=np.zeros_like(x), where=top > 0)
    return a.astype(np.float64, copy=True)


def noise_level(x: np.ndarray) -> np.ndarray:
    """Robust per-row noise sigma from first differences (MAD), shape (B,)."""
    d = np.diff(x, axis=-1)
    return 1.4826 * np.median(np.abs(d), axis=-1) / np.sqrt(2.0)


def screen(raw: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Reasons (B,) an image cannot be estimated ("" when fine), from the raw and prepared rows.

    Non-finite pixels, pixels out of range (a float image nowhere near normalised:
    beyond 1e100 or below 1e-100), no signal (nothing well above the noise),
    saturation (a flat top: many pixels at exactly the maximum of the image as read).
    """
    b = x.shape[0]
    reason = np.full(b, "", dtype=object)
    finite = np.all(np.isfinite(x), axis=1)
    reason[~finite] = NON_FINITE
    xs = np.where(finite[:, None], x, 0.0)
    scale = np.abs(xs).max(axis=1)
    wild = finite & ((scale > MAX_ABS) | ((scale > 0) & (scale < MIN_PEAK)))
    reason[wild] = OUT_OF_RANGE
    finite &= ~wild
    xs = np.where(finite[:, None], xs, 0.0)
    top = xs.max(axis=1)
    sig = noise_level(xs)
    no_sig = finite & ((top <= 0) | (top < MIN_SNR * sig))
    reason[no_sig] = NO_SIGNAL
    rawf = np.where(finite[:, None], raw, 0).astype(np.float64) if raw.dtype.kind == "f" else raw
    rmax = rawf.max(axis=1, keepdims=True)
    at_max = rawf == rmax
    count = at_max.sum(axis=1)
    run3 = np.any(at_max[:, :-2] & at_max[:, 1:-1] & at_max[:, 2:], axis=1)
    sat = finite & ~no_sig & ((count >= SAT_COUNT) | run3)
    reason[sat] = SATURATED
    return reason
