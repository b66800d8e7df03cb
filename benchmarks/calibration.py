"""Calibration benchmark: a population of simulated units, each calibrated and checked against
its truth on a second survey; plus, on the reference unit, wall time and a scipy cross-check.

    python benchmarks/calibration.py [--units 20] [--seed 1] [--method nlsq] [--no-off] [--json]

Population.  ``--units`` units are drawn with the simulator's tolerances
(``sim_backends.unit.draw_unit``: optics, slits, construction, mounting, encoders, lamp).  Each
is surveyed twice through the motion model and the sensor physics (``simulate_survey``: the
400-point ring grid, then the evaluation grid at half-step azimuths), calibrated from the first
survey (image model on), and evaluated on the second against the truth:

* model error: the angle between the true sun vector and what the calibrated model makes of the
  true peaks (no estimator noise), solid-angle-weighted rms over the evaluation survey, and max;
* end to end: the sun vector from the evaluation images by the calibration's peak method (and
  the model-template NLSQ) with the calibrated sensor, weighted mean error against the truth.

Twice per unit: the unit seen through the paper's model (``as_paper_model``: Table 1 optics, the
paper's noise, perfect encoders, the sun) and the imperfect unit itself; for the imperfect unit
also with ``--image-model off`` (unless ``--no-off``), the project's behaviour before it.
Prints median, 90th percentile and worst, and the share of fits that did not converge.

Targets (issue 13), imperfect units: model error median <= 0.010 deg, 90th percentile
<= 0.015 deg; non-converged share 0.  (The end-to-end figures are printed against the same
numbers, for information.)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sail_rig import calibration as C  # noqa: E402
from sail_rig.optics import angle_between, solve_sun_vector  # noqa: E402
from sail_rig.ppe import METHODS, estimate_batch  # noqa: E402
from sail_rig.survey import weighted_stats  # noqa: E402
from sim_backends.survey_sim import simulate_survey  # noqa: E402
from sim_backends.unit import TrueUnit, draw_unit  # noqa: E402

TARGET_MEDIAN, TARGET_P90 = 0.010, 0.015


def evaluate(cal: C.Calibration, ev, method: str) -> dict:
    s_model, ok = solve_sun_vector(cal.sensor, ev.true_peaks)
    err = np.degrees(angle_between(np.where(ok[:, None], s_model, ev.sun_vector), ev.sun_vector))
    model = weighted_stats(err, ev.weights, ok)
    out = {"converged": bool(cal.converged), "model_rms_deg": model.rms, "model_max_deg": model.max,
           "calibration_rms_deg": cal.rms_error_deg, "wall_s": cal.wall_time_s}
    for m in dict.fromkeys((method, "nlsq_model")):
        r = estimate_batch(ev.images, cal.sensor, m)
        e = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, ev.sun_vector), ev.sun_vector))
        st = weighted_stats(e, ev.weights, r.valid)
        out[f"{m}_mean_deg"], out[f"{m}_n_valid"] = st.mean, st.n_valid
    return out


def one_unit(k: int, seed: int, method: str, with_off: bool) -> dict:
    unit = draw_unit(np.random.default_rng(seed + k))
    res = {}
    cases = [("paper", unit.as_paper_model(), True), ("imperfect", unit, True)]
    if with_off:
        cases.append(("imperfect_off", unit, False))
    surveys = {}
    for label, u, image_model in cases:
        key = "paper" if label == "paper" else "imperfect"
        if key not in surveys:
            surveys[key] = (simulate_survey(u, seed=10_000 + 2 * k), simulate_survey(u, az_offset=0.5, seed=10_001 + 2 * k))
        cs, ev = surveys[key]
        try:
            cal = C.calibrate(cs.joints_deg, cs.images, method=method, weights=cs.weights, image_model=image_model,
                              budget=False, name=f"unit {k}")
        except C.CalibrationError as exc:
            res[label] = {"converged": False, "error": str(exc)}
            continue
        res[label] = evaluate(cal, ev, method)
    return res


def summary(rows: list[dict], label: str, key: str) -> dict:
    vals = np.array([r[label][key] for r in rows if label in r and r[label].get(key) is not None], dtype=float)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "worst": float("nan"), "n": 0}
    return {"median": float(np.median(vals)), "p90": float(np.percentile(vals, 90)), "worst": float(vals.max()),
            "n": int(vals.size)}


def reference_unit_check(method: str) -> dict:
    """The reference unit: wall time, evaluations, and an independent scipy minimisation."""
    unit = TrueUnit()
    cs = simulate_survey(unit, seed=11)
    t0 = time.perf_counter()
    cal = C.calibrate(cs.joints_deg, cs.images, method=method, weights=cs.weights)
    wall = time.perf_counter() - t0
    prob = C.Problem(cal.peaks[cal.used], np.radians(cs.joints_deg[cal.used]), cal.sensor)
    x_prior = C.params_vector(C.SensorParams(), C.LabParams())
    t1 = time.perf_counter()
    ls = least_squares(lambda z: prob.residuals(x_prior + z * C.SCALE)[0], np.zeros(12), method="trf",
                       x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    t_ls = time.perf_counter() - t1
    se = np.array([cal.stderr[k] for k in C.PARAM_NAMES])
    dev = np.abs(x_prior + ls.x * C.SCALE - cal.vector) / se
    return {"wall_s": wall, "image_model_s": cal.image_model["wall_time_s"], "rounds": cal.iterations,
            "evaluations": cal.evaluations, "converged": cal.converged, "rms_deg": cal.rms_error_deg,
            "scipy_dev_stderr": float(dev.max()), "scipy_nfev": int(ls.nfev), "scipy_s": t_ls,
            "table_builds": cal.image_model["table_builds"]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=20, help="units drawn within the tolerances (default 20)")
    ap.add_argument("--seed", type=int, default=1, help="first unit seed")
    ap.add_argument("--method", default="nlsq", choices=METHODS, help="peak method of the calibration")
    ap.add_argument("--no-off", action="store_true", help="skip the image-model-off calibrations")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    ref = reference_unit_check(args.method)
    if not args.json:
        print(f"reference unit (TrueUnit()): calibration {ref['wall_s']:.2f} s wall ({ref['rounds']} peak rounds, "
              f"image model {ref['image_model_s']:.2f} s, {ref['table_builds']} response tables; limit 10 s: "
              f"{'PASS' if ref['wall_s'] <= 10 else 'FAIL'}), rms residual {ref['rms_deg']:.4f} deg, "
              f"converged {ref['converged']}")
        print(f"  scipy least_squares (trf) from the prior: differs from nlopt's optimum by at most "
              f"{ref['scipy_dev_stderr']:.2e} standard errors ({ref['scipy_nfev']} evaluations, {ref['scipy_s']:.2f} s)\n")
        print(f"population: {args.units} units from draw_unit (seeds {args.seed}..{args.seed + args.units - 1}), "
              f"peak method {args.method}; each calibrated on one survey, evaluated on another against the truth")
        print(f"{'unit':>4s}  {'model':^19s} {'model rms / ' + args.method + ' mean (deg)':^44s}")
        print(f"{'':4s}  {'paper':>9s}  {'':9s} {'imperfect':>10s}  {'':8s} {'image model off':>18s}")
    rows = []
    t0 = time.perf_counter()
    for k in range(args.units):
        r = one_unit(k, args.seed, args.method, not args.no_off)
        rows.append(r)
        if not args.json:
            def cell(lbl):
                x = r.get(lbl)
                if x is None:
                    return f"{'-':>20s}"
                if "error" in x:
                    return f"{'FAILED':>20s}"
                flag = "" if x["converged"] else "*"
                return f"{x['model_rms_deg']:8.4f} / {x[args.method + '_mean_deg']:.4f}{flag:1s}"
            print(f"{args.seed + k:4d}  {cell('paper')}  {cell('imperfect')}  {cell('imperfect_off')}", flush=True)
    elapsed = time.perf_counter() - t0
    labels = ["paper", "imperfect"] + ([] if args.no_off else ["imperfect_off"])
    keys = ["model_rms_deg", "model_max_deg", f"{args.method}_mean_deg", "nlsq_model_mean_deg", "calibration_rms_deg",
            "wall_s"]
    table = {lbl: {k: summary(rows, lbl, k) for k in keys} for lbl in labels}
    for lbl in labels:
        n_conv = sum(1 for r in rows if r.get(lbl, {}).get("converged"))
        table[lbl]["not_converged_share"] = 1 - n_conv / len(rows)
    imp = table["imperfect"]["model_rms_deg"]
    verdict = {"median_ok": imp["median"] <= TARGET_MEDIAN, "p90_ok": imp["p90"] <= TARGET_P90,
               "converged_ok": table["imperfect"]["not_converged_share"] == 0}
    if args.json:
        print(json.dumps({"reference_unit": ref, "units": rows, "summary": table, "verdict": verdict,
                          "elapsed_s": elapsed}, indent=1, default=float))
        return
    print(f"\n{'':28s} {'median':>8s} {'p90':>8s} {'worst':>8s}   (deg; {len(rows)} units, {elapsed:.0f} s)")
    names = {"model_rms_deg": "model error rms", "model_max_deg": "model error max",
             f"{args.method}_mean_deg": f"{args.method} mean vs truth", "nlsq_model_mean_deg": "nlsq_model mean vs truth",
             "calibration_rms_deg": "calibration residual rms", "wall_s": "calibration wall (s)"}
    for lbl in labels:
        print(f"{lbl} (not converged: {100 * table[lbl]['not_converged_share']:.0f} %)")
        for k in keys:
            s = table[lbl][k]
            print(f"  {names[k]:26s} {s['median']:8.4f} {s['p90']:8.4f} {s['worst']:8.4f}")
    print(f"\ntargets on the imperfect units: model error median <= {TARGET_MEDIAN} ({imp['median']:.4f}: "
          f"{'PASS' if verdict['median_ok'] else 'FAIL'}), p90 <= {TARGET_P90} ({imp['p90']:.4f}: "
          f"{'PASS' if verdict['p90_ok'] else 'FAIL'}), non-converged share 0 "
          f"({100 * table['imperfect']['not_converged_share']:.0f} %: {'PASS' if verdict['converged_ok'] else 'FAIL'})")
    e2e = table["imperfect"][f"{args.method}_mean_deg"]
    print(f"end to end ({args.method} on the evaluation images vs truth), for information: median {e2e['median']:.4f}, "
          f"p90 {e2e['p90']:.4f}, worst {e2e['worst']:.4f} deg")


if __name__ == "__main__":
    main()
