"""Stage controls: live joint angles, software limits, jog, move-to, home, stop."""

from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtWidgets


class StagePanel(QtWidgets.QGroupBox):
    jog_requested = QtCore.Signal(int, float)  # axis, delta deg
    move_requested = QtCore.Signal(list)  # target deg
    home_requested = QtCore.Signal()
    stop_requested = QtCore.Signal()

    def __init__(self, names, limits, parent=None):
        super().__init__("Stage", parent)
        self.names = list(names)
        self.limits = list(limits)
        lay = QtWidgets.QGridLayout(self)
        lay.addWidget(QtWidgets.QLabel("<b>axis</b>"), 0, 0)
        lay.addWidget(QtWidgets.QLabel("<b>actual (deg)</b>"), 0, 1)
        lay.addWidget(QtWidgets.QLabel("<b>limits (deg)</b>"), 0, 2)
        lay.addWidget(QtWidgets.QLabel("<b>jog</b>"), 0, 3, 1, 2)
        lay.addWidget(QtWidgets.QLabel("<b>move to (deg)</b>"), 0, 5)
        self.actual_labels, self.targets, self._jog_buttons = [], [], []
        for i, (name, lim) in enumerate(zip(self.names, self.limits)):
            r = i + 1
            lay.addWidget(QtWidgets.QLabel(f"{name} (θ{i + 1})"), r, 0)
            a = QtWidgets.QLabel("-")
            a.setMinimumWidth(80)
            a.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
            a.setStyleSheet("font-family: monospace; font-size: 11pt")
            self.actual_labels.append(a)
            lay.addWidget(a, r, 1)
            lay.addWidget(QtWidgets.QLabel(f"[{lim.lo_deg:g}, {lim.hi_deg:g}]"), r, 2)
            for col, sign in ((3, -1.0), (4, +1.0)):
                b = QtWidgets.QPushButton("−" if sign < 0 else "+")
                b.setFixedWidth(30)
                b.setToolTip(f"jog {name} by {'-' if sign < 0 else '+'}step")
                b.clicked.connect(lambda _=False, i=i, s=sign: self.jog_requested.emit(i, s * self.step.value()))
                self._jog_buttons.append(b)
                lay.addWidget(b, r, col)
            t = QtWidgets.QDoubleSpinBox()
            t.setDecimals(3)
            t.setRange(lim.lo_deg, lim.hi_deg)
            t.setSuffix(" deg")
            t.setKeyboardTracking(False)
            self.targets.append(t)
            lay.addWidget(t, r, 5)
        r = len(self.names) + 1
        lay.addWidget(QtWidgets.QLabel("jog step:"), r, 0)
        self.step = QtWidgets.QDoubleSpinBox()
        self.step.setRange(0.001, 90.0)
        self.step.setValue(1.0)
        self.step.setDecimals(3)
        self.step.setSuffix(" deg")
        lay.addWidget(self.step, r, 1, 1, 2)
        self.move_button = QtWidgets.QPushButton("Move to")
        self.move_button.clicked.connect(lambda: self.move_requested.emit([t.value() for t in self.targets]))
        lay.addWidget(self.move_button, r, 5)
        r += 1
        self.home_button = QtWidgets.QPushButton("Home")
        self.home_button.setToolTip("home every axis")
        self.home_button.clicked.connect(self.home_requested)
        lay.addWidget(self.home_button, r, 0, 1, 2)
        self.stop_button = QtWidgets.QPushButton("Stop (Esc)")
        self.stop_button.setToolTip("decelerate every axis to rest (Esc); ends a running survey (resumable)")
        self.stop_button.clicked.connect(self.stop_requested)
        lay.addWidget(self.stop_button, r, 2, 1, 4)
        self.state_label = QtWidgets.QLabel("")
        lay.addWidget(self.state_label, r + 1, 0, 1, 6)

    def set_joints(self, joints_deg, moving: bool) -> None:
        if joints_deg is None:
            return
        for lab, v in zip(self.actual_labels, np.asarray(joints_deg, dtype=float)):
            lab.setText(f"{v:9.3f}")
        self.state_label.setText("moving" if moving else "at rest")

    def set_controls_enabled(self, on: bool) -> None:
        """Jog, move and home only while no survey runs (stop always works)."""
        for w in self._jog_buttons + [self.move_button, self.home_button]:
            w.setEnabled(on)
