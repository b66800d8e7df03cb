"""The ``sail-rig`` command line.

Each command module in ``COMMANDS`` defines ``NAME``, ``HELP`` (one line, shown
in the command list), optionally ``DESCRIPTION`` (the text at the top of its
``--help``; default ``HELP``), ``add_arguments(parser)`` and ``run(args) -> int``.

Every parser, nested ones included (``stage move``, ``emulate esp301``), is a
``Parser``: its ``--help`` shows each option's default (``HelpFormatter``) and a
sub-command added without a description gets its help line as one.  A command
module needs nothing of its own for that.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import textwrap

# In the order of work on a rig (the order ``sail-rig --help`` lists them in).
COMMANDS = [
    "sail_rig.commands.demo",
    "sail_rig.commands.check",
    "sail_rig.commands.stage",
    "sail_rig.commands.plan",
    "sail_rig.commands.survey",
    "sail_rig.commands.calibrate",
    "sail_rig.commands.evaluate",
    "sail_rig.commands.report",
    "sail_rig.commands.export",
    "sail_rig.commands.repair",
    "sail_rig.commands.gui",
    "sail_rig.commands.emulate",
    "sail_rig.commands.study",
]


from drivers.errors import DeviceError  # noqa: E402
from sail_rig.errors import UserError  # noqa: E402  (re-exported for command modules)

DESCRIPTION = """\
Control and analysis for a two-axis digital sun sensor test rig: a Sinclair
SS-330-class sensor on a three-axis rotary table under a sun-simulator lamp.
sail-rig runs the ring survey of sun directions and logs every image to an
HDF5 run file, calibrates the sensor's construction and mounting parameters
from it (Eq. 51 of the paper), evaluates the peak-position methods under that
calibration (Table 3) and writes a report: on the real rig or a simulated one.
"""

# The usual order of work: (command that must be registered, example, what it does).
# A line whose command is not registered is left out; the first line of a group with
# the same key wins (``check`` replaces the ``stage status`` line once it exists).
ORDER_OF_WORK = [
    ("check", "sail-rig check --config RIG.toml",
     "Check that the rig answers and is safe to move"),
    ("stage", "sail-rig stage --config RIG.toml status",
     "Check that the table answers (jog it with move, home, stop)"),
    ("plan", "sail-rig plan --config RIG.toml",
     "See the survey's points, order and duration, without moving"),
    ("survey", "sail-rig survey --config RIG.toml --out CAL.h5",
     "The 400-point calibration survey"),
    ("survey", "sail-rig survey --config RIG.toml --evaluation --out EVAL.h5",
     "The evaluation survey, at points the calibration never saw"),
    ("calibrate", "sail-rig calibrate CAL.h5 --out UNIT.cal.json",
     "Fit the 12 parameters of Eq. 51"),
    ("evaluate", "sail-rig evaluate EVAL.h5 --cal UNIT.cal.json",
     "Table 3: every peak-position method's error"),
    ("report", "sail-rig report EVAL.h5 --cal UNIT.cal.json --out REPORT",
     "Figures and an HTML page"),
]
# Lines that replace one another: the first registered one is shown.
_ALTERNATIVES = {"check": "first-step", "stage": "first-step"}

EPILOG_TAIL = """\
The same on the simulated rig, end to end, in one command:  sail-rig demo

A survey that was interrupted (Ctrl-C, a fault, a crash) continues with
sail-rig survey --resume RUN.h5. "sail-rig COMMAND --help" describes each command
and shows every option's default.

