"""``sail-rig gui`` on a machine without Qt's system libraries names them and the apt-get line."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sail_rig.gui import qtcheck

ROOT = Path(__file__).resolve().parents[1]

LDD_OUTPUT = """\
\tlinux-vdso.so.1 (0x00007f51c8ca5000)
\tlibQt6XcbQpa.so.6 => /venv/PySide6/Qt/lib/libQt6XcbQpa.so.6 (0x00007f51c8bd8000)
\tlibxcb-cursor.so.0 => /lib/x86_64-linux-gnu/libxcb-cursor.so.0 (0x00007f51c8b75000)
\tlibxcb-icccm.so.4 => not found
\tlibxcb-keysyms.so.1 => not found
\tlibxcb-icccm.so.4 => not found
"""


def test_parse_ldd_and_packages():
    assert qtcheck.parse_ldd(LDD_OUTPUT) == ["libxcb-icccm.so.4", "libxcb-keysyms.so.1"]
    cases = {"libxcb-icccm.so.4": "libxcb-icccm4", "libxcb-keysyms.so.1": "libxcb-keysyms1",
             "libxkbcommon-x11.so.0": "libxkbcommon-x11-0", "libEGL.so.1": "libegl1",
             "libxcb-render-util.so.0": "libxcb-render-util0", "libX11-xcb.so.1": "libx11-xcb1",
             "libglib-2.0.so.0": "libglib2.0-0", "libdbus-1.so.3": "libdbus-1-3"}
    for so, pkg in cases.items():
        assert qtcheck.debian_package(so) == pkg
    msg = qtcheck.missing_message(["libxcb-icccm.so.4", "libxcb-keysyms.so.1"])
    assert "sudo apt-get install -y libxcb-icccm4 libxcb-keysyms1" in msg
    assert "libxcb-icccm.so.4" in msg and "README" in msg


def test_platform_choice():
    assert qtcheck.platform({"QT_QPA_PLATFORM": "offscreen:configfile=x.json"}) == "offscreen"
    assert qtcheck.platform({"QT_QPA_PLATFORM": "", "DISPLAY": ":0"}) in ("xcb", "native")
    assert qtcheck.problem({"QT_QPA_PLATFORM": "offscreen"}) == ""  # no display needed, no probe


@pytest.mark.skipif(shutil.which("cc") is None or shutil.which("ldd") is None, reason="needs a C compiler and ldd")
def test_a_library_that_is_not_there_is_named_with_its_package(tmp_path):
    """A real ldd on a real library whose dependency was removed (what a fresh machine looks like)."""
    dep_c, lib_c = tmp_path / "dep.c", tmp_path / "lib.c"
    dep_c.write_text("int sailrig_dep(void) { return 1; }\n")
    lib_c.write_text("int sailrig_dep(void);\nint sailrig_lib(void) { return sailrig_dep(); }\n")
    dep = tmp_path / "libsailrigtest-dep.so.3"
    subprocess.run(["cc", "-shared", "-fPIC", "-Wl,-soname,libsailrigtest-dep.so.3", "-o", str(dep), str(dep_c)],
                   check=True)
    lib = tmp_path / "libuser.so"
    subprocess.run(["cc", "-shared", "-fPIC", f"-Wl,-rpath,{tmp_path}", "-o", str(lib), str(lib_c), str(dep)],
                   check=True)
    assert qtcheck.missing_libraries([lib]) == []  # there: found
    dep.unlink()  # a machine without it
    assert qtcheck.missing_libraries([lib]) == ["libsailrigtest-dep.so.3"]
    msg = qtcheck.problem({"QT_QPA_PLATFORM": "xcb", "DISPLAY": ":0"}, libraries=[lib], run_probe=False)
    assert "libsailrigtest-dep.so.3" in msg and "apt-get install -y libsailrigtest-dep3" in msg


def test_the_gui_command_says_what_is_missing_instead_of_aborting(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(QT_QPA_PLATFORM="xcb", PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "sail_rig", "gui", "--sim", "--dir", str(tmp_path)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    missing = qtcheck.missing_libraries(qtcheck.libraries_to_check("xcb"))
    if missing:  # a machine without Qt's X11 libraries: each named, and the line that installs them
        for so in missing:
            assert so in r.stderr
        assert "sudo apt-get install -y" in r.stderr
    else:
        assert "DISPLAY is not set" in r.stderr
    assert "Traceback" not in r.stderr and "core dumped" not in r.stderr
