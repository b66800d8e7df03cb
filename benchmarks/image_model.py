"""Image-model calibration against issue 13's accuracy targets, under the issue's own conditions
and under the default simulator's.

    python benchmarks/image_model.py [--case issue|default|both] [--seeds 10] [--method auto] [--json]

For each case and each seed k: a calibration survey of 400 points (the ring grid) and an
evaluation survey at other points (half-step azimuths), both through the motion model and the
sensor physics (``simulate_survey``), then the calibrations below and, on the evaluation survey,
the mean error (Eq. 50) against the truth of linear phase, Gaussian NLSQ and the model-template
NLSQ with each calibration's sensor, and the model error (the calibrated model applied to the
true peaks, rms over the field: no estimator noise).

Calibrations (peaks by ``--method`` for the Eq. 51 fit; "auto", the default, as ``calibrate``: Gaussian
NLSQ until the image model has fitted the optics, then the model template; "auto" with the image
model off is Gaussian NLSQ throughout):
  image model        the default: the 12 of Eq. 51 alternating with the image model
  image model off    Table 1 optics, the 12 calibrated
  true optics        the unit's true optics given, the 12 calibrated (issue 13's "given that
                     unit's true optics"): the baseline of the <= 1.1x target (with "auto", its
                     Eq. 51 fit uses the model template at once: the optics are known)
  image model, true n_glass   diagnostic: the image model with the unit's glass index given
                     (the one optic the survey cannot separate: from h)
  all true           no calibration: the estimators' floor on these images

Cases:
  issue    issue 13's own conditions: ``TrueUnit.issue_example()``, the reference unit's
           construction and mounting with optics off Table 1 by the issue's tolerances (w +2 %,
           d_x +1 um, d_y -1 um, n_glass +2e-4) and otherwise the paper's model: the sun's
           0.26 deg, sigma_G = 1 % white Gaussian noise (no shot noise), equal slits, perfect
           encoders, a uniform lamp, Table 1 pixel pitch.
  default  the default simulated unit ``TrueUnit()`` (read noise 1 % + shot noise, ~1.2 % at a
           peak; a 0.285 deg lamp with a gradient; per-slit widths and transmissions; encoder
           errors; pitch +0.01 %).

Prints each seed's row, the medians over seeds, the ratios of the image model to the true
optics (ratio of the medians, and the median of the per-seed ratios), the issue's targets
(linear phase <= 0.013, Gaussian NLSQ <= 0.0105, model template <= 0.0092 deg and <= 1.1x the
true optics) and the issue's own true-optics figures (0.0116 / 0.0097 / 0.0084) for comparison.
The load average is printed before and after: the machine is shared.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sail_rig import calibration as C  # noqa: E402
from sail_rig.budget import OPTICS_TOLERANCES  # noqa: E402
from sail_rig.optics import angle_between, solve_sun_vector  # noqa: E402
from sail_rig.ppe import METHODS, estimate_batch  # noqa: E402
from sail_rig.survey import weighted_stats  # noqa: E402
from sim_backends.survey_sim import simulate_survey  # noqa: E402
from sim_backends.unit import TrueUnit  # noqa: E402

ESTIMATORS = ("linear_phase", "nlsq", "nlsq_model")
TARGETS = {"linear_phase": 0.013, "nlsq": 0.0105, "nlsq_model": 0.0092}  # issue 13, item 2 (deg, mean)
RELATIVE_TARGET = 1.1  # x what the true optics give
ISSUE_TRUE_OPTICS = {"linear_phase": 0.0116, "nlsq": 0.0097, "nlsq_model": 0.0084}  # the issue's own figures
CALIBRATIONS = ("image_model", "off", "true_optics", "image_model_true_n", "all_true")
LABELS = {"image_model": "image model (default)", "off": "image model off (Table 1 optics)",
          "true_optics": "true optics given, 12 calibrated", "image_model_true_n": "image model, true n_glass given",
          "all_true": "all true (no calibration)"}
CASES = {"issue": ("issue 13's conditions (TrueUnit.issue_example(): paper model, sigma_G 1 %, the sun's 0.26 deg, "
                   "w +2 %, d_x/d_y 1 um off, n_glass +2e-4)", TrueUnit.issue_example),
         "default": ("the default simulated unit (TrueUnit(): read + shot noise ~1.2 % at a peak, 0.285 deg lamp with "
                     "a gradient, per-slit widths and transmissions, encoder errors)", TrueUnit)}


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def accuracy(sensor, ev) -> dict:
    """Mean error (deg, Eq. 50) of each estimator on the evaluation survey with ``sensor``, and the
    model error (rms, deg): ``sensor``'s model applied to the true peaks."""
    out = {}
    for m in ESTIMATORS:
        r = estimate_batch(ev.images, sensor, m)
        e = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, ev.sun_vector), ev.sun_vector))
        out[m] = weighted_stats(e, ev.weights, r.valid).mean
    s, ok = solve_sun_vector(sensor, ev.true_peaks)
    e = np.degrees(angle_between(np.where(ok[:, None], s, ev.sun_vector), ev.sun_vector))
    out["model_rms"] = weighted_stats(e, ev.weights, ok).rms
    return out


