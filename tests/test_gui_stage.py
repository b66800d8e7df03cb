"""The stage box and the log: typed values refused, never cut; commands logged with date and time;
the log filtered and saved (pytest-qt, offscreen)."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from gui_fixtures import LONG, make_window, stage_at_rest  # noqa: E402,F401
from sail_rig.gui.fields import NumberField, parse_number  # noqa: E402
from sail_rig.gui.messages import MessagesPanel  # noqa: E402


def test_number_field_keeps_what_was_typed(qtbot):
    f = NumberField(-180.0, 180.0, 0.0, unit="deg", name="move-to Y")
    qtbot.addWidget(f)
    f.clear()
    qtbot.keyClicks(f, "250")
    assert f.text() == "250"  # not 25: every keystroke kept
    v, msg = f.check()
    assert v is None and msg == "move-to Y: 250 deg is outside the allowed range [-180, 180] deg"
    assert "c00000" in f.styleSheet() and "250" in f.toolTip()
    f.setText("12,5")
    assert f.check() == (12.5, "") and f.styleSheet() == ""
    f.setText("abc")
    assert f.check()[1] == "move-to Y: 'abc' is not a number"
    for t in ("nan", "inf", ""):
        assert parse_number(t) is None
    assert parse_number("−3") == -3.0 and parse_number("4", integer=True) == 4
    assert parse_number("4.5", integer=True) is None


def test_move_to_refuses_out_of_range_and_nothing_moves(make_window, qtbot):
    w = make_window(realtime=True)
    rig, sp = w.rig, w.stage_panel
    w.motors_on()
    qtbot.waitUntil(lambda: all(st.enabled for st in rig.stage.motor_state()), timeout=LONG)
    y = sp.targets[1]
    y.clear()
    qtbot.keyClicks(y, "250")
    before = np.asarray(rig.stage.commanded_deg()).copy()
    qtbot.mouseClick(sp.move_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "move refused" in w.statusBar().currentMessage(), timeout=LONG)
    msg = w.statusBar().currentMessage()
    assert "250 deg is outside the allowed range [-180, 180] deg" in msg and "nothing moved" in msg
    qtbot.wait(200)
    assert not rig.stage.busy() and np.allclose(rig.stage.commanded_deg(), before)
    assert y.text() == "250"
    # the jog step refuses too, and a jog past a limit
    sp.step.setText("250")
    qtbot.mouseClick(sp._jog_buttons[1], QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "jog refused: jog step: 250 deg" in w.statusBar().currentMessage(), timeout=LONG)
    assert not rig.stage.busy()
    # a valid move goes, logged as a command with its date
    y.setText("5")
    qtbot.mouseClick(sp.move_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: any(t == "move done: at 0.000, 5.000, 0.000 deg" or t.startswith("move done")
                                for _, t in w.messages.lines), timeout=LONG)
    assert abs(rig.stage.actual_deg()[1] - 5.0) < 0.05
    cmds = [e for e in w.messages.entries if e.level == "command"]
    assert cmds and cmds[-1].text == "move to X 0.000, Y 5.000, Z 0.000 deg"
    assert re.match(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}\.\d{3} \[command\] move to", cmds[-1].line())
    sp.step.setText("2")
    qtbot.mouseClick(sp._jog_buttons[0], QtCore.Qt.MouseButton.LeftButton)  # X, -
    qtbot.waitUntil(lambda: any(e.text == "jog X by -2.000 deg" for e in w.messages.entries
                                if e.level == "command"), timeout=LONG)
    qtbot.waitUntil(lambda: stage_at_rest(rig), timeout=LONG)
    assert abs(rig.stage.actual_deg()[0] + 2.0) < 0.05
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Escape)
    qtbot.waitUntil(lambda: any(e.text == "stop the table" for e in w.messages.entries), timeout=LONG)


def test_messages_filter_and_save(qtbot, tmp_path):
    m = MessagesPanel()
    qtbot.addWidget(m)
    m.add("info", "rig: simulated", 1_800_000_000.25)
    m.add("command", "jog X by +1.000 deg")
    m.add("fault", "sensor: CRC mismatch")
    m.add("retry", "point 3: retry 1: timeout")
    m.add("warning", "ABORT")
    m.level_filter.setCurrentText("faults and warnings")
    assert [e.text for e in m.shown_entries()] == ["sensor: CRC mismatch", "ABORT"]
    assert m.text.toPlainText().count("\n") == 1
    m.search.setText("crc")
    assert [e.text for e in m.shown_entries()] == ["sensor: CRC mismatch"]
    out = tmp_path / "log.txt"
    assert m.save(out) == 1
    assert out.read_text().strip().endswith("[fault] sensor: CRC mismatch")
    m.level_filter.setCurrentText("everything")
    m.search.clear()
    assert m.save(out) == 5
    first = out.read_text().splitlines()[0]
    assert re.match(r"\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}\.250 \[info\] rig: simulated", first)
    m.add("fault", "another")  # a new message under a filter: shown only if it passes
    m.level_filter.setCurrentText("stage commands")
    m.add("fault", "not shown")
    assert "not shown" not in m.text.toPlainText() and "jog X" in m.text.toPlainText()


def test_motor_state_enable_disable_alarm_and_reference(make_window, qtbot):
    w = make_window(realtime=True)
    rig, sp = w.rig, w.stage_panel
    qtbot.waitUntil(lambda: sp.motor_states is not None, timeout=LONG)
    assert [lab.text() for lab in sp.motor_labels] == ["OFF"] * 3  # a controller powers up with motors off
    assert "Motors on" in sp.alarm_label.text()
    # a jog with the motors off is refused before the wire, in the window's words
    qtbot.mouseClick(sp._jog_buttons[1], QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: "click Motors on" in w.statusBar().currentMessage(), timeout=LONG)
    assert "sail-rig stage" not in w.statusBar().currentMessage() and not rig.stage.busy()
    qtbot.mouseClick(sp.enable_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, ref"] * 3, timeout=LONG)
    assert sp.alarm_label.text() == ""  # the simulated table knows where it is
    # the controller loses power: the window notices (a motor it turned on is off), positions LOST
    rig.stage.power_cycle()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["OFF, LOST"] * 3, timeout=LONG)
    qtbot.waitUntil(lambda: any(lvl == "fault" and "POSITION LOST" in t for lvl, t in w.messages.lines),
                    timeout=LONG)
    assert "positions lost" in sp.alarm_label.text() and "Home" in sp.alarm_label.text()
    w.motors_on()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, LOST"] * 3, timeout=LONG)
    qtbot.mouseClick(sp._jog_buttons[1], QtCore.Qt.MouseButton.LeftButton)  # only a home is sent now
    qtbot.waitUntil(lambda: "positions lost" in w.statusBar().currentMessage(), timeout=LONG)
    assert "click Home" in w.statusBar().currentMessage() and "--" not in w.statusBar().currentMessage()
    qtbot.mouseClick(sp.home_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, ref"] * 3, timeout=LONG)
    # a drive alarm on Y: shown, logged, cleared by Clear alarm
    rig.world.motion.axes[1].alarm = 0x30
    qtbot.waitUntil(lambda: sp.motor_labels[1].text() == "ALARM", timeout=LONG)
    assert "alarm 0x30" in sp.alarm_label.text() and sp.clear_alarm_button.isEnabled()
    qtbot.waitUntil(lambda: any(lvl == "fault" and "axis Y" in t and "alarm 0x30" in t
                                for lvl, t in w.messages.lines), timeout=LONG)
    qtbot.mouseClick(sp.clear_alarm_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: sp.motor_labels[1].text().startswith("on"), timeout=LONG)
    assert rig.world.motion.axes[1].alarm == 0 and not sp.clear_alarm_button.isEnabled()
    # motors off: OFF, and the reference lapses
    qtbot.mouseClick(sp.disable_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["OFF"] * 3, timeout=LONG)
    cmds = [e.text for e in w.messages.entries if e.level == "command"]
    assert any(t.startswith("motors on") for t in cmds) and any(t.startswith("motors off") for t in cmds)
    assert any(t.startswith("clear alarm") for t in cmds) and "home every axis" in cmds
    # mark referenced asks first; "no" does nothing
    w.motors_on()
    rig.stage.power_cycle()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["OFF, LOST"] * 3, timeout=LONG)
    asked = []
    w.ask_confirm = lambda title, text: asked.append(text) or False
    qtbot.mouseClick(sp.mark_button, QtCore.Qt.MouseButton.LeftButton)
    assert asked and "Home" in asked[0]
    qtbot.wait(300)
    assert [lab.text() for lab in sp.motor_labels] == ["OFF, LOST"] * 3
    w.ask_confirm = lambda title, text: True
    qtbot.mouseClick(sp.mark_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["OFF"] * 3, timeout=LONG)


def test_motor_buttons_wait_while_a_survey_runs(make_window, qtbot):
    w = make_window(realtime=True, n=40, rings=5)
    sp = w.stage_panel
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.survey_state == "running", timeout=LONG)
    assert not any(b.isEnabled() for b in (sp.enable_button, sp.disable_button, sp.mark_button, sp.home_button))
    assert sp.stop_button.isEnabled()
    w.motors_off()  # a shortcut around the button: still refused
    qtbot.waitUntil(lambda: "the table is the survey's" in w.statusBar().currentMessage(), timeout=LONG)
    qtbot.waitUntil(lambda: sp.motor_states is not None and all(st.enabled for st in sp.motor_states),
                    timeout=LONG)  # the survey turned them on itself (and said so)
    w.abort_all()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
