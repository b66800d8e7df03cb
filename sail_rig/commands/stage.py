"""``sail-rig stage``: jog the rotary table by hand (status, move, home, stop)."""

from __future__ import annotations

import json
import sys

NAME = "stage"
HELP = "Operate the rotary table: status, move, home, stop."


def add_arguments(parser):
    from ._common import finite, input_file, number

    timeout = number(0, 86400, lo_open=True, unit="s")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", metavar="RIG.toml", type=input_file, help="rig configuration file")
    src.add_argument("--sim", action="store_true", help="an in-process simulated table")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("status", help="actual and commanded angles, limits, speeds")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p = sub.add_parser("move", help="move to joint angles (deg), or by them with --relative")
    # Three positionals, not nargs=3 with a tuple metavar: argparse (3.11) cannot print that in
    # --help or in its "required" message.
    for i in (1, 2, 3):
        p.add_argument(f"theta{i}", type=finite, metavar=f"THETA{i}", help=f"joint {i} angle, deg")
    p.add_argument("--relative", action="store_true", help="angles are offsets from the commanded position")
    p.add_argument("--timeout", type=timeout, default=None, metavar="S", help="give up waiting after S seconds")
    p = sub.add_parser("home", help="home every axis")
    p.add_argument("--timeout", type=timeout, default=None, metavar="S", help="give up waiting after S seconds")
    sub.add_parser("stop", help="decelerate every axis to rest")


def _open(args):
    from drivers import make_stage
    from sail_rig.config import load_config, sim_config

    cfg = sim_config() if args.sim else load_config(args.config)
    return make_stage(cfg)


def _fmt(v) -> str:
    return "  ".join(f"{x:10.4f}" for x in v)


def run(args) -> int:
    from drivers.errors import DeviceError, LimitError
    from sail_rig.cli import UserError

    try:
        stage = _open(args)
    except DeviceError as exc:
        raise UserError(str(exc)) from None
    try:
        if args.action == "status":
            act, cmd = stage.actual_deg(), stage.commanded_deg()
            lim = stage.limits()
            if args.json:
                print(json.dumps({"axes": list(stage.names), "actual_deg": act.tolist(),
                                  "commanded_deg": cmd.tolist(),
                                  "limits_deg": [[l.lo_deg, l.hi_deg] for l in lim],
                                  "velocity_deg_s": stage.velocity_deg_s().tolist(),
                                  "acceleration_deg_s2": stage.acceleration_deg_s2().tolist()}))
            else:
                print("axis        " + "  ".join(f"{n:>10}" for n in stage.names))
                print("actual_deg  " + _fmt(act))
                print("command_deg " + _fmt(cmd))
                print("lo_deg      " + _fmt([l.lo_deg for l in lim]))
                print("hi_deg      " + _fmt([l.hi_deg for l in lim]))
                print("vel_deg_s   " + _fmt(stage.velocity_deg_s()))
            return 0
        if args.action == "stop":
            stage.stop()
            print("stopped")
            return 0
        stage.enable()
        if args.action == "move":
            target = [args.theta1, args.theta2, args.theta3]
            if args.relative:
                target = (stage.commanded_deg() + target).tolist()
            status = stage.move(target)
        else:
            status = stage.home()
        try:
            status.wait(args.timeout)
        except KeyboardInterrupt:
            stage.stop()
            raise
        print("actual_deg  " + _fmt(stage.actual_deg()))
        return 0
    except LimitError as exc:
        raise UserError(str(exc)) from None
    except DeviceError as exc:
        print(f"sail-rig stage: {type(exc).__name__}: {exc}", file=sys.stderr)
        try:
            stage.stop()
        except DeviceError:
            pass
        return 1
    finally:
        stage.close()
