"""Image-model calibration: the optics that shape the image, fitted to a survey's own images.

The 12 parameters of Eq. 51 say where the peaks are; the peak estimators also need
to know what a peak looks like (the model template, the Gaussian's sigma, the linear
phase's reference pattern) and how far apart the two peaks of a pair are (Eq. 26,
which ties them in NLSQ and linear phase).  Those come from optics the calibration of
Eq. 51 cannot see: the slit half-width ``w``, the slit separations ``d_x``/``d_y``,
the apparent radius of the light source ``xi_max`` (a lamp behind an iris is not
the sun), the slits' relative amplitudes and the background left in a prepared
image.  This module fits them to the survey's images.

Model of prepared image i near its peaks (pixels n within ``HALF_WIDTH_PX``)::

    f_i(n) = sum_s a_is G(n - m_is; w, xi_max) + c_i
    m_i = (cx_i - S_x/2, cx_i + S_x/2, cy_i - S_y/2, cy_i + S_y/2)

G is the illumination model's pixel response (Eqs. 12-22, ``optics.slit_response``).
Per image: the pair centres cx, cy, four amplitudes and a pedestal c (7 numbers);
shared by all images: w, S_x, S_y (and xi_max).  The pair spacings give the slit
separations through Eq. 26 with the calibrated psi: ``d_y = S_x dT cos(psi) / 2``,
``d_x = S_y dT sin(psi) / 2``.  The images used are those whose four peaks are all
at least ``MIN_SEPARATION_PX`` apart (each amplitude its own), seeded at the
calibrated directions (Eq. 51's peaks), so every peak's identity is known.

Solver: Gauss-Newton (Levenberg-Marquardt damped) on all images at once, the
per-image parameters eliminated by a Schur complement (batched 7x7 solves), so one
iteration costs a few table look-ups per fitted pixel.  The response's dependence on
w and xi_max is a quadratic interpolation between tables at nodes about the current
values (``ResponseFamily``: 3 tables for w, 6 with xi_max; ~0.2 s each, built once
per fit and re-centred only when the fit walks off them), so no table is built per
evaluation and the derivatives are analytic.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .optics import SensorParams, slit_response

HALF_WIDTH_PX = 6.0  # pixels fitted about each peak
MIN_SEPARATION_PX = 7.0  # images whose peaks of the two axes come closer are not used
DELTA_W_REL = 0.03  # family nodes at w0 (1 +- this)
DELTA_XI_REL = 0.2  # and xi0 (1 +- this)
# Re-centre the family when the fit leaves its nodes (inside them the quadratic interpolation
# is within 5e-5 of the peak of an exact table, 1/200 of the noise of one pixel).
RECENTRE = 1.0
MAX_ITER = 40
MIN_IMAGES = 30
OUTLIER_FACTOR = 4.0  # images whose rms misfit exceeds this times the median are left out
N_LOCAL = 7  # cx, cy, a1..a4, c


class ImageModelError(ValueError):
    """The images cannot support an image-model fit (too few usable images, no convergence)."""


@dataclass
class ResponseFamily:
    """Pixel responses at nodes in (w, xi_max) about (w0, xi0): G and its derivatives anywhere
    near them by quadratic interpolation (with one cross term when xi_max is free)."""

    base: SensorParams
    fit_xi: bool
    tables: dict = field(default_factory=dict)  # (i, j) node offsets -> SlitResponse
    build_s: float = 0.0

    def __post_init__(self):
        t0 = time.perf_counter()
        nodes = [(0, 0), (1, 0), (-1, 0)] + ([(0, 1), (0, -1), (1, 1)] if self.fit_xi else [])
        for i, j in nodes:
            self.tables[(i, j)] = slit_response(self.base.replace(w=self.w0 * (1 + i * DELTA_W_REL),
                                                                  xi_max=self.xi0 * (1 + j * DELTA_XI_REL)))
        self.build_s = time.perf_counter() - t0

    @property
    def w0(self) -> float:
        return self.base.w

    @property
    def xi0(self) -> float:
        return self.base.xi_max

    @property
    def n_tables(self) -> int:
        return len(self.tables)

    def uv(self, w: float, xi: float) -> tuple[float, float]:
        return (w / self.w0 - 1) / DELTA_W_REL, ((xi / self.xi0 - 1) / DELTA_XI_REL if self.fit_xi else 0.0)

    def serves(self, p: SensorParams, w: float, xi: float, margin: float = RECENTRE) -> bool:
        """True when this family models ``p``'s response at (w, xi) without re-centring."""
        b = self.base
        same = all(getattr(p, k) == getattr(b, k) for k in ("n_glass", "lambda0", "pixel_pitch", "p_max", "supersample"))
        u, v = self.uv(w, xi)
        return (same and abs(p.h / b.h - 1) < 1e-4 and abs(u) <= margin and abs(v) <= margin
                and (self.fit_xi or xi == self.xi0))

    def __call__(self, d, slopes: bool = True):
        """Node values and slopes at d: dict node -> (G, dG/dd) (slopes None unless asked)."""
        return {k: (t(d), t.derivative(d) if slopes else None) for k, t in self.tables.items()}

    def value(self, d, u: float, v: float):
        """G alone (no derivatives) at (u, v) node spacings."""
        return self.combine(self(d, slopes=False), u, v, slopes=False)[0]

    def combine(self, nodes, u: float, v: float, slopes: bool = True):
        """(G, dG/dd, dG/du, dG/dv) from the node look-ups at (u, v) node spacings."""
        out = []
        for q in ((0, 1) if slopes else (0,)):
            g00, gp, gm = nodes[(0, 0)][q], nodes[(1, 0)][q], nodes[(-1, 0)][q]
            a1, a2 = 0.5 * (gp - gm), 0.5 * (gp - 2 * g00 + gm)
            val = g00 + u * a1 + u * u * a2
            du = a1 + 2 * u * a2
            if self.fit_xi:
                gq, gn, gpp = nodes[(0, 1)][q], nodes[(0, -1)][q], nodes[(1, 1)][q]
                b1, b2 = 0.5 * (gq - gn), 0.5 * (gq - 2 * g00 + gn)
                c = gpp - gp - gq + g00
                val = val + v * b1 + v * v * b2 + u * v * c
                du = du + v * c
                dv = b1 + 2 * v * b2 + u * c
            else:
                dv = np.zeros_like(val)
            out.append((val, du, dv))
        if not slopes:
            g, g_u, g_v = out[0]
            return g, None, g_u, g_v
        (g, g_u, g_v), (dg, _, _) = out
        return g, dg, g_u, g_v


