"""Menus and keys: Ctrl+Q (asking during a survey), the Help menu's list of every shortcut."""

from __future__ import annotations

import os

import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore, QtWidgets  # noqa: E402

from gui_fixtures import LONG, make_window, stage_at_rest  # noqa: E402,F401


def _menu_shortcuts(w) -> set[str]:
    keys = set()
    for act in w.menuBar().actions():
        menu = act.menu()
        for a in menu.actions() if menu else []:
            if not a.shortcut().isEmpty():
                keys.add(a.shortcut().toString())
    return keys


def test_help_lists_every_shortcut(make_window, qtbot):
    w = make_window()
    text = w.shortcuts_text()
    keys = _menu_shortcuts(w) | {sc.key().toString() for sc in w.shortcuts}
    assert {"Ctrl+Q", "F12", "Ctrl+Shift+A", "Esc", "F1", "Ctrl+O", "Ctrl+R"} <= keys
    for k in keys:
        assert k in text, k
    dlg = w.show_shortcuts()
    qtbot.waitUntil(dlg.isVisible, timeout=LONG)
    labels = [lab.text() for lab in dlg.findChildren(QtWidgets.QLabel)]
    assert any("Ctrl+Q" in t and "ABORT" in t for t in labels)
    dlg.reject()


def test_ctrl_q_quits_and_asks_during_a_survey(make_window, qtbot):
    w = make_window(realtime=True, n=40, rings=5)
    asked = []
    w.ask_close = lambda: asked.append(1) or False  # "no, keep it running"
    assert w.start_survey()
    qtbot.waitUntil(lambda: w._n_done >= 1, timeout=LONG)
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Q, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: asked == [1], timeout=LONG)
    assert w.isVisible() and w.survey_running
    w.ask_close = lambda: asked.append(2) or True
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Q, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: w._closed, timeout=LONG)
    assert asked == [1, 2] and stage_at_rest(w.rig)


def test_ctrl_q_when_idle_closes_without_asking(make_window, qtbot):
    w = make_window()
    w.ask_close = lambda: pytest.fail("no survey: nothing to ask")
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Q, QtCore.Qt.KeyboardModifier.ControlModifier)
    qtbot.waitUntil(lambda: w._closed, timeout=LONG)


def test_view_toggle_and_tab_keys(make_window, qtbot):
    w = make_window()
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_R, QtCore.Qt.KeyboardModifier.ControlModifier)
    assert w.live.plot.mode == "raw counts"
    qtbot.keyClick(w, QtCore.Qt.Key.Key_3, QtCore.Qt.KeyboardModifier.ControlModifier)
    assert w.tabs.currentWidget() is w.runs
