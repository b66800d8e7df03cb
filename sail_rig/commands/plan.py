"""``sail-rig plan``: build a survey's plan and say what it would do, without moving anything."""

from __future__ import annotations

import math

from sail_rig.cli import UserError

NAME = "plan"
HELP = ("Build the survey plan and print its points, visiting order, planned motion, estimated total "
        "and the limit check, without moving anything.")
DESCRIPTION = """\
Build the plan that survey would run with the same options, and say what it would do,
moving nothing and opening no device: the points and rings, the visiting order (and
the solver that found it) from --start, the speeds, the planned motion, the estimated
total (moves, settles, measurements, image transfers), the calibration accuracy the
plan predicts, and whether every target is within the stage's software limits (the
targets outside are named). The rig's speeds and limits come from --config, else the
simulated rig's; a --velocity or --acceleration above the stage's maximum, or a
--start beyond its travel, is refused.

  sail-rig plan --sim
  sail-rig plan --config rig.toml --n 200 --order serpentine --json

The --json format: docs/conventions.md.
"""


def add_arguments(p):
    from sail_rig.commands.survey import MAX_POINTS, MAX_RINGS, MAX_SETTLE_S, add_plan_arguments

    from ._common import input_file, integer, number

    src = p.add_mutually_exclusive_group()
    src.add_argument("--sim", action="store_true", help="the simulated rig (the default without --config)")
    src.add_argument("--config", metavar="RIG.toml", type=input_file,
                     help="the rig configuration (speeds, limits, sensor)")
    p.add_argument("--n", type=integer(1, MAX_POINTS), default=400, help="number of points")
    p.add_argument("--zeta-max", type=number(0, 90, lo_open=True, hi_open=True, unit="deg",
                                             why="the sun must be in front of the sensor"),
                   default=70.0, metavar="DEG", help="largest boresight angle")
    p.add_argument("--rings", type=integer(2, MAX_RINGS), default=13, help="number of rings")
    p.add_argument("--az-offset", type=number(-1, 1, unit="steps"), default=0.0, metavar="STEPS",
                   help="azimuth offset in steps")
    p.add_argument("--evaluation", action="store_true", help="the evaluation survey (half-step azimuth offsets)")
    add_plan_arguments(p)
    p.add_argument("--settle", type=number(0, MAX_SETTLE_S, unit="s"), default=0.05, metavar="S",
                   help="extra settle after each move")
    p.add_argument("--velocity", type=float, metavar="DEG_S", help="speed of every axis for the plan and estimate")
    p.add_argument("--acceleration", type=float, metavar="DEG_S2", help="acceleration of every axis, likewise")
    p.add_argument("--start", metavar="X,Y,Z", default="0,0,0",
                   help="joint angles the table starts from, deg (default 0,0,0; a survey uses the present ones)")
    p.add_argument("--no-overlap", action="store_true", help="estimate with each image read before the next move")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def _positive(name: str, value):
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"{name} must be a positive number, got {value:g}")
    return float(value)


