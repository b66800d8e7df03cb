"""Benchmark: the survey's visiting order, readout overlap and ETA (issues 6 and 14).

1. Planned motion of the visiting orders at 20 deg/s, 40 deg/s^2 (the real rig's default)
   and at the simulated table's speeds: serpentine, the tour (default effort) and the tour
   given 10x the solver's effort (the practical optimum); solve times.
2. A 400-point survey on the in-process rig with modelled time (wall time, target <= 30 s).
3. With --wire: 400 points through the real drivers against the wire-level emulators (the
   NSP line paced at 115200 baud) at --wire-velocity/--wire-acceleration (default 20, 40),
   in real time: serpentine with sequential readout (today's), the tour sequential, the tour
   with readout during the next move; wall times, ratios, the time split, and the ETA's error
   at point 1 and at 10 % done against the final wall time.  At 20 deg/s that takes about
   20 min; --wire-n 100 (or --wire-velocity 120 --wire-acceleration 1800) is a shorter check.

    python benchmarks/survey.py [--repeats 3] [--wire] [--wire-n 400] [--wire-velocity 20]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from sail_rig.config import RigConfig, SimConfig, sim_config
from sail_rig.rig import axis_speeds
from sail_rig.runfile import read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig, plan_eta
from sequences.engine import EngineSettings
from sequences.plans import ring_survey


def planned(v, a, settle, order, effort=1):
    from sequences import ordering

    ordering._memory.clear()  # solve times without the cache
    os.environ["SAIL_RIG_CACHE_DIR"] = tempfile.mkdtemp(prefix="sail-rig-bench-tours-")
    t0 = time.perf_counter()
    p = ring_survey(settle_s=settle, velocity_deg_s=v, acceleration_deg_s2=a, order=order, effort=effort,
                    limits_deg=[[-180, 180]] * 3)
    return p, time.perf_counter() - t0


class EtaProbe:
    """Observer: the progress bar's ETA (the plan's, corrected) at point 1 and at 10 % done."""

    def __init__(self, eta, n_total):
        self.eta, self.n10 = eta, max(1, math.ceil(0.1 * n_total))
        self.t0 = None
        self.at = {}

    def __call__(self, ev):
        if ev.kind == "run_started":
            self.t0 = time.monotonic()
        elif ev.kind == "recorded" and self.t0 is not None:
            done = ev.n_done
            if done in (1, self.n10):
                el = time.monotonic() - self.t0
                self.at[done] = (el, self.eta.eta_s(done, el))


def one_survey(tmp: Path, config: RigConfig, options: RigOptions, settle_s: float, order="tour",
               overlap=True, n=400):
    v, a = axis_speeds(config)
    t0 = time.perf_counter()
    rig = open_session_rig(config, options)
    plan = ring_survey(n=n, settle_s=settle_s, velocity_deg_s=v, acceleration_deg_s2=a, order=order,
                       start_deg=[float(x) for x in rig.stage.actual_deg()],
                       limits_deg=[[lim.lo_deg, lim.hi_deg] for lim in rig.stage.limits()])
    path = tmp / f"run-{time.monotonic_ns()}.h5"
    writer = create_run(path, rig, plan, options)
    probe = EtaProbe(plan_eta(plan, config, options, overlap=overlap), plan.n)
    try:
        t_run = time.perf_counter()
        summary = make_engine(rig, plan, writer, observers=[probe],
                              settings=EngineSettings(overlap_readout=overlap)).run()
        run_wall = time.perf_counter() - t_run
    finally:
        writer.close()
        rig.close()
    wall = time.perf_counter() - t0
    assert read_run(path).n == n, "survey incomplete"
    return {"wall": wall, "run_wall": run_wall, "summary": summary, "probe": probe, "plan": plan}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--wire", action="store_true", help="also through the drivers and emulators, in real time")
    ap.add_argument("--wire-n", type=int, default=400, help="points of the wire-level surveys")
    ap.add_argument("--wire-velocity", type=float, default=20.0, help="deg/s of the emulated table")
    ap.add_argument("--wire-acceleration", type=float, default=40.0, help="deg/s^2 of the emulated table")
    ap.add_argument("--settle", type=float, default=0.05)
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    sim_v, sim_a = axis_speeds(sim_config())
    for v, a in (([20.0] * 3, [40.0] * 3), (sim_v, sim_a)):
        serp, _ = planned(v, a, args.settle, "serpentine")
        tour, ts = planned(v, a, args.settle, "tour")
        best, tb = planned(v, a, args.settle, "tour", effort=10)
        s, t, b = (p.order_info["motion_s"] for p in (serp, tour, best))
        print(f"planned motion at {v[0]:g} deg/s, {a[0]:g} deg/s^2: serpentine {s:.1f} s, tour {t:.1f} s "
              f"({t / s:.3f}x serpentine, target <= 0.80; solved in {ts:.2f} s), tour at 10x effort {b:.1f} s "
              f"(solved in {tb:.2f} s; default is {100 * (t / b - 1):+.2f} % from it, target within 3 %)")

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        walls, modelled = [], []
        for _ in range(args.repeats):
            r = one_survey(tmp, sim_config(), RigOptions(seed=1), args.settle)
            walls.append(r["wall"])
            modelled.append(r["summary"].modelled_s)
        print(f"in-process rig, modelled time: median wall {statistics.median(walls):.2f} s for 400 points "
              f"(modelled rig time {statistics.median(modelled):.0f} s; target <= 30 s wall)")
        if not args.wire:
            return
        cfg = RigConfig(sim=SimConfig(velocity_deg_s=args.wire_velocity, acceleration_deg_s2=args.wire_acceleration))
        opts = RigOptions(wire="pty", seed=1)
        runs = {}
        for label, order, overlap in (("serpentine, sequential readout (today)", "serpentine", False),
                                      ("tour, sequential readout", "tour", False),
                                      ("tour, readout during the next move", "tour", True)):
            r = one_survey(tmp, cfg, opts, args.settle, order=order, overlap=overlap, n=args.wire_n)
            runs[label] = r
            s = r["summary"]
            base = runs["serpentine, sequential readout (today)"]["run_wall"]
            tm = s.timing
            eta_lines = []
            for k, (el, eta) in sorted(r["probe"].at.items()):
                final_left = r["run_wall"] - el
                err = (el + eta - r["run_wall"]) / r["run_wall"]
                eta_lines.append(f"ETA at point {k}: {eta:.1f} s, actual {final_left:.1f} s left "
                                 f"(total off by {100 * err:+.1f} %)")
            print(f"wire, {args.wire_n} points at {args.wire_velocity:g} deg/s, {label}: wall {r['run_wall']:.1f} s "
                  f"({r['run_wall'] / base:.3f}x today's; planned motion {r['plan'].order_info['motion_s']:.1f} s), "
                  f"{s.retries} retries\n    split: moves {tm['move_s']:.1f} s, settles {tm['settle_s']:.1f} s, "
                  f"measurements {tm['measure_s']:.1f} s, readout {tm['read_s']:.1f} s sequential + "
                  f"{tm['read_overlapped_s']:.1f} s during moves, recording {tm['record_s']:.1f} s"
                  f"\n    " + "; ".join(eta_lines))


if __name__ == "__main__":
    main()
