"""Benchmark: a stage driver against its emulator (a separate process, so CPU figures are the driver's).

    python benchmarks/stage.py [--driver esp301|modbus] [--n 20] [--transport pty|tcp]

Prints medians of the protocol overhead of a move-and-settle round trip
(wall time of move()+wait() minus the modelled profile + settle time), and
the driver's CPU share (time.process_time / wall) while waiting on a long move.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.esp301 import Esp301Stage  # noqa: E402
from drivers.stage import AxisLimits, trapezoid_time  # noqa: E402

V, A, SETTLE = 20.0, 40.0, 0.05


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--transport", choices=["pty", "tcp"], default="pty")
    ap.add_argument("--driver", choices=["esp301", "modbus"], default="esp301")
    args = ap.parse_args()
    opt = ["--pty"] if args.transport == "pty" else ["--tcp", "127.0.0.1:0"]
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", args.driver, *opt,
                             "--velocity", str(V), "--acceleration", str(A), "--settle", str(SETTLE)],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        kw = dict(timeout_s=0.5, velocity_deg_s=[V] * 3, acceleration_deg_s2=[A] * 3,
                  settle_s=SETTLE, limits=[AxisLimits(-180, 180)] * 3)
        if args.driver == "esp301":
            st = Esp301Stage(url, **kw)
        else:
            from drivers.azmodbus import AzModbusStage

            st = AzModbusStage(url, steps_per_deg=(100,) * 3, **kw)
        st.enable()
        rng = np.random.default_rng(1)
        pos = np.zeros(3)
        overheads, moves = [], []
        for _ in range(args.n):
            target = np.round(rng.uniform(-10, 10, 3), 2)
            model_s = max(trapezoid_time(t - p, V, A) for p, t in zip(pos, target)) + SETTLE
            t0 = time.perf_counter()
            st.move(target).wait(30)
            wall = time.perf_counter() - t0
            overheads.append(wall - model_s)
            moves.append(model_s)
            pos = target
        # CPU while waiting on a long move (about 5 s)
        target = pos + np.array([100.0, 0, 0])
        model_s = trapezoid_time(100, V, A) + SETTLE
        c0, w0 = time.process_time(), time.perf_counter()
        st.move(target).wait(60)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        st.move([0, 0, 0]).wait(60)
        st.close()
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"{args.driver} over {args.transport}, {args.n} moves, median modelled move {statistics.median(moves) * 1e3:.1f} ms")
    print(f"median protocol overhead per move-and-settle: {statistics.median(overheads) * 1e3:.2f} ms "
          f"(min {min(overheads) * 1e3:.2f}, max {max(overheads) * 1e3:.2f})")
    print(f"long move {model_s:.2f} s modelled, {wall:.2f} s wall, driver CPU {cpu:.3f} s = {100 * cpu / wall:.2f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
