"""The ``sail-rig`` command line: one sub-command per module of ``sail_rig.commands``.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.  Add a module to ``COMMANDS`` to register it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = [
    "sail_rig.commands.demo",
    "sail_rig.commands.emulate",
    "sail_rig.commands.calibrate",
    "sail_rig.commands.evaluate",
    "sail_rig.commands.export",
    "sail_rig.commands.gui",
    "sail_rig.commands.report",
    "sail_rig.commands.repair",
    "sail_rig.commands.survey",
    "sail_rig.commands.stage",
]


from sail_rig.errors import UserError  # noqa: E402  (re-exported for command modules)


def build_parser() -> argparse.ArgumentParser:
    from sail_rig import __version__

    parser = argparse.ArgumentParser(prog="sail-rig", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"sail-rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for modname in COMMANDS:
        mod = importlib.import_module(modname)
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except UserError as exc:
        print(f"sail-rig {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sail-rig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
