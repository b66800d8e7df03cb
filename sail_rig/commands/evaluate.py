"""``sail-rig evaluate RUN.h5 --cal CAL [--json]``: Table 3, image fidelity (Fig. 7)."""

from __future__ import annotations

NAME = "evaluate"
HELP = "Evaluate the peak-position methods on a run under a calibration (Table 3, Fig. 7)."


def add_arguments(parser):
    parser.add_argument("run", metavar="RUN.h5", help="evaluation run file")
    parser.add_argument("--cal", required=True, metavar="CAL", help="calibration file (from calibrate --out)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON (CONVENTIONS)")
    parser.add_argument("--methods", default=None, metavar="M[,M]",
                        help="methods to run (default: peak, centroid, linear_phase, nlsq, nlsq_model)")
    parser.add_argument("--no-synthetic", action="store_true", help="skip the simulated images")
    parser.add_argument("--seed", type=int, default=0, help="noise seed of the simulated images")


def run(args) -> int:
    from sail_rig.cli import UserError
    from sail_rig.evaluation import evaluate_run
    from sail_rig.ppe import METHODS

    from ._common import dumps, load_calibration, load_run

    methods = None
    if args.methods:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad:
            raise UserError(f"--methods: unknown method(s) {', '.join(bad)}")
    cal = load_calibration(args.cal)
    run_data = load_run(args.run)
    ev = evaluate_run(run_data, cal, methods=methods, seed=args.seed, synthetic=not args.no_synthetic)
    if args.json:
        d = ev.to_dict()
        d["run"], d["calibration"] = args.run, args.cal
        print(dumps(d))
    else:
        print(ev.table())
    return 0
