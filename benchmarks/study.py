"""Benchmark: `sail-rig study` on Dask: throughput, scaling, overhead, agreement, predicted accuracy.

    python benchmarks/study.py [--directions 1000000] [--workers 1,2] [--units 20] [--json]
    python benchmarks/study.py --directions 50000 --units 20      # a smaller run

1. The estimator study (N directions x 4 methods x 3 noise levels, sigma_G 0.005, 0.01,
   0.02) as a plain in-process loop over its blocks, then on a LocalCluster of 1 and of 2
   single-threaded workers: directions per second, scaling 2 vs 1 worker (target >= 1.7x),
   overhead of the 1-worker cluster against the loop over the same blocks (target <= 10 %),
   and that all three give identical numbers.  Two kinds of figure:
   * CPU time per block (time.thread_time inside the block, where it ran) and page faults
     per block: what other developers' load on the shared cores changes least.  Also
     measured paired: the same blocks alternately in this process and in one LocalCluster
     worker (ABBA order), so both sides see the same load.
   * wall clock (the targets as the issue states them): valid only on a quiet machine;
     the load average is printed beside every run.
2. The study's NLSQ at sigma_G = 0.01 against benchmarks/table3.py (400-point surveys,
   Eq. 50, each direction random within its cell of the ring grid, so that table3.py's
   standard error holds the grid's quadrature error too): the difference in combined
   standard errors (target: within one; two is stated too).  table3.py's two fixed grids
   and its rotated rings are shown beside it, with the bias each leaves.
3. Predicted against achieved calibration model error (`study calibration`, >= 20 units per
   plan, the simulator's own imperfect units): median achieved / predicted within a factor
   of 1.5.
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


def _med(x) -> float:
    return float(np.median(x)) if len(x) else float("nan")


def estimator_part(n: int, block: int, workers: list[int], seed: int, skip_loop: bool, repeats: int) -> dict:
    """Every configuration ``repeats`` times, interleaved (loop, 1 worker, 2 workers, loop, ...), so
    that a load that comes and goes hits them alike; medians reported."""
    spec = EstimatorStudy(n_directions=n, noise=NOISE, methods=METHODS, block_size=block, seed=seed)
    out = {"directions": n, "block_size": block, "blocks": len(spec.blocks), "repeats": repeats, "runs": {}}
    ref = None
    configs = ([("loop", "loop", None)] if not skip_loop else []) + [(f"{w} worker(s)", None, w) for w in workers]
    runs = {c[0]: [] for c in configs}
    same = {c[0]: True for c in configs}
    for r in range(repeats):
        for label, where, w in configs:
            before = os.getloadavg()[0]
            res = run_estimator_study(spec, scheduler=where, n_workers=w, quiet=True)
            ds = res.to_dataset()
            if ref is None:
                ref = ds
            else:
                same[label] &= all(np.array_equal(ref[k].values, ds[k].values, equal_nan=True)
                                   for k in ("mean_error_deg", "rms_error_deg", "p99_error_deg",
                                             "error_histogram", "crlb_mean_error_deg"))
            i = res.info
            run = {"wall_s": i.wall_s, "compute_s": i.compute_s or i.wall_s, "start_s": i.start_s,
                   "block_cpu_s": _med(res.block_cpu_s), "block_wall_s": _med(res.block_wall_s),
                   "block_faults": _med(res.block_faults), "cpu_sum_s": float(np.sum(res.block_cpu_s)),
                   "wall_sum_s": float(np.sum(res.block_wall_s)), "load": (before, os.getloadavg()[0])}
            runs[label].append(run)
            print(f"  run {r + 1}/{repeats} {label:12s} wall {i.wall_s:7.1f} s (start {i.start_s:4.1f} s, compute "
                  f"{run['compute_s']:7.1f} s); per block: CPU {run['block_cpu_s']:.2f} s, wall "
                  f"{run['block_wall_s']:.2f} s, {run['block_faults']:.0f} page faults; load {before:.1f} -> "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
    for label, _, w in configs:
        rs = runs[label]
        med = {k: _med([x[k] for x in rs]) for k in rs[0] if k != "load"}
        med.update(directions_per_s=n / med["compute_s"], identical_to_first=same[label],
                   busy_fraction=med["wall_sum_s"] / ((w or 1) * med["compute_s"]),
                   loads=[x["load"] for x in rs], walls_s=[x["wall_s"] for x in rs])
        out["runs"][label] = med
    out["table"] = res.table()
    out["allocator"] = res.allocator
    nl = ref["mean_error_deg"].sel({"method": "nlsq", "noise": 0.01})
    se = ref["mean_error_stderr_deg"].sel({"method": "nlsq", "noise": 0.01})
    out["nlsq_1pct"] = {"mean_error_deg": float(nl), "stderr_deg": float(se)}
    rr = out["runs"]
    if "1 worker(s)" in rr and "2 worker(s)" in rr:
        one, two = rr["1 worker(s)"], rr["2 worker(s)"]
        out["scaling_2_vs_1"] = one["compute_s"] / two["compute_s"]
        out["scaling_2_vs_1_total"] = one["wall_s"] / two["wall_s"]
        out["cpu_ratio_2_vs_1"] = two["block_cpu_s"] / one["block_cpu_s"]
    if "loop" in rr and "1 worker(s)" in rr:
        one, loop = rr["1 worker(s)"], rr["loop"]
        out["overhead_1_worker_vs_loop"] = one["compute_s"] / loop["compute_s"] - 1
        out["overhead_1_worker_vs_loop_total"] = one["wall_s"] / loop["wall_s"] - 1
        out["cpu_ratio_worker_vs_loop"] = one["block_cpu_s"] / loop["block_cpu_s"]
    return out


def _timed_block(spec, b):
    """One block and what it cost where it ran (for the paired comparison)."""
    from sail_rig.study.estimators import run_block

    r = run_block(spec, b)
    return {"cpu_s": r.cpu_s, "wall_s": r.seconds, "faults": r.minor_faults, "pid": r.pid}


def paired_part(block: int, seed: int, pairs: int) -> dict:
    """The same blocks alternately in this process and in one LocalCluster worker (the study's own
    LocalCluster settings), in ABBA order: per-block CPU time and page faults side by side."""
    from sail_rig.study.runner import _local_cluster, sigint_held
    from multiprocessing import resource_tracker
    from distributed import Client

    spec = EstimatorStudy(n_directions=block * (2 * pairs + 2), noise=NOISE, methods=METHODS, block_size=block,
                          seed=seed + 1)
    loop, worker = [], []
    resource_tracker.ensure_running()
    with sigint_held():
        cluster, _ = _local_cluster(1)
    try:
        with Client(cluster, set_as_default=False) as c:
            c.submit(_timed_block, spec, 0, pure=False).result()  # both sides warm (tables, sigma fits)
            _timed_block(spec, 1)
            for k in range(pairs):
                b = 2 + 2 * k
                order = ("loop", "worker") if k % 2 == 0 else ("worker", "loop")
                for side, bb in zip(order, (b, b + 1)):
                    if side == "loop":
                        loop.append(_timed_block(spec, bb))
                    else:
                        worker.append(c.submit(_timed_block, spec, bb, pure=False).result())
    finally:
        cluster.close()
    f = lambda rs, k: _med([r[k] for r in rs])  # noqa: E731
    return {"pairs": pairs, "loop_cpu_s": f(loop, "cpu_s"), "worker_cpu_s": f(worker, "cpu_s"),
            "loop_wall_s": f(loop, "wall_s"), "worker_wall_s": f(worker, "wall_s"),
            "loop_faults": f(loop, "faults"), "worker_faults": f(worker, "faults"),
            "cpu_ratio": f(worker, "cpu_s") / f(loop, "cpu_s"), "wall_ratio": f(worker, "wall_s") / f(loop, "wall_s"),
            "load": os.getloadavg()[0]}


def table3_part(study: dict, seeds: int) -> dict:
    """table3.py's NLSQ on its default (stratified) surveys, and on its rotated rings and fixed grids."""
    from benchmarks.table3 import run as table3_run

    st = study["nlsq_1pct"]
    out = {"study_mean_error_deg": st["mean_error_deg"], "study_stderr_deg": st["stderr_deg"], "seeds": seeds}
    for grid in ("stratified", "rotated", "fixed"):
        t3 = table3_run(seeds, grid=grid)["nlsq"]
        diff = st["mean_error_deg"] - t3["mean_error_deg"]
        comb = math.hypot(st["stderr_deg"], t3["mean_error_stderr_deg"])
        out[grid] = {"mean_error_deg": t3["mean_error_deg"], "stderr_deg": t3["mean_error_stderr_deg"],
                     "difference_deg": diff, "difference_in_stderr": diff / comb if comb > 0 else float("nan")}
    return out


