"""CI runs the README's test command, in an environment of its own (never the README's .venv)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _command(text: str, python: str) -> str:
    """The one line running pytest, with the environment's interpreter written PYTHON."""
    lines = [ln.strip() for ln in text.splitlines() if "-m pytest" in ln and not ln.strip().startswith("#")]
    assert len(lines) == 1, lines
    return lines[0].replace(python, "PYTHON")


def test_ci_runs_the_readmes_test_command_with_its_own_python():
    readme = _command((ROOT / "README.md").read_text(), ".venv/bin/python")
    ci = _command((ROOT / ".ci" / "run").read_text(), '"$CI_VENV/bin/python"')
    assert readme == ci == "QT_QPA_PLATFORM=offscreen PYTHON -m pytest -q"


def test_ci_builds_its_environment_outside_the_readmes_venv_and_removes_it():
    code = "\n".join(ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if not ln.lstrip().startswith("#"))
    assert ".venv" not in code, "CI must not touch the checkout's .venv"
    assert re.search(r'CI_VENV=\$\(mktemp -d', code)
    assert re.search(r"""trap 'rm -rf "\$CI_VENV"' EXIT""", code)
    assert "pip install -q -e '.[test]'" in code  # from the project's own files
