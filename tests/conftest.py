"""Suite-wide isolation, and a realistic screen for the window tests.

- The stage memory of ``sail_rig.reference`` goes to a temporary folder of each test (also for every
  sail-rig subprocess it starts), never to the user's ~/.local/state, and never carries over from
  one test to the next (emulators' pty paths are reused).
- The window's settings (QSettings) go to a temporary folder, never the user's.
- Qt's offscreen platform has one 800x800 screen by default, smaller than any lab monitor
  (the window's layout, and its "ignore a saved layout that no longer fits", depend on the
  screen): the offscreen platform gets one 1920x1200 screen instead.
"""

from __future__ import annotations

import json
import os
import tempfile

import pytest

if os.environ.get("QT_QPA_PLATFORM", "offscreen") == "offscreen":
    _screen = os.path.join(tempfile.mkdtemp(prefix="sail-rig-qt-"), "offscreen.json")
    with open(_screen, "w") as _f:
        json.dump({"synthesizedmouse": True, "screens": [
            {"name": "lab", "x": 0, "y": 0, "width": 1920, "height": 1200, "logicalDpi": 96, "logicalBaseDpi": 96,
             "dpr": 1}]}, _f)
    os.environ["QT_QPA_PLATFORM"] = f"offscreen:configfile={_screen}"


@pytest.fixture(autouse=True)
def _stage_memory_in_a_temporary_folder(monkeypatch, tmp_path_factory):
    """Per test: the emulators' pty paths are reused, so one test's memory must not reach the next."""
    monkeypatch.setenv("SAIL_RIG_STATE_DIR", str(tmp_path_factory.mktemp("stage-memory")))


@pytest.fixture(autouse=True, scope="session")
def _private_settings(tmp_path_factory):
    home = tmp_path_factory.mktemp("config")
    old = os.environ.get("XDG_CONFIG_HOME")
    os.environ["XDG_CONFIG_HOME"] = str(home)  # subprocesses (``sail-rig gui``) too
    try:
        from PySide6 import QtCore
    except ImportError:
        QtCore = None
    if QtCore is not None:
        for fmt in (QtCore.QSettings.Format.IniFormat, QtCore.QSettings.Format.NativeFormat):
            QtCore.QSettings.setPath(fmt, QtCore.QSettings.Scope.UserScope, str(home))
    yield home
    if old is None:
        os.environ.pop("XDG_CONFIG_HOME", None)
    else:
        os.environ["XDG_CONFIG_HOME"] = old