def calibration_part(plans, units: int, workers: int, seed: int) -> dict:
    spec = CalibrationStudy(plans=tuple(parse_plan(p) for p in plans), n_units=units, seed=seed)
    print(f"  calibration study: {len(plans)} plan(s) x {units} units on {workers} worker(s) ({load()})", flush=True)
    res = run_calibration_study(spec, n_workers=workers, quiet=True)
    med, p90 = res.achieved()
    rows = []
    for k, ps in enumerate(spec.plans):
        pred = res.predicted[k].model_rms_deg
        crlb = res.predicted_crlb[k].model_rms_deg
        rows.append({"plan": ps.label, "median_deg": float(med[k]), "p90_deg": float(p90[k]), "predicted_deg": pred,
                     "ratio": float(med[k] / pred), "predicted_crlb_deg": crlb, "ratio_crlb": float(med[k] / crlb),
                     "planned_min": float(res.planned_s[k] / 60),
                     "failed": sum(1 for o in res.outcomes if o.plan == k and o.error)})
    return {"units": units, "wall_s": res.info.wall_s, "plans": rows, "table": res.table(),
            "unit_source": spec.units()[0].source}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--directions", type=int, default=1_000_000)
    ap.add_argument("--block-size", type=int, default=4096)
    ap.add_argument("--workers", default="1,2", help="LocalCluster sizes to time")
    ap.add_argument("--skip-loop", action="store_true", help="no in-process reference loop (no overhead figure)")
    ap.add_argument("--repeats", type=int, default=1, help="interleaved repeats of every configuration (medians)")
    ap.add_argument("--pairs", type=int, default=6, help="paired loop/worker blocks (0: skip)")
    ap.add_argument("--seeds", type=int, default=40, help="table3.py surveys per grid")
    ap.add_argument("--units", type=int, default=20, help="units per plan in the calibration study (0: skip)")
    ap.add_argument("--plans", nargs="+", default=list(DEFAULT_PLANS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",") if w.strip()]
    print(f"study benchmark: {args.directions:,} directions x {len(METHODS)} methods x {len(NOISE)} noise levels; "
          f"{load()}", flush=True)
    res = {"load_before": load()}
    if args.pairs > 0:
        print(f"  paired blocks: {args.pairs} in this process and {args.pairs} in one LocalCluster worker ...", flush=True)
        res["paired"] = paired_part(args.block_size, args.seed, args.pairs)
    est = estimator_part(args.directions, args.block_size, workers, args.seed, args.skip_loop, args.repeats)
    res["estimators"] = est
    res["table3"] = table3_part(est, args.seeds)
    if args.units > 0:
        res["calibration"] = calibration_part(args.plans, args.units, max(workers), args.seed)
    res["load_after"] = load()
    if args.json:
        print(json.dumps({k: v for k, v in res.items()}, indent=1, default=str))
        return
    print("\n" + est["table"])
    print(f"\nallocator in the blocks: {est['allocator']}")
    if "paired" in res:
        pr = res["paired"]
        ok = pr["cpu_ratio"] <= 1.10
        print(f"\npaired blocks ({pr['pairs']} + {pr['pairs']}, ABBA; load {pr['load']:.1f} at the end): CPU per block "
              f"{pr['loop_cpu_s']:.2f} s in this process, {pr['worker_cpu_s']:.2f} s in a LocalCluster worker: "
              f"ratio {pr['cpu_ratio']:.3f} (<= 1.10: {'PASS' if ok else 'FAIL'}); wall per block "
              f"{pr['loop_wall_s']:.2f} / {pr['worker_wall_s']:.2f} s (ratio {pr['wall_ratio']:.3f}, load-dependent); "
              f"page faults per block {pr['loop_faults']:.0f} / {pr['worker_faults']:.0f}")
    print(f"\n{est['directions']:,} directions in {est['blocks']} blocks of {est['block_size']}, median of "
          f"{est['repeats']} interleaved run(s):")
    print(f"  {'':12s} {'wall':>8s} {'start':>6s} {'compute':>8s} {'dir/s':>8s} {'CPU/block':>9s} {'wall/block':>10s} "
          f"{'faults':>7s} {'busy':>5s}  load  identical")
    for label, r in est["runs"].items():
        ld = ", ".join(f"{a:.1f}-{b:.1f}" for a, b in r["loads"])
        print(f"  {label:12s} {r['wall_s']:7.1f}s {r['start_s']:5.1f}s {r['compute_s']:7.1f}s "
              f"{r['directions_per_s']:8.1f} {r['block_cpu_s']:8.2f}s {r['block_wall_s']:9.2f}s {r['block_faults']:7.0f} "
              f"{100 * r['busy_fraction']:4.0f}%  {ld}  {r['identical_to_first']}")
    if "cpu_ratio_worker_vs_loop" in est:
        c = est["cpu_ratio_worker_vs_loop"]
        print(f"\nCPU per block, 1 worker vs the loop: {c:.3f} (load-independent; <= 1.10: "
              f"{'PASS' if c <= 1.10 else 'FAIL'})")
    if "cpu_ratio_2_vs_1" in est:
        c = est["cpu_ratio_2_vs_1"]
        print(f"CPU per block, 2 workers vs 1: {c:.3f} (2 / this bounds the wall scaling on 2 free cores: "
              f"{2 / c:.2f}x)")
    if "scaling_2_vs_1" in est:
        s = est["scaling_2_vs_1"]
        print(f"wall-clock scaling, 2 workers vs 1 (compute phase): {s:.2f}x, with cluster start "
              f"{est['scaling_2_vs_1_total']:.2f}x (target >= 1.7x: {'PASS' if s >= 1.7 else 'FAIL'}; load-dependent)")
    if "overhead_1_worker_vs_loop" in est:
        o = est["overhead_1_worker_vs_loop"]
        print(f"wall-clock overhead, 1-worker LocalCluster vs the in-process loop over the same blocks: {100 * o:+.1f} % "
              f"(compute phase), {100 * est['overhead_1_worker_vs_loop_total']:+.1f} % with cluster start "
              f"(target <= 10 %: {'PASS' if o <= 0.10 else 'FAIL'}; load-dependent)")
    t = res["table3"]
    for grid, text in (("stratified", "each direction random in its cell: its standard error is complete"),
                       ("rotated", "rings rotated at random: the zeta quadrature stays"),
                       ("fixed", "two fixed grids: standard error of the noise only")):
        g = t[grid]
        d = g["difference_in_stderr"]
        verdict = (f"within 1: {'PASS' if abs(d) <= 1 else 'FAIL'}; within 2: {'PASS' if abs(d) <= 2 else 'FAIL'}"
                   if grid == "stratified" else "for comparison")
        print(f"NLSQ at sigma_G 0.01: study {t['study_mean_error_deg']:.5f} +- {t['study_stderr_deg']:.5f} deg, "
              f"table3.py --grid {grid} ({t['seeds']} surveys; {text}) {g['mean_error_deg']:.5f} +- "
              f"{g['stderr_deg']:.5f}: difference {d:+.2f} combined standard errors ({verdict})")
    if "calibration" in res:
        c = res["calibration"]
        print("\n" + c["table"])
        for row in c["plans"]:
            ok = 1 / 1.5 <= row["ratio"] <= 1.5
            print(f"predicted vs achieved, {row['plan']}: median {row['median_deg']:.4f} deg over {c['units']} units "
                  f"({c['unit_source']}), predicted {row['predicted_deg']:.4f} from the measured per-sample noise: "
                  f"ratio {row['ratio']:.2f} (target within a factor 1.5: {'PASS' if ok else 'FAIL'}); CRLB-based "
                  f"{row['predicted_crlb_deg']:.4f} (ratio {row['ratio_crlb']:.2f})")
    print(f"\n{res['load_after']} at the end (before: {res['load_before']})")


if __name__ == "__main__":
    main()
