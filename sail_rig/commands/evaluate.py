"""``sail-rig evaluate RUN.h5 --cal CAL [--json]``: Table 3, image fidelity (Fig. 7)."""

from __future__ import annotations

import sys

NAME = "evaluate"
HELP = "Evaluate the peak-position methods on a run under a calibration (Table 3, Fig. 7)."
DESCRIPTION = """\
Table 3 for one run under one calibration: every peak-position method estimates the
sun vector from each of the run's images, and its error is the angle to the direction
Eq. 51 gives for the logged joints with the calibrated mounting; the same on
paper-model images simulated for the same directions (the synthetic column). Means
are solid-angle weighted (Eq. 50). Also the image fidelity (Fig. 7): the rms
difference between each image and the model's. Use an evaluation survey, not the
calibration survey, for errors the calibration has not seen.

  sail-rig evaluate EVAL.h5 --cal UNIT.cal.json [--json]

The --json format: docs/conventions.md.
"""


def add_min_valid(parser) -> None:
    """``--min-valid``: the share of the planned samples that must be valid (shared with report)."""
    from sail_rig.evaluation import DEFAULT_MIN_VALID

    from ._common import fraction

    parser.add_argument("--min-valid", type=fraction, default=DEFAULT_MIN_VALID, metavar="FRACTION",
                        help="refuse to report results when fewer than this share of the survey's planned "
                             f"samples are valid (default {DEFAULT_MIN_VALID:g}); below 1, a warning with "
                             "the counts is printed and embedded")


def parse_methods(text):
    """The --methods list, checked (None: all)."""
    from sail_rig.cli import UserError
    from sail_rig.ppe import METHODS

    if text is None:  # not given: all (an empty --methods "" names none, and is refused below)
        return None
    methods = [m.strip() for m in text.split(",") if m.strip()]
    if not methods:
        raise UserError(f"--methods {text!r} names no method (choose from {', '.join(METHODS)})")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise UserError(f"--methods: unknown method(s) {', '.join(bad)} "
                        f"(choose from {', '.join(METHODS)})")
    return methods


def usable_evaluation(args, run_data, cal):
    """The evaluation of ``run_data``, refused (UserError, one line) when fewer than
    ``args.min_valid`` of the planned samples are valid; a warning on stderr otherwise."""
    from sail_rig.cli import UserError
    from sail_rig.evaluation import data_usability, evaluate_run, planned_samples

    early = data_usability(run_data.joints_deg, run_data.image, planned_samples(run_data))
    why = early.refusal(args.min_valid)  # from the data alone: no estimator needed to refuse
    if why is None:
        ev = evaluate_run(run_data, cal, methods=parse_methods(args.methods), seed=args.seed,
                          synthetic=not getattr(args, "no_synthetic", False))
        why = ev.usability.refusal(args.min_valid)
    if why:
        raise UserError(f"{args.run}: {why}")
    warning = ev.usability.warning()
    if warning:
        print(f"sail-rig {args.command}: warning: {warning}", file=sys.stderr)
    return ev


def add_arguments(parser):
    from ._common import input_file, run_file, seed

    parser.add_argument("run", metavar="RUN.h5", type=run_file, help="evaluation run file")
    parser.add_argument("--cal", required=True, metavar="CAL", type=input_file,
                        help="calibration file (from calibrate --out)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON (format: docs/conventions.md)")
    parser.add_argument("--methods", default=None, metavar="M[,M]",
                        help="methods to run (default: peak, centroid, linear_phase, nlsq, nlsq_model)")
    parser.add_argument("--no-synthetic", action="store_true",
                        help="skip the simulated paper-model images (the synthetic column)")
    parser.add_argument("--seed", type=seed, default=0, help="noise seed of the simulated images")
    add_min_valid(parser)


def run(args) -> int:
    from ._common import dumps, load_calibration, load_run, recorded_on

    parse_methods(args.methods)
    cal = load_calibration(args.cal)
    run_data = load_run(args.run)
    ev = usable_evaluation(args, run_data, cal)
    if args.json:
        d = ev.to_dict()
        d["run"], d["calibration"] = args.run, args.cal
        print(dumps(d))
    else:
        print(ev.table())
        print(recorded_on(run_data))
    return 0
