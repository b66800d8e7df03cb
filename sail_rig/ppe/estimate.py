"""The entry points: ``estimate`` (one image) and ``estimate_batch`` (B images)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optics import SensorParams, peaks_on_array, solve_sun_vector
from . import centroid as _centroid
from . import classify as _classify
from . import detect as _detect
from . import linear_phase as _lp
from . import nlsq as _nlsq
from .prepare import as_image, as_image_batch, prepare_image, screen
from .result import CRITICAL, DIVERGED, FEW_PEAKS, NO_PAIRING, OFF_ARRAY, BatchResult, PeakResult

METHODS = ("peak", "centroid", "linear_phase", "nlsq", "nlsq_model")

_COMMON = {"high", "valley", "tol_px"}
_OPTIONS = {
    "peak": set(),
    "centroid": {"q"},
    "linear_phase": {"half_window", "exclude_px", "n_bins", "iterations"},
    "nlsq": {"sigma", "iterations", "tol", "max_iter", "half_width"},
    "nlsq_model": {"iterations", "tol", "max_iter", "half_width"},
}


def _check(method, options):
    if method not in METHODS:
        raise ValueError(f"unknown PPE method {method!r}; use one of {', '.join(METHODS)}")
    unknown = set(options) - _OPTIONS[method] - _COMMON
    if unknown:
        raise TypeError(f"method {method!r} takes no option(s) {', '.join(sorted(unknown))}; "
                        f"it takes {', '.join(sorted(_OPTIONS[method] | _COMMON))}")


def _pair_start(coarse, image_class, spacing):
    """m_x1, m_y1 (B, 2) from the coarse logical peaks, leaving out a shared peak."""
    use = _lp.usable_peaks(coarse, image_class, exclude_px=0.0)
    out = np.empty((coarse.shape[0], 2))
    for a, ((s1, s2), s) in enumerate(zip(((0, 1), (2, 3)), spacing)):
        u = use[:, [s1, s2]].astype(float)
        est = np.stack([coarse[:, s1], coarse[:, s2] - s], axis=1)
        out[:, a] = np.sum(u * est, axis=1) / u.sum(axis=1)
    return out


@dataclass
class FrontEnd:
    """What every method shares: prepared images, detection, pairing (B rows)."""

    x: np.ndarray  # (B, N) prepared images (zero where not good)
    good: np.ndarray  # (B,) still estimable
    reason: np.ndarray  # (B,) object, "" where good
    coarse: np.ndarray  # (B, 4) logical peaks from the physical ones, pixels
    image_class: np.ndarray  # (B,) Table 2 class, -1 where not good
    start: np.ndarray  # (B, 2) m_x1, m_y1 start for a fit (a shared peak left out)


def front_end(images, params: SensorParams, method: str = "nlsq", **options) -> FrontEnd:
    """Checks, preparation, detection (Eqs. 24-25), sub-pixel positions and Eq. 27 pairing."""
    if not isinstance(params, SensorParams):
        raise TypeError(f"params must be a SensorParams, got {type(params).__name__}")
    _check(method, options)
    raw = as_image_batch(images, params)
    x = prepare_image(raw)
    reason = screen(raw, x)
    good = reason == ""
    # A calibrated image model's pedestal (units of the peak; what preparing raw counts
    # leaves under the peaks) is not part of any peak: removed before the methods that weigh
    # pixels by brightness or use the illumination model (centroid, linear phase, model
    # template).  Not for the Gaussian NLSQ: its template is not the pattern, and on simulated
    # surveys the pedestal left in costs it nothing while removing it costs it 2-3 %.  Float
    # images carry none.
    counts = np.issubdtype(raw.dtype, np.integer)
    pedestal = params.background if (counts and method != "nlsq") else 0.0
    x = np.where(good[:, None], x - pedestal if pedestal else x, 0.0)
    lo, _ = params.pixel_range
    tol_px = options.get("tol_px", _classify.TOL_PX)

    cand = _detect.detect(x, high=options.get("high", _detect.HIGH), valley=options.get("valley", _detect.VALLEY))
    few = good & (cand.count < 3)
    reason[few] = FEW_PEAKS
    good &= ~few
    if method == "peak":
        pos = cand.index.astype(float)
    else:  # centroids (the fits start from three-pixel ones)
        pos = _centroid.centroid(x, cand.index, options.get("q", _centroid.Q) if method == "centroid" else 1)
    pos = pos + lo  # array index -> pixel
    pair = _classify.classify(pos, cand.present & good[:, None], params, tol_px=tol_px)
    nopair = good & ~pair.ok
    reason[nopair] = NO_PAIRING
    if nopair.any():
        ia = np.nonzero(nopair)[0]
        off = _classify.off_array_pairing(pos[ia], cand.present[ia], params, tol_px=tol_px)
        reason[ia[off]] = OFF_ARRAY
    good &= pair.ok
    slot = np.where(good[:, None], pair.slot, 0)
    coarse = np.where(good[:, None], np.take_along_axis(pos, slot, axis=1), 0.0)
    cls = np.where(good, pair.image_class, -1)
    return FrontEnd(x=x, good=good, reason=reason, coarse=coarse, image_class=cls,
                    start=_pair_start(coarse, cls, params.pair_spacing_px))


def estimate_batch(images, params: SensorParams, method: str = "nlsq", **options) -> BatchResult:
    """Peak-position estimation for a batch of images (B, N).

    Integer images are raw counts and are prepared (``prepare_image``); float
    images are taken as normalised. Options: ``high``, ``valley`` (detection),
    ``tol_px`` (pairing) for every method, and per method: centroid ``q``;
    linear_phase ``half_window``, ``exclude_px``, ``n_bins``, ``iterations``;
    nlsq ``sigma`` (pixels, default from the model), ``iterations`` (fixed count)
    or ``tol`` (+ ``max_iter``), ``half_width`` (pixels fitted about each peak);
    nlsq_model the same without ``sigma``.
    """
    if not isinstance(params, SensorParams):
        raise TypeError(f"params must be a SensorParams, got {type(params).__name__}")
    _check(method, options)
    if as_image_batch(images, params).shape[0] == 0:
        return BatchResult(peaks=np.zeros((0, 4)), sun_vector=np.zeros((0, 3)), valid=np.zeros(0, dtype=bool),
                           reason=np.zeros(0, dtype=str), image_class=np.zeros(0, dtype=int),
                           iterations=np.zeros(0, dtype=int), residual=np.zeros(0), method=method)
    fe = front_end(images, params, method, **options)
    x, good, reason, coarse, cls = fe.x, fe.good, fe.reason, fe.coarse, fe.image_class
    b, n = x.shape
    lo, _ = params.pixel_range
    spacing = params.pair_spacing_px

    iters = np.zeros(b, dtype=int)
    resid = np.full(b, np.nan)
    peaks = coarse.copy()
    if method in ("linear_phase", "nlsq", "nlsq_model") and good.any():
        gi = np.nonzero(good)[0]
        if method == "linear_phase":
            kw = {k: options[k] for k in ("half_window", "exclude_px", "n_bins", "iterations") if k in options}
            pk, it, rs = _lp.linear_phase(x[gi], coarse[gi], cls[gi], params, **kw)
            peaks[gi], iters[gi], resid[gi] = pk, it, rs
            # a phase slope that wrapped or ran away: far from the coarse peaks
            far = np.zeros(b, dtype=bool)
            far[gi] = ~(np.max(np.abs(pk - coarse[gi]), axis=1) <= _nlsq.DIVERGE_PX)
            reason[far] = DIVERGED
            good &= ~far
        else:
            if method == "nlsq":
                sigma = options["sigma"] if options.get("sigma") is not None else _nlsq.gaussian_sigma(params)
                template = _nlsq.GaussianTemplate(sigma)
            else:
                template = _nlsq.ModelTemplate(params)
            fit = _nlsq.gauss_newton(x[gi], np.arange(n, dtype=float) + lo, fe.start[gi],
                                     cls[gi], spacing, template, slit_amplitudes=params.slit_amplitudes,
                                     iterations=options.get("iterations", _nlsq.ITERATIONS),
                                     tol=options.get("tol"), max_iter=options.get("max_iter", _nlsq.MAX_ITER),
                                     half_width=options.get("half_width", _nlsq.FIT_HALF_WIDTH))
            m1 = fit.m1
            peaks[gi] = np.stack([m1[:, 0], m1[:, 0] + spacing[0], m1[:, 1], m1[:, 1] + spacing[1]], axis=1)
            iters[gi], resid[gi] = fit.iterations, fit.residual
            bad = np.zeros(b, dtype=bool)
            bad[gi] = fit.diverged
            reason[bad] = DIVERGED
            good &= ~bad
    fin = np.all(np.isfinite(peaks), axis=1)
    reason[good & ~fin] = DIVERGED
    good &= fin
    off = good & ~peaks_on_array(params, np.where(fin[:, None], peaks, 0.0))
    reason[off] = OFF_ARRAY
    good &= ~off
    s0, ok = solve_sun_vector(params, np.where(good[:, None], peaks, 0.0))
    crit = good & ~ok
    reason[crit] = CRITICAL
    good &= ok
    s0 = np.where(good[:, None], s0, np.nan)
    peaks = np.where((cls >= 0)[:, None], peaks, np.nan)
    return BatchResult(peaks=peaks, sun_vector=s0, valid=good, reason=reason.astype(str),
                       image_class=cls, iterations=iters, residual=resid, method=method)


def estimate(image, params: SensorParams, method: str = "nlsq", **options) -> PeakResult:
    """Peak-position estimation for one image (N,): logical peaks, sun vector, validity."""
    if not isinstance(params, SensorParams):
        raise TypeError(f"params must be a SensorParams, got {type(params).__name__}")
    a = as_image(image, params)
    return estimate_batch(a[None, :], params, method, **options)[0]
