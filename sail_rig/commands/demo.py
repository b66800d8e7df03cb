"""``sail-rig demo``: the main job on the simulated rig, end to end.

A calibration survey (400 points), an evaluation survey at other points
(half-step azimuths), the calibration of Eq. 51's 12 parameters, the Table 3
evaluation, a CSV export of the evaluation survey and the report (HTML and
PDF): the same commands an operator types, one after the other, into one
output folder.  Each table is printed once (the report prints its header,
not Table 3 again).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from sail_rig.cli import UserError

NAME = "demo"
HELP = "Simulated rig end to end: survey, evaluation survey, calibrate, evaluate, export, report."


def add_arguments(parser):
    parser.add_argument("--out", default="sail-rig-demo", metavar="DIR", help="output folder (default sail-rig-demo)")
    parser.add_argument("--n", type=int, default=400, help="points per survey (default 400)")
    parser.add_argument("--seed", type=int, default=1, help="simulator seed")
    parser.add_argument("--force", action="store_true", help="replace the output folder's earlier results")
    parser.add_argument("--paper-model", action="store_true", help="simulated sensor with the paper's image model")
    parser.add_argument("--no-report", action="store_true", help="skip the PNG/HTML report")


def run(args) -> int:
    from sail_rig.cli import main

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        if not args.force:
            raise UserError(f"{out} holds earlier results; give --force to replace them, or --out another folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    cal_run, eval_run, cal = out / "calibration_survey.h5", out / "evaluation_survey.h5", out / "calibration.json"
    common = ["--sim", "--n", str(args.n), "--quiet"] + (["--paper-model"] if args.paper_model else [])
    steps = [
        ("calibration survey", ["survey", *common, "--seed", str(args.seed), "--out", str(cal_run)]),
        ("evaluation survey", ["survey", *common, "--evaluation", "--seed", str(args.seed + 1),
                               "--out", str(eval_run)]),
        ("calibration", ["calibrate", str(cal_run), "--out", str(cal)]),
        ("evaluation", ["evaluate", str(eval_run), "--cal", str(cal)]),
        ("export", ["export", str(eval_run), "--cal", str(cal), "--csv", str(out / "evaluation_samples.csv")]),
    ]
    if not args.no_report:
        steps.append(("report", ["report", str(eval_run), "--cal", str(cal), "--out", str(out / "report"),
                                 "--pdf", "--no-table"]))
    t0 = time.monotonic()
    for title, argv in steps:
        print(f"\n=== {title}: sail-rig {' '.join(argv)}", flush=True)
        rc = main(argv)
        if rc:
            print(f"demo: {title} failed (exit {rc})")
            return rc
    print(f"\ndemo finished in {time.monotonic() - t0:.0f} s; results in {out}/"
          + ("" if args.no_report else f" (open {out / 'report' / 'index.html'})"))
    return 0
