"""The operator's window: live image, stage and survey controls, sky map, results, messages.

Threads: the engine runs on a ``SurveyRunner`` thread; its observer (on the
engine's dispatcher thread) and the ``RigMonitor`` / ``AnalysisThread`` only
stash data in the ``Hub``.  One QTimer on the GUI thread (``tick``) reads the
hub and redraws; no other thread touches a widget.
"""

from __future__ import annotations

import collections
import time
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from . import analysis as an
from .image_panel import LiveImagePanel
from .messages import MessagesPanel
from .results_panel import ResultsPanel
from .skymap import SkyMap
from .stage_panel import StagePanel
from .survey_panel import SurveyPanel
from .worker import AnalysisThread, Hub, RigMonitor, SurveyRunner, build_survey, run_in_thread

ABORT_KEYS = ("Ctrl+Shift+A", "F12")
GIL_SWITCH_S = 0.001  # the GUI thread gets the interpreter back within ~1 ms of a busy worker


def tune_interpreter() -> None:
    """Shorter GIL switch interval for the window's process (background threads estimate,
    render the simulated sensor and write HDF5 while the GUI thread must tick every 25 ms)."""
    import sys

    if sys.getswitchinterval() > GIL_SWITCH_S:
        sys.setswitchinterval(GIL_SWITCH_S)
STOP_KEY = "Esc"
EVENT_LEVELS = {"retry": "retry", "suspended": "suspended", "unsuspended": "info", "fault": "fault"}