def optics_errors(sensor, unit: TrueUnit) -> dict:
    """The image model's fitted optics against the unit's, in tolerances (w, d_x, d_y) and deg (xi_max)."""
    t = unit.params
    return {"w_tol": (sensor.w - t.w) / OPTICS_TOLERANCES["w"], "d_x_tol": (sensor.d_x - t.d_x) / OPTICS_TOLERANCES["d_x"],
            "d_y_tol": (sensor.d_y - t.d_y) / OPTICS_TOLERANCES["d_y"],
            "xi_max_deg": math.degrees(sensor.xi_max - t.xi_max)}


def one_seed(unit: TrueUnit, k: int, method: str) -> dict:
    cs = simulate_survey(unit, seed=11 + 2 * k)
    ev = simulate_survey(unit, az_offset=0.5, seed=12 + 2 * k)
    kw = {"method": method, "weights": cs.weights, "budget": False}
    truth = unit.true_optics()
    base_n = C.SensorParams().replace(n_glass=unit.params.n_glass)
    row, wall = {}, {}
    # the true optics give the model template from the start: "auto" would refine to it
    true_method = {"method": "nlsq_model"} if method == "auto" else {}
    for name, extra in (("image_model", {}), ("off", {"image_model": False}),
                        ("true_optics", {"base": truth, "image_model": False, **true_method}),
                        ("image_model_true_n", {"base": base_n})):
        t0 = time.perf_counter()
        cal = C.calibrate(cs.joints_deg, cs.images, **{**kw, **extra})
        wall[name] = time.perf_counter() - t0
        row[name] = {**accuracy(cal.sensor, ev), "converged": bool(cal.converged)}
        if name == "image_model":
            row["fitted_optics"] = optics_errors(cal.sensor, unit)
    row["all_true"] = accuracy(truth, ev)
    row["wall_s"] = wall
    return row


def summarise(rows: list[dict]) -> dict:
    med = {c: {m: float(np.median([r[c][m] for r in rows])) for m in (*ESTIMATORS, "model_rms")} for c in CALIBRATIONS}
    ratio_of_medians = {m: med["image_model"][m] / med["true_optics"][m] for m in ESTIMATORS}
    median_ratio = {m: float(np.median([r["image_model"][m] / r["true_optics"][m] for r in rows])) for m in ESTIMATORS}
    verdict = {m: {"absolute": med["image_model"][m] <= TARGETS[m], "relative": ratio_of_medians[m] <= RELATIVE_TARGET}
               for m in ESTIMATORS}
    fitted = {k: float(np.median([abs(r["fitted_optics"][k]) for r in rows])) for k in rows[0]["fitted_optics"]}
    return {"median": med, "ratio_of_medians": ratio_of_medians, "median_of_ratios": median_ratio,
            "verdict": verdict, "not_converged": sum(not r[c]["converged"] for r in rows for c in CALIBRATIONS[:4]),
            "fitted_optics_median_abs": fitted,
            "wall_s_median": {c: float(np.median([r["wall_s"][c] for r in rows])) for c in rows[0]["wall_s"]}}


