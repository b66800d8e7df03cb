"""Reliability, long form: kill -9 a survey mid-run, repair, resume (issues 6 and 12).

Each trial starts a 400-point survey on the simulated rig and kills it (``kill -9``)
twice, each time at a point count drawn from the file's own progress; checks that
every kill landed mid-survey (1 to N-1 complete points in the killed file), that a
plain ``h5py.File(path, "r")`` refuses the killed file and, after ``sail-rig repair``,
the project's first read or ``--resume`` (one of the three at random), sees every
complete row; resumes it to the end; and checks that the file holds exactly N
distinct points, that ``/samples/time`` never decreases, and that every recorded
image equals the one captured.  A trial that fails is reported, never retried.

    python benchmarks/kill_resume.py [--trials 20] [--n 400] [--kills 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter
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
    kills: list[int] = []
    ways: Counter = Counter()
    durations = []
    t0 = time.monotonic()
    for k in range(args.trials):
        t1 = time.monotonic()
        with tempfile.TemporaryDirectory() as d:
            try:
                r = kill_and_resume(Path(d), args.n, rng, kills=args.kills)
            except AssertionError as exc:
                print(f"trial {k + 1}: FAILED: {exc}", flush=True)
                continue
        durations.append(time.monotonic() - t1)
        ok += 1
        kills += r["at_kill"]
        ways.update(r["ways"])
        print(f"trial {k + 1}: killed at {', '.join(str(x) for x in r['at_kill'])} of {args.n} complete points "
              f"(opened by {', '.join(r['ways'])}); {r['rows']} distinct points, time monotonic, "
              f"{r['checked']} images checked against the captures", flush=True)
    print(f"{ok} of {args.trials} trials passed in {time.monotonic() - t0:.0f} s "
          f"(median trial {np.median(durations) if durations else float('nan'):.1f} s)")
    if kills:
        print(f"{len(kills)} kills, all mid-survey: complete points at the kill min {min(kills)}, "
              f"median {int(np.median(kills))}, max {max(kills)} of {args.n}; "
              f"plain h5py opened every killed file after: "
              + ", ".join(f"{w} {c}x" for w, c in sorted(ways.items())))
    return 0 if ok == args.trials else 1


if __name__ == "__main__":
    raise SystemExit(main())
