"""Test-wide isolation: the window's settings (QSettings) go to a temporary folder, never the user's."""

from __future__ import annotations

import os

import pytest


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
