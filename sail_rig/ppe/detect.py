"""Physical-peak detection (Eqs. 24-25), with a threshold and hysteresis.

Eq. 24 marks pixel n when it is the maximum of its five-pixel window; the
window falls back to three pixels when fewer than three peaks are found.
docs/conventions.md section 5 adds what the printed equation lacks:

* a threshold: a candidate must reach ``high`` times the image maximum, so
  noise bumps on the background are not peaks;
* a one-sided tie rule: ``>`` against the left neighbours, ``>=`` against the
  right ones, so a peak whose two top pixels tie is found once;
* hysteresis (the paper's LP state machine): after a peak, a new peak starts
  only once the signal has fallen below ``valley`` times the lower of the two
  peaks; otherwise the two maxima are one physical peak (the brighter kept).
  Partially overlapping slit images then count as one peak, as in the paper.

All of it is vectorised over a batch of prepared images (B, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HIGH = 0.25  # candidate threshold, fraction of the image maximum
VALLEY = 0.7  # hysteresis: dip needed between two peaks, fraction of the lower one
K_MAX = 8  # candidates kept per image (the brightest)


@dataclass(frozen=True)
class Candidates:
    """Physical peaks left to right: array index (B, K) (-1 pad), value (B, K) (NaN pad)."""

    index: np.ndarray
    value: np.ndarray
    count: np.ndarray  # (B,) kept candidates
    found: np.ndarray  # (B,) candidates found before keeping the K brightest

    @property
    def present(self) -> np.ndarray:
        return self.index >= 0


def _local_max(x: np.ndarray, half: int, thr: np.ndarray) -> np.ndarray:
    b, n = x.shape
    xp = np.full((b, n + 2 * half), -np.inf)
    xp[:, half:half + n] = x
    m = x >= thr[:, None]
    for k in range(1, half + 1):
        m &= x > xp[:, half - k:half - k + n]  # left: strict
        m &= x >= xp[:, half + k:half + k + n]  # right: ties allowed
    return m


def _merge(x: np.ndarray, mask: np.ndarray, valley: float) -> np.ndarray:
    """Hysteresis: drop the lower of two neighbouring maxima with no deep enough dip between."""
    r, c = np.nonzero(mask)
    if r.size < 2:
        return mask
    flat = x.ravel()
    fi = r * x.shape[1] + c
    v = flat[fi]
    dip = np.minimum.reduceat(flat, fi)[:-1]  # min over [fi[i], fi[i+1])
    same = r[:-1] == r[1:]
    merge = same & (dip > valley * np.minimum(v[:-1], v[1:]))
    drop = np.zeros(r.size, dtype=bool)
    drop[:-1] |= merge & (v[:-1] < v[1:])
    drop[1:] |= merge & (v[1:] <= v[:-1])
    out = mask.copy()
    out[r[drop], c[drop]] = False
    return out


def _pack(x: np.ndarray, mask: np.ndarray, k_max: int) -> Candidates:
    b = x.shape[0]
    r, c = np.nonzero(mask)
    v = x[r, c]
    found = np.bincount(r, minlength=b)
    # keep the k_max brightest of each row
    order = np.lexsort((-v, r))
    start = np.concatenate([[0], np.cumsum(found)[:-1]])
    rank = np.empty(r.size, dtype=int)
    rank[order] = np.arange(r.size) - start[r[order]]
    keep = rank < k_max
    r, c, v = r[keep], c[keep], v[keep]
    count = np.bincount(r, minlength=b)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    slot = np.arange(r.size) - start[r]
    index = np.full((b, k_max), -1, dtype=np.intp)
    value = np.full((b, k_max), np.nan)
    index[r, slot] = c
    value[r, slot] = v
    return Candidates(index=index, value=value, count=count, found=found)


def detect(x: np.ndarray, high: float = HIGH, valley: float = VALLEY, k_max: int = K_MAX) -> Candidates:
    """Physical peaks of prepared images x (B, N): Eq. 24 five-pixel maxima, three-pixel fallback."""
    x = np.asarray(x, dtype=float)
    thr = high * np.max(x, axis=1)
    m5 = _merge(x, _local_max(x, 2, thr), valley)
    few = m5.sum(axis=1) < 3
    if np.any(few):
        m3 = _merge(x[few], _local_max(x[few], 1, thr[few]), valley)
        m5[few] = m3
    return _pack(x, m5, k_max)
