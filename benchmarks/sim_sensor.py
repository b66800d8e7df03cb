"""Benchmark: frames per second of the in-process simulated SS-330 with all its effects (issue 5).

Target >= 2,000 frames/s: Eq. 51 from the table's actual joints, the tabulated
paper pattern with per-slit amplitudes, scattered light, dark current, the
subarray gain step, auto-exposure, shot and read noise, 12-bit counts.

    python benchmarks/sim_sensor.py [--frames 4000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from sim_backends.world import World


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    world = World(seed=1)
    stage = world.stage()
    stage.enable()
    stage.move((0.0, -35.0, 60.0)).wait(30)
    sensor = world.sensor(measurement_s=0.0, transfer_s=0.0)
    sensor.capture()  # tables built
    rates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for _ in range(args.frames):
            sensor.capture()
        rates.append(args.frames / (time.perf_counter() - t0))
    print(f"in-process simulated SS-330, all effects: median {statistics.median(rates):.0f} frames/s "
          f"(min {min(rates):.0f}, {args.repeats} repeats of {args.frames}; target >= 2000)")


if __name__ == "__main__":
    main()
