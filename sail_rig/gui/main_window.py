"""The operator's window: live image, stage and survey controls, sky map, results, runs, messages.

Threads: the engine runs on a ``SurveyRunner`` thread; its observer (on the
engine's dispatcher thread) and the ``RigMonitor`` / ``AnalysisThread`` only
stash data in the ``Hub``.  One QTimer on the GUI thread (``tick``) reads the
hub and redraws; no other thread touches a widget.  Stage commands run on
short-lived threads (a serial round trip never blocks the GUI thread).

Stopping: Stop table (Esc) decelerates the table and, during a survey, holds
it at its point (Resume continues it); a survey ends only by Abort survey or
ABORT (F12, Ctrl+Shift+A), which abort every axis.  Every survey writes a new
run file; an interrupted one is continued by Resume, from its file, the same
way ``sail-rig survey --resume`` continues it.

Start and Resume prepare on the runner's thread what ``sail-rig survey`` does
before its first move (``worker.prepare_survey`` / ``prepare_resume``: the
pre-flight checks, ``reference.plan_resume``, the plan from where the table
stands, solved in the planner's process); the window shows the plan
(``_check_prepared``) before the engine may move (``runner.go``).  A refusal is
shown in the Survey box; a question (home or assume referenced, reopen the rig
a file names) is asked on the GUI thread and the resume prepared again.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from . import analysis as an
from . import settings as st
from .fields import NumberField
from .image_panel import LiveImagePanel
from .messages import MessagesPanel
from .plots import EXPORT_FILTER, export_plot
from .results_panel import Job, ResultsPanel
from .runs import unit_tag
from .runs_panel import RunsPanel
from .skymap import SkyMap
from .stage_panel import StagePanel
from .survey_panel import RUNNING_STATES, SurveyPanel
from .wording import describe_error, plain
from . import planner as planner_mod
from .wording import check_text
from .worker import (AnalysisThread, Hub, RigMonitor, StartRefused, SurveyRunner, prepare_resume, prepare_survey,
                     run_in_thread)

ABORT_KEYS = ("Ctrl+Shift+A", "F12")
STOP_KEY = "Esc"
GIL_SWITCH_S = 0.001  # the GUI thread gets the interpreter back within ~1 ms of a busy worker
EVENT_LEVELS = {"retry": "retry", "suspended": "suspended", "unsuspended": "info", "fault": "fault", "notice": "info"}
DEFAULT_SIZE = (1400, 880)
SIDE_WIDTH = 450  # the side panel (ABORT, stage, survey, sky map); the tabs get the rest


def tune_interpreter() -> None:
    """Shorter GIL switch interval for the window's process (background threads estimate,
    render the simulated sensor and write HDF5 while the GUI thread must tick every 25 ms)."""
    import sys

    if sys.getswitchinterval() > GIL_SWITCH_S:
        sys.setswitchinterval(GIL_SWITCH_S)


def _deg(v) -> str:
    return ", ".join(f"{x:.3f}" for x in np.asarray(v, dtype=float))


class MainWindow(QtWidgets.QMainWindow):
    def __init__(self, rig, *, owns_rig: bool = True, tick_ms: int = 25, default_dir: str | Path | None = None,
                 calibration=None, options=None, settings: QtCore.QSettings | None = None):
        super().__init__()
        self.rig = rig
        self.options = options  # sail_rig.session.RigOptions the rig was opened with (stored for resume)
        self.owns_rig = owns_rig
        self.setWindowTitle(f"sail-rig — {rig.description or 'rig'}")
        self.hub = Hub()
        self.estimator = an.Estimator(calibration=calibration)
        self.analysis = AnalysisThread(self.hub, self.estimator)
        self.monitor = RigMonitor(rig, self.hub, self.analysis)
        self.runner: SurveyRunner | None = None
        self.plan = None
        self.run_path: str | None = None  # the run file of the survey in progress, or the last one
        self.survey_state = "idle"
        self.ask_close = None  # callable() -> bool answering "close during a survey?" (tests set it)
        self.settings = settings if settings is not None else st.default_settings()
        self._force_close = False
        self._closed = False
        self._eta = None  # sequences.estimate.PlanEta of the running survey (the plan's own ETA)
        self._n_done = 0
        self._n_total = 0
        self._t_start = None  # wall time the run (this part of it) started
        self._t_end = None
        self._n_start = 0
        self._held_s = 0.0
        self._held_since = None
        self._last_seq = 0
        self._unseen = 0  # faults, warnings, retries, suspensions not yet seen on the Messages tab
        self._sensor_id = ""
        self._unit_set = False
        self._fit_pending = False
        self._motor_shown = 0.0
        self._motor_said: dict[str, str] = {}  # the last motor-state change told in Messages, per axis
        self.ask_confirm = None  # callable(title, text) -> bool for "are you sure" questions (tests set it)
        self._fill_job: Job | None = None  # errors of the points a resumed run recorded before
        self.ask_choice = None  # callable(title, text, choices) -> the choice or None (tests set it)
        self.ask_text = None  # callable(title, label, text) -> the text typed, or None (tests set it)
        self._note_job = None
        self._prepared_seen = False
        self._what = "survey"
        self._state_before = "idle"
        self._resume_args: dict = {}
        self._retries = self._suspensions = 0
        self.planner = planner_mod.shared()  # tours are solved in a process of their own (LKH-3 holds the GIL)
        self._preview_job = None
        self._preview_key = None
        self.preview_plan = None  # the next survey's plan as planned for its duration
        self.tick_times: collections.deque[float] = collections.deque(maxlen=100000)
        self.tick_work_s: collections.deque[float] = collections.deque(maxlen=100000)
        self._build_ui()
        self._build_menus()
        for note in st.restore_state(self, self.settings):
            self.hub.message("info", note)
        if default_dir is not None:
            self.survey_panel.directory.setText(str(default_dir))
        self.runs.set_directory(self.survey_panel.directory.text() or ".")
        if calibration is not None:
            self.results.set_calibration(calibration, "given to the window at start")
        self._preview_timer = QtCore.QTimer(self)  # the planned duration, once the fields stop changing
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(600)
        self._preview_timer.timeout.connect(self._preview)
        sp = self.survey_panel
        for f in sp.plan_fields:
            f.textChanged.connect(self._schedule_preview)
        sp.order.currentIndexChanged.connect(self._schedule_preview)
        sp.home_first.toggled.connect(self._schedule_preview)
        self.planner.warm_up()
        self._schedule_preview()  # the planned duration of the survey the fields describe
        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.setInterval(tick_ms)
        self.timer.timeout.connect(self.tick)
        self.timer.start()
        self.hub.message("info", f"rig: {rig.description or 'rig'}")
        if not an.ppe_available():
            self.hub.message("warning", an.PPE_MISSING)
        run_in_thread(self._identify, name="gui-identify")

    def _identify(self) -> None:
        try:
            ident = self.rig.sensor.identify()
        except Exception as exc:
            self.hub.message("warning", f"the sensor did not identify itself: {plain(str(exc))}")
            return
        self._sensor_id = ident  # the tick puts it in the survey's unit field
        self.hub.message("info", f"sensor: {ident}")

    # ================================================================= layout
    def _build_ui(self) -> None:
        self.live = LiveImagePanel()
        self.live.method_changed.connect(self._set_method)
        self.live.export_requested.connect(lambda: self.export_dialog("live"))
        if an.methods():
            self.estimator.method = self.live.method.currentText()
        self.skymap = SkyMap()
        self.skymap.setMinimumSize(260, 260)
        self.skymap.set_reference("sim truth" if getattr(self.rig, "world", None) is not None else "expected sun")
        self.results = ResultsPanel(message=self.hub.message)
        self.results.calibration_ready.connect(self._set_calibration)
        self.results.note_requested.connect(self.edit_note)
        self.runs = RunsPanel()
        self.runs.resume_requested.connect(self.resume_run)
        self.runs.open_requested.connect(self.open_in_results)
        self.runs.note_requested.connect(self.edit_note)
        self.messages = MessagesPanel()
        self.tabs = QtWidgets.QTabWidget()
        self.tabs.addTab(self.live, "Live")
        self.tabs.addTab(self.results, "Results")
        self.tabs.addTab(self.runs, "Runs")
        self.tabs.addTab(self.messages, "Messages")
        self.tabs.currentChanged.connect(self._tab_changed)

        side = QtWidgets.QWidget()
        sl = QtWidgets.QVBoxLayout(side)
        self.abort_button = QtWidgets.QPushButton("ABORT")
        self.abort_button.setToolTip("emergency stop: abort every axis now and end a survey "
                                     f"({' or '.join(ABORT_KEYS)})")
        self.abort_button.setMinimumHeight(48)
        self.abort_button.setStyleSheet("QPushButton { background: #c00000; color: white; font-size: 16pt;"
                                        " font-weight: bold; border-radius: 6px; }"
                                        " QPushButton:pressed { background: #800000; }")
        self.abort_button.clicked.connect(self.abort_all)
        sl.addWidget(self.abort_button)
        stage = self.rig.stage
        self.stage_panel = StagePanel(getattr(stage, "names", ("X", "Y", "Z")), stage.limits())
        self.stage_panel.jog_requested.connect(self.jog)
        self.stage_panel.move_requested.connect(self.move_to)
        self.stage_panel.home_requested.connect(self.home)
        self.stage_panel.stop_requested.connect(self.stop_stage)
        self.stage_panel.enable_requested.connect(self.motors_on)
        self.stage_panel.disable_requested.connect(self.motors_off)
        self.stage_panel.clear_alarm_requested.connect(self.clear_alarm)
        self.stage_panel.mark_referenced_requested.connect(self.mark_referenced)
        self.stage_panel.refused.connect(self.refuse)
        sl.addWidget(self.stage_panel)
        self.survey_panel = SurveyPanel()
        self.survey_panel.start_requested.connect(self.start_survey)
        self.survey_panel.pause_requested.connect(self.pause_survey)
        self.survey_panel.resume_requested.connect(self.resume_survey)
        self.survey_panel.abort_requested.connect(self.abort_all)
        self.survey_panel.directory_changed.connect(lambda d: self.runs.set_directory(d))
        sl.addWidget(self.survey_panel)
        sky_row = QtWidgets.QHBoxLayout()
        sky_row.addWidget(QtWidgets.QLabel("colour range:"))
        self.skymap_auto = QtWidgets.QCheckBox("auto")
        self.skymap_auto.setChecked(True)
        self.skymap_auto.setToolTip("keep the range during a survey, fit it to the errors when the survey ends")
        self.skymap_max = NumberField(1e-4, 90.0, self.skymap.range_deg, decimals=4, unit="deg",
                                      name="colour range")
        self.skymap_max.setToolTip("the error shown in the top colour (deg)")
        self.skymap_max.setMaximumWidth(90)
        self.skymap_auto.toggled.connect(self._skymap_range_changed)
        self.skymap_max.editingFinished.connect(self._skymap_range_changed)
        sky_row.addWidget(self.skymap_auto)
        sky_row.addWidget(QtWidgets.QLabel("0 to"))
        sky_row.addWidget(self.skymap_max)
        sky_row.addWidget(QtWidgets.QLabel("deg"))
        sky_row.addStretch(1)
        sl.addWidget(self.skymap, 1)
        sl.addLayout(sky_row)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(side)
        scroll.setWidgetResizable(True)
        scroll.setMinimumWidth(SIDE_WIDTH)
        scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)

        self.main_split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        self.main_split.addWidget(self.tabs)
        self.main_split.addWidget(scroll)
        self.main_split.setStretchFactor(0, 3)
        self.main_split.setStretchFactor(1, 1)
        self.main_split.setChildrenCollapsible(False)
        self.setCentralWidget(self.main_split)
        self.main_split.setSizes([DEFAULT_SIZE[0] - SIDE_WIDTH - 30, SIDE_WIDTH + 20])

        sb = self.statusBar()
        self.rig_label = QtWidgets.QLabel(self.rig.description or "rig")
        self.state_label = QtWidgets.QLabel("idle")
        self.state_label.setMinimumWidth(160)
        sb.addWidget(self.rig_label, 1)
        sb.addPermanentWidget(self.state_label)

        self.shortcuts: list[QtGui.QShortcut] = []
        self.shortcut_help: list[tuple[str, str]] = []
        for key in ABORT_KEYS:
            self._shortcut(key, self.abort_all, "ABORT: abort every axis now and end a survey")
        self._shortcut(STOP_KEY, self.stop_stage, "Stop table: decelerate every axis (a survey holds; "
                       "Resume continues it)")
        self.resize(*DEFAULT_SIZE)

    def _shortcut(self, key: str, fn, text: str) -> QtGui.QShortcut:
        sc = QtGui.QShortcut(QtGui.QKeySequence(key), self)
        sc.setContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
        sc.activated.connect(fn)
        self.shortcuts.append(sc)
        self.shortcut_help.append((key, text))
        return sc

    def _action(self, menu: QtWidgets.QMenu, text: str, fn, key: str | None = None, tip: str = "") -> QtGui.QAction:
        act = menu.addAction(text)
        act.triggered.connect(lambda _=False: fn())
        if key:
            act.setShortcut(QtGui.QKeySequence(key))
            act.setShortcutContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
            self.shortcut_help.append((key, text.replace("…", "").replace("&", "")))
        if tip:
            act.setStatusTip(tip)
        return act

    def _build_menus(self) -> None:
        mb = self.menuBar()
        f = mb.addMenu("&File")
        self.actions = {}
        self.actions["open"] = self._action(f, "&Open run…", self.results._browse, "Ctrl+O",
                                            "open a run file in the Results tab")
        f.addSeparator()
        self.actions["export_live"] = self._action(f, "Export live plot…", lambda: self.export_dialog("live"),
                                                   "Ctrl+E", "the live image plot as PNG or SVG")
        self.actions["export_skymap"] = self._action(f, "Export sky map…", lambda: self.export_dialog("skymap"))
        self.actions["save_messages"] = self._action(f, "Save messages…", self.messages._save_dialog)
        f.addSeparator()
        self.actions["quit"] = self._action(f, "&Quit", self.close, "Ctrl+Q",
                                            "close the window (asks first during a survey)")
        v = mb.addMenu("&View")
        self.actions["raw"] = self._action(v, "Toggle raw counts / normalised", self._toggle_view, "Ctrl+R",
                                           "the live image as raw 12-bit counts or normalised")
        for i, name in enumerate(("Live", "Results", "Runs", "Messages")):
            self.actions[f"tab{i}"] = self._action(v, f"{name} tab", lambda i=i: self.tabs.setCurrentIndex(i),
                                                   f"Ctrl+{i + 1}")
        v.addSeparator()
        self.actions["reset_layout"] = self._action(v, "Reset window layout", self.reset_layout)
        s = mb.addMenu("&Survey")
        self.actions["start"] = self._action(s, "Start a new survey", self.start_survey)
        self.actions["pause"] = self._action(s, "Pause", self.pause_survey)
        self.actions["resume"] = self._action(s, "Resume", self.resume_survey)
        self.actions["abort_survey"] = self._action(s, "Abort survey", self.abort_all)
        h = mb.addMenu("&Help")
        self.actions["shortcuts"] = self._action(h, "Keyboard shortcuts…", self.show_shortcuts, "F1")
        self.actions["about"] = self._action(h, "About sail-rig…", self._about)

    def splitters(self) -> dict[str, QtWidgets.QSplitter]:
        return {"main": self.main_split, **self.results.splitters}

    # ================================================================= help
    def shortcuts_text(self) -> str:
        rows = [(QtGui.QKeySequence(k).toString(QtGui.QKeySequence.SequenceFormat.NativeText), t)
                for k, t in self.shortcut_help]
        rows.append(("Ctrl+C", "copy the selected cells of a Results table"))
        width = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{width}}   {t}" for k, t in rows)

    def show_shortcuts(self) -> QtWidgets.QDialog:
        dlg = QtWidgets.QDialog(self)
        dlg.setWindowTitle("Keyboard shortcuts")
        lay = QtWidgets.QVBoxLayout(dlg)
        lab = QtWidgets.QLabel(self.shortcuts_text())
        lab.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        lab.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        lay.addWidget(lab)
        buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Close)
        buttons.rejected.connect(dlg.reject)
        lay.addWidget(buttons)
        self.help_dialog = dlg
        dlg.open()
        return dlg

    def _about(self) -> None:
        from sail_rig import __version__

        QtWidgets.QMessageBox.about(self, "About sail-rig",
                                    f"sail-rig {__version__}: control and analysis of a sun-sensor test rig.\n"
                                    f"Rig: {self.rig.description}\nSettings: {self.settings.fileName()}")

    # ================================================================= the timer
    def tick(self) -> None:
        """Read what the background threads stashed and redraw (GUI thread only)."""
        t0 = time.perf_counter()
        self.tick_times.append(t0)
        try:
            self._drain_messages()
            self._check_prepared()  # before the events: the plan is on the sky map before its first point
            self._drain_events()
            self._drain_points()
            a = self.hub.analysis
            if a is not None and a.seq != self._last_seq:
                self._last_seq = a.seq
                if a.point is not None:
                    total = self._n_total or "?"
                    src = f"survey sample {a.sample if a.sample is not None else '?'} of {total} (plan point {a.point})"
                else:
                    src = "live"
                self.live.show_analysis(a, src)
            self.stage_panel.set_joints(self.hub.joints_deg, self.hub.moving)
            if self.hub.motor_time != self._motor_shown:
                self._motor_shown = self.hub.motor_time
                self._show_motor_states(self.hub.motor_states)
            if self._sensor_id and not self._unit_set:
                self._unit_set = True
                if self.survey_panel.unit.text() in ("", "unit"):
                    self.survey_panel.unit.setText(unit_tag(self._sensor_id))
            self._update_progress()
            self._check_fill()
            self._check_preview()
            self._check_note()
            if self.skymap.refresh() and self.skymap.auto_range and self.skymap_max.value() != self.skymap.range_deg:
                self.skymap_max.setValue(self.skymap.range_deg)  # the field shows the range auto chose
            self._check_runner()
        except Exception as exc:  # a redraw bug must never take the window down
            self.messages.add("fault", f"display error: {exc!r}")
        self.tick_work_s.append(time.perf_counter() - t0)

    def _drain_messages(self, limit: int = 500) -> None:
        q = self.hub.messages
        for _ in range(min(limit, len(q))):
            m = q.popleft()
            self.messages.add(m.level, m.text, m.time)
            if m.level in ("fault", "warning", "suspended"):
                self.statusBar().showMessage(m.text, 15000)
                self._flag_messages()
            elif m.level == "command":
                self.statusBar().showMessage(m.text, 5000)

    def _flag_messages(self) -> None:
        i = self.tabs.indexOf(self.messages)
        if self.tabs.currentIndex() != i:
            self._unseen += 1
            self.tabs.setTabText(i, f"Messages ({self._unseen})")
            self.tabs.tabBar().setTabTextColor(i, QtGui.QColor("#c00000"))

    def _tab_changed(self, i: int) -> None:
        if i == self.tabs.indexOf(self.messages):
            self._unseen = 0
            self.tabs.setTabText(i, "Messages")
            self.tabs.tabBar().setTabTextColor(i, self.palette().color(QtGui.QPalette.ColorRole.WindowText))
        elif i == self.tabs.indexOf(self.runs):
            self.runs.refresh()

    def _held_now(self, now: float) -> float:
        held = self._held_s
        if self._held_since is not None:
            held += max(0.0, now - self._held_since)
        return held

    def _drain_events(self, limit: int = 2000) -> None:
        q = self.hub.events
        for _ in range(min(limit, len(q))):
            ev = q.popleft()
            self._n_done, self._n_total = ev.n_done, ev.n_total
            if (ev.retries, ev.suspensions) != (self._retries, self._suspensions):
                self._retries, self._suspensions = ev.retries, ev.suspensions
                self.survey_panel.set_counts(ev.retries, ev.suspensions)
            k = ev.kind
            if k == "state":
                state = ev.data.get("state", self.survey_state)
                if state in ("paused", "suspended"):
                    if self._held_since is None:
                        self._held_since = ev.time
                elif self._held_since is not None:
                    self._held_s += max(0.0, ev.time - self._held_since)
                    self._held_since = None
                self.survey_state = state
                self.survey_panel.set_state(state)
                self.stage_panel.set_controls_enabled(state not in RUNNING_STATES)
                if state == "paused":
                    self.messages.add("info", f"survey holds after {ev.n_done} of {ev.n_total} points"
                                      + (" (stopped mid-point: that point is taken afresh)"
                                         if ev.data.get("held") else ""), ev.time)
            elif k == "run_started":
                self._t_start, self._n_start, self._t_end = ev.time, ev.n_done, None
                self._held_s, self._held_since = 0.0, None
                self.messages.add("info", f"survey started: {ev.data.get('todo')} points to do", ev.time)
            elif k == "point_started":
                self.skymap.set_current(ev.point)
            elif k == "recorded":
                self.skymap.mark_done(ev.point)
                if ev.data.get("retries"):
                    self.messages.add("retry", f"point {ev.point} recorded after {ev.data['retries']} retries",
                                      ev.time)
            elif k in EVENT_LEVELS:
                text = plain(ev.data.get("message") or ev.data.get("reason") or k)
                if k == "unsuspended":
                    text = f"condition cleared after {ev.data.get('after_s', 0):.1f} s: survey goes on"
                if k == "retry":
                    text = f"point {ev.point}: retry {ev.data.get('attempt')}: {plain(ev.data.get('reason', ''))}"
                if k == "fault" and ev.data.get("fatal"):
                    text = "survey stopped: " + text
                self.messages.add(EVENT_LEVELS[k], text, ev.time)
                if k != "unsuspended":
                    self._flag_messages()
                if k in ("fault", "suspended"):
                    self.statusBar().showMessage(text, 15000)
            elif k == "run_finished":
                s = ev.data.get("summary")
                self._t_end = ev.time
                if self._held_since is not None:
                    self._held_s += max(0.0, ev.time - self._held_since)
                    self._held_since = None
                self.skymap.set_current(None)
                if s is not None:
                    how = s.state.value
                    self.messages.add("info" if how == "finished" else "warning",
                                      f"survey {how}: {s.n_recorded}/{s.n_total} points "
                                      f"({s.n_this_run} this run) in {s.elapsed_s:.1f} s, {s.retries} retries, "
                                      f"{s.suspensions} suspensions. {plain(s.message)}", ev.time)

    def _drain_points(self, limit: int = 1000) -> None:
        q = self.hub.point_results
        idle = self._fit_pending and self.analysis.idle  # before draining: then every result is queued
        n = min(limit, len(q))
        for _ in range(n):
            a = q.popleft()
            self.skymap.mark_done(a.point, a.reference_error_deg)
        if n and self.runner is not None:
            self.skymap.fit_early()
        if self._fit_pending and self.runner is None:
            # the survey has ended: the auto range follows the estimates still arriving, then stays
            if n or idle:
                self.skymap.fit_range()
            if idle and not q:
                self._fit_pending = False

    def timing(self, now: float | None = None) -> tuple[float, float, float]:
        """(elapsed, held, eta) seconds of the survey: elapsed stops when it ends; held (paused or
        suspended) time is not counted in the rate the ETA comes from."""
        now = time.time() if now is None else now
        if self._t_start is None:
            return 0.0, 0.0, float("nan")
        end = self._t_end if self._t_end is not None else now
        elapsed = max(0.0, end - self._t_start)
        held = min(self._held_now(end), elapsed)
        active = elapsed - held
        n_this = self._n_done - self._n_start
        remaining = max(self._n_total - self._n_done, 0)
        if self._t_end is not None:
            eta = 0.0 if remaining == 0 else float("nan")
        elif remaining == 0:
            eta = 0.0
        else:
            # the plan's own estimate corrected by actual over planned, on the time not held
            eta = survey_eta_s(self._eta, n_this, active)
            if not np.isfinite(eta) and n_this > 0 and active > 0:
                eta = remaining * active / n_this
        return elapsed, held, eta

    def _update_progress(self) -> None:
        r = self.runner
        if r is not None and r.engine is None:
            self.survey_panel.set_phase(r.phase)  # before the first move: checking, homing, planning
            self.state_label.setText(f"survey: {r.phase}")
            return
        if r is None and self._n_total == 0:
            return
        elapsed, held, eta = self.timing()
        done, total = self._n_done, self._n_total
        self.survey_panel.set_progress(done, total, self.survey_state, eta, elapsed, held)
        self.state_label.setText(f"survey {self.survey_state} {done}/{total}")

    def _check_runner(self) -> None:
        r = self.runner
        if r is not None and not r.running and (r.refused is not None or r.decision is not None):
            self.runner = None  # it never got to its first move: the last run's state stays shown
            self.survey_state = self._state_before if self._state_before not in RUNNING_STATES else "idle"
            self.stage_panel.set_controls_enabled(True)
            self.survey_panel.set_state(self.survey_state)
            self.state_label.setText("survey not started")
            self._not_started(r)
            self._preview_key = None
            self._schedule_preview()
            return
        if r is not None and not r.running and not self.hub.events:  # every event shown first
            self.runner = None
            if self.survey_state in RUNNING_STATES:
                self.survey_state = r.summary.state.value if r.summary else "failed"
            if self._t_end is None:
                self._t_end = time.time()
            self.survey_panel.set_state(self.survey_state)
            self.stage_panel.set_controls_enabled(True)
            self.state_label.setText(f"survey {self.survey_state} {self._n_done}/{self._n_total}")
            self.runs.active = None
            if self.survey_state == "finished":
                self.survey_panel.set_resumable(None)
            else:
                self.survey_panel.set_resumable(self.run_path, f"({self._n_done} of {self._n_total} points)")
            self.survey_panel.set_run_file(self.run_path, f"{self.survey_state}, {self._n_done} of "
                                           f"{self._n_total} points")
            self.survey_panel.update_preview()
            self._fit_pending = True
            self._preview_key = None
            self._schedule_preview()
            self.runs.refresh()
            if self.results.path and self.run_path and Path(self.results.path).resolve() == Path(self.run_path).resolve():
                self.results.reload()

    # ================================================================= stage
    def refuse(self, text: str) -> None:
        """A command not carried out because of what was typed: say so where the operator looks."""
        self.hub.message("warning", text)

    def _stage_command(self, what: str, fn, done_text: str | None = None, after=None) -> None:
        """Run a stage command off the GUI thread; ``after()`` once it has succeeded (a move: once done)."""
        def work():
            try:
                status = fn()
            except Exception as exc:
                self.hub.message("fault", f"{what}: {describe_error(exc)}")
                return
            finally:
                self.monitor.motor_now.set()  # show the motors' state after the command at once
            if status is not None and hasattr(status, "add_callback"):
                def done(s):
                    self.monitor.motor_now.set()
                    if s.exception is not None:
                        self.hub.message("warning", f"{what}: {describe_error(s.exception)}")
                        return
                    if done_text:
                        try:
                            at = _deg(self.rig.stage.actual_deg())
                        except Exception:
                            at = "?"
                        self.hub.message("info", f"{done_text}: at {at} deg")
                    if after is not None:
                        after()
                status.add_callback(done)
            elif after is not None:
                after()
        run_in_thread(work, name=f"gui-{what.split()[0]}")

    def _survey_busy(self) -> bool:
        if self.runner is not None and self.runner.running:
            self.hub.message("warning", "a survey is running: the table is the survey's until it ends "
                             "(Pause, or Abort survey)")
            return True
        return False

    def jog(self, axis: int, delta: float) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage
        name = self.stage_panel.names[axis]
        self.hub.message("command", f"jog {name} by {delta:+.3f} deg")

        def go():  # never turns the motors on by itself: Motors on is the operator's
            target = np.asarray(stage.commanded_deg(), dtype=float).copy()
            target[axis] += delta
            return stage.move(target.tolist())
        self._stage_command(f"jog {name}", go, f"jog {name} done")

    def move_to(self, target) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage
        target = [float(v) for v in target]
        names = self.stage_panel.names
        self.hub.message("command", "move to " + ", ".join(f"{n} {v:.3f}" for n, v in zip(names, target)) + " deg")

        def go():
            return stage.move(target)
        self._stage_command("move", go, "move done")

    def home(self) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage
        self.hub.message("command", "home every axis")

        def go():
            return stage.home()
        self._stage_command("home", go, "home done: every axis referenced", after=self._remember_stage)

    # ---- motors
    def _show_motor_states(self, states) -> None:
        if states is None:
            return
        self.stage_panel.set_motor_states(states)
        for ms in states:  # a change of state is worth a line in Messages (an alarm, a power cycle)
            now = ms.describe()
            before = self._motor_said.get(ms.axis)
            if before is not None and before != now:
                level = "fault" if (ms.alarm_code or ms.position_lost) else "info"
                self.hub.message(level, f"axis {ms.axis}: {now} (was {before})")
            self._motor_said[ms.axis] = now

    def _remember_stage(self) -> None:
        try:
            from sail_rig.rig import remember_stage

            remember_stage(self.rig.stage, self.rig.config.stage)
        except Exception as exc:  # a convenience: never a failure
            self.hub.message("warning", f"the stage's reference was not remembered: {exc}")

    def motors_on(self) -> None:
        if self._survey_busy():
            return
        self.hub.message("command", "motors on (software limits and speeds sent again)")
        self._stage_command("motors on", self.rig.stage.enable, after=self._remember_stage)

    def motors_off(self) -> None:
        if self._survey_busy():
            return
        self.hub.message("command", "motors off (the axes are free)")
        self._stage_command("motors off", self.rig.stage.disable, after=self._remember_stage)

    def clear_alarm(self) -> None:
        """Reset the drive alarms: the drives' own reset where there is one (Oriental AZ), else the
        motors on, which clears an axis fault on the ESP301 (docs/protocols.md)."""
        if self._survey_busy():
            return
        stage = self.rig.stage
        reset = getattr(stage, "reset_alarms", None)
        if callable(reset):
            self.hub.message("command", "clear alarm (drive alarm reset)")
            self._stage_command("clear alarm", reset)
        else:
            self.hub.message("command", "clear alarm (motors on: the controller resets an axis fault)")
            self._stage_command("clear alarm", stage.enable, after=self._remember_stage)

    def _confirm(self, title: str, text: str) -> bool:
        if self.ask_confirm is not None:
            return bool(self.ask_confirm(title, text))
        ans = QtWidgets.QMessageBox.question(self, title, text, QtWidgets.QMessageBox.StandardButton.Yes
                                             | QtWidgets.QMessageBox.StandardButton.No,
                                             QtWidgets.QMessageBox.StandardButton.No)
        return ans == QtWidgets.QMessageBox.StandardButton.Yes

    def mark_referenced(self) -> None:
        if self._survey_busy():
            return
        if not self._confirm("Mark referenced", "Take every axis as referenced without homing?\n\nOnly if the "
                             "table stands exactly where it was when it was homed (e.g. the controller kept "
                             "power). Otherwise every angle is off by the difference: click Home instead."):
            self.hub.message("info", "mark referenced: not done")
            return
        self.hub.message("command", "mark referenced: every axis taken as referenced (the operator's word)")
        self._stage_command("mark referenced", self.rig.stage.mark_referenced, after=self._remember_stage)

    def stop_stage(self) -> None:
        """Stop table (Esc): decelerate every axis to rest.  A survey is not ended: it holds at its
        point (not recorded; taken afresh on Resume).  Only Abort survey and ABORT end a survey."""
        r = self.runner
        if r is not None and r.running:
            if r.engine is None:
                self.hub.message("command", "stop the table (the survey has not started moving yet; a home in "
                                 "progress is stopped)")
            else:
                self.hub.message("command", "stop the table: the survey holds (Resume continues it, Abort survey "
                                 "ends it)")
            run_in_thread(r.hold, name="gui-hold")  # the engine stops the table and holds
        else:
            self.hub.message("command", "stop the table")
            self._stage_command("stop", self.rig.stage.stop)

    def abort_all(self) -> None:
        """Emergency stop (always enabled): abort the survey and every axis, from any state."""
        r = self.runner
        self.hub.message("warning", "ABORT")
        if r is not None and r.running:
            r.request_abort()  # the engine stops at its next step even if the stage call hangs
            self._stage_command("abort", r.abort)
        else:
            self._stage_command("abort", self.rig.stage.abort)

    # ================================================================= survey
    def next_run_path(self) -> Path:
        values, _ = self.survey_panel.plan_values()
        n = int(values["n"]) if values else 0
        return self.survey_panel.namer().next_path(n=n, plan="ring_survey")

    @staticmethod
    def _ring_values(values: dict) -> dict:
        """The survey panel's values as ``session.ring_plan`` takes them."""
        return {"n": int(values["n"]), "n_rings": int(values["n_rings"]), "zeta_max_deg": float(values["zeta_max_deg"]),
                "settle_s": float(values["settle_s"]), "order": str(values.get("order", "tour"))}

    def start_survey(self) -> bool:
        """Start a new survey into a new run file: the pre-flight checks (as ``sail-rig survey``), a
        home if asked, the plan from where the table stands, all off the GUI thread; returns whether the
        start was accepted (a failed check is shown in the Survey box, nothing moves)."""
        if self._survey_busy():
            return False
        sp = self.survey_panel
        values, problem = sp.plan_values()
        if values is None:
            self.refuse(f"survey not started: {problem}")
            return False
        directory = Path(sp.directory.text().strip() or ".")
        if not directory.is_dir():
            self.refuse(f"survey not started: the folder {directory} does not exist; choose one with …")
            return False
        try:
            path = self.next_run_path()
        except (OSError, ValueError) as exc:
            self.refuse(f"survey not started: {describe_error(exc)}")
            return False
        prepare = prepare_survey(self.rig, path, self._ring_values(values), hub=self.hub, planner=self.planner,
                                 observers=[self._engine_observer], note=sp.note.text().strip(),
                                 options=self.options, home_first=sp.home_first.isChecked())
        self._launch(prepare, f"survey of {values['n']} points into {path.name}")
        return True

    def _launch(self, prepare, what: str) -> None:
        self.survey_panel.show_checks("")
        self._prepared_seen = False
        self._what = what
        self._state_before = self.survey_state
        self.survey_state = "checking"
        self.survey_panel.set_state("checking")
        self.survey_panel.set_phase("checking")
        self.stage_panel.set_controls_enabled(False)
        self.state_label.setText("survey: checking")
        self.runner = SurveyRunner(self.hub, self.monitor, prepare=prepare, options=self.options,
                                   stage=self.rig.stage).start()

    def _check_prepared(self) -> None:
        """A survey prepared on the runner's thread: show its plan, then let it move (``go``)."""
        r = self.runner
        if r is None or self._prepared_seen or r.prepared is None or r.go is None:
            return
        self._prepared_seen = True
        p = r.prepared
        if p.rig is not None and p.rig is not self.rig:
            self._switch_rig(p.rig, p.options)
        self._begin(p)
        r.go.set()

    def _begin(self, p) -> None:
        from sequences.estimate import PlanEta

        plan = p.plan
        self.plan = plan
        self.run_path = p.path
        pts = sorted(plan.points, key=lambda q: q.index)
        self.skymap.set_plan([q.zeta_deg for q in pts], [q.az_deg for q in pts],
                             plan.parameters.get("zeta_max_deg", 70.0))
        for q in p.recorded:
            self.skymap.mark_done(int(q))
        self.hub.point_results.clear()
        self._n_done, self._n_total, self._n_start = p.n_recorded, plan.n, p.n_recorded
        self._t_start, self._t_end, self._held_s, self._held_since = time.time(), None, 0.0, None
        self._retries = self._suspensions = 0
        self.survey_panel.set_counts(0, 0)
        self._eta = PlanEta(p.estimate) if p.estimate is not None else None
        self.survey_state = "starting"
        self.survey_panel.set_state("starting")
        self.survey_panel.set_resumable(None)
        self.survey_panel.set_run_file(p.path, "being written")
        line, detail = plan_text(plan, p.estimate, p.n_recorded, p.start_deg)
        self.survey_panel.set_plan_text(f"planned {line}", tip=detail)
        self.runs.add_run(p.path)
        self.runs.active = p.path
        self.results.add_recent(p.path)
        self.survey_panel.update_preview()
        if p.resumed:
            self.hub.message("info", f"resuming {p.path}: {p.n_recorded} of {plan.n} points recorded; "
                             f"{plan.n - p.n_recorded} to do")
            self._fill_recorded(p.prior_run)
            self.tabs.setCurrentWidget(self.live)
        else:
            self.hub.message("info", f"survey of {plan.n} points into {p.path}")

    def resume_run(self, path, reference: str | None = None, reopen: bool = False) -> bool:
        """Continue an interrupted run from its file (as ``sail-rig survey --resume`` does, through
        ``reference.plan_resume`` and the pre-flight checks); ``reference``: "home" or "assume", the
        operator's answer when positions may be lost; ``reopen``: the operator agreed to reopen the
        simulated rig the file names.  Returns whether the resume was accepted (it prepares off the
        GUI thread; a question or a refusal comes when it is done)."""
        if self._survey_busy():
            return False
        path = str(path)
        self._resume_args = {"path": path, "reference": reference, "reopen": reopen}
        prepare = prepare_resume(self.rig, path, hub=self.hub, observers=[self._engine_observer],
                                 reference=reference, reopen=reopen)
        self._launch(prepare, f"resume of {Path(path).name}")
        return True

    def _not_started(self, r) -> None:
        """A start or resume that did not get to its first move: say why, ask what the operator must decide."""
        if r.decision is not None:
            self.survey_panel.set_phase("waiting for your answer")
            QtCore.QTimer.singleShot(0, lambda d=r.decision, a=dict(self._resume_args): self._decide(d, a))
            return
        ref = r.refused or StartRefused(describe_error(r.error) if r.error else "it did not start")
        text = describe_error(ref)
        failed = [check_text(c) for c in ref.checks if c.failed]
        warned = [check_text(c) for c in ref.checks if c.status == "warn"]
        head = f"{self._what} not started: {text}"
        self.survey_panel.show_checks(head, failed, warned)
        self.survey_panel.set_phase("not started")
        self.hub.message("fault", head + (" (the failed checks are listed in the Survey box)" if failed else ""))

    # ---- the questions a resume may ask
    def _choose(self, title: str, text: str, choices: list[str]) -> str | None:
        if self.ask_choice is not None:
            return self.ask_choice(title, text, choices)
        box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Icon.Warning, title, text, parent=self)
        buttons = {box.addButton(c, QtWidgets.QMessageBox.ButtonRole.AcceptRole): c for c in choices}
        box.addButton(QtWidgets.QMessageBox.StandardButton.Cancel)
        box.exec()
        return buttons.get(box.clickedButton())

    def _decide(self, d, args: dict) -> None:
        name = Path(args["path"]).name
        if d.kind == "reopen":
            ok = self._confirm(
                "Resume on the rig the file names",
                f"{d}\n\nContinue it on that rig? The window closes its simulated rig and opens the one the "
                "file names (its unit, and how it was run), as sail-rig survey --resume does; the window then "
                "runs that rig until it is closed.")
            if ok:
                self.resume_run(args["path"], reference=args["reference"], reopen=True)
            else:
                self.hub.message("info", f"{name}: not resumed (it needs the rig it was recorded on)")
                self.survey_panel.show_checks(f"resume of {name} not started: {plain(str(d))}")
            return
        # positions may be lost
        home_frame = d.frame == "home"
        lines = [f"Positions may be lost: {d.why}.", ""]
        if home_frame:
            lines.append(f"The {d.n_recorded} points recorded count from the stage's home. Before the table moves "
                         "again, the axes must be homed (Home and resume), or, if they stand exactly where the "
                         "run's positions count from, taken as referenced (Assume referenced…).")
            choices = ["Home and resume", "Assume referenced…"]
        else:
            lines.append(f"The {d.n_recorded} points recorded count from where the table stood at power-up (the "
                         "run was not started after a home), so a home cannot bring that frame back. Only if the "
                         "table stands at that zero again can the run go on (Assume referenced…); otherwise start "
                         "a new run with 'home first' ticked, so that it can be resumed after a power cycle.")
            choices = ["Assume referenced…"]
        lines += ["", "Nothing has moved."]
        choice = self._choose("Positions may be lost", "\n".join(lines), choices)
        if choice == "Home and resume":
            self.resume_run(args["path"], reference="home", reopen=args["reopen"])
            return
        if choice == "Assume referenced…" and self._confirm("Assume referenced", assume_text(d.n_recorded)):
            self.hub.message("command", "assume referenced: the operator's word that the axes stand where the "
                             f"run's positions count from ({name})")
            self.resume_run(args["path"], reference="assume", reopen=args["reopen"])
            return
        self.hub.message("info", f"{name}: not resumed; nothing moved")
        self.survey_panel.show_checks(f"resume of {name} not started: positions may be lost ({d.why}): Home "
                                      "(Stage box), then Resume", [])

    # ---- another simulated rig
    def _switch_rig(self, rig, options) -> None:
        """Run on ``rig`` from now on (a resume reopened the simulated rig its file names)."""
        old, owned = self.rig, self.owns_rig
        self.monitor.close()
        self.rig, self.owns_rig, self.options = rig, True, options
        self.monitor = RigMonitor(rig, self.hub, self.analysis)
        self.monitor.live.clear()  # the survey about to run has the sensor
        if self.runner is not None:
            self.runner.monitor = self.monitor
        stage = rig.stage
        self.stage_panel.set_axes(getattr(stage, "names", ("X", "Y", "Z")), stage.limits())
        self._motor_said.clear()
        self.setWindowTitle(f"sail-rig — {rig.description or 'rig'}")
        self.rig_label.setText(rig.description or "rig")
        self.skymap.set_reference("sim truth" if getattr(rig, "world", None) is not None else "expected sun")
        if owned:
            try:
                old.close()
            except Exception as exc:
                self.hub.message("warning", f"closing the previous rig: {describe_error(exc)}")
        else:
            old.safe_stop()
        self.hub.message("info", f"the window now runs {rig.description} (the rig the run file names)")
        self._preview_key = None

    def _fill_recorded(self, run) -> None:
        """Colour the points a resumed run recorded before, estimated in the background.

        ``run`` is the data the resume read before its writer reopened the file: the background
        job touches no HDF5 object while the survey thread writes that file (h5py's global lock,
        a garbage collection on another thread and a writer in the same process hung the window
        once in a test run, in the manner of h5py issue 2019)."""
        if run is None:
            return
        est = self.estimator

        def work():
            return run.extra.get("point"), an.run_errors(run, est.calibration, est.method or "nlsq")
        self._fill_job = Job(work, "gui-fill-resumed")

    def _check_fill(self) -> None:
        job = self._fill_job
        if job is None or not job.done:
            return
        self._fill_job = None
        if job.error is not None:
            self.hub.message("warning", f"sky map of the points recorded before: {describe_error(job.error)}")
            return
        points, errs = job.result
        if points is None:
            return
        for p, e in zip(np.asarray(points, dtype=int), errs.reference_deg):
            self.skymap.mark_done(int(p), float(e))

    def _engine_observer(self, ev) -> None:
        """On the engine's dispatcher thread: stash, and queue recorded images for estimation."""
        self.hub.engine_observer(ev)
        if ev.kind == "recorded":
            joints = np.asarray(ev.data.get("joints_deg"), dtype=float)
            truth = ev.data.get("truth_sun_vector")  # the simulator's, at the true joints (not the encoders')
            if truth is None:
                world = getattr(self.rig, "world", None)
                if world is not None:
                    truth = world.true_sun_vector(joints)
            self.analysis.submit(ev.data["image"], joints, truth, ev.point,
                                 exposure=ev.data.get("exposure", float("nan")), sample=ev.n_done)

    def pause_survey(self) -> None:
        if self.runner is not None and self.runner.running:
            self.runner.pause()
            self.hub.message("info", "pause requested: the survey holds after this point")

    def resume_survey(self) -> None:
        """Resume: a paused survey goes on; with none running, the interrupted run is continued."""
        r = self.runner
        if r is not None and r.running:
            if self.survey_state == "paused":
                r.resume()
                self.hub.message("info", "resume")
            return
        path = self.survey_panel.resumable
        if path:
            self.resume_run(path)
        else:
            self.refuse("nothing to resume: choose an interrupted run in the Runs tab")

    # ---- the planned duration before Start
    def _plan_inputs_now(self):
        """(start, limits) the next survey would plan from, without a device read (the monitor's angles)."""
        joints = self.hub.joints_deg
        if joints is None:
            return None
        start = [0.0] * len(joints) if self.survey_panel.home_first.isChecked() else [float(x) for x in joints]
        limits = [[float(lim.lo_deg), float(lim.hi_deg)] for lim in self.rig.stage.limits()]
        return start, limits

    def _schedule_preview(self, *_) -> None:
        self._preview_timer.start()

    def _preview(self) -> None:
        """Plan the next survey in the background (the planner's process) and show its estimate."""
        if self.runner is not None or self._preview_job is not None:
            if self._preview_job is not None:
                self._preview_timer.start()  # again once this one is in
            return
        values, problem = self.survey_panel.plan_values()
        inputs = self._plan_inputs_now()
        if values is None:
            self.survey_panel.set_plan_text(f"no plan: {problem}", stale=True)
            return
        if inputs is None:  # the table's angles not read yet
            self._preview_timer.start()
            return
        start, limits = inputs
        ring = self._ring_values(values)
        key = (tuple(sorted(ring.items())), tuple(round(x, 1) for x in start), tuple(map(tuple, limits)),
               id(self.rig))
        if key == self._preview_key:
            return
        self._preview_key = key
        rig, options, planner = self.rig, self.options, self.planner

        def work():
            from sail_rig.session import plan_estimate

            plan = planner.plan(rig.config, start, limits, ring)
            return plan, plan_estimate(plan, rig.config, options, start_deg=start)
        self.survey_panel.set_plan_text("planning…", stale=True)
        self._preview_job = (key, Job(work, "gui-plan-preview"))

    def _check_preview(self) -> None:
        if self._preview_job is None:
            if self.runner is None and self.hub.joints_deg is not None and not self.hub.moving:
                inputs = self._plan_inputs_now()  # the table moved: the tour starts elsewhere now
                if inputs is not None and self._preview_key is not None and \
                        tuple(round(x, 1) for x in inputs[0]) != self._preview_key[1] and \
                        not self._preview_timer.isActive():
                    self._preview_timer.start()
            return
        key, job = self._preview_job
        if not job.done:
            return
        self._preview_job = None
        if self.runner is not None:
            return  # a survey started meanwhile: its own plan is shown
        if job.error is not None:
            self.survey_panel.set_plan_text(f"no plan: {describe_error(job.error)}", stale=True)
            return
        if key != self._preview_key:
            return
        plan, est = job.result
        self.preview_plan = plan
        line, detail = plan_text(plan, est)
        self.survey_panel.set_plan_text(f"next survey: {line}", tip=detail)

    # ================================================================= the note of a run, later
    def _ask_note(self, name: str, current: str) -> str | None:
        if self.ask_text is not None:
            return self.ask_text("Note", f"The note of {name}:", current)
        text, ok = QtWidgets.QInputDialog.getMultiLineText(self, "Note", f"The operator's note of {name}:", current)
        return text if ok else None

    def edit_note(self, path, note: str | None = None) -> bool:
        """Change the note stored in the run file ``path`` (asked for when ``note`` is None); written off
        the GUI thread under the file's writer lock: a file another process writes is refused."""
        from sail_rig.gui.runs import describe_run

        path = str(path)
        name = Path(path).name
        if self.runs.active and Path(self.runs.active).resolve() == Path(path).resolve():
            self.refuse(f"the note of {name} was not changed: the survey in this window is writing that file; "
                        "change it once the survey has ended")
            return False
        if self._note_job is not None:
            self.refuse("a note is being written: try again in a moment")
            return False
        if note is None:
            note = self._ask_note(name, describe_run(path).note)
            if note is None:
                return False
        from sail_rig.runnote import set_note

        self.hub.message("command", f"note of {name}: “{note.strip()}”")
        self._note_job = (path, note, Job(lambda: set_note(path, note), "gui-note"))
        return True

    def _check_note(self) -> None:
        if self._note_job is None or not self._note_job[2].done:
            return
        path, note, job = self._note_job
        self._note_job = None
        name = Path(path).name
        if job.error is not None:
            from sail_rig.errors import RunFileLocked

            exc = job.error
            if isinstance(exc, RunFileLocked):
                who = exc.holder.describe() if exc.holder is not None else "another process"
                why = f"{who} is writing that file; change the note once that survey has ended"
            else:
                why = describe_error(exc)
            self.hub.message("fault", f"the note of {name} was not changed: {why}")
            return
        self.hub.message("info", f"note of {name} saved in the file (the one it replaced is kept in its "
                         "note_history)")
        self.runs.refresh()
        if self.results.path and Path(self.results.path).resolve() == Path(path).resolve():
            self.results.reload()

    def open_in_results(self, path) -> None:
        if self.results.open_run(path):
            self.tabs.setCurrentWidget(self.results)

    # ================================================================= other
    def _set_method(self, method: str) -> None:
        if method:
            self.estimator.method = method

    def _set_calibration(self, cal) -> None:
        self.estimator.calibration = cal
        self.skymap.set_reference("sim truth" if getattr(self.rig, "world", None) is not None
                                  else "expected sun (calibrated)")
        self.hub.message("info", "calibration in use for the live estimate and the expected sun vector")

    def _toggle_view(self) -> None:
        m = self.live.mode
        m.setCurrentIndex((m.currentIndex() + 1) % m.count())

    def _skymap_range_changed(self, *_) -> None:
        if self.skymap_auto.isChecked():
            self.skymap.set_range(None)
            self.skymap_max.setEnabled(False)
            self.skymap_max.setValue(self.skymap.range_deg)
            return
        self.skymap_max.setEnabled(True)
        v, msg = self.skymap_max.check()
        if v is None:
            self.refuse(f"colour range not changed: {msg}")
            return
        self.skymap.set_range(v)

    def set_skymap_range(self, hi_deg: float | None) -> None:
        """None: auto; else a fixed range 0..hi_deg (the controls follow)."""
        if hi_deg is None:
            self.skymap_auto.setChecked(True)
            self._skymap_range_changed()
        else:
            self.skymap_max.setValue(hi_deg)
            self.skymap_auto.setChecked(False)
            self._skymap_range_changed()

    def export_dialog(self, which: str) -> None:
        name = time.strftime(f"sail-rig-{which}-%Y%m%d-%H%M%S.png")
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Export plot", name, EXPORT_FILTER)
        if path:
            self.export_plot(which, path)

    def export_plot(self, which: str, path) -> bool:
        widget = {"live": self.live.plot, "skymap": self.skymap}.get(which) or self.results.plot_widget(which)
        try:
            export_plot(widget, path)
        except Exception as exc:
            self.hub.message("fault", f"cannot export the plot: {describe_error(exc)}")
            return False
        self.hub.message("info", f"plot written to {path}")
        return True

    def reset_layout(self) -> None:
        self.resize(*DEFAULT_SIZE)
        w = self.main_split.width()
        self.main_split.setSizes([w - SIDE_WIDTH - 20, SIDE_WIDTH + 20])
        self.hub.message("info", "window layout reset")

    def tick_stats(self, since: float | None = None) -> dict:
        t = np.asarray(self.tick_times)
        w = np.asarray(self.tick_work_s)
        if since is not None:
            keep = t >= since
            t, w = t[keep], w[keep]
        if t.size < 2:
            return {"ticks": int(t.size), "rate_hz": 0.0, "max_gap_ms": float("nan"), "max_work_ms": float("nan")}
        gaps = np.diff(t)
        return {"ticks": int(t.size), "rate_hz": float((t.size - 1) / (t[-1] - t[0])),
                "max_gap_ms": float(gaps.max() * 1e3), "p99_gap_ms": float(np.percentile(gaps, 99) * 1e3),
                "max_work_ms": float(w.max() * 1e3), "mean_work_ms": float(w.mean() * 1e3)}

    @property
    def survey_running(self) -> bool:
        return self.runner is not None and self.runner.running

    def _confirm_close(self) -> bool:
        if self.ask_close is not None:
            return bool(self.ask_close())
        ans = QtWidgets.QMessageBox.question(
            self, "Survey running", "A survey is running. Abort it, stop the stage and close?\n"
            "(The run file stays consistent; Resume continues it next time.)",
            QtWidgets.QMessageBox.StandardButton.Yes | QtWidgets.QMessageBox.StandardButton.No,
            QtWidgets.QMessageBox.StandardButton.No)
        return ans == QtWidgets.QMessageBox.StandardButton.Yes

    def force_close(self) -> None:
        """Close without asking (Ctrl-C in the terminal): the survey is aborted, the stage stopped."""
        self._force_close = True
        self.close()

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:
        if self._closed:
            event.accept()
            return
        r = self.runner
        if r is not None and r.running:
            if not self._force_close and not self._confirm_close():
                event.ignore()
                return
            r.abort()
            if not r.join(15.0):
                self.messages.add("fault", "the survey thread did not end in 15 s")
            try:
                if r.writer is not None:
                    r.writer.close()
            except Exception:
                pass
        try:
            st.save_state(self, self.settings)
        except Exception as exc:  # never keep the window open over its settings
            self.messages.add("warning", f"window layout not saved: {exc}")
        self.shutdown()
        event.accept()

    def shutdown(self) -> None:
        """Stop the timers and threads; stop the stage; close the rig if the window owns it."""
        if self._closed:
            return
        self._closed = True
        self.timer.stop()
        self.monitor.close()
        self.analysis.close()
        self.rig.safe_stop()
        if self.owns_rig:
            self.rig.close()


