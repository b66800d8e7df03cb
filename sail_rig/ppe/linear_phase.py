"""Linear phase (Eqs. 29-36): per-axis phase correlation against the model's pair pattern.

For each axis the pair's sub-image (Eq. 33) is cut out with a window of
``half_window`` pixels about each usable peak; the reference I_x0 (Eq. 34) is
the model's noiseless pattern of the same pair (``optics.slit_response``)
placed at the coarse integer shift, cut with the same window, so only a
sub-pixel shift alpha remains. The slope of the phase of S_alpha / S_0 is
fitted by least squares weighted by the magnitude (Eq. 31) over the bins below
Nyquist (k = 1..N/2 - 1), and ``m = n0 -/+ S/2 + alpha`` (Eqs. 35-36, alpha
absorbing the detector offsets).  The magnitude weight gives each bin the share of
the pattern's power it holds: the pattern is about a pixel wide, so a twentieth of
its magnitude is still there at Nyquist, and the bins above N/4 that an earlier cut
left out carry about a third of the slope's information (the mean error on Table 3's
surveys fell from 0.0114 to 0.0084 deg with them).

Three-peak images (paper): the overlapping peaks are ignored, so each axis
becomes a single-peak image and the reference holds only the usable peak.
This implementation also sets aside, in four-peak images, a peak that lies
within ``exclude_px`` of a peak of the other axis (a partial overlap the
window could not separate), keeping at least one peak a pair.

``iterations`` > 1 refines: the reference is moved by the current alpha and
the residual slope fitted again (the first pass is the paper's algorithm).
"""

from __future__ import annotations

import numpy as np

from ..optics import SensorParams, slit_response

HALF_WINDOW = 4  # pixels each side of a peak
EXCLUDE_PX = 8.0  # a peak this close to one of the other axis is set aside
N_BINS = None  # bins k = 1..N_BINS in the slope fit; None: every bin below Nyquist (N/2 - 1)
ITERATIONS = 3

# logical slots of the two pairs and the Table 2 classes that make each slot shared
_SHARED_BY_CLASS = {1: (0, 2), 2: (1, 2), 3: (0, 3), 4: (1, 3)}


def usable_peaks(coarse: np.ndarray, image_class: np.ndarray, exclude_px: float) -> np.ndarray:
    """(B, 4) mask of logical peaks fit for a single-axis sub-image."""
    b = coarse.shape[0]
    shared = np.zeros((b, 4), dtype=bool)
    for cl, slots in _SHARED_BY_CLASS.items():
        hit = image_class == cl
        for s in slots:
            shared[hit, s] = True
    # distance from each peak to the nearest peak of the other axis
    dist = np.empty((b, 4))
    dx = np.abs(coarse[:, :2, None] - coarse[:, None, 2:])  # (B, 2 x, 2 y)
    dist[:, :2] = dx.min(axis=2)
    dist[:, 2:] = dx.min(axis=1)
    use = ~shared & (dist > exclude_px)
    for s1, s2 in ((0, 1), (2, 3)):
        none = ~use[:, s1] & ~use[:, s2]
        # keep the better-separated unshared peak of the pair
        pick1 = none & ~shared[:, s1] & ((dist[:, s1] >= dist[:, s2]) | shared[:, s2])
        pick2 = none & ~pick1 & ~shared[:, s2]
        use[pick1, s1] = True
        use[pick2, s2] = True
        still = ~use[:, s1] & ~use[:, s2]
        use[still, s1] = True
        use[still, s2] = True
    return use


def linear_phase(x: np.ndarray, coarse: np.ndarray, image_class: np.ndarray, params: SensorParams,
                 half_window: int = HALF_WINDOW, exclude_px: float = EXCLUDE_PX,
                 n_bins: int | None = N_BINS, iterations: int = ITERATIONS):
    """Logical peaks (B, 4) in pixels from prepared images x (B, N) and coarse peaks (B, 4).

    Returns (peaks (B, 4), iterations (B,), residual (B,) rms of the windowed misfit).
    """
    if not isinstance(half_window, (int, np.integer)) or half_window < 1:
        raise ValueError(f"half_window must be an integer >= 1, got {half_window!r}")
    if not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    b, n = x.shape
    n_bins = n // 2 - 1 if n_bins is None else int(min(max(1, n_bins), n // 2 - 1))
    resp = slit_response(params)
    amp_all = np.asarray(params.slit_amplitudes, dtype=float)
    lo, _ = params.pixel_range
    k = np.arange(1, n_bins + 1)
    offs = np.arange(-half_window, half_window + 1)
    use = usable_peaks(coarse, image_class, exclude_px)
    out = np.empty((b, 4))
    sq = np.zeros(b)
    for (s1, s2), spacing in zip(((0, 1), (2, 3)), params.pair_spacing_px):
        off = np.array([-0.5 * spacing, 0.5 * spacing])
        u = use[:, [s1, s2]].astype(float)  # (B, 2)
        ua = u * amp_all[[s1, s2]]  # the reference pair in its slits' calibrated amplitude ratio
        centre = np.sum(u * (coarse[:, [s1, s2]] - off), axis=1) / u.sum(axis=1)
        n0 = np.round(centre)  # the coarse integer shift
        ref_pos = n0[:, None] + off  # (B, 2) reference peaks
        # the window: half_window pixels about each usable coarse peak (scattered into
        # (B, N + 1) arrays whose last column takes the pixels off the array or unused)
        wp = np.round(coarse[:, [s1, s2]])[:, :, None] + offs  # (B, 2, W) pixel coordinates
        idx = (wp - lo).astype(np.intp)
        inside = (u[:, :, None] > 0) & (idx >= 0) & (idx < n)
        idx = np.where(inside, idx, n).reshape(b, -1)
        wpf = wp.reshape(b, 1, -1)
        win = np.zeros((b, n + 1))
        np.put_along_axis(win, idx, 1.0, axis=1)
        win = win[:, :n]
        sub = x * win
        s_sub = np.fft.rfft(sub, axis=1)[:, 1:n_bins + 1]

        def reference(pos):
            vals = np.einsum("bjq,bj->bq", resp(wpf - pos[:, :, None]), ua)  # at the window pixels
            ref = np.zeros((b, n + 1))
            np.put_along_axis(ref, idx, vals, axis=1)
            ref[:, n] = 0.0
            return ref[:, :n]

        alpha = np.zeros(b)
        for _ in range(iterations):
            ref = reference(ref_pos + alpha[:, None])
            cross = s_sub * np.conj(np.fft.rfft(ref, axis=1)[:, 1:n_bins + 1])
            wgt = np.abs(cross)
            phase = np.angle(cross)
            den = np.sum(wgt * k**2, axis=1)
            slope = np.divide(np.sum(wgt * k * phase, axis=1), den, out=np.zeros(b), where=den > 0)
            alpha = alpha - slope * n / (2 * np.pi)
        out[:, s1] = ref_pos[:, 0] + alpha
        out[:, s2] = ref_pos[:, 1] + alpha
        ref = reference(ref_pos + alpha[:, None])
        # amplitude of the pair by least squares, then the windowed misfit
        num = np.sum(sub * ref, axis=1)
        den = np.sum(ref**2, axis=1)
        amp = np.divide(num, den, out=np.ones(b), where=den > 0)
        sq += np.sum((sub - amp[:, None] * ref) ** 2, axis=1) / np.maximum(win.sum(axis=1), 1)
    return out, np.full(b, iterations, dtype=int), np.sqrt(sq / 2)