@dataclass
class ImageModelFit:
    """The fitted optics (SI) and the record of the fit."""

    w: float
    d_x: float
    d_y: float
    xi_max: float
    amplitudes: tuple[float, float, float, float]  # x1, x2, y1, y2, mean 1
    background: float  # pedestal in units of the peak (median over the images used; 0 for float images)
    spacing_px: tuple[float, float]  # the pair spacings the images show (S_x, S_y, pixels; Eq. 26)
    stderr: dict  # name -> SI standard error (and "spacing_x_px", "spacing_y_px")
    fit_xi: bool
    n_images: int
    n_rejected: int
    rms_residual: float  # rms misfit over the fitted pixels, units of the peak
    iterations: int
    converged: bool
    message: str
    table_builds: int
    wall_time_s: float
    family: ResponseFamily | None = field(default=None, repr=False)

    @property
    def optics(self) -> dict:
        """The SensorParams fields this fit sets."""
        a = self.amplitudes
        return {"w": self.w, "d_x": self.d_x, "d_y": self.d_y, "xi_max": self.xi_max,
                "amp_x1": a[0], "amp_x2": a[1], "amp_y1": a[2], "amp_y2": a[3], "background": self.background}

    def apply(self, p: SensorParams) -> SensorParams:
        """``p`` with the fitted optics; the slit separations from the fitted pair spacings and
        ``p``'s own psi (Eq. 26), so that a psi calibrated later keeps the spacings the images show."""
        return p.replace(**{**self.optics, **separations(self.spacing_px, p)})

    def to_dict(self) -> dict:
        return {"optics": self.optics, "spacing_px": list(self.spacing_px), "stderr": dict(self.stderr),
                "fit_sun_radius": self.fit_xi,
                "n_images": self.n_images, "n_rejected": self.n_rejected, "rms_residual": self.rms_residual,
                "iterations": self.iterations, "converged": self.converged, "message": self.message,
                "table_builds": self.table_builds, "wall_time_s": self.wall_time_s}


