"""Reliability, long form: kill -9 a survey at random moments, then --resume (issue 6).

Each trial kills a 400-point survey on the simulated rig twice at random
moments, checks the file opens after each kill, resumes it to the end and
checks that it holds exactly 400 distinct points and that every recorded
image equals the one captured.

    python benchmarks/kill_resume.py [--trials 20] [--n 400]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from survey_reliability import kill_and_resume  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--kills", type=int, default=2, help="kills per trial before the final resume")
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    ok = 0
    t0 = time.monotonic()
    for k in range(args.trials):
        with tempfile.TemporaryDirectory() as d:
            try:
                r = kill_and_resume(Path(d), args.n, rng, kills=args.kills, window_s=(0.8, 4.0))
            except AssertionError as exc:
                print(f"trial {k + 1}: FAILED: {exc}")
                continue
        ok += 1
        print(f"trial {k + 1}: {r['rows']} distinct points, {r['checked']} images checked against the captures, "
              f"the file existed and opened after {r['opens_after_kill']} of {args.kills} kills (the others came before it was created)")
    print(f"{ok} of {args.trials} trials passed in {time.monotonic() - t0:.0f} s")
    return 0 if ok == args.trials else 1


if __name__ == "__main__":
    raise SystemExit(main())