class MainWindow(QtWidgets.QMainWindow):
    def __init__(self, rig, *, owns_rig: bool = True, tick_ms: int = 25, default_dir: str | Path = ".",
                 calibration=None, options=None):
        super().__init__()
        self.rig = rig
        self.options = options  # sail_rig.session.RigOptions the rig was opened with (for --resume)
        self.owns_rig = owns_rig
        self.setWindowTitle("sail-rig — sun-sensor test rig")
        self.hub = Hub()
        self.estimator = an.Estimator(calibration=calibration)
        self.analysis = AnalysisThread(self.hub, self.estimator)
        self.monitor = RigMonitor(rig, self.hub, self.analysis)
        self.runner: SurveyRunner | None = None
        self.plan = None
        self.survey_state = "idle"
        self.ask_close = None  # callable() -> bool answering "close during a survey?" (tests set it)
        self._force_close = False
        self._closed = False
        self._run_t0 = None
        self._eta = None  # sequences.estimate.PlanEta of the running survey
        self._run_n0 = 0
        self._n_done = 0
        self._n_total = 0
        self._last_seq = 0
        self._unseen = 0  # faults, warnings, retries, suspensions not yet seen on the Messages tab
        self.tick_times: collections.deque[float] = collections.deque(maxlen=100000)
        self.tick_work_s: collections.deque[float] = collections.deque(maxlen=100000)
        self._build_ui(default_dir)
        if calibration is not None:
            self.results.show_calibration(calibration)
        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.setInterval(tick_ms)
        self.timer.timeout.connect(self.tick)
        self.timer.start()
        self.hub.message("info", f"rig: {rig.description or 'rig'}")
        if not an.ppe_available():
            self.hub.message("warning", an.PPE_MISSING)

    # ================================================================= layout
    def _build_ui(self, default_dir) -> None:
        self.live = LiveImagePanel()
        self.live.method_changed.connect(self._set_method)
        if an.methods():
            self.estimator.method = self.live.method.currentText()
        self.skymap = SkyMap()
        self.skymap.setMinimumSize(300, 300)
        self.skymap.reference = "sim truth" if getattr(self.rig, "world", None) is not None else "expected sun"
        live_tab = self.live
        self.results = ResultsPanel(message=self.hub.message)
        self.results.calibration_ready.connect(self._set_calibration)
        self.messages = MessagesPanel()
        self.tabs = QtWidgets.QTabWidget()
        self.tabs.addTab(live_tab, "Live")
        self.tabs.addTab(self.results, "Results")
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
        sl.addWidget(self.stage_panel)
        self.survey_panel = SurveyPanel(default_dir=default_dir)
        self.survey_panel.start_requested.connect(self.start_survey)
        self.survey_panel.pause_requested.connect(self.pause_survey)
        self.survey_panel.resume_requested.connect(self.resume_survey)
        self.survey_panel.abort_requested.connect(self.abort_all)
        sl.addWidget(self.survey_panel)
        sl.addWidget(self.skymap, 1)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidget(side)
        scroll.setWidgetResizable(True)
        scroll.setMinimumWidth(540)
        scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)

        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        split.addWidget(self.tabs)
        split.addWidget(scroll)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 1)
        self.setCentralWidget(split)

        sb = self.statusBar()
        self.rig_label = QtWidgets.QLabel(self.rig.description or "rig")
        self.state_label = QtWidgets.QLabel("idle")
        self.state_label.setMinimumWidth(160)
        sb.addWidget(self.rig_label, 1)
        sb.addPermanentWidget(self.state_label)

        self.shortcuts = []
        for key in ABORT_KEYS:
            sc = QtGui.QShortcut(QtGui.QKeySequence(key), self)
            sc.setContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
            sc.activated.connect(self.abort_all)
            self.shortcuts.append(sc)
        sc = QtGui.QShortcut(QtGui.QKeySequence(STOP_KEY), self)
        sc.setContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
        sc.activated.connect(self.stop_stage)
        self.shortcuts.append(sc)
        self.resize(1400, 880)

    # ================================================================= the timer
    def tick(self) -> None:
        """Read what the background threads stashed and redraw (GUI thread only)."""
        t0 = time.perf_counter()
        self.tick_times.append(t0)
        try:
            self._drain_messages()
            self._drain_events()
            self._drain_points()
            a = self.hub.analysis
            if a is not None and a.seq != self._last_seq:
                self._last_seq = a.seq
                src = f"survey point {a.point}" if a.point is not None else "live"
                self.live.show_analysis(a, src)
            self.stage_panel.set_joints(self.hub.joints_deg, self.hub.moving)
            self._update_progress()
            self.skymap.refresh()
            self._check_runner()
        except Exception as exc:  # a redraw bug must never take the window down
            self.messages.add("fault", f"display error: {type(exc).__name__}: {exc}")
        self.tick_work_s.append(time.perf_counter() - t0)

    def _drain_messages(self, limit: int = 500) -> None:
        q = self.hub.messages
        for _ in range(min(limit, len(q))):
            m = q.popleft()
            self.messages.add(m.level, m.text, m.time)
            if m.level in ("fault", "warning", "suspended"):
                self.statusBar().showMessage(m.text, 10000)
                self._flag_messages()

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

    def _drain_events(self, limit: int = 2000) -> None:
        q = self.hub.events
        for _ in range(min(limit, len(q))):
            ev = q.popleft()
            self._n_done, self._n_total = ev.n_done, ev.n_total
            k = ev.kind
            if k == "state":
                self.survey_state = ev.data.get("state", self.survey_state)
                self.survey_panel.set_state(self.survey_state)
                self.stage_panel.set_controls_enabled(self.survey_state not in ("running", "paused", "suspended"))
                if self.survey_state == "paused":
                    self.messages.add("info", f"survey paused at point {ev.point}")
            elif k == "run_started":
                self._run_t0, self._run_n0 = ev.time, ev.n_done
                self.messages.add("info", f"survey started: {ev.data.get('todo')} points to do")
            elif k == "point_started":
                self.skymap.set_current(ev.point)
            elif k == "recorded":
                self.skymap.mark_done(ev.point)
                if ev.data.get("retries"):
                    self.messages.add("retry", f"point {ev.point} recorded after {ev.data['retries']} retries")
            elif k in EVENT_LEVELS:
                text = ev.data.get("message") or ev.data.get("reason") or k
                if k == "unsuspended":
                    text = f"condition cleared after {ev.data.get('after_s', 0):.1f} s: survey goes on"
                if k == "retry":
                    text = f"point {ev.point}: retry {ev.data.get('attempt')}: {ev.data.get('reason')}"
                if k == "fault" and ev.data.get("fatal"):
                    text = "survey stopped: " + text
                self.messages.add(EVENT_LEVELS[k], text, ev.time)
                if k != "unsuspended":
                    self._flag_messages()
                if k in ("fault", "suspended"):
                    self.statusBar().showMessage(text, 15000)
            elif k == "run_finished":
                s = ev.data.get("summary")
                self.skymap.set_current(None)
                if s is not None:
                    self.messages.add("info" if s.state.value == "finished" else "warning",
                                      f"survey {s.state.value}: {s.n_recorded}/{s.n_total} points "
                                      f"({s.n_this_run} this run) in {s.elapsed_s:.1f} s, {s.retries} retries, "
                                      f"{s.suspensions} suspensions. {s.message}")

    def _drain_points(self, limit: int = 1000) -> None:
        q = self.hub.point_results
        for _ in range(min(limit, len(q))):
            a = q.popleft()
            self.skymap.mark_done(a.point, a.reference_error_deg)

    def _update_progress(self) -> None:
        if self.runner is None and self._n_total == 0:
            return
        done, total = self._n_done, self._n_total
        elapsed = time.time() - self._run_t0 if self._run_t0 else 0.0
        n_this = done - self._run_n0
        eta = survey_eta_s(self._eta, n_this, elapsed) if self.survey_state == "running" else float("nan")
        if self.runner is None or not self.runner.running:
            eta = 0.0 if done >= total else float("nan")
        self.survey_panel.set_progress(done, total, self.survey_state, eta, elapsed)
        self.state_label.setText(f"survey {self.survey_state} {done}/{total}")

    def _check_runner(self) -> None:
        r = self.runner
        if r is not None and not r.running and not self.hub.events:  # every event shown first
            self.runner = None
            if self.survey_state in ("starting", "running", "paused", "suspended"):
                self.survey_state = r.summary.state.value if r.summary else "failed"
            self.survey_panel.set_state(self.survey_state)
            self.stage_panel.set_controls_enabled(True)
            self.state_label.setText(f"survey {self.survey_state}")

    # ================================================================= stage
    def _stage_command(self, what: str, fn) -> None:
        def work():
            try:
                status = fn()
            except Exception as exc:
                self.hub.message("fault", f"{what}: {type(exc).__name__}: {exc}")
                return
            if status is not None and hasattr(status, "add_callback"):
                def done(st):
                    if st.exception is not None:
                        self.hub.message("warning", f"{what}: {st.exception}")
                status.add_callback(done)
        run_in_thread(work, name=f"gui-{what}")

    def _survey_busy(self) -> bool:
        if self.runner is not None and self.runner.running:
            self.hub.message("warning", "a survey is running: pause or abort it first")
            return True
        return False

    def jog(self, axis: int, delta: float) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage

        def go():
            stage.enable()
            target = np.asarray(stage.commanded_deg(), dtype=float).copy()
            target[axis] += delta
            return stage.move(target.tolist())
        self._stage_command(f"jog axis {axis + 1} by {delta:+g} deg", go)

    def move_to(self, target) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage
        target = [float(v) for v in target]

        def go():
            stage.enable()
            return stage.move(target)
        self._stage_command(f"move to {target} deg", go)

    def home(self) -> None:
        if self._survey_busy():
            return
        stage = self.rig.stage

        def go():
            stage.enable()
            return stage.home()
        self._stage_command("home", go)

    def stop_stage(self) -> None:
        """Decelerate every axis to rest (Esc).  A running survey ends there, aborted with its run
        file consistent (``sail-rig survey --resume`` continues it); unlike ABORT the axes decelerate."""
        r = self.runner
        if r is not None and r.running:
            self.hub.message("warning", "stop: the survey ends here (resumable)")
            # The engine's own abort would abort the axes; here it only learns to end its run, and the
            # stage is stopped (decelerating) below, so the move in progress ends as an abort.
            r.engine._abort.set()
            r.engine._wake.set()
        else:
            self.hub.message("info", "stop")
        self._stage_command("stop", self.rig.stage.stop)

    def abort_all(self) -> None:
        """Emergency stop (always enabled): abort the survey and every axis, from any state."""
        r = self.runner
        self.hub.message("warning", "ABORT")
        if r is not None and r.running:
            r.engine._abort.set()  # the engine stops at its next step even if the stage call hangs
            self._stage_command("abort", r.abort)
        else:
            self._stage_command("abort", self.rig.stage.abort)

    # ================================================================= survey
    def make_plan(self):
        from sequences.plans import ring_survey

        sp = self.survey_panel
        # The visiting order minimises motion time at the table's own speeds.
        kw = {}
        try:
            kw["velocity_deg_s"] = [float(v) for v in self.rig.stage.velocity_deg_s()]
            kw["acceleration_deg_s2"] = [float(v) for v in self.rig.stage.acceleration_deg_s2()]
        except Exception:
            axes = self.rig.config.stage.axes
            kw = {"velocity_deg_s": [a.velocity_deg_s for a in axes],
                  "acceleration_deg_s2": [a.acceleration_deg_s2 for a in axes]}
        return ring_survey(n=sp.n_points.value(), zeta_max_deg=sp.zeta_max.value(), n_rings=sp.n_rings.value(),
                           settle_s=sp.settle.value(), **kw)

    def start_survey(self) -> bool:
        if self.runner is not None and self.runner.running:
            return False
        path = self.survey_panel.out_path.text().strip()
        try:
            plan = self.make_plan()
            engine, writer = build_survey(self.rig, plan, path, observers=[self._engine_observer],
                                          note="sail-rig gui", options=self.options)
        except Exception as exc:
            self.hub.message("fault", f"cannot start the survey: {type(exc).__name__}: {exc}")
            return False
        self.plan = plan
        pts = sorted(plan.points, key=lambda p: p.index)
        self.skymap.set_plan([p.zeta_deg for p in pts], [p.az_deg for p in pts], plan.parameters["zeta_max_deg"])
        self.hub.point_results.clear()
        self._n_done, self._n_total, self._run_t0, self._run_n0 = 0, plan.n, time.time(), 0
        self._eta = plan_eta_or_none(plan, self.rig, self.options)
        self.survey_state = "starting"
        self.survey_panel.set_state("starting")
        self.stage_panel.set_controls_enabled(False)
        self.runner = SurveyRunner(engine, writer, self.hub, self.monitor).start()
        self.hub.message("info", f"survey of {plan.n} points to {path}")
        return True

    def _engine_observer(self, ev) -> None:
        """On the engine's dispatcher thread: stash, and queue recorded images for estimation."""
        self.hub.engine_observer(ev)
        if ev.kind == "recorded":
            joints = np.asarray(ev.data.get("joints_deg"), dtype=float)
            truth = None
            world = getattr(self.rig, "world", None)
            if world is not None:
                truth = world.true_sun_vector(joints)
            self.analysis.submit(ev.data["image"], joints, truth, ev.point)

    def pause_survey(self) -> None:
        if self.runner is not None:
            self.runner.engine.pause()
            self.hub.message("info", "pause requested: the survey holds after this point")

    def resume_survey(self) -> None:
        if self.runner is not None:
            self.runner.engine.resume()
            self.hub.message("info", "resume")

    # ================================================================= other
    def _set_method(self, method: str) -> None:
        if method:
            self.estimator.method = method

    def _set_calibration(self, cal) -> None:
        self.estimator.calibration = cal
        self.hub.message("info", "calibration in use for the live estimate and the expected sun vector")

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
            self, "Survey running", "A survey is running. Abort it, stop the stage and close?",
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
            r.engine.abort()
            if not r.join(15.0):
                self.messages.add("fault", "the survey thread did not end in 15 s")
            try:
                r.writer.close()
            except Exception:
                pass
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


def plan_eta_or_none(plan, rig, options=None):
    """The plan's ETA (``sail_rig.session.plan_eta``) for the survey panel, or None if unknown."""
    try:
        from sail_rig.session import plan_eta

        return plan_eta(plan, rig.config, options)
    except Exception:  # the ETA is advice: never stop a survey over it
        return None


def survey_eta_s(eta, n_this_run: int, elapsed_s: float) -> float:
    """Seconds left: the plan's estimate corrected by actual over planned (NaN when unknown)."""
    if eta is None:
        return float("nan")
    return eta.eta_s(n_this_run, elapsed_s)
