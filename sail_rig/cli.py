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


def _remembering(base):
    """``base`` action that also notes, in ``namespace._given``, that the user typed the option
    (so that a command can tell a typed value from a default: ``_common.given(args)``)."""

    class Remembering(base):
        def __call__(self, parser, namespace, values, option_string=None):
            super().__call__(parser, namespace, values, option_string)
            if option_string is not None:
                given = set(getattr(namespace, "_given", ()) or ())
                given.add(self.dest)
                namespace._given = given

    Remembering.__name__ = f"Remembering{base.__name__}"
    return Remembering


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``sail-rig CMD: error: ...``, exit 2) and
    whose options remember whether they were typed."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        for name, base in ((None, argparse._StoreAction), ("store", argparse._StoreAction),
                           ("store_true", argparse._StoreTrueAction),
                           ("store_false", argparse._StoreFalseAction),
                           ("store_const", argparse._StoreConstAction), ("append", argparse._AppendAction)):
            self.register("action", name, _remembering(base))

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from sail_rig import __version__

    parser = Parser(prog="sail-rig", description=__doc__.splitlines()[0])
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
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            cmd = f"sail-rig {args.command}" if getattr(args, "command", None) else "sail-rig"
            parser.exit(2, f"{cmd}: error: unrecognized arguments: {' '.join(extra)} (see {cmd} --help)\n")
    except SystemExit as exc:  # --help, --version, or a bad argument (one line printed already)
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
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
