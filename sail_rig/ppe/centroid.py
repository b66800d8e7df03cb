"""Centroiding (Eq. 28): a (2q+1)-pixel centre of mass about each physical peak."""

from __future__ import annotations

import numpy as np

Q = 1  # default half-window (a three-pixel centroid)


def centroid(x: np.ndarray, index: np.ndarray, q: int = Q) -> np.ndarray:
    """Centroids (B, K) in array-index units about peak pixels ``index`` (B, K) (-1 pad -> NaN).

    Eq. 28 on the image as given (no background removal), over the pixels
    ``index - q .. index + q`` that lie on the array.
    """
    if not isinstance(q, (int, np.integer)) or q < 1:
        raise ValueError(f"centroid half-window q must be an integer >= 1, got {q!r}")
    b, n = x.shape
    offs = np.arange(-q, q + 1)
    l = index[:, :, None] + offs  # (B, K, 2q+1)
    inside = (l >= 0) & (l < n) & (index[:, :, None] >= 0)
    vals = np.take_along_axis(x, np.clip(l, 0, n - 1).reshape(b, -1), axis=1).reshape(l.shape)
    vals = np.where(inside, vals, 0.0)
    s0 = vals.sum(axis=2)
    s1 = (vals * l).sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = s1 / s0
    # a window with no positive mass (cannot happen above the threshold) falls back to the pixel
    bad = ~(s0 > 0) | ~np.isfinite(m)
    m = np.where(bad, index.astype(float), m)
    return np.where(index >= 0, m, np.nan)