def _start(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise UserError(f"--start must be three joint angles in deg, X,Y,Z; got {text!r}")
    return vals


def build(args):
    """(plan, estimate, config, limits) for the options of ``args`` (also used by the tests)."""
    from drivers.stage import AxisLimits
    from sail_rig.commands.survey import theta1_option
    from sail_rig.config import load_config, sim_config
    from sail_rig.rig import axis_speeds
    from sail_rig.session import RigOptions, plan_estimate, rig_timing
    from sequences.plans import ring_survey

    if args.rings > args.n:
        raise UserError(f"--rings {args.rings} is more than --n {args.n} points: every ring needs at least one")
    config = load_config(args.config) if args.config else sim_config()
    velocity = _positive("--velocity", args.velocity)
    acceleration = _positive("--acceleration", args.acceleration)
    axes = config.stage.axes
    for opt, value, key in (("--velocity", velocity, "max_velocity_deg_s"),
                            ("--acceleration", acceleration, "max_acceleration_deg_s2")):
        top = min(getattr(a, key) for a in axes)
        if value is not None and value > top:
            raise UserError(f"{opt} {value:g} is above the stage's maximum {top:g} (stage.axes.*.{key})")
    start = _start(args.start)
    for a, x in zip(axes, start):
        if not a.travel_lo_deg <= x <= a.travel_hi_deg:
            raise UserError(f"--start: axis {a.name} at {x:g} deg is beyond the stage's travel "
                            f"{a.travel_lo_deg:g}..{a.travel_hi_deg:g} deg")
    timing = rig_timing(config, RigOptions(), overlap=not args.no_overlap, velocity_deg_s=velocity,
                        acceleration_deg_s2=acceleration)
    v, acc = axis_speeds(config)
    v = list(timing.velocity_deg_s) if velocity else v
    acc = list(timing.acceleration_deg_s2) if acceleration else acc
    limits = [AxisLimits(a.lo_deg, a.hi_deg) for a in config.stage.axes]
    try:
        plan = ring_survey(n=args.n, zeta_max_deg=args.zeta_max, n_rings=args.rings,
                           az_offset=0.5 if args.evaluation else args.az_offset, settle_s=args.settle,
                           order=args.order, velocity_deg_s=v, acceleration_deg_s2=acc,
                           theta1_deg=theta1_option(args.theta1), start_deg=start,
                           limits_deg=[[lim.lo_deg, lim.hi_deg] for lim in limits],
                           overlap_readout=not args.no_overlap,
                           name="evaluation_survey" if args.evaluation else "ring_survey")
    except ValueError as exc:
        raise UserError(f"cannot plan this survey: {exc}") from None
    est = plan_estimate(plan, config, timing=timing)
    return plan, est, config, limits


def _prediction(plan):
    """The calibration accuracy the plan should give (sail_rig.predicted_accuracy), or None."""
    import numpy as np

    from sail_rig.predicted_accuracy import predict_for_plan

    try:
        return predict_for_plan(plan)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        return None


def run(args) -> int:
    from sail_rig.commands._common import dumps
    from sail_rig.commands.survey import _fmt

    plan, est, config, limits = build(args)
    bad = plan.preflight(limits, [a.name for a in config.stage.axes])
    info = plan.order_info
    result = {
        "plan": plan.name, "n": plan.n, "order": plan.parameters["order"], "solver": info.get("solver"),
        "visiting_order": [p.index for p in plan.points],
        "motion_s": est.motion_s, "estimated_s": est.total_s,
        "estimate": {k: v for k, v in est.as_dict().items() if k not in ("n", "estimated_s")},
        "velocity_deg_s": list(plan.parameters["velocity_deg_s"]),
        "acceleration_deg_s2": list(plan.parameters["acceleration_deg_s2"]),
        "start_deg": list(plan.parameters["start_deg"]), "overlap_readout": plan.parameters["overlap_readout"],
        "limits": {"ok": not bad, "n_violations": len(bad),
                   "violations": [{"point": b.point, "axis": b.axis, "target_deg": b.target_deg,
                                   "limit_deg": b.limit_deg} for b in bad]},
    }
    pred = _prediction(plan)
    result["predicted_calibration"] = pred.as_dict() if pred is not None else None
    if args.json:
        print(dumps(result))
        return 0 if not bad else 1
    first = ", ".join(str(i) for i in result["visiting_order"][:12])
    more = ", ..." if plan.n > 12 else ""
    print(f"plan: {plan.name}, {plan.n} points to {plan.parameters['zeta_max_deg']:g} deg in "
          f"{plan.parameters['n_rings']} rings")
    print(f"order: {result['order']} ({result['solver'] or 'no solver'}) from {result['start_deg']} deg: "
          f"{first}{more}")
    print(f"speeds: {', '.join(f'{x:g}' for x in result['velocity_deg_s'])} deg/s, "
          f"{', '.join(f'{x:g}' for x in result['acceleration_deg_s2'])} deg/s^2")
    e = est
    print(f"planned motion: {e.motion_s:.1f} s ({_fmt(e.motion_s)})")
    print(f"estimated total: {e.total_s:.1f} s ({_fmt(e.total_s)}): moves {e.motion_s:.1f} s, settles "
          f"{e.settle_s:.1f} s, measurements {e.measurement_s:.1f} s, transfers {e.transfer_s:.1f} s"
          f"{' (the rest during moves)' if plan.parameters['overlap_readout'] else ''}")
    for line in (pred.lines() if pred is not None else ["predicted calibration: not available"]):
        print(line)
    if bad:
        lines = "\n  ".join(str(b) for b in bad[:20])
        extra = f"\n  ... and {len(bad) - 20} more" if len(bad) > 20 else ""
        print(f"limit check: {len(bad)} target(s) outside the software limits:\n  {lines}{extra}")
        return 1
    print("limit check: every target within the software limits")
    return 0
