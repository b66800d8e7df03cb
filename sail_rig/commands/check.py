"""``sail-rig check``: the pre-flight of a rig, one line per check; exit 0 only when a survey could start."""

from __future__ import annotations

import json

NAME = "check"
HELP = "Pre-flight: open each device and check it, one line per check; exit 0 only when a survey could start."
DESCRIPTION = """\
Open the stage and the sensor and check, one line each: the port, the identity
(ESP301 VE?, the SS-330's PING), units, the software limits against the
configuration and the controller's own, motor state, drive alarms, whether the
axes are referenced, one capture (exposure, brightness, temperature), the lamp
as that capture sees it, and the line time the driver expects per capture.
Nothing moves.  Exit 0 when a survey could start, 1 when a check failed.
`sail-rig survey` runs the same checks before its first move.

  sail-rig check --config RIG.toml
  sail-rig check --sim [--wire pty]
"""


def add_arguments(parser):
    from ._common import input_file

    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", metavar="RIG.toml", type=input_file, help="the rig configuration")
    src.add_argument("--sim", action="store_true", help="the simulated rig")
    parser.add_argument("--wire", choices=("pty", "tcp"),
                        help="with --sim: the real drivers against the wire-level emulators")
    parser.add_argument("--json", action="store_true", help="machine-readable: a list of checks and 'ready'")


def run(args) -> int:
    from sail_rig.cli import UserError
    from sail_rig.config import load_config, sim_config
    from sail_rig.preflight import open_and_check, ready

    config = sim_config() if args.sim else load_config(args.config)
    if args.wire and config.sensor.driver != "sim":
        raise UserError("--wire is for the simulated rig")
    checks = open_and_check(config, wire=args.wire)
    ok = ready(checks)
    if args.json:
        print(json.dumps({"ready": ok, "checks": [c.as_dict() for c in checks]}, indent=1))
    else:
        for c in checks:
            print(c.line())
        failed = [c for c in checks if c.failed]
        print("ready: a survey can start" if ok else
              f"not ready: {len(failed)} check{'s' if len(failed) > 1 else ''} failed")
    return 0 if ok else 1
