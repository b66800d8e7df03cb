"""Benchmark: `sail-rig study` on Dask: throughput, scaling, overhead, agreement, predicted accuracy.

    python benchmarks/study.py [--directions 1000000] [--workers 1,2] [--units 20] [--json]
    python benchmarks/study.py --directions 50000 --units 20      # a smaller run

1. The estimator study (N directions x 4 methods x 3 noise levels, sigma_G 0.005, 0.01,
   0.02) as a plain in-process loop over its blocks, then on a LocalCluster of 1 and of 2
   single-threaded workers: directions per second, scaling 2 vs 1 worker (target >= 1.7x),
   overhead of the 1-worker cluster against the loop over the same blocks (target <= 10 %),
   and that all three give identical numbers.
2. The study's NLSQ at sigma_G = 0.01 against benchmarks/table3.py (ring surveys, Eq. 50):
   the difference in combined standard errors (target: within one; two is stated too).
3. Predicted against achieved calibration model error (`study calibration`, >= 20 units per
   plan): median achieved / predicted within a factor of 1.5.

The machine's load average is printed before and after: scaling measured while other
work shares the two cores is not the machine's scaling.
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

from sail_rig.study.calibration import CalibrationStudy, parse_plan, run_calibration_study  # noqa: E402
from sail_rig.study.estimators import EstimatorStudy, run_estimator_study  # noqa: E402

NOISE = (0.005, 0.01, 0.02)
METHODS = ("peak", "centroid", "linear_phase", "nlsq")
DEFAULT_PLANS = ("n=400,rings=13,zeta=70", "n=200,rings=9,zeta=70", "n=400,rings=13,zeta=45")


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def estimator_part(n: int, block: int, workers: list[int], seed: int, skip_loop: bool, repeats: int) -> dict:
    """Every configuration ``repeats`` times, interleaved (loop, 1 worker, 2 workers, loop, ...), so
    that a load that comes and goes hits them alike; medians reported."""
    spec = EstimatorStudy(n_directions=n, noise=NOISE, methods=METHODS, block_size=block, seed=seed)
    out = {"directions": n, "block_size": block, "blocks": len(spec.blocks), "repeats": repeats, "runs": {}}
    ref = None
    configs = ([("loop", "loop", None)] if not skip_loop else []) + [(f"{w} worker(s)", None, w) for w in workers]
    walls = {c[0]: [] for c in configs}
    computes = {c[0]: [] for c in configs}
    same = {c[0]: True for c in configs}
    for r in range(repeats):
        for label, where, w in configs:
            print(f"  run {r + 1}/{repeats}: {label} ... ({load()})", flush=True)
            res = run_estimator_study(spec, scheduler=where, n_workers=w, quiet=True)
            ds = res.to_dataset()
            if ref is None:
                ref = ds
            else:
                same[label] &= all(np.array_equal(ref[k].values, ds[k].values, equal_nan=True)
                                   for k in ("mean_error_deg", "rms_error_deg", "p99_error_deg",
                                             "error_histogram", "crlb_mean_error_deg"))
            walls[label].append(res.info.wall_s)
            computes[label].append(res.block_seconds)
            print(f"    {label:12s} {res.info.wall_s:8.1f} s  {n / res.info.wall_s:9.1f} directions/s  "
                  f"(blocks' own compute {res.block_seconds:.1f} s)", flush=True)
    for label, _, w in configs:
        wall = float(np.median(walls[label]))
        comp = float(np.median(computes[label]))
        out["runs"][label] = {"wall_s": wall, "directions_per_s": n / wall, "block_compute_s": comp,
                              "walls_s": walls[label], "identical_to_first": same[label],
                              "busy_fraction": comp / ((w or 1) * wall)}
    out["table"] = res.table()
    nl = ref["mean_error_deg"].sel({"method": "nlsq", "noise": 0.01})
    se = ref["mean_error_stderr_deg"].sel({"method": "nlsq", "noise": 0.01})
    out["nlsq_1pct"] = {"mean_error_deg": float(nl), "stderr_deg": float(se)}
    rr = out["runs"]
    if "1 worker(s)" in rr and "2 worker(s)" in rr:
        out["scaling_2_vs_1"] = rr["1 worker(s)"]["wall_s"] / rr["2 worker(s)"]["wall_s"]
    if "loop" in rr and "1 worker(s)" in rr:
        out["overhead_1_worker_vs_loop"] = rr["1 worker(s)"]["wall_s"] / rr["loop"]["wall_s"] - 1
    return out


def table3_part(study: dict, seeds: int) -> dict:
    from benchmarks.table3 import run as table3_run

    t3 = table3_run(seeds)["nlsq"]
    per = np.array(t3["mean_error_deg_per_seed"])
    se3 = float(per.std(ddof=1) / math.sqrt(per.size)) if per.size > 1 else float("nan")
    st = study["nlsq_1pct"]
    diff = st["mean_error_deg"] - t3["mean_error_deg"]
    comb = math.sqrt(st["stderr_deg"] ** 2 + se3**2)
    return {"table3_mean_error_deg": t3["mean_error_deg"], "table3_stderr_deg": se3, "seeds": seeds,
            "study_mean_error_deg": st["mean_error_deg"], "study_stderr_deg": st["stderr_deg"],
            "difference_deg": diff, "difference_in_stderr": diff / comb if comb > 0 else float("nan")}


def rotated_rings_part(surveys: int, seed: int = 100) -> dict:
    """table3.py's estimate (400-point ring surveys, Eq. 50) with every ring rotated by a random
    fraction of its azimuth step per survey: its spread over surveys then includes the ring
    quadrature's own error, which table3.py's fixed two grids leave out of its standard error."""
    from sail_rig.optics import SensorParams, angle_between, render
    from sail_rig.optics.geometry import sun_from_angles
    from sail_rig.ppe import estimate_batch
    from sail_rig.survey import ring_grid, weighted_stats

    p, rng, means = SensorParams(), np.random.default_rng(seed), []
    for k in range(surveys):
        g = ring_grid(400)
        az = g.az + 2 * np.pi * rng.random(g.zeta_lo.size)[g.ring] / g.count[g.ring]
        s0 = sun_from_angles(g.zeta, az)
        r = estimate_batch(render(p, s0, np.random.default_rng(seed + 1 + k)), p, "nlsq")
        e = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, s0), s0))
        means.append(weighted_stats(e, g.weights, r.valid).mean)
    m = np.array(means)
    return {"surveys": surveys, "mean_error_deg": float(m.mean()), "stderr_deg": float(m.std(ddof=1) / np.sqrt(m.size))}


def calibration_part(plans, units: int, workers: int, seed: int) -> dict:
    spec = CalibrationStudy(plans=tuple(parse_plan(p) for p in plans), n_units=units, seed=seed)
    print(f"  calibration study: {len(plans)} plan(s) x {units} units on {workers} worker(s) ({load()})", flush=True)
    res = run_calibration_study(spec, n_workers=workers, quiet=True)
    med, p90 = res.achieved()
    rows = []
    for k, ps in enumerate(spec.plans):
        pred = res.predicted[k].model_rms_deg
        rows.append({"plan": ps.label, "median_deg": float(med[k]), "p90_deg": float(p90[k]), "predicted_deg": pred,
                     "ratio": float(med[k] / pred), "predicted_crlb_deg": res.predicted_crlb[k].model_rms_deg,
                     "planned_min": float(res.planned_s[k] / 60),
                     "failed": sum(1 for o in res.outcomes if o.plan == k and o.error)})
    return {"units": units, "wall_s": res.info.wall_s, "plans": rows, "table": res.table()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--directions", type=int, default=1_000_000)
    ap.add_argument("--block-size", type=int, default=4096)
    ap.add_argument("--workers", default="1,2", help="LocalCluster sizes to time")
    ap.add_argument("--skip-loop", action="store_true", help="no in-process reference loop (no overhead figure)")
    ap.add_argument("--repeats", type=int, default=1, help="interleaved repeats of every configuration (medians)")
    ap.add_argument("--seeds", type=int, default=5, help="table3.py noise seeds")
    ap.add_argument("--rotated-surveys", type=int, default=16, help="ring surveys with random ring rotations")
    ap.add_argument("--units", type=int, default=20, help="units per plan in the calibration study (0: skip)")
    ap.add_argument("--plans", nargs="+", default=list(DEFAULT_PLANS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",") if w.strip()]
    print(f"study benchmark: {args.directions:,} directions x {len(METHODS)} methods x {len(NOISE)} noise levels; "
          f"{load()}", flush=True)
    res = {"load_before": load()}
    est = estimator_part(args.directions, args.block_size, workers, args.seed, args.skip_loop, args.repeats)
    res["estimators"] = est
    res["table3"] = table3_part(est, args.seeds)
    res["rotated_rings"] = rotated_rings_part(args.rotated_surveys)
    if args.units > 0:
        res["calibration"] = calibration_part(args.plans, args.units, max(workers), args.seed)
    res["load_after"] = load()
    if args.json:
        print(json.dumps({k: v for k, v in res.items()}, indent=1, default=str))
        return
    print("\n" + est["table"])
    print(f"\n{est['directions']:,} directions in {est['blocks']} blocks of {est['block_size']}, median of "
          f"{est['repeats']} interleaved run(s):")
    for label, r in est["runs"].items():
        print(f"  {label:12s} {r['wall_s']:8.1f} s  {r['directions_per_s']:9.1f} directions/s; workers busy "
              f"{100 * r['busy_fraction']:.0f} % of the wall time; identical numbers: {r['identical_to_first']}")
    if "scaling_2_vs_1" in est:
        s = est["scaling_2_vs_1"]
        print(f"\nscaling, 2 workers vs 1: {s:.2f}x (target >= 1.7x: {'PASS' if s >= 1.7 else 'FAIL'})")
    if "overhead_1_worker_vs_loop" in est:
        o = est["overhead_1_worker_vs_loop"]
        print(f"overhead, 1-worker LocalCluster vs the in-process loop over the same blocks: {100 * o:+.1f} % "
              f"(target <= 10 %: {'PASS' if o <= 0.10 else 'FAIL'})")
    t = res["table3"]
    print(f"NLSQ at sigma_G 0.01: study {t['study_mean_error_deg']:.5f} +- {t['study_stderr_deg']:.5f} deg, "
          f"table3.py ({t['seeds']} x 400-point ring surveys) {t['table3_mean_error_deg']:.5f} +- "
          f"{t['table3_stderr_deg']:.5f}: difference {t['difference_in_stderr']:+.2f} combined standard errors "
          f"(within 1: {'PASS' if abs(t['difference_in_stderr']) <= 1 else 'FAIL'}; "
          f"within 2: {'PASS' if abs(t['difference_in_stderr']) <= 2 else 'FAIL'})")
    rr, st = res["rotated_rings"], est["nlsq_1pct"]
    d = (st["mean_error_deg"] - rr["mean_error_deg"]) / math.hypot(st["stderr_deg"], rr["stderr_deg"])
    res["rotated_rings"]["difference_in_stderr"] = d
    print(f"  the same ring surveys with each ring rotated at random ({rr['surveys']} surveys): "
          f"{rr['mean_error_deg']:.5f} +- {rr['stderr_deg']:.5f}: difference {d:+.2f} combined standard errors "
          f"(within 1: {'PASS' if abs(d) <= 1 else 'FAIL'}; within 2: {'PASS' if abs(d) <= 2 else 'FAIL'})")
    if "calibration" in res:
        c = res["calibration"]
        print("\n" + c["table"])
        for row in c["plans"]:
            ok = 1 / 1.5 <= row["ratio"] <= 1.5
            print(f"predicted vs achieved, {row['plan']}: median achieved / predicted = {row['ratio']:.2f} over "
                  f"{c['units']} units (target within a factor 1.5: {'PASS' if ok else 'FAIL'})")
    print(f"\n{res['load_after']} at the end (before: {res['load_before']})")


if __name__ == "__main__":
    main()
