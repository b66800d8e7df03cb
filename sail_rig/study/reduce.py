"""Per-block reduction of angle errors, and the exact combination of blocks.

A block reduces its errors to sums that add across blocks: counts, the sum and the
sum of squares of the valid errors (mean, rms and the standard error of the mean
follow), the maximum, counts of the reasons for invalid results, the same sums in
boresight-angle bins, and a histogram on fixed logarithmic bins for the quantiles.

p99 (any quantile): the bins are 1/200 of a decade wide (a factor 10^(1/200), 1.16 %)
from 1e-7 deg to 1e3 deg, plus an underflow and an overflow bin.  The quantile is read
off the cumulative histogram, interpolated log-linearly inside the bin that holds it;
the sample quantile itself lies in that bin, so the figure is within one bin width
(1.16 %) of the exact sample p99 (in practice much closer).  The histogram is kept in
the study's dataset, so any other quantile can be read from it the same way.

Combining is a sum over the blocks in block order (``combine``), the same however the
blocks were computed, so a study gives identical numbers on any number of workers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BINS_PER_DECADE = 200
LOG10_LO, LOG10_HI = -7.0, 3.0
N_BINS = int(round((LOG10_HI - LOG10_LO) * BINS_PER_DECADE))
BIN_RATIO = 10 ** (1.0 / BINS_PER_DECADE)  # upper edge / lower edge of every bin


def p99_bin_edges_deg() -> np.ndarray:
    """Edges (N_BINS + 1,) of the fixed logarithmic error bins, deg."""
    return 10 ** (LOG10_LO + np.arange(N_BINS + 1) / BINS_PER_DECADE)


def bin_index(errors_deg) -> np.ndarray:
    """Histogram slot per error: 0 underflow, 1..N_BINS the bins, N_BINS + 1 overflow."""
    e = np.asarray(errors_deg, dtype=float)
    with np.errstate(divide="ignore"):
        k = np.floor((np.log10(e) - LOG10_LO) * BINS_PER_DECADE)
    k = np.where(e > 0, k, -1)
    return (np.clip(k, -1, N_BINS) + 1).astype(np.intp)


def quantile_from_histogram(hist, q: float) -> np.ndarray:
    """The q-quantile (deg) of histograms (..., N_BINS + 2); NaN where a histogram is empty."""
    hist = np.asarray(hist)
    n = hist.sum(axis=-1)
    cum = np.cumsum(hist, axis=-1)
    target = q * n
    # first slot whose cumulative count reaches the target (at least one sample in)
    i = np.argmax(cum >= np.maximum(target, 1)[..., None], axis=-1)
    before = np.take_along_axis(cum, i[..., None] - 1, axis=-1)[..., 0]
    before = np.where(i > 0, before, 0)
    count = np.take_along_axis(hist, i[..., None], axis=-1)[..., 0]
    frac = np.clip((target - before) / np.maximum(count, 1), 0.0, 1.0)
    lo = LOG10_LO + (np.clip(i, 1, N_BINS) - 1) / BINS_PER_DECADE
    val = 10 ** (lo + frac / BINS_PER_DECADE)
    val = np.where(i == 0, 10 ** LOG10_LO, val)  # underflow: below the first edge
    val = np.where(i == N_BINS + 1, 10 ** LOG10_HI, val)
    return np.where(n > 0, val, np.nan)


@dataclass
class ErrorAccumulator:
    """Additive statistics of angle errors for an array of cells (shape ``shape``)."""

    n: np.ndarray  # (*shape,) samples seen
    n_valid: np.ndarray
    sum: np.ndarray  # sum of valid errors, deg
    sum2: np.ndarray  # sum of squared valid errors, deg^2
    max: np.ndarray  # largest valid error, deg (-inf when none)
    hist: np.ndarray  # (*shape, N_BINS + 2) counts on the fixed log bins
    reasons: np.ndarray  # (*shape, R) counts of invalid results by reason
    zeta_n: np.ndarray  # (*shape, Z) valid samples per boresight-angle bin
    zeta_sum: np.ndarray  # (*shape, Z)
    zeta_sum2: np.ndarray  # (*shape, Z)

    @classmethod
    def empty(cls, shape, n_reasons: int, n_zeta: int) -> "ErrorAccumulator":
        shape = tuple(shape)
        z = lambda *s, dt=float: np.zeros(shape + s, dtype=dt)  # noqa: E731
        return cls(n=z(dt=np.int64), n_valid=z(dt=np.int64), sum=z(), sum2=z(), max=np.full(shape, -np.inf),
                   hist=z(N_BINS + 2, dt=np.int64), reasons=z(n_reasons, dt=np.int64),
                   zeta_n=z(n_zeta, dt=np.int64), zeta_sum=z(n_zeta), zeta_sum2=z(n_zeta))

    def add(self, cell, errors_deg, valid, reason_index, zeta_bin) -> None:
        """Add one cell's samples: errors (n,) deg (ignored where not valid), reason index
        (n,) of the invalid ones (-1 where valid), boresight-angle bin (n,)."""
        e = np.asarray(errors_deg, dtype=float)
        ok = np.asarray(valid, dtype=bool) & np.isfinite(e)
        ev = e[ok]
        self.n[cell] += e.size
        self.n_valid[cell] += ev.size
        self.sum[cell] += ev.sum()
        self.sum2[cell] += np.dot(ev, ev)
        if ev.size:
            self.max[cell] = max(self.max[cell], ev.max())
        self.hist[cell] += np.bincount(bin_index(ev), minlength=N_BINS + 2)
        r = np.asarray(reason_index)[~ok]
        self.reasons[cell] += np.bincount(np.clip(r, 0, None), minlength=self.reasons.shape[-1])
        nz = self.zeta_n.shape[-1]
        zb = np.asarray(zeta_bin)[ok]
        self.zeta_n[cell] += np.bincount(zb, minlength=nz)
        self.zeta_sum[cell] += np.bincount(zb, weights=ev, minlength=nz)
        self.zeta_sum2[cell] += np.bincount(zb, weights=ev * ev, minlength=nz)

    @classmethod
    def combine(cls, parts) -> "ErrorAccumulator":
        """The sum of block accumulators, in the order given (the study passes block order)."""
        parts = list(parts)
        if not parts:
            raise ValueError("nothing to combine")
        out = {}
        for f in ("n", "n_valid", "sum", "sum2", "hist", "reasons", "zeta_n", "zeta_sum", "zeta_sum2"):
            out[f] = np.sum(np.stack([getattr(p, f) for p in parts]), axis=0)
        out["max"] = np.max(np.stack([p.max for p in parts]), axis=0)
        return cls(**out)

    # derived statistics (NaN where a cell has no valid sample)
    def _div(self, a, b):
        return np.divide(a, b, out=np.full(np.shape(a), np.nan), where=np.asarray(b) > 0)

    @property
    def mean(self) -> np.ndarray:
        return self._div(self.sum, self.n_valid)

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(self._div(self.sum2, self.n_valid))

    @property
    def mean_stderr(self) -> np.ndarray:
        """Standard error of the mean: sqrt(var / n_valid), var with n_valid - 1."""
        n = self.n_valid.astype(float)
        var = self._div(self.sum2 - self.sum * self._div(self.sum, n), n - 1)
        return np.sqrt(np.clip(var, 0, None) / np.where(n > 0, n, np.nan))

    @property
    def valid_fraction(self) -> np.ndarray:
        return self._div(self.n_valid, self.n)

    @property
    def maximum(self) -> np.ndarray:
        return np.where(self.n_valid > 0, self.max, np.nan)

    def quantile(self, q: float) -> np.ndarray:
        return quantile_from_histogram(self.hist, q)

    @property
    def zeta_mean(self) -> np.ndarray:
        return self._div(self.zeta_sum, self.zeta_n)

    @property
    def zeta_rms(self) -> np.ndarray:
        return np.sqrt(self._div(self.zeta_sum2, self.zeta_n))