def separations(spacing_px, p: SensorParams) -> dict:
    """d_x, d_y (m) giving the pair spacings ``spacing_px`` (S_x, S_y) at p's psi and pitch (Eq. 26)."""
    sx, sy = spacing_px
    return {"d_y": float(sx * p.pixel_pitch * math.cos(p.psi) / 2), "d_x": float(sy * p.pixel_pitch * math.sin(p.psi) / 2)}


def usable_images(seed_peaks, params: SensorParams, min_separation_px: float = MIN_SEPARATION_PX) -> np.ndarray:
    """(n,) True where all four seed peaks are on the array and the two pairs' peaks are apart."""
    m = np.asarray(seed_peaks, dtype=float)
    lo, hi = params.pixel_range
    ok = np.all(np.isfinite(m), axis=1)
    mm = np.where(ok[:, None], m, 0.0)
    ok &= np.all((mm >= lo + 2) & (mm <= hi - 3), axis=1)
    cross = np.abs(mm[:, :2, None] - mm[:, None, 2:]).min(axis=(1, 2))
    return ok & (cross >= min_separation_px)


def _positions(cx, cy, sx, sy):
    return np.stack([cx - 0.5 * sx, cx + 0.5 * sx, cy - 0.5 * sy, cy + 0.5 * sy], axis=1)


