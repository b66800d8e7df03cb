"""Calibration benchmark: a population of simulated units, each calibrated and checked against
its truth on a second survey; plus, on the reference unit, wall time and a scipy cross-check.

    python benchmarks/calibration.py [--units 20] [--seed 1] [--method auto] [--no-off] [--json]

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
paper's noise, perfect encoders, the sun) and the imperfect unit itself; each also with
``--image-model off`` (unless ``--no-off``), the project's behaviour before it.  Prints median,
90th percentile and worst, and the share of fits that did not converge.

Reference unit (``TrueUnit()``, issue 13's example: w +2 %, separations 1 um off, glass +2e-4),
over ``--ref-seeds`` pairs of surveys: the mean errors of linear phase, Gaussian NLSQ and the
model-template NLSQ on the second survey against the truth, calibrated with the image model,
without it, with the unit's true optics given (the image model off, the 12 calibrated), and with
everything true (no calibration: the estimators' floor); and the wall time with a scipy
cross-check of the optimum.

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


def estimator_of(method: str) -> str:
    """The estimator the end-to-end figures use for a calibration ``method`` ("auto": the Gaussian
    NLSQ, whose figure the issue's targets name; the model template is reported beside it)."""
    return "nlsq" if method == C.AUTO_METHOD else method


def evaluate(cal: C.Calibration, ev, method: str) -> dict:
    s_model, ok = solve_sun_vector(cal.sensor, ev.true_peaks)
    err = np.degrees(angle_between(np.where(ok[:, None], s_model, ev.sun_vector), ev.sun_vector))
    model = weighted_stats(err, ev.weights, ok)
    out = {"converged": bool(cal.converged), "model_rms_deg": model.rms, "model_max_deg": model.max,
           "calibration_rms_deg": cal.rms_error_deg, "wall_s": cal.wall_time_s}
    for m in dict.fromkeys((estimator_of(method), "nlsq_model")):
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
        cases += [("paper_off", unit.as_paper_model(), False), ("imperfect_off", unit, False)]
    surveys = {}
    for label, u, image_model in cases:
        key = "paper" if label.startswith("paper") else "imperfect"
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


def _means(sensor, ev) -> dict:
    out = {}
    for m in ("linear_phase", "nlsq", "nlsq_model"):
        r = estimate_batch(ev.images, sensor, m)
        e = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, ev.sun_vector), ev.sun_vector))
        out[m] = weighted_stats(e, ev.weights, r.valid).mean
    return out


