"""Survey controls: plan settings, output file, start / pause / resume / abort, progress and ETA."""

from __future__ import annotations

import time
from pathlib import Path

from PySide6 import QtCore, QtWidgets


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

    def __init__(self, parent=None, default_dir: str | Path = "."):
        super().__init__("Survey", parent)
        outer = QtWidgets.QVBoxLayout(self)
        grid = QtWidgets.QGridLayout()
        outer.addLayout(grid)
        lay = QtWidgets.QFormLayout()
        outer.addLayout(lay)
        self._grid_n = 0

        def cell(label, w):
            r, c = divmod(self._grid_n, 2)
            grid.addWidget(QtWidgets.QLabel(label), r, 2 * c)
            grid.addWidget(w, r, 2 * c + 1)
            self._grid_n += 1
        self.n_points = QtWidgets.QSpinBox()
        self.n_points.setRange(1, 100000)
        self.n_points.setValue(400)
        self.n_points.setToolTip("number of sun directions (default 400, the paper's survey)")
        cell("points N:", self.n_points)
        self.n_rings = QtWidgets.QSpinBox()
        self.n_rings.setRange(1, 200)
        self.n_rings.setValue(13)
        cell("rings K:", self.n_rings)
        self.zeta_max = QtWidgets.QDoubleSpinBox()
        self.zeta_max.setRange(1.0, 89.0)
        self.zeta_max.setValue(70.0)
        self.zeta_max.setSuffix(" deg")
        cell("zeta max:", self.zeta_max)
        self.settle = QtWidgets.QDoubleSpinBox()
        self.settle.setRange(0.0, 60.0)
        self.settle.setValue(0.05)  # as the survey command: extra settle after "done"
        self.settle.setDecimals(2)
        self.settle.setSuffix(" s")
        cell("settle:", self.settle)
        row = QtWidgets.QHBoxLayout()
        self.out_path = QtWidgets.QLineEdit(str(Path(default_dir) / time.strftime("run-%Y%m%d-%H%M%S.h5")))
        self.out_path.setToolTip("the run file to write (HDF5); it must not exist yet")
        row.addWidget(self.out_path, 1)
        browse = QtWidgets.QToolButton()
        browse.setText("…")
        browse.clicked.connect(self._browse)
        row.addWidget(browse)
        lay.addRow("run file:", row)
        buttons = QtWidgets.QHBoxLayout()
        self.start_button = QtWidgets.QPushButton("Start")
        self.pause_button = QtWidgets.QPushButton("Pause")
        self.resume_button = QtWidgets.QPushButton("Resume")
        self.abort_button = QtWidgets.QPushButton("Abort survey")
        self.pause_button.setToolTip("finish the current point, then hold with the stage stopped")
        self.abort_button.setToolTip("stop the stage now; the run file stays consistent (F12 / Ctrl+Shift+A)")
        for b, sig in ((self.start_button, self.start_requested), (self.pause_button, self.pause_requested),
                       (self.resume_button, self.resume_requested), (self.abort_button, self.abort_requested)):
            b.clicked.connect(sig)
            buttons.addWidget(b)
        lay.addRow(buttons)
        self.progress = QtWidgets.QProgressBar()
        self.progress.setRange(0, self.n_points.value())
        self.progress.setValue(0)
        self.progress.setFormat("%v / %m points")
        self.n_points.valueChanged.connect(self._planned_points_changed)
        lay.addRow(self.progress)
        self.eta_label = QtWidgets.QLabel("idle")
        lay.addRow(self.eta_label)
        self.set_state("idle")

    def _planned_points_changed(self, n: int) -> None:
        """Before a survey starts, the bar shows the planned number of points."""
        if self.progress.value() == 0:
            self.progress.setRange(0, n)

    def _browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Run file", self.out_path.text(), "HDF5 (*.h5 *.hdf5)")
        if path:
            self.out_path.setText(path)

    def set_state(self, state: str) -> None:
        running = state in ("starting", "running", "paused", "suspended")
        for w in (self.n_points, self.n_rings, self.zeta_max, self.settle, self.out_path):
            w.setEnabled(not running)
        self.start_button.setEnabled(not running)
        self.pause_button.setEnabled(state in ("running", "suspended"))
        self.resume_button.setEnabled(state == "paused")
        self.abort_button.setEnabled(running)

    def set_progress(self, done: int, total: int, state: str, eta_s: float, elapsed_s: float) -> None:
        self.progress.setRange(0, max(total, 1))
        self.progress.setValue(min(done, max(total, 1)))
        self.eta_label.setText(f"{state}: {done} / {total} points, elapsed {fmt_duration(elapsed_s)}, "
                               f"ETA {fmt_duration(eta_s)}")