def fit_image_model(images, params: SensorParams, seed_peaks, *, fit_xi: bool = True,
                    family: ResponseFamily | None = None, max_iter: int = MAX_ITER,
                    half_width_px: float = HALF_WIDTH_PX, min_separation_px: float = MIN_SEPARATION_PX,
                    tol: float = 1e-7) -> ImageModelFit:
    """Fit w, S_x, S_y (-> d_x, d_y), xi_max (``fit_xi``), slit amplitudes and background.

    ``images`` (n, N) as read; ``params`` the current (calibrated) sensor, whose w, xi_max and
    spacings start the fit and whose psi turns spacings into separations; ``seed_peaks``
    (n, 4) where each image's peaks are expected (Eq. 51 at the calibrated directions).
    ``family`` from an earlier fit is reused when it still serves.  Raises ImageModelError
    when fewer than ``MIN_IMAGES`` images are usable.
    """
    from .ppe.nlsq import fit_pixels
    from .ppe.prepare import prepare_image, screen

    t0 = time.perf_counter()
    raw = np.asarray(images)
    seed = np.asarray(seed_peaks, dtype=float)
    if raw.ndim != 2 or raw.shape[1] != params.n_pixels or seed.shape != (raw.shape[0], 4):
        raise ValueError(f"images (n, {params.n_pixels}) and seed peaks (n, 4) expected, got {raw.shape}, {seed.shape}")
    x_all = prepare_image(raw)
    use = usable_images(seed, params, min_separation_px) & (screen(raw, x_all) == "")
    if use.sum() < MIN_IMAGES:
        raise ImageModelError(f"{int(use.sum())} images with four separated peaks; the image model needs "
                              f"at least {MIN_IMAGES}")
    idx_all = np.flatnonzero(use)
    lo, hi = params.pixel_range
    pixels = np.arange(lo, hi, dtype=float)
    xi_start = params.xi_max
    builds = 0
    if family is None or not family.serves(params, params.w, xi_start) or family.fit_xi != fit_xi:
        family = ResponseFamily(params, fit_xi)
        builds += family.n_tables
    sx, sy = params.pair_spacing_px
    q = 4 if fit_xi else 3  # globals: w/w0, S_x, S_y, (xi/xi0)

    def setup(idx):
        pix, data, mask = fit_pixels(x_all[idx], pixels, seed[idx], half_width_px)
        return pix, data, mask.astype(float)

    def model(state, pix, mask):
        cx, cy, amp, c, w, sx_, sy_, xi = state
        m = _positions(cx, cy, sx_, sy_)
        d = pix[:, None, :] - m[:, :, None]  # (B, 4, P)
        u, v = family.uv(w, xi)
        g, dg, g_u, g_v = family.combine(family(d), u, v)
        f = np.einsum("bsp,bs->bp", g, amp) + c[:, None]
        return f * mask, g, dg, g_u, g_v

    def run(idx, state, lam=1e-3):
        nonlocal family, builds
        pix, data, mask = setup(idx)
        b = idx.size
        cx, cy, amp, c, w, sx_, sy_, xi = state
        it, converged, message = 0, False, "iteration limit"
        f, g, dg, g_u, g_v = model(state, pix, mask)
        cost = np.sum((data - f) ** 2, axis=1)
        while it < max_iter:
            it += 1
            r = (data - f) * mask
            gm, dgm = g * mask[:, None, :], dg * mask[:, None, :]
            jl = np.empty((b, N_LOCAL, pix.shape[1]))
            jl[:, 0] = -(amp[:, 0, None] * dgm[:, 0] + amp[:, 1, None] * dgm[:, 1])
            jl[:, 1] = -(amp[:, 2, None] * dgm[:, 2] + amp[:, 3, None] * dgm[:, 3])
            jl[:, 2:6] = gm
            jl[:, 6] = mask
            jg = np.empty((b, q, pix.shape[1]))
            # globals: relative changes of w and xi_max (w -> w (1 + e)), so d u / d e = (w / w0) / DELTA_W_REL
            jg[:, 0] = np.einsum("bsp,bs->bp", g_u * mask[:, None, :], amp) * (w / family.w0 / DELTA_W_REL)
            jg[:, 1] = 0.5 * (amp[:, 0, None] * dgm[:, 0] - amp[:, 1, None] * dgm[:, 1])
            jg[:, 2] = 0.5 * (amp[:, 2, None] * dgm[:, 2] - amp[:, 3, None] * dgm[:, 3])
            if fit_xi:
                jg[:, 3] = np.einsum("bsp,bs->bp", g_v * mask[:, None, :], amp) * (xi / family.xi0 / DELTA_XI_REL)
            a_ = jl @ np.swapaxes(jl, 1, 2)
            bm = jl @ np.swapaxes(jg, 1, 2)
            cm = np.einsum("bip,bjp->ij", jg, jg)
            gl = np.einsum("bip,bp->bi", jl, r)
            gg = np.einsum("bip,bp->i", jg, r)
            di = np.arange(N_LOCAL)
            while True:
                ad = a_.copy()
                ad[:, di, di] *= 1 + lam
                ad[:, di, di] += 1e-12
                cd = cm.copy()
                cd[np.arange(q), np.arange(q)] *= 1 + lam
                ainv_b = np.linalg.solve(ad, bm)
                ainv_g = np.linalg.solve(ad, gl[:, :, None])[..., 0]
                s = cd - np.einsum("bki,bkj->ij", bm, ainv_b)
                rhs = gg - np.einsum("bki,bk->i", bm, ainv_g)
                dgl = np.linalg.solve(s, rhs)
                dl = ainv_g - ainv_b @ dgl
                w_n = w * (1 + dgl[0])
                xi_n = xi * (1 + dgl[3]) if fit_xi else xi
                trial = (cx + dl[:, 0], cy + dl[:, 1], amp + dl[:, 2:6], c + dl[:, 6], w_n,
                         sx_ + dgl[1], sy_ + dgl[2], xi_n)
                if not family.serves(params, w_n, xi_n):
                    family = ResponseFamily(params.replace(w=w_n, xi_max=xi_n), fit_xi)
                    builds += family.n_tables
                evaluated = model(trial, pix, mask)  # with the slopes: reused when accepted
                new_cost = np.sum((data - evaluated[0]) ** 2, axis=1)
                if new_cost.sum() < cost.sum() or lam > 1e6:
                    break
                lam *= 10.0
            if new_cost.sum() >= cost.sum():
                converged, message = True, "no further decrease"
                break
            cx, cy, amp, c, w, sx_, sy_, xi = trial
            step_pos = float(np.max(np.abs(dl[:, :2])))
            step_glob = float(np.max(np.abs(np.array([dgl[0], dgl[1] / 10, dgl[2] / 30] + ([dgl[3]] if fit_xi else [])))))
            cost = new_cost
            lam = max(lam * 0.3, 1e-7)
            f, g, dg, g_u, g_v = evaluated
            if step_glob < tol and step_pos < 1e-6:
                converged, message = True, "steps below tolerance"
                break
        state = (cx, cy, amp, c, w, sx_, sy_, xi)
        # Covariance of the globals: sigma^2 times the inverse of the undamped Schur complement.
        npix = mask.sum()
        sigma2 = float(cost.sum() / max(npix - b * N_LOCAL - q, 1))
        a_[:, di, di] += 1e-12
        s = cm - np.einsum("bki,bkj->ij", bm, np.linalg.solve(a_, bm))
        cov = sigma2 * np.linalg.pinv(s)
        rms_img = np.sqrt(cost / np.maximum(mask.sum(axis=1), 1))
        return state, it, converged, message, cov, rms_img, sigma2

    def start(idx):
        m = seed[idx]
        cx = 0.5 * (m[:, 0] + m[:, 1])
        cy = 0.5 * (m[:, 2] + m[:, 3])
        return (cx, cy, np.ones((idx.size, 4)), np.zeros(idx.size), params.w, sx, sy, xi_start)

    idx = idx_all
    state = start(idx)
    state, it1, conv, msg, cov, rms_img, sigma2 = run(idx, state)
    # Leave out images the model does not fit (a stray reflection, a misidentified peak) and refit.
    bad = rms_img > OUTLIER_FACTOR * np.median(rms_img)
    n_rej = int(bad.sum())
    iters = it1
    if n_rej and idx.size - n_rej >= MIN_IMAGES:
        keep = ~bad
        idx = idx[keep]
        cx, cy, amp, c, w, sx_, sy_, xi = state
        state = (cx[keep], cy[keep], amp[keep], c[keep], w, sx_, sy_, xi)
        state, it2, conv, msg, cov, rms_img, sigma2 = run(idx, state)
        iters += it2
    cx, cy, amp, c, w, sx_, sy_, xi = state
    psi, dt = params.psi, params.pixel_pitch
    sep = separations((sx_, sy_), params)
    d_x, d_y = sep["d_x"], sep["d_y"]
    ratios = amp / amp.mean(axis=1, keepdims=True)
    amps = np.median(ratios, axis=0)
    amps = amps / amps.mean()
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    stderr = {"w": float(se[0] * w), "d_y": float(se[1] * dt * abs(math.cos(psi)) / 2),
              "d_x": float(se[2] * dt * abs(math.sin(psi)) / 2)}
    stderr["xi_max"] = float(se[3] * xi) if fit_xi else 0.0
    stderr["spacing_x_px"], stderr["spacing_y_px"] = float(se[1]), float(se[2])
    if not (np.isfinite(w) and w > 0 and np.isfinite(xi) and xi > 0 and np.all(np.isfinite(amps))):
        raise ImageModelError(f"the image-model fit diverged (w = {w!r}, xi_max = {xi!r})")
    return ImageModelFit(w=float(w), d_x=d_x, d_y=d_y, xi_max=float(xi),
                         amplitudes=tuple(float(a) for a in amps),
                         background=float(np.median(c)) if np.issubdtype(raw.dtype, np.integer) else 0.0,
                         spacing_px=(float(sx_), float(sy_)), stderr=stderr,
                         fit_xi=fit_xi, n_images=int(idx.size), n_rejected=n_rej,
                         rms_residual=float(np.sqrt(np.mean(rms_img ** 2))), iterations=iters, converged=bool(conv),
                         message=msg, table_builds=builds, wall_time_s=time.perf_counter() - t0, family=family)
