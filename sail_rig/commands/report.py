"""``sail-rig report RUN.h5 --cal CAL --out DIR``: figures (PNG) and one HTML page."""

from __future__ import annotations

NAME = "report"
HELP = "Write the evaluation figures (Figs. 7, 10, 11, residual vectors) and an HTML page."


def add_arguments(parser):
    from ._common import add_overwrite, input_file, output_dir, seed
    from .evaluate import add_min_valid

    parser.add_argument("run", metavar="RUN.h5", type=input_file, help="run file to evaluate")
    parser.add_argument("--cal", required=True, metavar="CAL", type=input_file, help="calibration file")
    parser.add_argument("--out", required=True, metavar="DIR", type=output_dir,
                        help="directory for the PNG files and index.html")
    add_overwrite(parser, "write into a directory that already has a report")
    parser.add_argument("--methods", default=None, metavar="M[,M]", help="methods to run (default: all)")
    parser.add_argument("--seed", type=seed, default=0, help="noise seed of the simulated images")
    add_min_valid(parser)


def run(args) -> int:
    import os

    from sail_rig.cli import UserError
    from sail_rig.report import write_report

    from ._common import load_calibration, load_run
    from .evaluate import parse_methods, usable_evaluation

    if os.path.exists(os.path.join(args.out, "index.html")) and not args.overwrite:
        raise UserError(f"{args.out} already holds a report; not overwriting it (use --overwrite)")
    parse_methods(args.methods)
    cal = load_calibration(args.cal)
    run_data = load_run(args.run)
    ev = usable_evaluation(args, run_data, cal)
    files = write_report(ev, cal, args.out, run_name=args.run, cal_name=args.cal)
    print(ev.table())
    print(f"report: {os.path.join(args.out, 'index.html')} ({len(files)} files)")
    return 0
