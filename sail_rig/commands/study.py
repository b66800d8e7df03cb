"""``sail-rig study estimators|calibration``: design studies on Dask (LocalCluster or a scheduler)."""

from __future__ import annotations

import math
import os
import sys

from sail_rig.cli import UserError

NAME = "study"
HELP = ("Design studies on Dask: every estimator over many sun directions and noise levels, or "
        "candidate survey plans calibrated on simulated units.")


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UserError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise UserError(f"{what}: give at least one value")
    bad = [v for v in vals if not math.isfinite(v)]
    if bad:
        raise UserError(f"{what}: {bad[0]} is not a finite number")
    return vals


def _common(p, default_out: str | None = None):
    p.add_argument("--seed", type=int, default=0, help="random seed (blocks and units spawn their own from it)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler (its workers need sail-rig installed); "
                        "default: a LocalCluster sized to this machine")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster workers (default: one per core)")
    p.add_argument("--in-process", action="store_true",
                   help="no Dask: run the blocks in a plain loop in this process (the reference)")
    p.add_argument("--overwrite", "--force", dest="overwrite", action="store_true",
                   help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_arguments(parser):
    from sail_rig.ppe import METHODS

    sub = parser.add_subparsers(dest="study", metavar="STUDY")
    e = sub.add_parser("estimators", help="every PPE method over sun directions uniform in solid angle",
                       description="Every peak-position estimator over N sun directions uniform in solid angle "
                                   "within the field, at each noise level sigma_G (Eq. 23, fast-renderer units), "
                                   "optionally on K units drawn with the simulator's tolerances; reduced per "
                                   "block and written as an xarray dataset (netCDF or zarr by the extension).")
    e.add_argument("--directions", type=int, required=True, metavar="N", help="number of sun directions")
    e.add_argument("--noise", required=True, metavar="A,B,...", help="noise levels sigma_G (peak = 1), e.g. 0.005,0.01,0.02")
    e.add_argument("--methods", default="peak,centroid,linear_phase,nlsq", metavar="M,M,...",
                   help=f"estimators to run ({', '.join(METHODS)})")
    e.add_argument("--tolerance-draws", type=int, default=0, metavar="K",
                   help="K units drawn with the simulator's tolerances (0: the Table 1 unit)")
    e.add_argument("--lamp-radius-deg", default=None, metavar="R,R,...",
                   help="lamp sizes: the source's apparent radius in deg (the sun's is 0.26), a dimension "
                        "lamp_radius of the dataset; images, estimator template and CRLB use each (default: "
                        "the unit's own source)")
    e.add_argument("--zeta-max", type=float, default=70.0, metavar="DEG", help="the field's boresight-angle limit")
    e.add_argument("--block-size", type=int, default=4096, metavar="N",
                   help="directions per block (results depend on it, not on the number of workers)")
    e.add_argument("--estimator-knows", choices=("construction", "all", "none"), default="construction",
                   help="parameters the estimator is given: the unit's construction parameters on Table 1 "
                        "optics (a calibrated unit), every true optic, or Table 1 alone")
    e.add_argument("--out", required=True, metavar="FILE.nc|DIR.zarr", help="the dataset to write")
    _common(e)

    c = sub.add_parser("calibration", help="candidate survey plans on simulated units: achieved and predicted accuracy",
                       description="For each candidate survey plan, K simulated units are surveyed in process "
                                   "(modelled time), calibrated, and their model error over the field compared "
                                   "with the truth (median, 90th percentile) and with the accuracy the plan "
                                   "predicts; with the planned survey time, as a table, a plot and a dataset.")
    c.add_argument("--plans", nargs="+", required=True, metavar="PLAN",
                   help="candidate plans, each n=POINTS,rings=K,zeta=DEG[,theta1=A+B...] (points per pass; "
                        "theta1 passes separated by +), e.g. n=400,rings=13,zeta=70 n=200,rings=9,zeta=70,theta1=0+90")
    c.add_argument("--units", type=int, required=True, metavar="K", help="simulated units per plan")
    c.add_argument("--method", default="nlsq", choices=METHODS, help="peak-position method of the calibration")
    c.add_argument("--field", type=float, default=70.0, metavar="DEG",
                   help="the field over which the model error is measured (default 70)")
    c.add_argument("--config", metavar="RIG.toml", help="the rig whose table the planned times are estimated for "
                                                         "(default: the simulated rig)")
    c.add_argument("--nominal-units", action="store_true",
                   help="every unit the simulator's default unit (no tolerance draws)")
    c.add_argument("--out", required=True, metavar="FILE.nc|DIR.zarr",
                   help="the dataset to write; the plot goes beside it (.png)")
    _common(c)


def _where(args) -> str | None:
    if args.in_process and args.scheduler:
        raise UserError("--in-process and --scheduler exclude each other")
    if args.workers is not None and (args.workers < 1 or args.scheduler or args.in_process):
        raise UserError("--workers N (N >= 1) sizes the LocalCluster; not with --scheduler or --in-process")
    if args.in_process:
        return "loop"
    if args.scheduler:
        from sail_rig.study.runner import StudyError, check_scheduler_address
        try:
            check_scheduler_address(args.scheduler)
        except StudyError as exc:
            raise UserError(str(exc)) from None
    return args.scheduler


def _check_out(path: str, overwrite: bool) -> None:
    from sail_rig.study.estimators import output_kind

    try:
        output_kind(path)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    parent = os.path.dirname(os.path.abspath(path.rstrip("/")))
    if not os.path.isdir(parent):
        raise UserError(f"{path}: the folder {parent} does not exist")
    from ._common import holds_measurements

    if os.path.isfile(path) and holds_measurements(path):
        raise UserError(f"{path} is a sail-rig run file (measured data); not replacing it with a study, "
                        "even with --overwrite: choose another name")
    if os.path.exists(path) and not overwrite:
        raise UserError(f"{path} exists; not overwriting a study (use --overwrite)")


def run(args) -> int:
    if not getattr(args, "study", None):
        raise UserError("name a study: `sail-rig study estimators ...` or `sail-rig study calibration ...`")
    where = _where(args)
    _check_out(args.out, args.overwrite)
    from sail_rig.study.runner import StudyError, StudyInterrupted

    try:
        if args.study == "estimators":
            return _estimators(args, where)
        return _calibration(args, where)
    except StudyError as exc:
        raise UserError(str(exc)) from None
    except StudyInterrupted as exc:
        rc = _interrupted(args, exc)
    except KeyboardInterrupt:  # before the blocks were handed out (the calibration study's predictions)
        print(f"sail-rig study: interrupted before the study started; nothing written ({args.out} not created)",
              file=sys.stderr)
        rc = 130
    _ignore_further_ctrl_c()
    return rc


def _ignore_further_ctrl_c() -> None:
    """The interrupted study is over and said so: a SIGINT that reaches the process once Python
    shuts down (and has put SIGINT back to its default action, after dask's own exit handlers)
    must not turn exit status 130 into death by signal.  Registered at exit only, so that a
    caller of ``cli.main`` in the same process keeps its Ctrl-C."""
    import atexit
    import signal

    atexit.register(signal.signal, signal.SIGINT, signal.SIG_IGN)  # LIFO: before dask's handlers


def _interrupted(args, exc) -> int:
    """Ctrl-C: one line saying what was written: nothing, or the finished part, marked incomplete."""
    from sail_rig.study.estimators import interrupted_path, write_dataset
    from sail_rig.study.runner import sigint_held

    part = getattr(exc, "partial", None)
    total, unit = getattr(exc, "total", len(exc.results)), getattr(exc, "unit", "blocks")
    if exc.info.mode != "loop" and exc.info.start_s == 0.0:
        when = "while the cluster was starting"
    else:
        when = f"after {len(exc.done)} of {total} {unit}"
    if part is None:
        print(f"sail-rig study: interrupted {when}; nothing written ({args.out} not created)", file=sys.stderr)
        return 130
    path = interrupted_path(args.out)
    with sigint_held(discard=True):  # the partial results are written whole, whatever else is pressed
        print(part.table())
        kind = write_dataset(part.to_dataset(), path, overwrite=True)
        if hasattr(part, "spec") and args.study == "calibration":
            from sail_rig.study.calibration import plot_study
            plot_study(part, os.path.splitext(path.rstrip("/"))[0] + ".png")
    print(f"sail-rig study: interrupted {when}; wrote those to {path} ({kind}, marked incomplete: attribute "
          f"status = {part.status()!r}); {args.out} not created", file=sys.stderr)
    return 130


def _estimators(args, where) -> int:
    from sail_rig.study.estimators import EstimatorStudy, run_estimator_study, write_dataset
    from sail_rig.study.runner import sigint_held
    from sail_rig.study.units import study_units

    noise = _floats(args.noise, "--noise")
    lamps = _floats(args.lamp_radius_deg, "--lamp-radius-deg") if args.lamp_radius_deg is not None else ()
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    if args.tolerance_draws < 0:
        raise UserError(f"--tolerance-draws must be >= 0, got {args.tolerance_draws}")
    if args.directions < 1:
        raise UserError(f"--directions must be >= 1, got {args.directions}")
    try:
        spec = EstimatorStudy(n_directions=args.directions, noise=noise, methods=methods,
                              units=tuple(study_units(args.seed, args.tolerance_draws)), seed=args.seed,
                              zeta_max_deg=args.zeta_max, block_size=args.block_size, knows=args.estimator_knows,
                              unit_draws=args.tolerance_draws, lamp_radius_deg=lamps)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    n_cells = len(spec.units) * len(spec.lamps) * len(noise) * len(methods)
    lamp_text = f" x {len(lamps)} lamp size(s)" if lamps else ""
    print(f"estimator study: {spec.n_directions:,} directions x {len(methods)} method(s) x {len(noise)} noise "
          f"level(s){lamp_text} x {len(spec.units)} unit(s) = {spec.n_directions * n_cells:,} estimates in "
          f"{len(spec.blocks)} block(s) of {spec.block_size}", flush=True)
    res = run_estimator_study(spec, scheduler=where, n_workers=args.workers, quiet=args.quiet)
    print(res.table())
    with sigint_held(discard=True):  # the study is done: a Ctrl-C now cannot leave half a file
        kind = write_dataset(res.to_dataset(), args.out, overwrite=args.overwrite)
    print(f"wrote {args.out} ({kind})")
    return 0


def _calibration(args, where) -> int:
    from sail_rig.study.calibration import (CalibrationStudy, parse_plan, plot_study, run_calibration_study)
    from sail_rig.study.estimators import write_dataset
    from sail_rig.study.runner import sigint_held

    if args.units < 1:
        raise UserError(f"--units must be >= 1, got {args.units}")
    if not 0 < args.field < 90:
        raise UserError(f"--field must be in (0, 90) deg, got {args.field}")
    try:
        plans = tuple(parse_plan(p) for p in args.plans)
        spec = CalibrationStudy(plans=plans, n_units=args.units, seed=args.seed, method=args.method,
                                field_deg=args.field, draw_units=not args.nominal_units, timing_config=args.config)
        if args.config:
            from sail_rig.config import load_config
            load_config(args.config)  # a bad file is a one-line error before any survey
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"calibration study: {len(plans)} plan(s) x {args.units} unit(s), peaks by {args.method}, "
          f"model error over {args.field:g} deg", flush=True)
    res = run_calibration_study(spec, scheduler=where, n_workers=args.workers, quiet=args.quiet)
    print(res.table())
    png = os.path.splitext(args.out.rstrip("/"))[0] + ".png"
    with sigint_held(discard=True):  # the study is done: a Ctrl-C now cannot leave half a file
        kind = write_dataset(res.to_dataset(), args.out, overwrite=args.overwrite)
        plot_study(res, png)
    print(f"wrote {args.out} ({kind}) and {png}")
    return 0 if res.all_ok else 1
