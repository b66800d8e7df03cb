"""The command line's help, as a user meets it: every (sub-)command's --help works, says
what the command does, shows each option's default, and speaks the user's language.

The parsers are discovered by walking the real parser, so commands added later are
checked without being listed here.
"""

import argparse
import contextlib
import io
import pkgutil
import re
import shlex

import pytest

import sail_rig.commands
from sail_rig import cli


def walk(parser, path=()):
    """(path, parser) for the parser and every sub-command parser below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from walk(sub, path + (name,))


PARSERS = list(walk(cli.build_parser()))
IDS = [" ".join(p) or "sail-rig" for p, _ in PARSERS]


def help_text(path) -> str:
    """What ``sail-rig PATH --help`` prints, run in-process; asserts it exits 0."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            code = cli.main(list(path) + ["--help"])
        except SystemExit as exc:
            code = exc.code
    assert code == 0, f"sail-rig {' '.join(path)} --help exited {code}"
    return out.getvalue()


def flat(text: str) -> str:
    return " ".join(text.split())


def default_forms(value) -> set[str]:
    """The ways a hand-written help text may state a default."""
    forms = {str(value)}
    if isinstance(value, float):
        forms.add(f"{value:g}")
    if isinstance(value, int) and not isinstance(value, bool):
        forms.add(hex(value))
    if isinstance(value, (list, tuple)):
        forms.add(", ".join(map(str, value)))
    return forms


def test_the_walk_finds_nested_commands():
    names = set(IDS)
    assert {"sail-rig", "survey", "calibrate", "emulate", "emulate esp301", "stage move"} <= names


def test_every_command_module_is_registered():
    modules = {m.name for m in pkgutil.iter_modules(sail_rig.commands.__path__) if not m.name.startswith("_")}
    registered = {m.rsplit(".", 1)[1] for m in cli.COMMANDS}
    assert modules == registered, "a module in sail_rig/commands is not in cli.COMMANDS (or the reverse)"


@pytest.mark.parametrize("path,parser", PARSERS, ids=IDS)
def test_help_exits_0_describes_the_command_and_shows_every_default(path, parser):
    text = help_text(path)
    assert (parser.description or "").strip(), f"sail-rig {' '.join(path)} --help has no description"
    assert flat(parser.description.splitlines()[0])[:40] in flat(text)
    formatter = cli.HelpFormatter(parser.prog)
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
            continue
        if action.help is argparse.SUPPRESS:
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help, f"sail-rig {' '.join(path)}: {name} has no help text"
        expanded = formatter._expand_help(action)
        assert expanded.lower().count("default") <= 1, f"{name}: default stated twice: {expanded!r}"
        assert flat(expanded) in flat(text)
        if cli.shows_default(action):
            assert "default" in expanded.lower(), f"{name}: default {action.default!r} not shown"
            assert any(form in expanded for form in default_forms(action.default)), (
                f"{name}: help says {expanded!r}, but the default is {action.default!r}")


@pytest.mark.parametrize("path,parser", PARSERS, ids=IDS)
def test_help_has_no_noise_and_no_internal_names(path, parser):
    text = help_text(path)
    assert "(default: None)" not in text and "(default: False)" not in text and "(default: [])" not in text
    internal = re.findall(r"\b(?:sail_rig|sim_backends|drivers|sequences|benchmarks)\.[a-z_]+|\b\w+\.py\b", text)
    assert not internal, f"sail-rig {' '.join(path)} --help names internals: {internal}"
    assert "``" not in text, "reStructuredText markup in a help text"


def test_top_level_help_says_what_the_tool_does_and_the_order_of_work():
    text = flat(help_text(()))
    assert "sun sensor" in text and "survey" in text and "calibrat" in text
    order = [text.index(f"sail-rig {c} ") for c in ("survey", "calibrate", "evaluate", "report")]
    assert order == sorted(order)
    if "check" in {m.rsplit(".", 1)[1] for m in cli.COMMANDS}:
        assert "sail-rig check" in text


@pytest.mark.parametrize("example,what", cli.workflow_lines({m.rsplit(".", 1)[1] for m in cli.COMMANDS}))
def test_the_order_of_work_examples_are_valid_command_lines(example, what, tmp_path, monkeypatch):
    argv = shlex.split(example)
    assert argv[0] == "sail-rig"
    monkeypatch.chdir(tmp_path)  # the files an example names exist here (the parser checks inputs)
    for arg in argv:
        if re.fullmatch(r"[A-Z][\w.]*\.(?:toml|h5|json)", arg):
            (tmp_path / arg).write_text("")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            cli.build_parser().parse_args(argv[1:])
        except SystemExit:
            pytest.fail(f"{example!r} does not parse: {err.getvalue()}")


def test_a_check_command_replaces_the_stage_status_step():
    with_check = [e for e, _ in cli.workflow_lines({"check", "stage", "survey"})]
    without = [e for e, _ in cli.workflow_lines({"stage", "survey"})]
    assert with_check[0].startswith("sail-rig check") and not any("stage" in e for e in with_check)
    assert without[0].startswith("sail-rig stage")


def test_formatter_shows_defaults_but_not_flags_or_empty_ones():
    p = cli.Parser(prog="x")
    p.add_argument("--n", type=int, default=400, help="points")
    p.add_argument("--zero", type=float, default=0.0, help="offset")
    p.add_argument("--flag", action="store_true", help="a flag")
    p.add_argument("--none", default=None, help="nothing")
    p.add_argument("--list", action="append", default=[], help="many")
    p.add_argument("--said", type=int, default=3, help="three (default 3)")
    sub = p.add_subparsers(dest="cmd")
    child = sub.add_parser("child", help="the child's one line")
    text = flat(p.format_help())
    assert "points (default: 400)" in text and "offset (default: 0.0)" in text
    assert "a flag (default" not in text and "nothing (default" not in text and "many (default" not in text
    assert "three (default 3)" in text and "(default 3) (default" not in text
    assert isinstance(child, cli.Parser) and child.description == "the child's one line"


COMMANDS = [(p, x) for p, x in PARSERS if len(p) == 1]


@pytest.mark.parametrize("path,parser", COMMANDS, ids=[p[0] for p, _ in COMMANDS])
def test_every_command_describes_more_than_its_help_line_with_an_example(path, parser):
    # repair, export and plan showed their help line again as --help's description; demo and gui had
    # no example (qa round).
    if any(isinstance(a, argparse._SubParsersAction) for a in parser._actions):
        pytest.skip("a command of sub-commands: its sub-commands describe themselves")
    top = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    one_line = next(c.help for c in top._choices_actions if c.dest == path[0])
    assert flat(parser.description) != flat(one_line), f"sail-rig {path[0]} --help only repeats its help line"
    assert re.search(rf"^  sail-rig {path[0]}\b", parser.description, re.M), (
        f"sail-rig {path[0]} --help shows no example")
