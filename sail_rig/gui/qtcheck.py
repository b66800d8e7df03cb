"""Can the window start here?  Which system libraries Qt lacks, and the line that installs them.

Qt's own message on a fresh machine ("could not load the Qt platform plugin xcb
... no Qt platform plugin could be initialized") names no library.  Before Qt is
imported, ``problem()`` runs ``ldd`` on PySide6's modules and on the platform plugin
the window will use, and names every library that is not found, with its Debian
package.  Where ``ldd`` says nothing is missing but Qt still cannot start (no
display, a display that refuses), a probe in a subprocess says so instead of the
process aborting.  No Qt import here: this module runs when Qt may not load.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

# What Qt 6's xcb platform needs on Debian/Ubuntu (Qt's "X11 requirements"); the README lists it.
XCB_PACKAGES = ("libxcb-cursor0", "libxcb-icccm4", "libxcb-image0", "libxcb-keysyms1", "libxcb-randr0",
                "libxcb-render-util0", "libxcb-shape0", "libxcb-xinerama0", "libxcb-xkb1", "libxkbcommon-x11-0",
                "libegl1", "libgl1", "libfontconfig1", "libdbus-1-3")
# sonames whose Debian package is not the soname's own name (the rule in ``debian_package``)
PACKAGE_OF = {"libglib-2.0.so.0": "libglib2.0-0", "libgthread-2.0.so.0": "libglib2.0-0",
              "libgobject-2.0.so.0": "libglib2.0-0", "libgio-2.0.so.0": "libglib2.0-0",
              "libX11.so.6": "libx11-6", "libGLX.so.0": "libglx0", "libGLdispatch.so.0": "libglvnd0",
              "libxcb-util.so.1": "libxcb-util1", "libfreetype.so.6": "libfreetype6"}
NOT_FOUND = re.compile(r"^\s*(\S+)\s+=>\s+not found", re.MULTILINE)
NO_DISPLAY_PLATFORMS = ("offscreen", "minimal", "vnc", "linuxfb", "eglfs", "vkkhrdisplay", "minimalegl")


def debian_package(soname: str) -> str:
    """The Debian package that ships ``soname`` (libxcb-icccm.so.4 -> libxcb-icccm4)."""
    if soname in PACKAGE_OF:
        return PACKAGE_OF[soname]
    m = re.match(r"^(lib.+?)\.so\.(\d+)", soname)
    if not m:
        return soname
    name, ver = m.group(1).lower(), m.group(2)
    return f"{name}-{ver}" if name[-1].isdigit() else f"{name}{ver}"


def parse_ldd(text: str) -> list[str]:
    """The sonames ``ldd`` reports as not found, in order, once each."""
    out = []
    for so in NOT_FOUND.findall(text):
        if so not in out:
            out.append(so)
    return out


def platform(env=None) -> str:
    """The Qt platform plugin the window will load (QT_QPA_PLATFORM, else Qt's own choice)."""
    env = os.environ if env is None else env
    name = (env.get("QT_QPA_PLATFORM") or "").split(":")[0].split(";")[0].strip()
    if name:
        return name
    if sys.platform != "linux":
        return "native"
    if env.get("WAYLAND_DISPLAY") and env.get("XDG_SESSION_TYPE") == "wayland":
        return "wayland"
    return "xcb"


def pyside_dir() -> Path | None:
    spec = importlib.util.find_spec("PySide6")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def libraries_to_check(plat: str) -> list[Path]:
    base = pyside_dir()
    if base is None:
        return []
    libs = [base / "QtWidgets.abi3.so", base / "QtGui.abi3.so"]
    plugin = {"xcb": "libqxcb.so", "wayland": "libqwayland.so"}.get(plat)
    if plugin:
        libs.append(base / "Qt" / "plugins" / "platforms" / plugin)
    return [p for p in libs if p.exists()]


def missing_libraries(libraries) -> list[str] | None:
    """Sonames not found for any of ``libraries`` (None when ``ldd`` cannot tell)."""
    ldd = shutil.which("ldd")
    if ldd is None:
        return None
    missing: list[str] = []
    for lib in libraries:
        try:
            r = subprocess.run([ldd, str(lib)], capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        for so in parse_ldd(r.stdout + r.stderr):
            if so not in missing:
                missing.append(so)
    return missing


def missing_message(missing: list[str], what: str = "Qt's X11 platform (xcb)") -> str:
    pkgs = []
    for so in missing:
        p = debian_package(so)
        if p not in pkgs:
            pkgs.append(p)
    width = max(len(s) for s in missing)
    lines = [f"the window cannot start: {what} needs libraries this machine lacks:"]
    lines += [f"  {so:<{width}}  (package {debian_package(so)})" for so in missing]
    lines += ["install them with:", f"  sudo apt-get install -y {' '.join(pkgs)}",
              "(the README lists every library the window needs, under \"The operator's window\")"]
    return "\n".join(lines)


def probe(env=None, timeout_s: float = 30.0) -> str:
    """Start a Qt application in a subprocess; "" if it starts, else the last lines Qt printed."""
    code = ("import sys\nfrom PySide6.QtGui import QGuiApplication\n"
            "app = QGuiApplication(sys.argv[:1])\nprint('ok', app.platformName())\n")
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s,
                           env=dict(os.environ if env is None else env))
    except subprocess.TimeoutExpired:
        return f"Qt did not start within {timeout_s:.0f} s (a display that does not answer?)"
    except OSError as exc:
        return f"could not run Python to try Qt: {exc}"
    if r.returncode == 0 and r.stdout.startswith("ok"):
        return ""
    err = [ln for ln in (r.stderr or "").splitlines() if ln.strip() and not ln.startswith("Traceback")]
    return "\n".join(err[-4:]) or f"Qt exited with status {r.returncode}"


def problem(env=None, libraries=None, run_probe: bool = True) -> str:
    """Why the window cannot start here, in words to act on; "" when it can."""
    env = os.environ if env is None else env
    plat = platform(env)
    if pyside_dir() is None:
        return "the window needs PySide6: pip install PySide6-Essentials (the project's own install does it)"
    libs = libraries if libraries is not None else libraries_to_check(plat)
    missing = missing_libraries(libs) if libs else []
    if missing:
        what = {"xcb": "Qt's X11 platform (xcb)", "wayland": "Qt's Wayland platform"}.get(plat, "Qt")
        return missing_message(missing, what)
    if plat == "xcb" and not env.get("DISPLAY"):
        return ("the window needs a display and DISPLAY is not set: run it on the lab PC's desktop, "
                "over 'ssh -X', or under Xvfb ('xvfb-run sail-rig gui ...')")
    if plat == "wayland" and not env.get("WAYLAND_DISPLAY"):
        return "the window needs a Wayland display and WAYLAND_DISPLAY is not set"
    if not run_probe or plat in NO_DISPLAY_PLATFORMS:
        return ""
    said = probe(env)
    if not said:
        return ""
    hint = ""
    if "xcb" in said:
        hint = ("\nif a library is missing: sudo apt-get install -y " + " ".join(XCB_PACKAGES))
    return "the window cannot start: Qt says:\n  " + "\n  ".join(said.splitlines()) + hint