def plan_text(plan, est, n_recorded: int = 0, start_deg=None) -> tuple[str, str]:
    """The plan in a line and its details (for a tooltip): the estimated duration (``sail-rig plan``'s
    shared estimate), the order, where the table starts from."""
    from .survey_panel import fmt_duration

    info = plan.order_info or {}
    order = plan.parameters.get("order", "?")
    start = start_deg if start_deg is not None else (plan.parameters.get("start_deg") or ())
    where = ", ".join(f"{0.0 if abs(x) < 0.05 else x:.1f}" for x in start)  # never "-0.0"
    todo = plan.n - n_recorded
    what = f"{todo} of {plan.n} points" if n_recorded else f"{plan.n} points"
    solver = info.get("solver") or "no solver"
    if est is None:
        return f"{what}, {order}", f"order {order} ({solver})"
    line = (f"{fmt_duration(est.total_s)} for {what} (moves {fmt_duration(est.motion_s)}), {order}"
            + (f" from {where}" if where else ""))
    detail = (f"order {order} ({solver}); from {where} deg; estimated {est.total_s:.1f} s: moves {est.motion_s:.1f} s, "
              f"settles {est.settle_s:.1f} s, measurements {est.measurement_s:.1f} s, transfers {est.transfer_s:.1f} s"
              + (" (the rest during moves)" if plan.parameters.get("overlap_readout", True) else ""))
    return line, detail


def assume_text(n_recorded: int) -> str:
    return ("Take every axis as referenced without homing?\n\n"
            "This is your word that each axis stands where the run's positions count from: the controller kept "
            "its count, or the table was put back exactly. The run then goes on at the positions the controller "
            f"reads now, beside the {n_recorded} points recorded before.\n\n"
            "If that is not so, every new point is off by the difference and the run mixes two frames (its "
            "calibration would be wrong). The run file records that the reference was assumed.")


def survey_eta_s(eta, n_this_run: int, elapsed_s: float) -> float:
    """Seconds left: the plan's estimate corrected by actual over planned (NaN when unknown)."""
    if eta is None:
        return float("nan")
    return eta.eta_s(n_this_run, elapsed_s)
