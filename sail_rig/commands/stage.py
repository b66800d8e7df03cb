"""``sail-rig stage``: operate the rotary table by hand (status, enable, disable, move, home, stop)."""

from __future__ import annotations

import json
import sys

NAME = "stage"
HELP = "Operate the rotary table: status, enable, disable, move, home, stop."
DESCRIPTION = """\
Operate the rotary table by hand: read its status (angles, limits, speeds, motor
state, whether the axes are referenced), turn the motors on or off, move it to
joint angles (or by them), home it, stop it. A target past a software limit, or
a move to a motor that is off, is refused before anything is sent to the
controller; `move` and `home` never turn the motors on by themselves (--enable
does). Ctrl-C during a move stops the table.

  sail-rig stage --config RIG.toml status [--json]
  sail-rig stage --config RIG.toml enable
  sail-rig stage --config RIG.toml move 0 -30 45
  sail-rig stage --sim move 0 5 0 --relative --enable

Joint angles are theta1, theta2, theta3 of axes X, Y, Z (outer to inner), degrees.
"""


def add_arguments(parser):
    from ._common import finite, input_file, number

    timeout = number(0, 86400, lo_open=True, unit="s")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", metavar="RIG.toml", type=input_file, help="rig configuration file")
    src.add_argument("--sim", action="store_true", help="an in-process simulated table")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("status", help="angles, limits, speeds, motor state and whether the axes are referenced")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    sub.add_parser("enable", help="turn the motors on (and send the software limits and speeds again)")
    sub.add_parser("disable", help="turn the motors off (the axes are then free and their reference lapses: "
                                   "`home` again before a survey that must survive a power cycle)")
    p = sub.add_parser("move", help="move to joint angles (deg), or by them with --relative")
    # Three positionals, not nargs=3 with a tuple metavar: argparse (3.11) cannot print that in
    # --help or in its "required" message.
    for i, axis in zip((1, 2, 3), "XYZ"):
        p.add_argument(f"theta{i}", type=finite, metavar=f"THETA{i}", help=f"joint {i} (axis {axis}) angle, deg")
    p.add_argument("--relative", action="store_true", help="angles are offsets from the commanded position")
    p.add_argument("--enable", action="store_true", help="turn the motors on first if they are off")
    p.add_argument("--timeout", type=timeout, default=None, metavar="S",
                   help="stop the table if the move has not ended after S seconds (default: wait)")
    p = sub.add_parser("home", help="home every axis (a home search: the axes are referenced afterwards)")
    p.add_argument("--enable", action="store_true", help="turn the motors on first if they are off")
    p.add_argument("--timeout", type=timeout, default=None, metavar="S",
                   help="stop the table if homing has not ended after S seconds (default: wait)")
    sub.add_parser("stop", help="decelerate every axis to rest (motors that are off are left alone)")


def _config(args):
    from sail_rig.config import load_config, sim_config

    return sim_config() if args.sim else load_config(args.config)


def _fmt(v) -> str:
    return "  ".join(f"{x:10.4f}" for x in v)


def _row(label: str, values) -> str:
    return f"{label:<12}" + "  ".join(f"{v:>10}" for v in values)


def motor_rows(states) -> list[str]:
    """The motor-state lines of ``status`` (also used by ``sail-rig check``)."""
    return [_row("motor", ["on" if s.enabled else "OFF" for s in states]),
            _row("referenced", ["LOST" if s.position_lost else ("yes" if s.referenced else "no") for s in states]),
            _row("moving", ["yes" if s.moving else "no" for s in states]),
            _row("alarm", [f"{s.alarm_code:#x}" if s.alarm_code else "-" for s in states])]


def _enable_hint(args) -> str:
    if args.sim:
        return "add --enable (the simulated table is a new one in every command)"
    return f"`sail-rig stage --config {args.config} enable` first, or add --enable"


def run(args) -> int:
    from drivers.errors import DeviceError, LimitError, NotReadyError, PositionLost
    from sail_rig.cli import UserError
    from sail_rig.rig import close_stage, open_stage, remember_stage

    config = _config(args)
    stage, notes = open_stage(config)
    try:
        if args.action == "status":
            act, cmd = stage.actual_deg(), stage.commanded_deg()
            lim = stage.limits()
            states = stage.motor_state()
            if args.json:
                print(json.dumps({"axes": list(stage.names), "identity": stage.identify(),
                                  "actual_deg": act.tolist(), "commanded_deg": cmd.tolist(),
                                  "limits_deg": [[l.lo_deg, l.hi_deg] for l in lim],
                                  "velocity_deg_s": stage.velocity_deg_s().tolist(),
                                  "acceleration_deg_s2": stage.acceleration_deg_s2().tolist(),
                                  "motors": [{"axis": s.axis, "enabled": s.enabled, "referenced": s.referenced,
                                              "moving": s.moving, "alarm_code": s.alarm_code,
                                              "alarm_text": s.alarm_text, "position_lost": s.position_lost}
                                             for s in states],
                                  "notes": notes}))
            else:
                print(f"stage: {stage.identify()}")
                print(_row("axis", stage.names))
                print("actual_deg  " + _fmt(act))
                print("command_deg " + _fmt(cmd))
                print("lo_deg      " + _fmt([l.lo_deg for l in lim]))
                print("hi_deg      " + _fmt([l.hi_deg for l in lim]))
                print("vel_deg_s   " + _fmt(stage.velocity_deg_s()))
                for line in motor_rows(states):
                    print(line)
                for s in states:
                    if s.alarm_code and s.alarm_text:
                        print(f"alarm {s.axis}: {s.alarm_code:#x} {s.alarm_text}")
                for n in notes:
                    print(f"note: {n}")
                if not all(s.referenced for s in states) and not any(s.position_lost for s in states):
                    print("note: axes not referenced count from where the table stood at power-up; "
                          "`home` references them")
            return 0
        if args.action == "stop":
            stage.stop()
            print("stopped")
            return 0
        if args.action in ("enable", "disable"):
            (stage.enable if args.action == "enable" else stage.disable)()
            remember_stage(stage, config.stage)
            on = [s.enabled for s in stage.motor_state()]
            print(f"motors {'on' if args.action == 'enable' else 'off'}: "
                  + ", ".join(f"{n} {'on' if o else 'OFF'}" for n, o in zip(stage.names, on))
                  + (" (software limits and speeds sent again)" if args.action == "enable" else
                     "; the reference lapsed (positions count as from power-up until `home`)"))
            return 0
        if getattr(args, "enable", False) and not all(s.enabled for s in stage.motor_state()):
            stage.enable()
            print("motors on (--enable)")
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
        if args.action == "home":
            print("homed: every axis referenced")
        return 0
    except LimitError as exc:
        raise UserError(str(exc)) from None
    except NotReadyError as exc:
        what = "; ".join(f"axis {a}: {r}" for a, r in exc.reasons.items())
        print(f"sail-rig stage: {what}: nothing moved; {_enable_hint(args)}", file=sys.stderr)
        return 1
    except PositionLost as exc:
        print(f"sail-rig stage: {exc}", file=sys.stderr)
        return 1
    except DeviceError as exc:
        print(f"sail-rig stage: {type(exc).__name__}: {exc}", file=sys.stderr)
        try:
            stage.stop()
        except DeviceError:
            pass
        return 1
    finally:
        close_stage(stage, config.stage)
