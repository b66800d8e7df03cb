"""Results: open a run file (also one still being written), step through its images with every
estimator's peaks, run a calibration and show its parameters, uncertainties and residuals."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from . import analysis as an
from .image_panel import ImagePlot


class ResultsPanel(QtWidgets.QWidget):
    calibration_ready = QtCore.Signal(object)  # a Calibration, for the live panel's expected sun

    def __init__(self, parent=None, message=None):
        super().__init__(parent)
        self.message = message or (lambda level, text: None)
        self.run = None
        self.path: str | None = None
        self.index = 0
        self.outcome: an.CalibrationOutcome | None = None
        self._cal_thread: threading.Thread | None = None
        self._cal_result = None  # (outcome | None, error | None), set by the calibration thread
        self.estimator = an.Estimator()

        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        top = QtWidgets.QHBoxLayout()
        self.open_button = QtWidgets.QPushButton("Open run…")
        self.open_button.clicked.connect(self._browse)
        top.addWidget(self.open_button)
        self.reload_button = QtWidgets.QPushButton("Reload")
        self.reload_button.setToolTip("read the file again (a survey may still be writing it)")
        self.reload_button.clicked.connect(self.reload)
        top.addWidget(self.reload_button)
        self.follow = QtWidgets.QCheckBox("follow (reload every 2 s)")
        top.addWidget(self.follow)
        self.file_label = QtWidgets.QLabel("no run file")
        top.addWidget(self.file_label, 1)
        lay.addLayout(top)

        split = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        left = QtWidgets.QWidget()
        ll = QtWidgets.QVBoxLayout(left)
        ll.setContentsMargins(0, 0, 0, 0)
        self.plot = ImagePlot(title="Run image")
        ll.addWidget(self.plot, 1)
        step = QtWidgets.QHBoxLayout()
        self.prev_button = QtWidgets.QPushButton("◀ Prev")
        self.prev_button.clicked.connect(lambda: self.show_sample(self.index - 1))
        self.next_button = QtWidgets.QPushButton("Next ▶")
        self.next_button.clicked.connect(lambda: self.show_sample(self.index + 1))
        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.valueChanged.connect(self.show_sample)
        self.spin = QtWidgets.QSpinBox()
        self.spin.valueChanged.connect(self.show_sample)
        for w in (self.prev_button, self.slider, self.spin, self.next_button):
            step.addWidget(w, 1 if w is self.slider else 0)
        ll.addLayout(step)
        self.sample_label = QtWidgets.QLabel("")
        self.sample_label.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored,
                                        QtWidgets.QSizePolicy.Policy.Preferred)
        self.sample_label.setStyleSheet("font-family: monospace")
        ll.addWidget(self.sample_label)
        split.addWidget(left)

        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(0, 0, 0, 0)
        cal_row = QtWidgets.QHBoxLayout()
        self.calibrate_button = QtWidgets.QPushButton("Calibrate")
        self.calibrate_button.clicked.connect(self.start_calibration)
        self.load_cal_button = QtWidgets.QPushButton("Load calibration…")
        self.load_cal_button.clicked.connect(self._load_cal)
        self.save_cal_button = QtWidgets.QPushButton("Save…")
        self.save_cal_button.clicked.connect(self._save_cal)
        for w in (self.calibrate_button, self.load_cal_button, self.save_cal_button):
            cal_row.addWidget(w)
        rl.addLayout(cal_row)
        self.cal_label = QtWidgets.QLabel(an.CALIBRATION_MISSING or "no calibration")
        self.cal_label.setWordWrap(True)
        self.cal_label.setMinimumHeight(2 * self.cal_label.fontMetrics().lineSpacing() + 4)
        rl.addWidget(self.cal_label)
        self.table = QtWidgets.QTableWidget(0, 4)
        self.table.setHorizontalHeaderLabels(["parameter", "value", "std err", "unit"])
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        rl.addWidget(self.table, 1)
        self.residual_plot = pg.PlotWidget(background="w")
        rp = self.residual_plot.getPlotItem()
        rp.setTitle("Calibration residuals")
        rp.setLabel("bottom", "boresight angle zeta (deg)")
        rp.setLabel("left", "residual (deg)")
        rp.showGrid(x=True, y=True, alpha=0.25)
        self.residual_scatter = pg.ScatterPlotItem(size=6, pen=pg.mkPen(None), brush=pg.mkBrush("#1f77b4"))
        rp.addItem(self.residual_scatter)
        self.residual_plot.setMinimumHeight(160)
        rl.addWidget(self.residual_plot, 1)
        split.addWidget(right)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)
        lay.addWidget(split, 1)

        if not an.calibration_available():
            for w in (self.calibrate_button, self.load_cal_button, self.save_cal_button):
                w.setEnabled(False)
                w.setToolTip(an.CALIBRATION_MISSING)
        self._set_stepping_enabled(False)
        self._timer = QtCore.QTimer(self)
        self._timer.setInterval(200)
        self._timer.timeout.connect(self._poll)
        self._timer.start()
        self._last_follow = 0.0

    # ------------------------------------------------------------- run file
    def _browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open run file", self.path or "",
                                                        "HDF5 run files (*.h5 *.hdf5);;All files (*)")
        if path:
            self.open_run(path)

    def open_run(self, path) -> bool:
        from sail_rig.runfile import RunFileError, read_run

        try:
            run = read_run(path)
        except (RunFileError, OSError) as exc:
            self.message("fault", f"cannot open run file: {exc}")
            self.file_label.setText(f"cannot open {path}")
            return False
        self.run, self.path = run, str(path)
        n_plan = int(np.sum(run.count))
        growing = " (growing)" if run.n < n_plan else ""
        self.file_label.setText(f"{Path(path).name}: {run.n} of {n_plan} samples{growing}")
        self._set_stepping_enabled(run.n > 0)
        for w in (self.slider, self.spin):
            w.blockSignals(True)
            w.setRange(0, max(run.n - 1, 0))
            w.blockSignals(False)
        self.show_sample(min(self.index, max(run.n - 1, 0)), force=True)
        return True

    def reload(self) -> None:
        if self.path:
            self.open_run(self.path)

    def _set_stepping_enabled(self, on: bool) -> None:
        for w in (self.prev_button, self.next_button, self.slider, self.spin):
            w.setEnabled(on)
        self.calibrate_button.setEnabled(on and an.calibration_available() and self._cal_thread is None)

    def show_sample(self, i: int, force: bool = False) -> None:
        run = self.run
        if run is None or run.n == 0:
            return
        i = int(min(max(i, 0), run.n - 1))
        if i == self.index and not force and self.slider.value() == i:
            return
        self.index = i
        for w in (self.slider, self.spin):
            w.blockSignals(True)
            w.setValue(i)
            w.blockSignals(False)
        image = run.image[i]
        prepared = an.prepare(image)
        by_method, lines = {}, []
        truth = run.truth.sun_vector[i] if run.truth is not None else None
        nlsq_peaks = None
        for method in an.methods():
            try:
                r = self.estimator.estimate(image, method)
            except Exception as exc:
                by_method[method] = None
                lines.append(f"{method:12s} failed: {exc}")
                continue
            by_method[method] = r.peaks
            if method == "nlsq":
                nlsq_peaks = r.peaks
            txt = " ".join(f"{v:7.2f}" for v in r.peaks)
            if r.valid:
                z, a = an.angles_deg(r.sun_vector)
                txt += f"  {z:6.2f} {a:8.2f}"
                if truth is not None and np.all(np.isfinite(truth)):
                    err = float(np.degrees(an.angle_between(r.sun_vector, truth)))
                    txt += f"  {err:8.4f}"
            else:
                txt += f"  invalid ({r.reason})"
            lines.append(f"{method:12s} {txt}")
        model = an.gaussian_model(prepared, nlsq_peaks, self.estimator.params) if nlsq_peaks is not None else None
        self.plot.set_image(prepared, model)
        self.plot.set_peaks(nlsq_peaks)
        self.plot.set_method_peaks(by_method, prepared)
        point = run.extra.get("point")
        retries = run.extra.get("retries")
        head = (f"sample {i} of {run.n}: point {int(point[i]) if point is not None else '-'}, ring {run.ring[i]}, "
                f"joints {' '.join(f'{v:.3f}' for v in run.joints_deg[i])} deg, "
                f"retries {int(retries[i]) if retries is not None else 0}, "
                f"time {time.strftime('%H:%M:%S', time.localtime(run.time[i]))}")
        if truth is not None and np.all(np.isfinite(truth)):
            z, a = an.angles_deg(truth)
            head += f"\nsim truth: zeta {z:.3f} az {a:.3f} deg"
        if not an.ppe_available():
            lines.append(an.PPE_MISSING)
        else:
            lines.insert(0, f"{'estimator':12s} {'x1':>7s} {'x2':>7s} {'y1':>7s} {'y2':>7s}  {'zeta':>6s} "
                            f"{'az':>8s}  {'error':>8s}   (px, deg; error vs sim truth)")
        self.sample_label.setText(head + "\n" + "\n".join(lines))

    # ------------------------------------------------------------- calibration
    def start_calibration(self) -> bool:
        if self.run is None or self._cal_thread is not None or not an.calibration_available():
            return False
        run = self.run
        self.cal_label.setText(f"calibrating {run.n} samples…")
        self.calibrate_button.setEnabled(False)

        def work():
            try:
                self._cal_result = (an.run_calibration(run), None)
            except Exception as exc:
                self._cal_result = (None, exc)

        self._cal_thread = threading.Thread(target=work, name="gui-calibrate", daemon=True)
        self._cal_thread.start()
        return True

    @property
    def calibrating(self) -> bool:
        return self._cal_thread is not None

    def _poll(self) -> None:
        if self._cal_thread is not None and self._cal_result is not None:
            outcome, err = self._cal_result
            self._cal_thread, self._cal_result = None, None
            self.calibrate_button.setEnabled(self.run is not None)
            if err is not None:
                self.cal_label.setText(f"calibration failed: {err}")
                self.message("fault", f"calibration failed: {type(err).__name__}: {err}")
            else:
                self.show_outcome(outcome)
                self.calibration_ready.emit(outcome.calibration)
        if self.follow.isChecked() and self.path and time.monotonic() - self._last_follow > 2.0:
            self._last_follow = time.monotonic()
            self.reload()

    def show_calibration(self, cal) -> None:
        rows = an.param_rows(cal)
        self.table.setRowCount(len(rows))
        for r, (name, value, se, unit) in enumerate(rows):
            for c, text in enumerate([name, f"{value:.6g}", f"± {se:.3g}" if se > 0 else "fixed", unit]):
                item = QtWidgets.QTableWidgetItem(text)
                if c in (1, 2):
                    item.setTextAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
                self.table.setItem(r, c, item)
        self.table.resizeColumnsToContents()
        self.cal_label.setText(f"rms error {cal.rms_error_deg:.4f} deg, {cal.n_used} used, "
                               f"{cal.n_rejected} rejected" + ("" if cal.converged else "; not converged (hover)"))
        self.cal_label.setToolTip(cal.message or "")
        self.estimator.calibration = cal

    def show_outcome(self, outcome: an.CalibrationOutcome) -> None:
        self.outcome = outcome
        self.show_calibration(outcome.calibration)
        ok = np.isfinite(outcome.residual_deg)
        self.residual_scatter.setData(outcome.zeta_deg[ok], outcome.residual_deg[ok])
        self.residual_plot.getPlotItem().enableAutoRange()
        if self.run is not None:
            self.show_sample(self.index, force=True)

    def _load_cal(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Load calibration", "", "JSON (*.json);;All files (*)")
        if path:
            self.load_calibration(path)

    def load_calibration(self, path) -> bool:
        try:
            cal = an.load_calibration(path)
        except Exception as exc:
            self.message("fault", f"cannot load calibration {path}: {exc}")
            return False
        self.show_calibration(cal)
        if self.run is not None:
            try:
                self.show_outcome(an.residuals(cal, self.run.joints_deg, self.run.image))
            except Exception as exc:
                self.message("warning", f"residuals: {exc}")
        self.calibration_ready.emit(cal)
        return True

    def _save_cal(self) -> None:
        cal = self.estimator.calibration
        if cal is None:
            self.message("warning", "no calibration to save")
            return
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save calibration", "calibration.json", "JSON (*.json)")
        if path:
            try:
                an.save_calibration(cal, path)
                self.message("info", f"calibration saved to {path}")
            except Exception as exc:
                self.message("fault", f"cannot save calibration: {exc}")
