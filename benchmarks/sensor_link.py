"""Benchmark: SS-330 capture through the driver against the NSP emulator over a pty.

Prints medians of the capture time, of the overhead the driver and link add
to the sensor's measurement time (budget: 10 ms), of the CPU time per capture
(no busy-waiting: far below the wall time), and the expected line transfer
time at 115200 baud (a pty does not pace bytes; a real RS-485 line adds it).

    python benchmarks/sensor_link.py [--n 30]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.ss330 import SS330  # noqa: E402
from sim_backends.link import PtyServer  # noqa: E402
from sim_backends.nsp_emulator import NspEmulator  # noqa: E402


def run(measurement_s: float, poll_first_s: float, n: int) -> dict:
    emu = NspEmulator(measurement_s=measurement_s)
    with PtyServer(emu) as srv, SS330(srv.url, baudrate=115200, poll_first_s=poll_first_s) as d:
        d.ping()
        d.capture()  # warm up
        wall, cpu, polls = [], [], []
        for _ in range(n):
            c0, t0 = time.process_time(), time.perf_counter()
            f = d.capture()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            polls.append(f.extras["polls"])
            assert f.retries == 0
        return {"capture": statistics.median(wall), "overhead": statistics.median(wall) - measurement_s,
                "cpu": statistics.median(cpu), "polls": statistics.median(polls),
                "transfer": d.expected_transfer_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="captures per case")
    args = ap.parse_args(argv)
    ok = True
    print(f"{'case':38s} {'capture':>9s} {'overhead':>9s} {'cpu':>8s} {'polls':>5s}")
    for meas, first, label in [(0.02, 0.02, "20 ms measurement, first poll 20 ms"),
                               (0.10, 0.10, "100 ms measurement, first poll 100 ms")]:
        r = run(meas, first, args.n)
        print(f"{label:38s} {r['capture']*1e3:7.2f}ms {r['overhead']*1e3:7.2f}ms "
              f"{r['cpu']*1e3:6.2f}ms {r['polls']:5.0f}")
        ok &= r["overhead"] <= 0.010
    print(f"expected line transfer time of one capture at 115200 baud: {r['transfer']*1e3:.2f} ms "
          f"(not paced by the pty; add it on a real line)")
    print("overhead within 10 ms budget:", "yes" if ok else "NO")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
