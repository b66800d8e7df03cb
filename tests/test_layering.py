"""The layering rule, checked on the source: ``drivers`` (interfaces, codecs, real drivers) imports
nothing from the application (``sail_rig``), the simulators (``sim_backends``) or the sequencer;
the sequencer knows devices only through ``drivers`` (never a simulator).  Imports are read with
``ast``, so an import inside a function counts too."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RULES = {
    "drivers": ("sail_rig", "sim_backends", "sequences"),
    "sequences": ("sim_backends", "sail_rig.gui", "sail_rig.commands", "sail_rig.rig", "sail_rig.session"),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


@pytest.mark.parametrize("package", sorted(RULES))
def test_package_imports_follow_the_layering(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files
    bad = [f"{p.relative_to(ROOT)}:{line}: imports {mod}" for p in files for line, mod in imported_modules(p)
           if any(mod == f or mod.startswith(f + ".") for f in RULES[package])]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_imports_inside_functions(tmp_path):
    p = tmp_path / "m.py"
    p.write_text("def f():\n    from sim_backends.world import World\n    import sail_rig.rig\n")
    assert imported_modules(p) == [(2, "sim_backends.world"), (3, "sail_rig.rig")]