def reference_unit_check(method: str, seeds: int) -> dict:
    """The reference unit: accuracy with and without the image model, against the true optics and
    the estimators' floor (means over survey seeds); wall time; an independent scipy minimisation."""
    unit = TrueUnit()
    rows = {k: [] for k in ("image_model", "off", "true_optics", "all_true")}
    wall = []
    for k in range(seeds):
        cs, ev = simulate_survey(unit, seed=11 + 2 * k), simulate_survey(unit, az_offset=0.5, seed=12 + 2 * k)
        t0 = time.perf_counter()
        cal = C.calibrate(cs.joints_deg, cs.images, method=method, weights=cs.weights)
        wall.append(time.perf_counter() - t0)
        if k == 0:
            first, first_cs = cal, cs
        off = C.calibrate(cs.joints_deg, cs.images, method=method, weights=cs.weights, image_model=False,
                          budget=False)
        true_cal = C.calibrate(cs.joints_deg, cs.images, method="nlsq_model" if method == C.AUTO_METHOD else method,
                               weights=cs.weights,
                               base=unit.true_optics(), image_model=False, budget=False)
        rows["image_model"].append(_means(cal.sensor, ev))
        rows["off"].append(_means(off.sensor, ev))
        rows["true_optics"].append(_means(true_cal.sensor, ev))
        rows["all_true"].append(_means(unit.true_optics(), ev))
    accuracy = {k: {m: float(np.mean([r[m] for r in v])) for m in v[0]} for k, v in rows.items()}
    accuracy_per_seed = {k: v for k, v in rows.items()}
    cal, cs = first, first_cs
    prob = C.Problem(cal.peaks[cal.used], np.radians(cs.joints_deg[cal.used]), cal.sensor)
    x_prior = C.params_vector(C.SensorParams(), C.LabParams())
    t1 = time.perf_counter()
    ls = least_squares(lambda z: prob.residuals(x_prior + z * C.SCALE)[0], np.zeros(12), method="trf",
                       x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    t_ls = time.perf_counter() - t1
    se = np.array([cal.stderr[k] for k in C.PARAM_NAMES])
    dev = np.abs(x_prior + ls.x * C.SCALE - cal.vector) / se
    return {"wall_s": float(np.median(wall)), "image_model_s": cal.image_model["wall_time_s"],
            "rounds": cal.iterations, "evaluations": cal.evaluations, "converged": cal.converged,
            "rms_deg": cal.rms_error_deg, "scipy_dev_stderr": float(dev.max()), "scipy_nfev": int(ls.nfev),
            "scipy_s": t_ls, "table_builds": cal.image_model["table_builds"], "accuracy": accuracy,
            "accuracy_per_seed": accuracy_per_seed, "seeds": seeds}


# issue 13's targets on the reference unit (mean deg on the second survey; and <= 1.1 x the true optics)
REF_TARGETS = {"linear_phase": 0.013, "nlsq": 0.0105, "nlsq_model": 0.0092}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=20, help="units drawn within the tolerances (default 20)")
    ap.add_argument("--seed", type=int, default=1, help="first unit seed")
    ap.add_argument("--method", default=C.AUTO_METHOD, choices=(C.AUTO_METHOD,) + METHODS,
                    help="peak method of the calibration (default auto, as calibrate; the end-to-end figures "
                         "are then the Gaussian NLSQ's)")
    ap.add_argument("--no-off", action="store_true", help="skip the image-model-off calibrations")
    ap.add_argument("--ref-seeds", type=int, default=3, help="survey pairs of the reference unit (default 3)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    est = estimator_of(args.method)
    ref = reference_unit_check(args.method, args.ref_seeds)
    if not args.json:
        acc = ref["accuracy"]
        print(f"reference unit (TrueUnit(): w +2 %, d_x/d_y 1 um off, n_glass +2e-4, ...), second survey against "
              f"the truth, mean deg over {ref['seeds']} survey pairs:")
        print(f"  {'calibration':34s} {'linear phase':>12s} {'NLSQ':>8s} {'NLSQ model':>10s}")
        labels = {"image_model": "image model (default)", "off": "image model off (Table 1 optics)",
                  "true_optics": "the unit's true optics given", "all_true": "all true (no calibration)"}
        for k, lab in labels.items():
            a = acc[k]
            print(f"  {lab:34s} {a['linear_phase']:12.4f} {a['nlsq']:8.4f} {a['nlsq_model']:10.4f}")
        for base in ("true_optics", "all_true"):
            r = {m: acc["image_model"][m] / acc[base][m] for m in REF_TARGETS}
            print(f"  image model / {labels[base]:28s} " + " ".join(f"{m} {v:.2f}x" for m, v in r.items())
                  + f"  (target <= 1.1x: {'PASS' if max(r.values()) <= 1.1 else 'FAIL'})")
        print("  targets (issue 13, its unit's noise): " + ", ".join(
            f"{m} <= {t} ({acc['image_model'][m]:.4f}: {'PASS' if acc['image_model'][m] <= t else 'FAIL'})"
            for m, t in REF_TARGETS.items()))
        print(f"reference unit (TrueUnit()): calibration {ref['wall_s']:.2f} s wall ({ref['rounds']} peak rounds, "
              f"image model {ref['image_model_s']:.2f} s, {ref['table_builds']} response tables; limit 10 s: "
              f"{'PASS' if ref['wall_s'] <= 10 else 'FAIL'}), rms residual {ref['rms_deg']:.4f} deg, "
              f"converged {ref['converged']}")
        print(f"  scipy least_squares (trf) from the prior: differs from nlopt's optimum by at most "
              f"{ref['scipy_dev_stderr']:.2e} standard errors ({ref['scipy_nfev']} evaluations, {ref['scipy_s']:.2f} s)\n")
        print(f"population: {args.units} units from draw_unit (seeds {args.seed}..{args.seed + args.units - 1}), "
              f"peak method {args.method}; each calibrated on one survey, evaluated on another against the truth")
        print(f"{'unit':>4s}  {'model':^19s} {'model rms / ' + est + ' mean (deg)':^44s}")
        print(f"{'':4s}  {'paper':>9s}  {'':9s} {'imperfect':>10s}  {'':8s} {'paper, off':>12s} {'':8s} "
              f"{'imperfect, off':>14s}")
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
                return f"{x['model_rms_deg']:8.4f} / {x[est + '_mean_deg']:.4f}{flag:1s}"
            print(f"{args.seed + k:4d}  {cell('paper')}  {cell('imperfect')}  {cell('paper_off')}  "
                  f"{cell('imperfect_off')}", flush=True)
    elapsed = time.perf_counter() - t0
    if not rows:
        if args.json:
            print(json.dumps({"reference_unit": ref}, indent=1, default=float))
        return
    labels = ["paper", "imperfect"] + ([] if args.no_off else ["paper_off", "imperfect_off"])
    keys = ["model_rms_deg", "model_max_deg", f"{est}_mean_deg", "nlsq_model_mean_deg", "calibration_rms_deg",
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
             f"{est}_mean_deg": f"{est} mean vs truth", "nlsq_model_mean_deg": "nlsq_model mean vs truth",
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
    e2e = table["imperfect"][f"{est}_mean_deg"]
    print(f"end to end ({est} on the evaluation images vs truth), for information: median {e2e['median']:.4f}, "
          f"p90 {e2e['p90']:.4f}, worst {e2e['worst']:.4f} deg")


if __name__ == "__main__":
    main()
