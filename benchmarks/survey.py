"""Benchmark: a 400-point survey on the simulated rig (issue 6).

Prints the wall time of a survey on the in-process rig with modelled time
(target <= 30 s, logging included) and, with --wire, through the real
drivers against the wire-level emulators at their default motion (target
<= 120 s); and the planned motion time of the chosen visiting order against
visiting the points in grid order.

    python benchmarks/survey.py [--repeats 3] [--wire]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from sail_rig.config import sim_config
from sail_rig.rig import axis_speeds
from sail_rig.runfile import read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sequences.ordering import compare_orders
from sequences.plans import ring_survey


def one_survey(tmp: Path, options: RigOptions, settle_s: float) -> tuple[float, float, int]:
    config = sim_config()
    v, a = axis_speeds(config)
    t0 = time.perf_counter()
    rig = open_session_rig(config, options)
    plan = ring_survey(settle_s=settle_s, velocity_deg_s=v, acceleration_deg_s2=a)
    path = tmp / f"run-{time.monotonic_ns()}.h5"
    writer = create_run(path, rig, plan, options)
    try:
        summary = make_engine(rig, plan, writer).run()
    finally:
        writer.close()
        rig.close()
    wall = time.perf_counter() - t0
    assert read_run(path).n == 400, "survey incomplete"
    return wall, summary.modelled_s, summary.retries


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--wire", action="store_true", help="also through the drivers and emulators (about 2 min)")
    ap.add_argument("--settle", type=float, default=0.05)
    args = ap.parse_args()

    v, a = axis_speeds(sim_config())
    chosen = ring_survey(settle_s=args.settle, velocity_deg_s=v, acceleration_deg_s2=a)
    grid = ring_survey(settle_s=args.settle, velocity_deg_s=v, acceleration_deg_s2=a, order="grid")
    cmp = compare_orders(grid.points, chosen.points, v, a)
    print(f"planned motion + settle at {v[0]:g} deg/s, {a[0]:g} deg/s^2: serpentine {cmp['chosen_order_s']:.1f} s, "
          f"grid order {cmp['grid_order_s']:.1f} s (saves {100 * cmp['saving']:.0f}%)")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        walls, modelled = [], []
        for _ in range(args.repeats):
            w, m, _ = one_survey(tmp, RigOptions(seed=1), args.settle)
            walls.append(w)
            modelled.append(m)
        print(f"in-process rig, modelled time: median wall {statistics.median(walls):.2f} s for 400 points "
              f"(modelled rig time {statistics.median(modelled):.0f} s; target <= 30 s wall)")
        if args.wire:
            w, m, r = one_survey(tmp, RigOptions(wire="pty", seed=1), args.settle)
            print(f"real drivers on the wire (pty): wall {w:.1f} s for 400 points, {r} retries (target <= 120 s)")
            w, m, r = one_survey(tmp, RigOptions(wire="pty", seed=1, fault_rate=0.01), args.settle)
            print(f"  with 1% of replies dropped or corrupted on both links: wall {w:.1f} s, {r} retries, all 400 points")


if __name__ == "__main__":
    main()
