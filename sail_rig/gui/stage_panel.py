"""Stage controls: joint angles, motor state, software limits, jog, move-to, home, motors on/off,
clear alarm, and Stop (the table only).

Every number typed is checked before anything moves: a target outside the software
limits, or a step too large, is refused with a sentence saying so (``refused``),
never clamped or cut to what the box would hold.  The motor state per axis (on or OFF,
referenced or not, positions lost, a drive alarm) is the stage's own report
(``drivers.stage.MotorState``), read by the window's monitor thread.
"""

from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtWidgets

from .fields import NumberField

MAX_JOG_DEG = 90.0


class StagePanel(QtWidgets.QGroupBox):
    jog_requested = QtCore.Signal(int, float)  # axis, delta deg
    move_requested = QtCore.Signal(list)  # target deg
    home_requested = QtCore.Signal()
    stop_requested = QtCore.Signal()
    enable_requested = QtCore.Signal()
    disable_requested = QtCore.Signal()
    clear_alarm_requested = QtCore.Signal()
    mark_referenced_requested = QtCore.Signal()
    refused = QtCore.Signal(str)  # a typed value that was not acted on, and why

    def __init__(self, names, limits, parent=None):
        super().__init__("Stage", parent)
        self.names = list(names)
        self.limits = list(limits)
        lay = QtWidgets.QGridLayout(self)
        self.grid = lay
        for col, text in enumerate(["axis", "actual (deg)", "limits", "jog", "", "move to (deg)", "motor"]):
            if text:
                lay.addWidget(QtWidgets.QLabel(f"<b>{text}</b>"), 0, col, 1, 2 if text == "jog" else 1)
        self.actual_labels, self.targets, self._jog_buttons, self.motor_labels = [], [], [], []
        self.limit_labels = []
        for i, (name, lim) in enumerate(zip(self.names, self.limits)):
            r = i + 1
            lay.addWidget(QtWidgets.QLabel(f"{name} (θ{i + 1})"), r, 0)
            a = QtWidgets.QLabel("-")
            a.setMinimumWidth(80)
            a.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
            a.setStyleSheet("font-family: monospace; font-size: 11pt")
            self.actual_labels.append(a)
            lay.addWidget(a, r, 1)
            lim_label = QtWidgets.QLabel("")
            self.limit_labels.append(lim_label)
            lay.addWidget(lim_label, r, 2)
            for col, sign in ((3, -1.0), (4, +1.0)):
                b = QtWidgets.QPushButton("−" if sign < 0 else "+")
                b.setFixedWidth(30)
                b.setToolTip(f"jog {name} by {'-' if sign < 0 else '+'}step")
                b.clicked.connect(lambda _=False, i=i, s=sign: self._jog(i, s))
                self._jog_buttons.append(b)
                lay.addWidget(b, r, col)
            t = NumberField(lim.lo_deg, lim.hi_deg, 0.0, decimals=3, unit="deg", name=f"move-to {name}")
            t.setMinimumWidth(80)
            self.targets.append(t)
            lay.addWidget(t, r, 5)
            m = QtWidgets.QLabel("?")
            m.setToolTip("motor state not read yet")
            m.setMinimumWidth(58)
            self.motor_labels.append(m)
            lay.addWidget(m, r, 6)
        r = len(self.names) + 1
        lay.addWidget(QtWidgets.QLabel("jog step:"), r, 0)
        self.step = NumberField(0.001, MAX_JOG_DEG, 1.0, decimals=3, unit="deg", name="jog step")
        self.step.setToolTip(f"jog step in degrees, [0.001, {MAX_JOG_DEG:g}]")
        lay.addWidget(self.step, r, 1, 1, 2)
        row = QtWidgets.QHBoxLayout()
        self.copy_button = QtWidgets.QPushButton("← actual")
        self.copy_button.setToolTip("fill the move-to boxes with the actual angles")
        self.copy_button.clicked.connect(self.copy_actual)
        self.move_button = QtWidgets.QPushButton("Move to")
        self.move_button.setToolTip("move every axis to the angles typed (each checked against its limits first)")
        self.move_button.clicked.connect(self._move)
        row.addWidget(self.copy_button)
        row.addWidget(self.move_button)
        lay.addLayout(row, r, 3, 1, 4)
        r += 1
        self.home_button = QtWidgets.QPushButton("Home")
        self.home_button.setToolTip("home every axis")
        self.home_button.clicked.connect(self.home_requested)
        lay.addWidget(self.home_button, r, 0, 1, 2)
        self.stop_button = QtWidgets.QPushButton("Stop table (Esc)")
        self.stop_button.setToolTip("decelerate every axis to rest (Esc).  A survey is not ended: it holds at its "
                                    "point, and Resume in the Survey box continues it")
        self.stop_button.clicked.connect(self.stop_requested)
        lay.addWidget(self.stop_button, r, 2, 1, 5)
        r += 1
        mrow = QtWidgets.QHBoxLayout()
        self.enable_button = QtWidgets.QPushButton("Motors on")
        self.enable_button.setToolTip("turn every motor on (the controller gets its software limits and speeds "
                                      "again; a drive fault is reset)")
        self.enable_button.clicked.connect(self.enable_requested)
        self.disable_button = QtWidgets.QPushButton("Motors off")
        self.disable_button.setToolTip("turn every motor off: the axes are free and their reference lapses "
                                       "(Home again before a survey that must survive a power cycle)")
        self.disable_button.clicked.connect(self.disable_requested)
        self.clear_alarm_button = QtWidgets.QPushButton("Clear alarm")
        self.clear_alarm_button.setToolTip("reset the drive alarms shown (after the cause is removed)")
        self.clear_alarm_button.clicked.connect(self.clear_alarm_requested)
        self.mark_button = QtWidgets.QPushButton("Mark referenced…")
        self.mark_button.setToolTip("take every axis as referenced without homing (only if the table stands "
                                    "where it was homed: you are asked first)")
        self.mark_button.clicked.connect(self.mark_referenced_requested)
        for b in (self.enable_button, self.disable_button, self.clear_alarm_button, self.mark_button):
            mrow.addWidget(b)
        lay.addLayout(mrow, r, 0, 1, 7)
        self.clear_alarm_button.setEnabled(False)
        self.state_label = QtWidgets.QLabel("")
        self.alarm_label = QtWidgets.QLabel("")
        self.alarm_label.setWordWrap(True)
        self.alarm_label.setStyleSheet("color: #c00000")
        self._next_row = r + 1
        lay.addWidget(self.state_label, self._next_row, 0, 1, 7)
        lay.addWidget(self.alarm_label, self._next_row + 1, 0, 1, 7)
        self._joints = None
        self.motor_states = None
        self._controls_on = True
        self._show_limits()

    def _show_limits(self) -> None:
        for name, lim, lab, t in zip(self.names, self.limits, self.limit_labels, self.targets):
            lab.setText(f"±{lim.hi_deg:g}" if lim.lo_deg == -lim.hi_deg else f"{lim.lo_deg:g} .. {lim.hi_deg:g}")
            lab.setToolTip(f"software limits of {name}: [{lim.lo_deg:g}, {lim.hi_deg:g}] deg")
            t.setRange(lim.lo_deg, lim.hi_deg)

    def set_axes(self, names, limits) -> None:
        """Another rig's software limits (the window reopened the rig a run file names)."""
        names, limits = list(names), list(limits)
        if len(names) != len(self.names):
            raise ValueError(f"the stage box has {len(self.names)} axes, the rig {len(names)}")
        self.names, self.limits = names, limits
        self._show_limits()
        self.motor_states = None

    # ------------------------------------------------------------------ input checks
    def _jog(self, axis: int, sign: float) -> None:
        step, msg = self.step.check()
        if step is None:
            self.refused.emit(f"jog refused: {msg}")
            return
        if self._joints is not None:
            lim = self.limits[axis]
            to = float(self._joints[axis]) + sign * step
            if not lim.lo_deg <= to <= lim.hi_deg:
                self.refused.emit(f"jog refused: {self.names[axis]} would go to {to:.3f} deg, outside its "
                                  f"software limits [{lim.lo_deg:g}, {lim.hi_deg:g}] deg; nothing moved")
                return
        self.jog_requested.emit(axis, sign * step)

    def targets_or_problem(self) -> tuple[list[float] | None, str]:
        values, problems = [], []
        for t in self.targets:
            v, msg = t.check()
            values.append(v)
            if msg:
                problems.append(msg)
        if problems:
            return None, "; ".join(problems)
        return [float(v) for v in values], ""

    def _move(self) -> None:
        target, msg = self.targets_or_problem()
        if target is None:
            self.refused.emit(f"move refused: {msg}; nothing moved")
            return
        self.move_requested.emit(target)

    def copy_actual(self) -> None:
        if self._joints is None:
            return
        for t, v in zip(self.targets, self._joints):
            t.setValue(float(v))

    # ------------------------------------------------------------------ display
    def set_joints(self, joints_deg, moving: bool) -> None:
        if joints_deg is None:
            return
        self._joints = np.asarray(joints_deg, dtype=float)
        for lab, v in zip(self.actual_labels, self._joints):
            lab.setText(f"{v:9.3f}")
        self.state_label.setText("moving" if moving else "at rest")

    def set_motor_states(self, states) -> None:
        """Per axis: "on"/"OFF", referenced or not, positions lost, a drive alarm (MotorState)."""
        if states is None:
            return
        self.motor_states = tuple(states)
        alarms, lost, unref = [], [], []
        for lab, st in zip(self.motor_labels, self.motor_states):
            if st.alarm_code:
                text, col = "ALARM", "#c00000"
                alarms.append(f"{st.axis}: alarm {st.alarm_code:#x}" + (f" ({st.alarm_text})" if st.alarm_text else ""))
            elif st.position_lost:
                text, col = ("on" if st.enabled else "OFF") + ", LOST", "#c00000"
            elif not st.enabled:
                text, col = "OFF", "#c00000"
            elif st.referenced:
                text, col = "on, ref", "#2a7a2a"
            else:
                text, col = "on, no ref", "#b06000"
            if st.position_lost:
                lost.append(st.axis)
            elif not st.referenced:
                unref.append(st.axis)
            lab.setText(text)
            lab.setStyleSheet(f"color: {col}; font-weight: bold")
            lab.setToolTip(f"axis {st.axis}: {st.describe()}")
        notes = []
        if alarms:
            notes.append("drive alarm " + "; ".join(alarms) + ": remove the cause, then Clear alarm")
        if lost:
            notes.append(f"positions lost on {', '.join(lost)} (power cycle?): Home before moving")
        elif unref:
            notes.append(f"not referenced: {', '.join(unref)} (positions count from power-up; Home references them)")
        if not all(st.enabled for st in self.motor_states):
            notes.append("a motor is off: Motors on before jogging or moving")
        self.alarm_label.setText(";  ".join(notes))
        self.alarm_label.setVisible(bool(notes))  # no empty line when all is well: room for the sky map
        self.alarm_label.setStyleSheet("color: #c00000" if (alarms or lost) else "color: #b06000")
        self.clear_alarm_button.setEnabled(self._controls_on and bool(alarms))

    def set_controls_enabled(self, on: bool) -> None:
        """Jog, move, home, motors on/off, clear alarm, mark referenced only while no survey runs
        (Stop always works)."""
        self._controls_on = on
        for w in self._jog_buttons + [self.move_button, self.home_button, self.enable_button, self.disable_button,
                                      self.mark_button]:
            w.setEnabled(on)
        alarms = bool(self.motor_states) and any(s.alarm_code for s in self.motor_states)
        self.clear_alarm_button.setEnabled(on and alarms)