def run_case(case: str, seeds: int, method: str, quiet: bool = False) -> dict:
    title, make = CASES[case]
    unit = make()
    if not quiet:
        print(f"{case}: {title}\n  calibration: {method} peaks; {seeds} survey pairs (400 points, then the half-step "
              f"azimuths), load average {load_average()}")
        print(f"  {'seed':>4s}  {'calibration':34s} {'LP':>8s} {'NLSQ':>8s} {'template':>8s} {'model rms':>9s}")
    rows = []
    t0 = time.perf_counter()
    for k in range(seeds):
        r = one_seed(unit, k, method)
        rows.append(r)
        if not quiet:
            for c in CALIBRATIONS:
                a = r[c]
                flag = "" if a.get("converged", True) else "  NOT CONVERGED"
                print(f"  {k:4d}  {LABELS[c]:34s} {a['linear_phase']:8.4f} {a['nlsq']:8.4f} {a['nlsq_model']:8.4f} "
                      f"{a['model_rms']:9.4f}{flag}", flush=True)
    s = summarise(rows)
    s["elapsed_s"] = time.perf_counter() - t0
    if not quiet:
        print(f"  medians over {seeds} seeds (deg):")
        for c in CALIBRATIONS:
            a = s["median"][c]
            print(f"        {LABELS[c]:34s} {a['linear_phase']:8.4f} {a['nlsq']:8.4f} {a['nlsq_model']:8.4f} "
                  f"{a['model_rms']:9.4f}")
        print("  image model / true optics: " + ", ".join(
            f"{m} {s['ratio_of_medians'][m]:.3f}x (per-seed median {s['median_of_ratios'][m]:.3f}x)" for m in ESTIMATORS)
            + f"  (target <= {RELATIVE_TARGET}x)")
        print("  targets (issue 13): " + ", ".join(
            f"{m} <= {TARGETS[m]} ({s['median']['image_model'][m]:.4f}: "
            f"{'PASS' if s['verdict'][m]['absolute'] else 'FAIL'})" for m in ESTIMATORS)
            + "; relative: " + ("PASS" if all(v["relative"] for v in s["verdict"].values()) else "FAIL"))
        print("  the issue's own true-optics figures " + " / ".join(f"{ISSUE_TRUE_OPTICS[m]}" for m in ESTIMATORS)
              + "; ours (true optics, 12 calibrated) " + " / ".join(
                  f"{s['median']['true_optics'][m]:.4f}" for m in ESTIMATORS)
              + "; image model over the issue's: " + ", ".join(
                  f"{s['median']['image_model'][m] / ISSUE_TRUE_OPTICS[m]:.3f}x" for m in ESTIMATORS))
        f = s["fitted_optics_median_abs"]
        print(f"  image model's optics against the unit's (median |error|): w {f['w_tol']:.3f}, d_x {f['d_x_tol']:.3f}, "
              f"d_y {f['d_y_tol']:.3f} tolerances; source radius {f['xi_max_deg']:.4f} deg")
        w = s["wall_s_median"]
        print(f"  calibration wall (median s): image model {w['image_model']:.2f}, off {w['off']:.2f}; "
              f"fits not converged: {s['not_converged']}; {s['elapsed_s']:.0f} s in all, load average {load_average()}\n")
    return {"case": case, "title": title, "method": method, "seeds": seeds, "rows": rows, "summary": s}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=("issue", "default", "both"), default="both")
    ap.add_argument("--seeds", type=int, default=10, help="survey pairs per case (default 10)")
    ap.add_argument("--method", default="auto", choices=("auto",) + METHODS,
                    help="peak method of the Eq. 51 fit (default auto, as calibrate)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")
    cases = ("issue", "default") if args.case == "both" else (args.case,)
    out = {"load_average_before": load_average()}
    out["cases"] = [run_case(c, args.seeds, args.method, quiet=args.json) for c in cases]
    out["load_average_after"] = load_average()
    if args.json:
        print(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
