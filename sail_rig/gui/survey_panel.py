"""Survey controls: plan settings, where the run file goes and what it is called, the note,
start / pause / resume / abort, progress, elapsed time and ETA.

Each Start writes a new run file named from the pattern (``{unit}_{date}_{time}.h5``
by default), so a survey after a survey never collides with the first.  Resume
continues a paused survey, or the interrupted run chosen last (an aborted,
stopped, closed or crashed one), from its file.
"""

from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore, QtWidgets

from .fields import NumberField
from .runs import DEFAULT_PATTERN, PLACEHOLDERS, RunNamer, pattern_problem

RUNNING_STATES = ("checking", "starting", "running", "paused", "suspended")
ORDERS = (("tour", "tour: shortest in move time from where the table stands"),
          ("serpentine", "serpentine: Z sweeps each ring"),
          ("grid", "grid: as the rings are generated"))
PHASES = {"checking": "checking the rig (the pre-flight of sail-rig check)…", "homing": "homing every axis…",
          "planning": "planning the visiting order…", "ready": "starting…"}


def fmt_duration(s: float) -> str:
    if s != s or s < 0:  # NaN
        return "-"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


class SurveyPanel(QtWidgets.QGroupBox):
    start_requested = QtCore.Signal()
    pause_requested = QtCore.Signal()
    resume_requested = QtCore.Signal()
    abort_requested = QtCore.Signal()
    directory_changed = QtCore.Signal(str)

    def __init__(self, parent=None, default_dir: str | Path = "."):
        super().__init__("Survey", parent)
        outer = QtWidgets.QVBoxLayout(self)
        grid = QtWidgets.QGridLayout()
        outer.addLayout(grid)
        self._grid_n = 0

        def cell(label, w):
            r, c = divmod(self._grid_n, 2)
            grid.addWidget(QtWidgets.QLabel(label), r, 2 * c)
            grid.addWidget(w, r, 2 * c + 1)
            self._grid_n += 1
        self.n_points = NumberField(1, 100000, 400, integer=True, name="points N")
        self.n_points.setToolTip("number of sun directions (default 400, the paper's survey)")
        cell("points N:", self.n_points)
        self.n_rings = NumberField(1, 200, 13, integer=True, name="rings K")
        cell("rings K:", self.n_rings)
        self.zeta_max = NumberField(1.0, 89.0, 70.0, decimals=1, unit="deg", name="zeta max")
        cell("zeta max (deg):", self.zeta_max)
        self.settle = NumberField(0.0, 60.0, 0.05, decimals=2, unit="s", name="settle")  # as the survey command
        self.settle.setToolTip("extra settle time after each move is reported done, [0, 60] s")
        cell("settle (s):", self.settle)
        self.plan_fields = (self.n_points, self.n_rings, self.zeta_max, self.settle)
        self.order = QtWidgets.QComboBox()
        for key, text in ORDERS:
            self.order.addItem(key, key)
            self.order.setItemData(self.order.count() - 1, text, QtCore.Qt.ItemDataRole.ToolTipRole)
        self.order.setToolTip("visiting order (as sail-rig survey --order): " + "; ".join(t for _, t in ORDERS))
        cell("order:", self.order)
        self.home_first = QtWidgets.QCheckBox("home first")
        self.home_first.setToolTip("home every axis before the first point: the run's positions then count from "
                                   "the home, and the run can be resumed after a power cycle (as --home)")
        r, c = divmod(self._grid_n, 2)
        grid.addWidget(self.home_first, r, 2 * c, 1, 2)
        self._grid_n += 1

        form = QtWidgets.QFormLayout()
        outer.addLayout(form)
        row = QtWidgets.QHBoxLayout()
        self.directory = QtWidgets.QLineEdit(str(Path(default_dir)))
        self.directory.setToolTip("the folder new run files are written to")
        self.directory.editingFinished.connect(lambda: self.directory_changed.emit(self.directory.text()))
        row.addWidget(self.directory, 1)
        browse = QtWidgets.QToolButton()
        browse.setText("…")
        browse.setToolTip("choose the folder")
        browse.clicked.connect(self._browse)
        row.addWidget(browse)
        form.addRow("folder:", row)
        self.pattern = QtWidgets.QLineEdit(DEFAULT_PATTERN)
        self.pattern.setToolTip("name of each new run file; " + ", ".join(
            f"{{{k}}}: {v}" for k, v in PLACEHOLDERS.items()) + ".  A name in use gets -2, -3, ...")
        self.unit = QtWidgets.QLineEdit("unit")
        self.unit.setToolTip("the unit under test, for {unit} in the file name (from the sensor's identity; "
                             "type its serial number)")
        prow = QtWidgets.QHBoxLayout()
        prow.addWidget(self.pattern, 2)
        prow.addWidget(QtWidgets.QLabel("unit:"))
        prow.addWidget(self.unit, 1)
        form.addRow("file name:", prow)
        self.next_label = QtWidgets.QLabel("")
        self.next_label.setStyleSheet("color: #555555")
        self.next_label.setWordWrap(True)
        form.addRow("next file:", self.next_label)
        self.note = QtWidgets.QLineEdit()
        self.note.setPlaceholderText("operator's note, stored in the run file")
        self.note.setMaxLength(2000)
        form.addRow("note:", self.note)
        for w in (self.pattern, self.unit, self.directory):
            w.textChanged.connect(self.update_preview)
        self.n_points.textChanged.connect(self.update_preview)

        buttons = QtWidgets.QHBoxLayout()
        self.start_button = QtWidgets.QPushButton("Start")
        self.pause_button = QtWidgets.QPushButton("Pause")
        self.resume_button = QtWidgets.QPushButton("Resume")
        self.abort_button = QtWidgets.QPushButton("Abort survey")
        self.start_button.setToolTip("a new survey into a new run file (see 'next file')")
        self.pause_button.setToolTip("finish the current point, then hold with the stage stopped")
        self.abort_button.setToolTip("end the survey: stop the stage now; the run file stays consistent and "
                                     "can be resumed (F12 / Ctrl+Shift+A abort everything)")
        for b, sig in ((self.start_button, self.start_requested), (self.pause_button, self.pause_requested),
                       (self.resume_button, self.resume_requested), (self.abort_button, self.abort_requested)):
            b.clicked.connect(sig)
            buttons.addWidget(b)
        outer.addLayout(buttons)
        self.plan_label = QtWidgets.QLabel("")
        self.plan_label.setWordWrap(True)
        self.plan_label.setToolTip("the plan's estimate (as sail-rig plan): moves at the table's speeds, settles, "
                                   "measurements and transfers, from where the table stands")
        outer.addWidget(self.plan_label)
        self.checks_label = QtWidgets.QLabel("")
        self.checks_label.setWordWrap(True)
        self.checks_label.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.checks_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        self.checks_label.setVisible(False)
        outer.addWidget(self.checks_label)
        self.progress = QtWidgets.QProgressBar()
        self.progress.setRange(0, int(self.n_points.value()))
        self.progress.setValue(0)
        self.progress.setFormat("%v / %m points")
        self.n_points.textChanged.connect(self._planned_points_changed)  # typed, restored or set
        outer.addWidget(self.progress)
        self.eta_label = QtWidgets.QLabel("idle")
        self.eta_label.setWordWrap(True)
        erow = QtWidgets.QHBoxLayout()
        erow.addWidget(self.eta_label, 1)
        outer.addLayout(erow)
        self.counts_label = QtWidgets.QLabel("")
        self.counts_label.setToolTip("retries (a re-sent request or capture) and suspensions (the survey held "
                                     "for a condition such as a dark image) since this survey or resume started: "
                                     "the figures its summary gives")
        erow.addWidget(self.counts_label, 0, QtCore.Qt.AlignmentFlag.AlignTop)
        self.run_label = QtWidgets.QLabel("")
        self.run_label.setWordWrap(True)
        self.run_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
        outer.addWidget(self.run_label)
        self.state = "idle"
        self.resumable: str | None = None  # the interrupted run Resume continues when no survey runs
        self.set_state("idle")
        self._preview_timer = QtCore.QTimer(self)
        self._preview_timer.setInterval(1000)
        self._preview_timer.timeout.connect(self.update_preview)
        self._preview_timer.start()
        self.update_preview()

    # ------------------------------------------------------------------ values
    def namer(self) -> RunNamer:
        return RunNamer(Path(self.directory.text().strip() or "."), self.pattern.text().strip(),
                        self.unit.text().strip() or "unit")

    def plan_values(self) -> tuple[dict | None, str]:
        """({n, n_rings, zeta_max_deg, settle_s, order}, "") or (None, what is wrong)."""
        out, problems = {"order": self.order.currentData() or "tour"}, []
        for key, f in zip(("n", "n_rings", "zeta_max_deg", "settle_s"), self.plan_fields):
            v, msg = f.check()
            out[key] = v
            if msg:
                problems.append(msg)
        problem = pattern_problem(self.pattern.text())
        if problem:
            problems.append(problem)
        if out.get("n") is not None and out.get("n_rings") is not None and out["n_rings"] > out["n"]:
            problems.append(f"rings K ({out['n_rings']}) cannot exceed points N ({out['n']})")
        return (None, "; ".join(problems)) if problems else (out, "")

    def update_preview(self) -> None:
        problem = pattern_problem(self.pattern.text())
        if problem:
            self.next_label.setText(problem)
            self.next_label.setStyleSheet("color: #c00000")
            return
        n, _ = self.n_points.check()
        try:
            name = self.namer().next_path(n=n or 0).name
        except (OSError, ValueError) as exc:
            name = str(exc)
        self.next_label.setText(name)
        self.next_label.setStyleSheet("color: #555555")

    def _planned_points_changed(self, *_) -> None:
        """Before a survey starts, the bar shows the number of points in the N field (when valid)."""
        n, _problem = self.n_points.check()
        if n is not None and self.state not in RUNNING_STATES and self.progress.value() == 0:
            self.progress.setRange(0, int(n))

    def _browse(self) -> None:
        d = QtWidgets.QFileDialog.getExistingDirectory(self, "Folder of new run files", self.directory.text())
        if d:
            self.directory.setText(d)
            self.directory_changed.emit(d)

    # ------------------------------------------------------------------ state
    def set_run_file(self, path: str | None, state: str = "") -> None:
        """The run file of the survey in progress or the last one (the name; the full path on hover)."""
        if not path:
            self.run_label.setText("")
            return
        self.run_label.setText(f"run file: {Path(path).name}" + (f" ({state})" if state else ""))
        self.run_label.setToolTip(str(Path(path).resolve()))

    def set_resumable(self, path: str | None, text: str = "") -> None:
        self.resumable = path
        self.set_state(self.state)
        if path and self.state not in RUNNING_STATES:
            self.resume_button.setToolTip(f"continue {Path(path).name} {text}".strip())

    def set_state(self, state: str) -> None:
        self.state = state
        running = state in RUNNING_STATES
        for w in (*self.plan_fields, self.order, self.home_first, self.directory, self.pattern, self.unit, self.note):
            w.setEnabled(not running)
        self.start_button.setEnabled(not running)
        self.pause_button.setEnabled(state in ("running", "suspended"))
        self.resume_button.setEnabled(state == "paused" or (not running and bool(self.resumable)))
        if state == "paused":
            self.resume_button.setToolTip("continue the survey from where it holds")
        self.abort_button.setEnabled(running)

    def set_progress(self, done: int, total: int, state: str, eta_s: float, elapsed_s: float,
                     paused_s: float = 0.0) -> None:
        self.progress.setRange(0, max(total, 1))
        self.progress.setValue(min(done, max(total, 1)))
        held = f" (held {fmt_duration(paused_s)})" if paused_s >= 1.0 else ""
        eta = f", ETA {fmt_duration(eta_s)}" if state in RUNNING_STATES else ""
        self.eta_label.setText(f"{state}: {done} / {total} points, elapsed {fmt_duration(elapsed_s)}{held}{eta}")

    def set_phase(self, phase: str) -> None:
        """Before the first move: what Start (or Resume) is doing now."""
        self.eta_label.setText(PHASES.get(phase, phase))

    def set_counts(self, retries: int, suspensions: int) -> None:
        """The running totals of this survey (the engine's events carry them)."""
        self.counts_label.setText(f"retries {retries}, suspensions {suspensions}")
        bad = retries or suspensions
        self.counts_label.setStyleSheet("color: #b06000; font-weight: bold" if bad else "color: #555555")

    def set_plan_text(self, text: str, stale: bool = False, tip: str = "") -> None:
        self.plan_label.setText(text)
        self.plan_label.setStyleSheet("color: #777777" if stale else "")
        self.plan_label.setToolTip(tip or "the plan's estimate (as sail-rig plan): moves at the table's speeds, "
                                          "settles, measurements and transfers, from where the table stands")

    def show_checks(self, headline: str, lines_failed=(), lines_warned=()) -> None:
        """What a pre-flight found: the failed checks (red) with what to click or fix, the warnings
        (orange); hidden when there is nothing to say."""
        import html

        if not headline and not lines_failed and not lines_warned:
            self.checks_label.clear()
            self.checks_label.setVisible(False)
            return
        parts = []
        if headline:
            colour = "#c00000" if lines_failed else "#333333"
            parts.append(f"<span style='color:{colour}; font-weight:bold'>{html.escape(headline)}</span>")
        parts += [f"<span style='color:#c00000'>✗ {html.escape(t)}</span>" for t in lines_failed]
        parts += [f"<span style='color:#b06000'>! {html.escape(t)}</span>" for t in lines_warned]
        self.checks_label.setText("<br>".join(parts))
        self.checks_label.setVisible(True)