Frames, units, the paper's errata, the survey grid, the run-file layout, the --json
formats and the rig configuration: docs/conventions.md. Device protocols:
docs/protocols.md.
"""


def workflow_lines(registered) -> list[tuple[str, str]]:
    """(example, what) of the usual order of work, for the commands that are registered."""
    out, taken = [], set()
    for name, example, what in ORDER_OF_WORK:
        if name not in registered:
            continue
        group = _ALTERNATIVES.get(name)
        if group is not None:
            if group in taken:
                continue
            taken.add(group)
        out.append((example, what))
    return out


def _epilog(registered) -> str:
    body = "\n".join(f"  {i}. {what}\n       {example}"
                     for i, (example, what) in enumerate(workflow_lines(registered), 1))
    return f"The usual order of work on the rig:\n{body}\n\n{EPILOG_TAIL}"


# --------------------------------------------------------------------------- help formatting
class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, where there is one to show; keeps indented text blocks.

    No "(default: None)" or "(default: False)" noise: an option without a default value
    (None, an empty string or list, a flag) shows none, and a help text that already
    says "default" is left as written.  In descriptions and epilogs a paragraph with
    indented lines (examples, tables) keeps its line breaks; other paragraphs are
    wrapped.  Positionals with a tuple metavar (``stage move THETA1 THETA2 THETA3``)
    are listed instead of crashing argparse's help.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        if shows_default(action) and "default" not in text.lower():
            text += " (default: %(default)s)"
        return text

    def _fill_text(self, text, width, indent):
        blocks = re.split(r"\n\s*\n", text.strip("\n"))
        out = []
        for block in blocks:
            lines = block.splitlines()
            if any(line[:1].isspace() for line in lines):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(textwrap.fill(" ".join(line.strip() for line in lines), width,
                                         initial_indent=indent, subsequent_indent=indent,
                                         break_on_hyphens=False, break_long_words=False))
        return "\n\n".join(out)

    def _split_lines(self, text, width):
        # never break "--zeta-max" or "comma-separated" at its hyphen
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _format_action_invocation(self, action):
        if not action.option_strings and isinstance(action.metavar, tuple):
            return " ".join(action.metavar)
        return super()._format_action_invocation(action)


def shows_default(action: argparse.Action) -> bool:
    """True when ``action`` has a default worth showing in its help."""
    if action.help is argparse.SUPPRESS or action.default is argparse.SUPPRESS:
        return False
    if action.nargs == 0 or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        return False  # flags: store_true/false/const, help, version
    if not action.option_strings and action.nargs not in (argparse.OPTIONAL, argparse.ZERO_OR_MORE):
        return False  # a required positional has no default
    d = action.default
    return not (d is None or d is False or (isinstance(d, (str, list, tuple, dict, set)) and len(d) == 0))


class _SubParsers(argparse._SubParsersAction):
    """Sub-commands whose ``--help`` starts with their help line when no description is given."""

    def add_parser(self, name, **kwargs):
        if kwargs.get("description") is None and kwargs.get("help") not in (None, argparse.SUPPRESS):
            kwargs["description"] = kwargs["help"]
        return super().add_parser(name, **kwargs)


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
    """The parser of ``sail-rig`` and of every sub-command below it: its help shows defaults
    (``HelpFormatter``), a sub-command without a description gets its help line as one, its
    errors are one line (``sail-rig CMD: error: ...``, exit 2) and its options remember
    whether they were typed."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        self.register("action", "parsers", _SubParsers)
        for name, base in ((None, argparse._StoreAction), ("store", argparse._StoreAction),
                           ("store_true", argparse._StoreTrueAction),
                           ("store_false", argparse._StoreFalseAction),
                           ("store_const", argparse._StoreConstAction), ("append", argparse._AppendAction)):
            self.register("action", name, _remembering(base))

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from sail_rig import __version__

    modules = [importlib.import_module(m) for m in COMMANDS]
    parser = Parser(prog="sail-rig", description=DESCRIPTION,
                    epilog=_epilog({m.NAME for m in modules}))
    parser.add_argument("--version", action="version", version=f"sail-rig {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", title="commands")
    for mod in modules:
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP),
                           epilog=getattr(mod, "EPILOG", None))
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
    undo = _guard_streams()
    try:
        return int(args._run(args) or 0)
    except UserError as exc:
        print(f"sail-rig {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except DeviceError as exc:  # a device that cannot be used: one line (device, port, likely cause)
        print(f"sail-rig {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"sail-rig {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        sys.stdout.flush()  # here, where a closed pipe is caught, not at exit
        undo()


class _PipeSafe:
    """A text stream whose reader may go away (``sail-rig survey ... | less``, then q): the first write
    that finds the pipe closed points the descriptor at /dev/null and the command carries on (a survey
    is not stopped because its output has no reader any more)."""

    def __init__(self, stream):
        self._stream, self.broken = stream, False

    def _break(self) -> None:
        self.broken = True
        import os

        try:
            fd = os.open(os.devnull, os.O_WRONLY)
            os.dup2(fd, self._stream.fileno())
            os.close(fd)
        except (OSError, ValueError, AttributeError):
            pass

    def write(self, text):
        if not self.broken:
            try:
                return self._stream.write(text)
            except BrokenPipeError:
                self._break()
        return len(text)

    def flush(self):
        if not self.broken:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._break()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _guard_streams():
    """Wrap stdout and stderr in ``_PipeSafe`` (once: ``demo`` calls ``main`` again); returns the undo."""
    saved = (sys.stdout, sys.stderr)
    if not isinstance(sys.stdout, _PipeSafe):
        sys.stdout = _PipeSafe(sys.stdout)
    if not isinstance(sys.stderr, _PipeSafe):
        sys.stderr = _PipeSafe(sys.stderr)

    def undo():
        sys.stdout, sys.stderr = saved

    return undo


if __name__ == "__main__":
    raise SystemExit(main())
