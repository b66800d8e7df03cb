"""Benchmark: PPE latency and throughput, and batched Gauss-Newton NLSQ against scipy.

In one process on this machine (medians over repeats): per-image latency of
``estimate`` and batched throughput of ``estimate_batch`` for every method on a
400-image survey; then the Gaussian NLSQ against ``scipy.optimize.least_squares``
on the same model (Eq. 37 with the Table 2 ties, same pixels, same starts, same
images), with the accuracy of both.

Targets: peak + centroid + linear phase + NLSQ over a 400-image survey in
under 1 s together; NLSQ at least 10x faster than the scipy baseline.

    python benchmarks/ppe_speed.py [--repeats 7] [--latency-images 100]
"""

from __future__ import annotations

import argparse
import os
import statistics

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _timing import median_time  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from sail_rig.optics import SensorParams, angle_between, render, solve_sun_vector  # noqa: E402
from sail_rig.ppe import METHODS, estimate, estimate_batch  # noqa: E402
from sail_rig.ppe import nlsq as _nlsq  # noqa: E402
from sail_rig.ppe.estimate import front_end  # noqa: E402
from sail_rig.survey import ring_grid, weighted_stats  # noqa: E402


def scipy_fit(x, pix, start, cls, spacing, sigma, half_width):
    """The same Gaussian Eq. 37 fit, one image at a time, by scipy.optimize.least_squares."""
    sx, sy = spacing
    t_all = _nlsq._T
    out = np.empty_like(start)
    for i in range(x.shape[0]):
        t = t_all[max(cls[i], 0)]
        nfree = 4 if cls[i] <= 0 else 3
        t = t[:, :nfree]
        ms0 = np.array([start[i, 0], start[i, 0] + sx, start[i, 1], start[i, 1] + sy])
        near = np.any(np.abs(pix[None, :] - ms0[:, None]) <= half_width, axis=0)
        px, y = pix[near], x[i, near]

        def parts(lam):
            ms = np.array([lam[-2], lam[-2] + sx, lam[-1], lam[-1] + sy])
            d = px[None, :] - ms[:, None]
            g = np.exp(-0.5 * (d / sigma) ** 2)
            return g, -d / sigma**2 * g, t @ lam[:nfree]

        def fun(lam):
            g, _, a = parts(lam)
            return a @ g - y

        def jac(lam):
            g, dg, a = parts(lam)
            ja = (t.T @ g).T
            jx = -(a[0] * dg[0] + a[1] * dg[1])
            jy = -(a[2] * dg[2] + a[3] * dg[3])
            return np.column_stack([ja, jx, jy])

        g0, _, _ = parts(np.concatenate([np.ones(nfree), start[i]]))
        a0 = np.linalg.lstsq((t.T @ g0).T, y, rcond=None)[0]
        sol = least_squares(fun, np.concatenate([a0, start[i]]), jac=jac, method="lm")
        out[i] = sol.x[-2:]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--latency-images", type=int, default=100)
    args = ap.parse_args()

    p = SensorParams()
    g = ring_grid(400)
    s0 = g.sun_vectors
    imgs = render(p, s0, np.random.default_rng(1))
    for m in METHODS:  # warm up: tables, sigma, caches
        estimate_batch(imgs[:8], p, m)

    print(f"PPE speed, one process, {os.cpu_count()} cores on the machine, OMP/BLAS threads = 1; medians")
    print(f"{'method':14s} {'batch 400 [ms]':>15s} {'images/s':>10s} {'latency [us]':>13s}")
    total = 0.0
    for m in METHODS:
        tb = median_time(lambda: estimate_batch(imgs, p, m), args.repeats)
        sub = imgs[: args.latency_images]
        lat = median_time(lambda: [estimate(im, p, m) for im in sub], max(3, args.repeats // 2)) / len(sub)
        if m != "nlsq_model":
            total += tb
        print(f"{m:14s} {tb * 1e3:15.1f} {len(imgs) / tb:10.0f} {lat * 1e6:13.0f}")
    print(f"peak + centroid + linear_phase + nlsq over 400 images: {total * 1e3:.0f} ms "
          f"(target < 1000 ms) {'PASS' if total < 1.0 else 'FAIL'}")

    # NLSQ (batched Gauss-Newton) against scipy.optimize.least_squares
    fe = front_end(imgs, p, "nlsq")
    assert fe.good.all()
    lo, hi = p.pixel_range
    pix = np.arange(lo, hi, dtype=float)
    sigma = _nlsq.gaussian_sigma(p)
    spacing = p.pair_spacing_px
    tmpl = _nlsq.GaussianTemplate(sigma)

    def ours():
        return _nlsq.gauss_newton(fe.x, pix, fe.start, fe.image_class, spacing, tmpl).m1

    # interleaved, so that both see the same load on a shared machine; median of per-repeat ratios
    n_sp = max(3, args.repeats // 2)
    t_fit, t_full, t_sp, r_fit, r_full = [], [], [], [], []
    for _ in range(n_sp):
        tf = median_time(ours, 3)
        tw = median_time(lambda: estimate_batch(imgs, p, "nlsq"), 3)
        ts = median_time(lambda: scipy_fit(fe.x, pix, fe.start, fe.image_class, spacing, sigma,
                                           _nlsq.FIT_HALF_WIDTH), 1)
        t_fit.append(tf), t_full.append(tw), t_sp.append(ts)
        r_fit.append(ts / tf), r_full.append(ts / tw)
    t_fit, t_full, t_sp = (statistics.median(v) for v in (t_fit, t_full, t_sp))
    ratio_fit, ratio_full = statistics.median(r_fit), statistics.median(r_full)
    m_ours = ours()
    m_sp = scipy_fit(fe.x, pix, fe.start, fe.image_class, spacing, sigma, _nlsq.FIT_HALF_WIDTH)

    def err(m1):
        m = np.stack([m1[:, 0], m1[:, 0] + spacing[0], m1[:, 1], m1[:, 1] + spacing[1]], axis=1)
        s, ok = solve_sun_vector(p, m)
        return weighted_stats(np.degrees(angle_between(s, s0)), g.weights, ok)

    e_o, e_s = err(m_ours), err(m_sp)
    print("\nGaussian NLSQ, 400 images, same model/pixels/starts:")
    print(f"  batched Gauss-Newton ({_nlsq.ITERATIONS} iterations): fit {t_fit * 1e3:.1f} ms, "
          f"whole estimate_batch {t_full * 1e3:.1f} ms; mean error {e_o.mean:.5f} deg, max {e_o.max:.4f}")
    print(f"  scipy least_squares (lm, analytic Jacobian): {t_sp * 1e3:.0f} ms; mean error {e_s.mean:.5f} deg, "
          f"max {e_s.max:.4f}")
    print(f"  largest peak difference between the two: {np.abs(m_ours - m_sp).max():.2e} px")
    print(f"  speed-up: {ratio_fit:.0f}x fit-for-fit, {ratio_full:.0f}x counting our whole pipeline "
          f"(target >= 10x) {'PASS' if ratio_fit >= 10 else 'FAIL'}")
    print("  (the scipy times cover its fit only: it needs the same front end as ours on top)")


if __name__ == "__main__":
    main()
