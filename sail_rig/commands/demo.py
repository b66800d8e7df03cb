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
DESCRIPTION = """\
The main job on the simulated rig, end to end: a 400-point calibration survey, an
evaluation survey at other points (half-step azimuths), the calibration of the 12
parameters of Eq. 51, the Table 3 evaluation, a CSV export of the evaluation survey
and the report (HTML and PDF), into one folder. Each step is the command an operator
types on the real rig; each is printed before it runs.

The simulated unit is as imperfect as a real one: construction and mounting parameters
of its own, which the calibration has to find; optics off Table 1 by manufacturing
tolerances, which the image model fits; encoders that do not read the true angles; a
lamp that is not the sun; and images with the effects the paper's model lacks.
--unit-seed N draws another unit within the tolerances; --paper-model keeps the
paper's model exactly (Table 1 optics, its image and noise, perfect encoders).

  sail-rig demo
  sail-rig demo --out /tmp/unit7 --unit-seed 7 --overwrite
"""


MARKER = ".sail-rig-demo"  # written first into the demo's folder: only such a folder is ever replaced
OUTPUTS = ("calibration_survey.h5", "evaluation_survey.h5", "calibration.json", "evaluation_samples.csv",
           "report")  # every file and folder the steps write (demo_steps; a test holds the two together)


def add_arguments(parser):
    from ._common import add_overwrite, integer, output_dir

    parser.add_argument("--out", default="sail-rig-demo", metavar="DIR", type=output_dir, help="output folder")
    parser.add_argument("--n", type=integer(40, 100_000), default=400, help="points per survey")
    parser.add_argument("--seed", type=integer(0, 2**31), default=1,
                        help="simulator seed (the evaluation survey uses SEED + 1)")
    add_overwrite(parser, "replace the results of an earlier demo in the output folder (only a folder the "
                          "demo wrote, recognised by its marker file; anything else in it is left alone)")
    parser.add_argument("--paper-model", action="store_true",
                        help="the paper's model: Table 1 optics, its image and noise, perfect encoders, the sun")
    parser.add_argument("--unit-seed", type=integer(0, 2**31), default=None, metavar="N",
                        help="simulated unit N drawn within the manufacturing tolerances (default: the reference unit)")
    parser.add_argument("--no-report", action="store_true", help="skip the report (HTML and PDF)")


def prepare_folder(out: Path, overwrite: bool) -> None:
    """Make ``out`` ready for the demo: new or empty, or an earlier demo's (with ``overwrite``:
    its outputs are removed, nothing else).  A folder the demo did not write is refused."""
    import json

    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise UserError(f"{out} holds files the demo did not write (no {MARKER} marker); not touching it: "
                            "give --out a new or empty folder")
        if not overwrite:
            raise UserError(f"{out} holds an earlier demo's results; give --overwrite to replace them, "
                            "or --out another folder")
        for name in OUTPUTS:  # only what the demo writes; a lock file of a live run refuses below
            p = out / name
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            elif p.exists() or p.is_symlink():
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    from sail_rig import __version__

    (out / MARKER).write_text(json.dumps({"written_by": "sail-rig demo", "version": __version__,
                                          "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                          "outputs": list(OUTPUTS)}) + "\n")


def demo_steps(out: Path, args) -> list[tuple[str, list[str]]]:
    """(title, sail-rig argv) of each step, writing only ``OUTPUTS`` in ``out``."""
    cal_run, eval_run, cal = out / OUTPUTS[0], out / OUTPUTS[1], out / OUTPUTS[2]
    common = ["--sim", "--n", str(args.n), "--quiet"] + (["--paper-model"] if args.paper_model else [])
    if args.unit_seed is not None:
        common += ["--unit-seed", str(args.unit_seed)]
    steps = [
        ("calibration survey", ["survey", *common, "--seed", str(args.seed), "--out", str(cal_run)]),
        ("evaluation survey", ["survey", *common, "--evaluation", "--seed", str(args.seed + 1),
                               "--out", str(eval_run)]),
        ("calibration", ["calibrate", str(cal_run), "--out", str(cal)]),
        ("evaluation", ["evaluate", str(eval_run), "--cal", str(cal)]),
        ("export", ["export", str(eval_run), "--cal", str(cal), "--csv", str(out / OUTPUTS[3])]),
    ]
    if not args.no_report:
        steps.append(("report", ["report", str(eval_run), "--cal", str(cal), "--out", str(out / OUTPUTS[4]),
                                 "--pdf", "--no-table"]))
    return steps


def run(args) -> int:
    import sys

    from sail_rig.cli import main
    from sail_rig.runlock import current_holder

    out = Path(args.out)
    for name in OUTPUTS[:2]:
        h = current_holder(out / name)
        if h is not None:
            raise UserError(f"{out / name}: being written by {h.describe()}; not replacing it")
    prepare_folder(out, args.overwrite)
    t0 = time.monotonic()
    for title, argv in demo_steps(out, args):
        print(f"\n=== {title}: sail-rig {' '.join(argv)}", flush=True)
        rc = main(argv)
        if rc:
            print(f"sail-rig demo: {title} failed (exit {rc}); the steps before it are in {out}/", file=sys.stderr)
            return rc
    print(f"\ndemo finished in {time.monotonic() - t0:.0f} s; results in {out}/"
          + ("" if args.no_report else f" (open {out / 'report' / 'index.html'})"))
    return 0
