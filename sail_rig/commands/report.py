"""``sail-rig report RUN.h5 --cal CAL --out DIR [--pdf [FILE]]``: a self-contained report folder."""

from __future__ import annotations

NAME = "report"
HELP = ("Write the evaluation report: a self-contained folder (index.html, PNG figures of Figs. 7, 10, 11 and "
        "the residual vectors) and, with --pdf, the same content as one PDF.")
DESCRIPTION = """\
The evaluation of a run under a calibration (as sail-rig evaluate computes it), as a
self-contained folder DIR: index.html and PNG figures of the error of every method
over the field of view (Fig. 10), the cumulative weighted error against boresight
angle (Fig. 11), the image fidelity (Fig. 7) and the residual vectors; with --pdf,
the same content as one PDF.

  sail-rig report EVAL.h5 --cal UNIT.cal.json --out REPORT --pdf
"""


def add_arguments(parser):
    from ._common import add_overwrite, input_file, output_dir, run_file, seed
    from .evaluate import add_min_valid

    parser.add_argument("run", metavar="RUN.h5", type=run_file, help="run file to evaluate")
    parser.add_argument("--cal", required=True, metavar="CAL", type=input_file,
                        help="calibration file (from calibrate --out)")
    parser.add_argument("--out", required=True, metavar="DIR", type=output_dir,
                        help="directory for index.html and the figures")
    parser.add_argument("--pdf", nargs="?", const=True, default=None, metavar="FILE",
                        help="also write the report as one PDF (default DIR/report.pdf)")
    add_overwrite(parser, "write into a directory that already has a report (and replace the PDF)")
    parser.add_argument("--methods", default=None, metavar="M[,M]", help="methods to run (default: all)")
    parser.add_argument("--seed", type=seed, default=0, help="noise seed of the simulated images")
    parser.add_argument("--no-table", action="store_true",
                        help="print the header and warnings but not Table 3 (when evaluate printed it already)")
    add_min_valid(parser)


def run(args) -> int:
    import os

    from sail_rig.cli import UserError
    from sail_rig.report import report_header, terminal_summary, write_report

    from ._common import load_calibration, load_run, output_file, refuse_overwrite
    from .evaluate import parse_methods, usable_evaluation

    if os.path.exists(os.path.join(args.out, "index.html")) and not args.overwrite:
        raise UserError(f"{args.out} already holds a report; not overwriting it (use --overwrite)")
    if isinstance(args.pdf, str):
        if not args.pdf.lower().endswith(".pdf"):
            raise UserError(f"--pdf {args.pdf}: the file name must end in .pdf")
        import argparse

        try:
            output_file(args.pdf)
        except argparse.ArgumentTypeError as exc:
            raise UserError(f"--pdf {args.pdf}: {exc}") from None
        refuse_overwrite(args.pdf, args.overwrite, "report's PDF", inputs=(args.run, args.cal))
    parse_methods(args.methods)
    cal = load_calibration(args.cal)
    run_data = load_run(args.run)
    ev = usable_evaluation(args, run_data, cal)
    header = report_header(ev, cal, run_data, args.run, args.cal, seed=args.seed)  # with the usability warning
    try:
        files = write_report(ev, cal, args.out, run_name=args.run, cal_name=args.cal, run=run_data, pdf=args.pdf,
                             seed=args.seed, header=header)
    except OSError as exc:
        raise UserError(f"cannot write the report: {exc}") from None
    if args.no_table:
        print("Report\n" + header.text())
    else:
        print(terminal_summary(ev, header))
    pdf = [f for f in files if f.endswith(".pdf")]
    print(f"report: {os.path.join(args.out, 'index.html')} ({len(files)} files)" + (f"; PDF {pdf[0]}" if pdf else ""))
    return 0
