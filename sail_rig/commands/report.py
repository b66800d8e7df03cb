"""``sail-rig report RUN.h5 --cal CAL --out DIR``: figures (PNG) and one HTML page."""

from __future__ import annotations

NAME = "report"
HELP = "Write the evaluation figures (Figs. 7, 10, 11, residual vectors) and an HTML page."
DESCRIPTION = """\
The evaluation of a run under a calibration (as sail-rig evaluate computes it), as
PNG figures and one HTML page in DIR: the error of every method over the field of
view (Fig. 10), the cumulative weighted error against boresight angle (Fig. 11), the
image fidelity (Fig. 7) and the residual vectors. Open DIR/index.html.

  sail-rig report EVAL.h5 --cal UNIT.cal.json --out REPORT
"""


def add_arguments(parser):
    parser.add_argument("run", metavar="RUN.h5", help="run file to evaluate")
    parser.add_argument("--cal", required=True, metavar="CAL", help="calibration file (from calibrate --out)")
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for the PNG files and index.html")
    parser.add_argument("--force", action="store_true", help="write into a directory that already has a report")
    parser.add_argument("--methods", default=None, metavar="M[,M]", help="methods to run (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the simulated images")


def run(args) -> int:
    import os

    from sail_rig.cli import UserError
    from sail_rig.evaluation import evaluate_run
    from sail_rig.report import write_report

    from ._common import load_calibration, load_run

    if os.path.exists(os.path.join(args.out, "index.html")) and not args.force:
        raise UserError(f"{args.out} already holds a report; not overwriting it (use --force)")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UserError(f"{args.out} exists and is not a directory")
    cal = load_calibration(args.cal)
    run_data = load_run(args.run)
    methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
    ev = evaluate_run(run_data, cal, methods=methods, seed=args.seed)
    files = write_report(ev, cal, args.out, run_name=args.run, cal_name=args.cal)
    print(ev.table())
    print(f"report: {os.path.join(args.out, 'index.html')} ({len(files)} files)")
    return 0
