"""Calibration benchmark: accuracy against a known truth, wall time, evaluations, scipy cross-check.

    python benchmarks/calibration.py [--method nlsq] [--no-realism]

A simulated unit (its own h, rho, psi, phi and a misaligned mount) is surveyed on the
400-point ring grid (joints of the nominal plan, 0.002 deg stage repeatability) and
calibrated; a second survey at other points (``ring_grid(az_offset=0.5)``) is then
solved with the calibrated model and compared with the truth.  Once on paper-model
images, once on the simulated sensor with its realism effects (``sim_backends``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sail_rig import calibration as C  # noqa: E402
from sail_rig.estimation import TEMPLATE, estimate_peaks, ppe_available  # noqa: E402
from sail_rig.kinematics import joints_for_sun, sun_vector_from_joints  # noqa: E402
from sail_rig.optics import angle_between, forward_peaks, render, solve_sun_vector  # noqa: E402
from sail_rig.survey import ring_grid, weighted_stats  # noqa: E402
from sim_backends.sensor_physics import SensorPhysics  # noqa: E402
from sim_backends.world import TrueUnit  # noqa: E402


def survey(unit: TrueUnit, az_offset: float, seed: int, realism: bool):
    grid = ring_grid(400, az_offset=az_offset)
    rng = np.random.default_rng(seed)
    theta = joints_for_sun(grid.sun_vectors)
    actual = theta + np.radians(0.002) * rng.standard_normal(theta.shape)
    s_true = sun_vector_from_joints(actual, unit.lab)
    if realism:
        phys = SensorPhysics(unit.params, unit.realism)
        images = np.stack([phys.expose(s, rng).image for s in s_true])
    else:
        images = render(unit.params, s_true, rng=rng)
    return grid, np.degrees(theta), s_true, images


def run_case(unit: TrueUnit, realism: bool, method: str) -> dict:
    grid, joints, _, images = survey(unit, 0.0, 11, realism)
    t0 = time.perf_counter()
    cal = C.calibrate(joints, images, method=method, weights=grid.weights, name="benchmark")
    wall = time.perf_counter() - t0
    g2, j2, s2, im2 = survey(unit, 0.5, 12, realism)
    prior = forward_peaks(cal.sensor, sun_vector_from_joints(np.radians(j2), cal.lab)) if method == TEMPLATE else None
    pk = estimate_peaks(im2, cal.sensor, method, prior_peaks=prior)
    s_est, ok = solve_sun_vector(cal.sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    ok &= pk.valid
    err = np.degrees(angle_between(np.where(ok[:, None], s_est, s2), s2))
    acc = weighted_stats(err, g2.weights, ok)
    # Cross-check the optimum with scipy on the same residuals (final peaks, samples used),
    # an independent minimisation from the same prior (Table 1, nominal mount).
    prob = C.Problem(cal.peaks[cal.used], np.radians(joints[cal.used]), cal.sensor.replace())
    x_prior = C.params_vector(C.SensorParams(), C.LabParams())

    def fun(z):
        return prob.residuals(x_prior + z * C.SCALE)[0]

    t1 = time.perf_counter()
    ls = least_squares(fun, np.zeros(12), method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    t_ls = time.perf_counter() - t1
    se = np.array([cal.stderr[k] for k in C.PARAM_NAMES])
    dev = np.abs(x_prior + ls.x * C.SCALE - cal.vector) / se
    truth = C.params_vector(unit.params, unit.lab)
    return {"cal": cal, "wall": wall, "acc": acc, "dev": dev, "ls_nfev": ls.nfev, "t_ls": t_ls,
            "z_truth": (cal.vector - truth) / se}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default=None, help="peak method (default nlsq, or template without ppe)")
    ap.add_argument("--no-realism", action="store_true")
    args = ap.parse_args()
    method = args.method or ("nlsq" if ppe_available() else TEMPLATE)
    cases = [("paper-model images", TrueUnit.paper_model(), False, 0.015)]
    if not args.no_realism:
        cases.append(("simulated sensor (realism effects)", TrueUnit(), True, 0.025))
    print(f"peak method: {method}")
    for label, unit, realism, limit in cases:
        r = run_case(unit, realism, method)
        cal, ev = r["cal"], r["cal"].evaluations
        print(f"\n== {label}")
        print(f"  accuracy vs truth on the evaluation survey: rms {r['acc'].rms:.4f} deg, weighted mean "
              f"{r['acc'].mean:.4f}, max {r['acc'].max:.4f}, n_valid {r['acc'].n_valid}  "
              f"(limit {limit} deg: {'PASS' if r['acc'].rms <= limit else 'FAIL'})")
        print(f"  calibration wall time {r['wall']:.2f} s for 400 samples incl. {ev['peak_estimates']} peak "
              f"estimates ({cal.iterations} rounds) (limit 10 s: {'PASS' if r['wall'] <= 10 else 'FAIL'})")
        print(f"  evaluations: global (GN_CRS2_LM) {ev['global']}, local (LD_LBFGS) {ev['local']} in "
              f"{ev['local_rounds']} polish rounds, {ev['jacobians']} extra Jacobians; residual rms "
              f"{cal.rms_error_deg:.4f} deg, {cal.n_used} used / {cal.n_rejected} rejected; converged {cal.converged}")
        print(f"  scipy least_squares (trf) from the prior: differs from nlopt's optimum by at most {r['dev'].max():.2e} standard errors "
              f"({r['ls_nfev']} evaluations, {r['t_ls']:.2f} s)")
        print("  parameters vs truth, in standard errors: "
              + ", ".join(f"{k} {z:+.1f}" for k, z in zip(C.PARAM_NAMES, r["z_truth"])))
        pairs = cal.strong_pairs
        print(f"  strongly correlated pairs: {', '.join(f'{a}/{b} {c:+.4f}' for a, b, c in pairs) or 'none'}")


if __name__ == "__main__":
    main()
