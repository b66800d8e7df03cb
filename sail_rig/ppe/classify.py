"""Physical -> logical peaks (Eq. 27), including three-peak images (Table 2 classes).

Every choice of an x pair (i, j) and a y pair (k, l) among the candidates is
scored by Eq. 27 (spacing errors, in pixels squared, against the signed pair
spacings of Eq. 26 from the *current* psi) plus ``unexplained`` for each
candidate that the choice leaves unused. The pairs may share one physical
peak (a three-peak image: one physical peak serves two logical ones), never
two. A spurious peak (a reflection, albedo) is then left out because using it
breaks a spacing; a choice whose spacing misses by more than ``tol_px`` is not
a pairing at all. Vectorised over the batch: the ``n_best`` best-spaced pairs
of each axis are combined, (B, n_best, n_best) scores.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optics import SensorParams

TOL_PX = 3.0  # largest accepted spacing error of a pair, pixels
UNEXPLAINED = 4.0  # score of a candidate left unused, pixels^2
N_BEST = 6  # best-spaced pairs per axis that are combined

# (x index, y index) -> Table 2 class: x1=0, x2=1, y1=2, y2=3 logical slots
_SHARED_CLASS = {(0, 2): 1, (1, 2): 2, (0, 3): 3, (1, 3): 4}


@dataclass(frozen=True)
class Pairing:
    slot: np.ndarray  # (B, 4) candidate slot of x1, x2, y1, y2 (-1 when not ok)
    image_class: np.ndarray  # (B,) Table 2 class, -1 when not ok
    cost: np.ndarray  # (B,) Eq. 27 score (inf when not ok)
    ok: np.ndarray  # (B,)


def classify(pos: np.ndarray, present: np.ndarray, params: SensorParams,
             tol_px: float = TOL_PX, unexplained: float = UNEXPLAINED, n_best: int = N_BEST) -> Pairing:
    """Map candidates (B, K) (positions in pixels, left to right) onto logical peaks."""
    pos = np.where(present, pos, 0.0)
    b, k = pos.shape
    if b == 0:
        return Pairing(slot=np.zeros((0, 4), dtype=int), image_class=np.zeros(0, dtype=int),
                       cost=np.zeros(0), ok=np.zeros(0, dtype=bool))
    sx, sy = params.pair_spacing_px
    d = pos[:, None, :] - pos[:, :, None]  # d[b, i, j] = pos_j - pos_i
    pair_ok = present[:, :, None] & present[:, None, :] & ~np.eye(k, dtype=bool)
    ex = np.where(pair_ok & (np.abs(d - sx) <= tol_px), (d - sx) ** 2, np.inf)
    ey = np.where(pair_ok & (np.abs(d - sy) <= tol_px), (d - sy) ** 2, np.inf)
    # the few best-spaced candidate pairs of each axis (a spurious peak adds pairs,
    # rarely well spaced ones); then every combination of those
    top = min(n_best, k * k)
    xi = np.argpartition(ex.reshape(b, -1), top - 1, axis=1)[:, :top]  # (B, top) flat (i, j)
    yi = np.argpartition(ey.reshape(b, -1), top - 1, axis=1)[:, :top]
    exv = np.take_along_axis(ex.reshape(b, -1), xi, axis=1)
    eyv = np.take_along_axis(ey.reshape(b, -1), yi, axis=1)
    i, j = np.divmod(xi, k)
    kk, ll = np.divmod(yi, k)
    # shared physical peaks between x pair (i, j) and y pair (kk, ll): (B, top, top)
    shared = ((i[:, :, None] == kk[:, None, :]).astype(int) + (i[:, :, None] == ll[:, None, :])
              + (j[:, :, None] == kk[:, None, :]) + (j[:, :, None] == ll[:, None, :]))
    n_present = present.sum(axis=1)
    cost = exv[:, :, None] + eyv[:, None, :] + unexplained * (n_present[:, None, None] - (4 - shared))
    cost = np.where(shared <= 1, cost, np.inf).reshape(b, -1)
    best = np.argmin(cost, axis=1)
    rows = np.arange(b)
    c = cost[rows, best]
    ok = np.isfinite(c)
    bx, by = np.divmod(best, top)
    slot = np.stack([i[rows, bx], j[rows, bx], kk[rows, by], ll[rows, by]], axis=1)
    cls = np.zeros(b, dtype=int)
    for (xs, ys), cl in _SHARED_CLASS.items():
        cls[slot[:, xs] == slot[:, ys]] = cl
    slot[~ok] = -1
    cls[~ok] = -1
    return Pairing(slot=slot, image_class=cls, cost=c, ok=ok)


def off_array_pairing(pos: np.ndarray, present: np.ndarray, params: SensorParams,
                      tol_px: float = TOL_PX) -> np.ndarray:
    """(B,) True where the candidates pair up only if one logical peak lies off the array.

    For images with no pairing: three candidates, one pair complete among them,
    and the third whose partner (at the signed spacing) falls
    beyond an end of the array. Such an image is reported as "peak off array".
    """
    lo, hi = params.pixel_range
    sx, sy = params.pair_spacing_px
    out = np.zeros(pos.shape[0], dtype=bool)
    for b in range(pos.shape[0]):
        c = pos[b][present[b]]
        if c.size != 3:  # one complete pair and the lone peak of the other
            continue
        d = c[None, :] - c[:, None]
        for s_full, s_half in ((sx, sy), (sy, sx)):
            ii, jj = np.nonzero(np.abs(d - s_full) <= tol_px)
            for i, j in zip(ii, jj):
                rest = np.delete(c, [i, j])
                partner = np.concatenate([rest + s_half, rest - s_half])
                if np.any((partner < lo - 0.5) | (partner > hi - 0.5)):
                    out[b] = True
                    break
            if out[b]:
                break
    return out
