"""The ring survey grid and solid-angle weighting (Eqs. 48-50).

Sun directions in evenly spaced rings about the boresight out to
``zeta_max``; each ring's share of the N samples is proportional to the
solid angle it covers (largest remainder, so the counts add up to exactly N,
and every ring gets at least one sample).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .optics.geometry import sun_from_angles


@dataclass(frozen=True)
class RingGrid:
    """A survey's sun directions, their rings and Eq. 48 weights (radians, sr)."""

    zeta: np.ndarray  # (N,) boresight angle of each sample
    az: np.ndarray  # (N,) azimuth of each sample
    ring: np.ndarray  # (N,) ring index
    zeta_lo: np.ndarray  # (K,) ring bounds
    zeta_hi: np.ndarray  # (K,)
    count: np.ndarray  # (K,) samples per ring N_i
    zeta_max: float

    @property
    def n(self) -> int:
        return int(self.zeta.size)

    @property
    def sun_vectors(self) -> np.ndarray:
        return sun_from_angles(self.zeta, self.az)

    @property
    def weights(self) -> np.ndarray:
        """Eq. 48 solid angle of each sample, sr."""
        return ring_weights(self.zeta_lo, self.zeta_hi, self.count)[self.ring]

    @property
    def total_solid_angle(self) -> float:
        """Eq. 49."""
        return total_solid_angle(self.zeta_max)


def total_solid_angle(zeta_max: float) -> float:
    """Omega_T = 2 pi (1 - cos zeta_max) (Eq. 49)."""
    return float(2 * np.pi * (1 - np.cos(zeta_max)))


def ring_weights(zeta_lo, zeta_hi, count) -> np.ndarray:
    """Omega_i = 2 pi / N_i (cos zeta_i- - cos zeta_i+) (Eq. 48), one value per ring."""
    zeta_lo = np.asarray(zeta_lo, dtype=float)
    zeta_hi = np.asarray(zeta_hi, dtype=float)
    count = np.asarray(count)
    return 2 * np.pi / np.maximum(count, 1) * (np.cos(zeta_lo) - np.cos(zeta_hi))


def largest_remainder(shares, total: int, minimum: int = 1) -> np.ndarray:
    """Integer counts proportional to ``shares`` adding up to ``total``, each >= minimum."""
    shares = np.asarray(shares, dtype=float)
    k = shares.size
    if total < minimum * k:
        raise ValueError(f"{total} samples cannot give {k} rings at least {minimum} each")
    quota = shares / shares.sum() * total
    counts = np.maximum(np.floor(quota).astype(int), minimum)
    while counts.sum() > total:  # minimums pushed us over: take from the largest overshoot
        over = np.where(counts > minimum, counts - quota, -np.inf)
        counts[np.argmax(over)] -= 1
    remainder = quota - counts
    order = np.argsort(-remainder, kind="stable")
    counts[order[: total - counts.sum()]] += 1
    return counts


def ring_grid(n: int = 400, zeta_max_deg: float = 70.0, n_rings: int = 13,
              az_offset: float = 0.0) -> RingGrid:
    """The survey of docs/conventions.md section 6: K rings at zeta_i = i zeta_max / (K-1), bounds at the
    midpoints clamped to [0, zeta_max], counts by largest remainder, azimuths
    2 pi (j + az_offset) / N_i (``az_offset`` in steps: 0.5 gives the half-step
    evaluation survey of the same unit)."""
    if n_rings < 2:
        raise ValueError("a ring survey needs at least 2 rings")
    if not 0 < zeta_max_deg < 90:
        raise ValueError(f"zeta_max must be in (0, 90) deg, got {zeta_max_deg}")
    zeta_max = np.radians(zeta_max_deg)
    centres = np.arange(n_rings) * zeta_max / (n_rings - 1)
    half = 0.5 * zeta_max / (n_rings - 1)
    lo = np.clip(centres - half, 0.0, zeta_max)
    hi = np.clip(centres + half, 0.0, zeta_max)
    counts = largest_remainder(np.cos(lo) - np.cos(hi), n)
    zeta, az, ring = [], [], []
    for i, (z, c) in enumerate(zip(centres, counts)):
        j = np.arange(c)
        zeta.append(np.full(c, z))
        az.append(np.mod(2 * np.pi * (j + (az_offset if z > 0 else 0.0)) / c, 2 * np.pi))
        ring.append(np.full(c, i, dtype=np.int32))
    return RingGrid(zeta=np.concatenate(zeta), az=np.concatenate(az), ring=np.concatenate(ring),
                    zeta_lo=lo, zeta_hi=hi, count=counts.astype(np.int32), zeta_max=float(zeta_max))


@dataclass(frozen=True)
class WeightedStats:
    """Solid-angle-weighted statistics of an error quantity over the valid samples (Eq. 50)."""

    mean: float
    rms: float
    max: float
    n_valid: int
    n: int

    def as_dict(self, unit: str = "") -> dict:
        suffix = f"_{unit}" if unit else ""
        return {f"mean_error{suffix}": self.mean, f"rms_error{suffix}": self.rms,
                f"max_error{suffix}": self.max, "n_valid": self.n_valid, "n": self.n}


def weighted_stats(values, weights, valid=None) -> WeightedStats:
    """Eq. 50 mean and rms over the valid samples, normalised by their weights.

    With every sample valid the normaliser is the sum of the weights, Omega_T for a
    full survey. ``valid`` defaults to the finite values; non-finite values are never
    averaged in.  With no valid sample the statistics are NaN and ``n_valid`` is 0.
    """
    values = np.asarray(values, dtype=float)
    weights = np.broadcast_to(np.asarray(weights, dtype=float), values.shape)
    ok = np.isfinite(values)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    n_valid = int(ok.sum())
    if n_valid == 0:
        return WeightedStats(float("nan"), float("nan"), float("nan"), 0, int(values.size))
    w = weights[ok]
    v = values[ok]
    wsum = w.sum()
    return WeightedStats(mean=float(np.sum(w * v) / wsum), rms=float(np.sqrt(np.sum(w * v**2) / wsum)),
                         max=float(v.max()), n_valid=n_valid, n=int(values.size))
