"""Benchmark: the paper's Table 3 (synthetic column) beside this implementation, with the CRLB.

On 400-point ring surveys (Eqs. 48-50) of paper-model images (Table 1,
sigma_G = 0.01, several noise seeds), prints for every PPE method the
solid-angle-weighted mean angle error, its rms and the max over all seeds,
the valid count, and the Cramer-Rao bound of the same surveys.

Targets: peak detection and centroiding within 15% of the paper's 0.260 and
0.085 deg; linear phase and Gaussian NLSQ <= 0.015 deg; model-template NLSQ
<= 1.15 x CRLB; no valid LP/NLSQ result off by more than 0.1 deg, none of
peak/centroid by more than 2 deg; every image valid.

    python benchmarks/table3.py [--seeds 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sail_rig.optics import SensorParams, angle_between, render  # noqa: E402
from sail_rig.ppe import METHODS, crlb, estimate_batch  # noqa: E402
from sail_rig.survey import ring_grid, weighted_stats  # noqa: E402

PAPER = {"peak": 0.260, "centroid": 0.085, "linear_phase": 0.021, "nlsq": 0.025, "nlsq_model": None}
LABEL = {"peak": "Peak detection", "centroid": "Centroiding", "linear_phase": "Linear phase",
         "nlsq": "NLSQ (Gaussian)", "nlsq_model": "NLSQ (model template)"}
GROSS = {"peak": 2.0, "centroid": 2.0, "linear_phase": 0.1, "nlsq": 0.1, "nlsq_model": 0.1}


def run(seeds: int, first_seed: int = 1):
    p = SensorParams()
    grids = [ring_grid(400, az_offset=0.5 * (k % 2)) for k in range(seeds)]
    out = {m: {"mean": [], "rms2": [], "max": 0.0, "n_valid": 0, "n": 0} for m in METHODS}
    bound = {"mean": [], "rms2": []}
    known = {"mean": [], "rms2": []}
    for k, g in enumerate(grids):
        s0, w = g.sun_vectors, g.weights
        imgs = render(p, s0, np.random.default_rng(first_seed + k))
        for m in METHODS:
            r = estimate_batch(imgs, p, m)
            err = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, s0), s0))
            st = weighted_stats(err, w, r.valid)
            o = out[m]
            o["mean"].append(st.mean)
            o["rms2"].append(st.rms**2)
            o["max"] = max(o["max"], st.max)
            o["n_valid"] += st.n_valid
            o["n"] += st.n
        c = crlb(p, s0)
        bound["mean"].append(weighted_stats(np.degrees(c.angle_mean), w).mean)
        bound["rms2"].append(weighted_stats(np.degrees(c.angle_rms), w).rms ** 2)
        ck = crlb(p, s0, amplitudes="known")
        known["mean"].append(weighted_stats(np.degrees(ck.angle_mean), w).mean)
        known["rms2"].append(weighted_stats(np.degrees(ck.angle_rms), w).rms ** 2)
    res = {m: {"mean_error_deg": float(np.mean(o["mean"])), "rms_error_deg": float(np.sqrt(np.mean(o["rms2"]))),
               "max_error_deg": float(o["max"]), "n_valid": o["n_valid"], "n": o["n"],
               "mean_error_deg_per_seed": [float(v) for v in o["mean"]]}
           for m, o in out.items()}
    res["crlb"] = {"mean_error_deg": float(np.mean(bound["mean"])), "rms_error_deg": float(np.sqrt(np.mean(bound["rms2"])))}
    res["crlb_known_amplitudes"] = {"mean_error_deg": float(np.mean(known["mean"])),
                                    "rms_error_deg": float(np.sqrt(np.mean(known["rms2"])))}
    return res


def verdicts(res):
    cr = res["crlb"]["mean_error_deg"]
    v = {}
    for m in METHODS:
        r = res[m]
        mean = r["mean_error_deg"]
        if m in ("peak", "centroid"):
            ok = abs(mean / PAPER[m] - 1) <= 0.15
            t = f"within 15% of {PAPER[m]:.3f}"
        elif m in ("linear_phase", "nlsq"):
            ok = mean <= 0.015
            t = "<= 0.015"
        else:
            ok = mean <= 1.15 * cr
            t = f"<= 1.15 x CRLB ({mean / cr:.3f} x)"
        gross = r["max_error_deg"] <= GROSS[m]
        allv = r["n_valid"] == r["n"]
        v[m] = {"target": t, "mean_ok": bool(ok), "max_ok": bool(gross), "all_valid": bool(allv)}
    return v


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="noise seeds (400-point surveys)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = run(args.seeds)
    v = verdicts(res)
    if args.json:
        print(json.dumps({"results": res, "verdicts": v}, indent=2))
        return
    print(f"Table 3, synthetic images: {args.seeds} x 400-point ring surveys, sigma_G = 0.01, Table 1 parameters")
    print("solid-angle-weighted (Eq. 50), mean over seeds; rms pooled; max over all images\n")
    print(f"{'method':24s} {'paper':>7s} {'mean':>8s} {'rms':>8s} {'max':>8s} {'valid':>10s}  target")
    for m in METHODS:
        r = res[m]
        paper = f"{PAPER[m]:.3f}" if PAPER[m] else "-"
        ok = v[m]
        flag = "PASS" if ok["mean_ok"] and ok["max_ok"] and ok["all_valid"] else "FAIL"
        print(f"{LABEL[m]:24s} {paper:>7s} {r['mean_error_deg']:8.4f} {r['rms_error_deg']:8.4f} "
              f"{r['max_error_deg']:8.4f} {r['n_valid']:>5d}/{r['n']:<4d}  {ok['target']} {flag}")
    c = res["crlb"]
    print(f"{'CRLB (amplitudes free)':24s} {'-':>7s} {c['mean_error_deg']:8.4f} {c['rms_error_deg']:8.4f}")
    c = res["crlb_known_amplitudes"]
    print(f"{'CRLB (amplitudes known)':24s} {'-':>7s} {c['mean_error_deg']:8.4f} {c['rms_error_deg']:8.4f}")
    print("\n(deg; CRLB mean = expected mean angle error of the bound's 2-D Gaussian, rms = sqrt(trace))")


if __name__ == "__main__":
    main()
