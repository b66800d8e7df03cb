"""Results: open a run file (also one still being written), step through its images with every
estimator's peaks, see its points on a sky map coloured by error, run a calibration and show its
parameters, uncertainties and residuals.

Everything shown belongs to the file shown: opening another file clears the previous one's
residuals and sky map; the calibration in use (made here, loaded, or given to the window) is
named with where it came from, and its residuals are those on the file shown.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from . import analysis as an
from .image_panel import MODES, ImagePlot
from .plots import EXPORT_FILTER, export_plot, plain_axes
from .skymap import SkyMap
from .wording import describe_error

SAMPLE_COLUMNS = ("estimator", "x1 (px)", "x2 (px)", "y1 (px)", "y2 (px)", "zeta (deg)", "az (deg)", "error (deg)",
                  "result")


def _text_label(text: str = "", colour: str | None = None, selectable: bool = True) -> QtWidgets.QLabel:
    """A wrapped label of the panel (selectable text, so a value can be copied; ``colour`` for notes)."""
    label = QtWidgets.QLabel(text)
    label.setWordWrap(True)
    if colour:
        label.setStyleSheet(f"color: {colour}")
    if selectable:
        label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
    return label


class Job:
    """A computation on a thread of its own; the GUI polls ``done`` and reads ``result``/``error``."""

    def __init__(self, fn, name: str):
        self.result = None
        self.error: BaseException | None = None
        self._done = threading.Event()

        def work():
            try:
                self.result = fn()
            except Exception as exc:
                self.error = exc
            finally:
                self._done.set()
        self.thread = threading.Thread(target=work, name=name, daemon=True)
        self.thread.start()

    @property
    def done(self) -> bool:
        return self._done.is_set()


class ResultsPanel(QtWidgets.QWidget):
    calibration_ready = QtCore.Signal(object)  # a Calibration, for the live panel's expected sun
    note_requested = QtCore.Signal(str)  # edit the note of the run file shown

    def __init__(self, parent=None, message=None):
        super().__init__(parent)
        self.message = message or (lambda level, text: None)
        self.run = None
        self.path: str | None = None
        self.index = 0
        self.outcome: an.CalibrationOutcome | None = None  # calibration made on the file shown
        self.calibration = None  # the calibration in use (any source)
        self.cal_source = ""  # where it came from
        self.errors: an.RunErrors | None = None  # per-sample errors of the file shown
        self._errors_key = None
        self._cal_job: Job | None = None
        self._err_job: Job | None = None
        self._err_pending = False
        self._cal_path: str | None = None
        self.estimator = an.Estimator()
        self._build()
        self._set_stepping_enabled(False)
        self._timer = QtCore.QTimer(self)
        self._timer.setInterval(200)
        self._timer.timeout.connect(self._poll)
        self._timer.start()
        self._last_follow = 0.0

    # ================================================================= layout
    def _build(self) -> None:
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        top = QtWidgets.QHBoxLayout()
        self.open_button = QtWidgets.QPushButton("Open run…")
        self.open_button.setToolTip("open a run file (Ctrl+O)")
        self.open_button.clicked.connect(self._browse)
        top.addWidget(self.open_button)
        self.recent = QtWidgets.QComboBox()
        self.recent.setToolTip("runs made or opened in this window")
        self.recent.setMinimumContentsLength(24)
        self.recent.setSizeAdjustPolicy(QtWidgets.QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.recent.addItem("recent runs…")
        self.recent.activated.connect(self._recent_chosen)
        top.addWidget(self.recent)
        self.reload_button = QtWidgets.QPushButton("Reload")
        self.reload_button.setToolTip("read the file again (a survey may still be writing it)")
        self.reload_button.clicked.connect(self.reload)
        top.addWidget(self.reload_button)
        self.follow = QtWidgets.QCheckBox("follow")
        self.follow.setToolTip("reload every 2 s and show the newest sample")
        top.addWidget(self.follow)
        top.addWidget(QtWidgets.QLabel("  View:"))
        self.mode = QtWidgets.QComboBox()
        self.mode.addItems(list(MODES))
        self.mode.currentTextChanged.connect(self._mode)
        top.addWidget(self.mode)
        self.export_button = QtWidgets.QToolButton()
        self.export_button.setText("Export…")
        self.export_button.setPopupMode(QtWidgets.QToolButton.ToolButtonPopupMode.InstantPopup)
        menu = QtWidgets.QMenu(self.export_button)
        self.export_actions = {}
        for key, text in (("image", "run image plot…"), ("residuals", "residuals plot…"), ("skymap", "sky map…")):
            act = menu.addAction(text)
            act.triggered.connect(lambda _=False, k=key: self._export_dialog(k))
            self.export_actions[key] = act
        self.export_button.setMenu(menu)
        top.addWidget(self.export_button)
        self.note_button = QtWidgets.QPushButton("Edit note…")
        self.note_button.setToolTip("change the operator's note stored in this run file")
        self.note_button.setEnabled(False)
        self.note_button.clicked.connect(lambda: self.path and self.note_requested.emit(self.path))
        top.addWidget(self.note_button)
        top.addStretch(1)
        lay.addLayout(top)
        self.file_label = _text_label("no run file")
        lay.addWidget(self.file_label)

        vsplit = QtWidgets.QSplitter(QtCore.Qt.Orientation.Vertical)
        upper = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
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
        self.spin.setToolTip("sample number (0 = the first recorded)")
        self.spin.valueChanged.connect(self.show_sample)
        for w in (self.prev_button, self.slider, self.spin, self.next_button):
            step.addWidget(w, 1 if w is self.slider else 0)
        ll.addLayout(step)
        upper.addWidget(left)

        right = QtWidgets.QWidget()
        rl = QtWidgets.QVBoxLayout(right)
        rl.setContentsMargins(0, 0, 0, 0)
        cal_row = QtWidgets.QHBoxLayout()
        self.calibrate_button = QtWidgets.QPushButton("Calibrate")
        self.calibrate_button.setToolTip("fit the 12 parameters of Eq. 51 to this run")
        self.calibrate_button.clicked.connect(self.start_calibration)
        self.load_cal_button = QtWidgets.QPushButton("Load calibration…")
        self.load_cal_button.clicked.connect(self._load_cal)
        self.save_cal_button = QtWidgets.QPushButton("Save…")
        self.save_cal_button.setToolTip("save the calibration in use")
        self.save_cal_button.clicked.connect(self._save_cal)
        for w in (self.calibrate_button, self.load_cal_button, self.save_cal_button):
            cal_row.addWidget(w)
        rl.addLayout(cal_row)
        self.cal_label = QtWidgets.QLabel(an.CALIBRATION_MISSING or "no calibration: nominal parameters")
        self.cal_label.setWordWrap(True)
        rl.addWidget(self.cal_label)
        self.table = QtWidgets.QTableWidget(0, 4)
        self.table.setHorizontalHeaderLabels(["parameter", "value", "std err", "unit"])
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        self.table.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        rl.addWidget(self.table, 1)
        upper.addWidget(right)
        upper.setStretchFactor(0, 3)
        upper.setStretchFactor(1, 2)
        vsplit.addWidget(upper)

        lower = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        sample = QtWidgets.QWidget()
        sl = QtWidgets.QVBoxLayout(sample)
        sl.setContentsMargins(0, 0, 0, 0)
        self.sample_label = _text_label()
        sl.addWidget(self.sample_label)
        self.table_caption = _text_label(colour="#555555", selectable=False)
        sl.addWidget(self.table_caption)
        self.sample_table = QtWidgets.QTableWidget(0, len(SAMPLE_COLUMNS))
        self.sample_table.setHorizontalHeaderLabels(list(SAMPLE_COLUMNS))
        self.sample_table.verticalHeader().setVisible(False)
        self.sample_table.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.sample_table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.ExtendedSelection)
        self.sample_table.horizontalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        self.sample_table.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
        sl.addWidget(self.sample_table, 1)
        self.invalid_label = _text_label(colour="#c00000", selectable=False)
        sl.addWidget(self.invalid_label)
        crow = QtWidgets.QHBoxLayout()
        self.copy_button = QtWidgets.QPushButton("Copy table")
        self.copy_button.setToolTip("copy this sample's table (tab-separated, with its header) to the clipboard; "
                                    "Ctrl+C copies the selected cells")
        self.copy_button.clicked.connect(self.copy_sample_table)
        crow.addWidget(self.copy_button)
        crow.addStretch(1)
        sl.addLayout(crow)
        copy_sc = QtGui.QShortcut(QtGui.QKeySequence.StandardKey.Copy, self.sample_table)
        copy_sc.setContext(QtCore.Qt.ShortcutContext.WidgetShortcut)
        copy_sc.activated.connect(lambda: self.copy_sample_table(selected_only=True))
        lower.addWidget(sample)

        self.residual_plot = pg.PlotWidget(background="w")
        rp = self.residual_plot.getPlotItem()
        rp.setTitle("Residuals")
        rp.setLabel("bottom", "boresight angle zeta (deg)")
        rp.setLabel("left", "residual (deg)")
        plain_axes(rp)
        rp.showGrid(x=True, y=True, alpha=0.25)
        self.residual_scatter = pg.ScatterPlotItem(size=6, pen=pg.mkPen(None), brush=pg.mkBrush("#1f77b4"))
        rp.addItem(self.residual_scatter)
        self.residual_plot.setMinimumHeight(160)
        lower.addWidget(self.residual_plot)
        lower.setStretchFactor(0, 3)
        lower.setStretchFactor(1, 2)
        vsplit.addWidget(lower)
        vsplit.setStretchFactor(0, 1)
        vsplit.setStretchFactor(1, 1)

        # The sky map of the run has a tab of its own, the whole height of the Results tab: its points
        # are told apart at 400 and more (it was a quarter of the lower row); a point clicked there shows
        # that sample.
        sky = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        self.skymap = SkyMap(title="Run", bar="vertical")
        self.skymap.setMinimumSize(360, 360)
        self.skymap.point_clicked.connect(self._sky_point_clicked)
        sky.addWidget(self.skymap)
        side = QtWidgets.QWidget()
        sd = QtWidgets.QVBoxLayout(side)
        sd.setContentsMargins(6, 0, 0, 0)
        self.sky_summary = _text_label("no run file")
        sd.addWidget(self.sky_summary)
        self.sky_point = _text_label("click a point on the map to see its sample", colour="#555555")
        sd.addWidget(self.sky_point)
        self.sky_show = QtWidgets.QPushButton("Show this sample")
        self.sky_show.setToolTip("the sample clicked on the map, in the Sample and calibration tab")
        self.sky_show.setEnabled(False)
        self.sky_show.clicked.connect(lambda: self.views.setCurrentIndex(0))
        sd.addWidget(self.sky_show)
        sd.addStretch(1)
        side.setMinimumWidth(240)
        sky.addWidget(side)
        sky.setStretchFactor(0, 3)
        sky.setStretchFactor(1, 1)
        sky.setSizes([760, 300])
        sky.setChildrenCollapsible(False)

        self.views = QtWidgets.QTabWidget()
        self.views.addTab(vsplit, "Sample and calibration")
        self.views.addTab(sky, "Sky map")
        lay.addWidget(self.views, 1)
        self.splitters = {"results_v": vsplit, "results_upper": upper, "results_lower": lower, "results_sky": sky}

        if not an.calibration_available():
            for w in (self.calibrate_button, self.load_cal_button, self.save_cal_button):
                w.setEnabled(False)
                w.setToolTip(an.CALIBRATION_MISSING)

    # ================================================================= run file
    def _browse(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open run file", self.path or "",
                                                        "HDF5 run files (*.h5 *.hdf5);;All files (*)")
        if path:
            self.open_run(path)

    def add_recent(self, path) -> None:
        """Offer ``path`` in the recent-runs list (a run made in the window, or opened)."""
        p = str(path)
        for i in range(1, self.recent.count()):
            if self.recent.itemData(i) == p:
                self.recent.removeItem(i)
                break
        self.recent.insertItem(1, Path(p).name, p)
        self.recent.setItemData(1, p, QtCore.Qt.ItemDataRole.ToolTipRole)
        while self.recent.count() > 21:
            self.recent.removeItem(self.recent.count() - 1)
        self.recent.setCurrentIndex(0)

    def recent_paths(self) -> list[str]:
        return [self.recent.itemData(i) for i in range(1, self.recent.count())]

    def _recent_chosen(self, i: int) -> None:
        p = self.recent.itemData(i)
        self.recent.setCurrentIndex(0)
        if p:
            self.open_run(p)

    def open_run(self, path, newest: bool = False) -> bool:
        from sail_rig.runfile import read_run

        try:
            run = read_run(path)
        except Exception as exc:
            self.message("fault", f"cannot open run file: {describe_error(exc)}")
            self.file_label.setText(f"cannot open {path}")
            return False
        same = self.path is not None and Path(self.path).resolve() == Path(path).resolve()
        if not same:
            self._reset_for_new_file()
        self.run, self.path = run, str(path)
        self.add_recent(path)
        n_plan = int(run.plan.get("n", 0) or np.sum(run.count))
        growing = " (growing)" if run.n < n_plan else ""
        parts = [f"<b>{Path(path).name}</b>: {run.n} of {n_plan} samples{growing}"]
        for key, label in (("created", "created"), ("plan_name", "plan"), ("sensor_id", "sensor")):
            v = run.attrs.get(key)
            if v:
                parts.append(f"{label} {v}")
        note = str(run.attrs.get("note", "") or "")
        if note:
            parts.append(f"note: “{note}”")
        self.file_label.setText(";  ".join(parts))
        self.file_label.setToolTip(str(path))
        self.note_button.setEnabled(True)
        self._set_stepping_enabled(run.n > 0)
        for w in (self.slider, self.spin):
            w.blockSignals(True)
            w.setRange(0, max(run.n - 1, 0))
            w.blockSignals(False)
        target = run.n - 1 if (newest or self.follow.isChecked()) else min(self.index, max(run.n - 1, 0))
        self.show_sample(target, force=True)
        self._request_errors()
        return True

    def _reset_for_new_file(self) -> None:
        """Nothing of the previous file stays beside a new one."""
        self.index = 0
        self.outcome = None
        self.errors = None
        self._errors_key = None
        self.residual_scatter.setData([], [])
        self.skymap.set_plan([], [])
        self.skymap.refresh()
        self.sky_summary.setText("")
        self.sky_point.setText("click a point on the map to see its sample")
        self.sky_show.setEnabled(False)
        self.sample_table.setRowCount(0)
        self.sample_label.setText("")
        self._show_calibration_state()

    def reload(self) -> None:
        if self.path:
            self.open_run(self.path)

    def _set_stepping_enabled(self, on: bool) -> None:
        for w in (self.prev_button, self.next_button, self.slider, self.spin):
            w.setEnabled(on)
        self.calibrate_button.setEnabled(on and an.calibration_available() and self._cal_job is None)

    def _mode(self, mode: str) -> None:
        self.plot.set_mode(mode)
        if self.run is not None:
            self.show_sample(self.index, force=True)

    # ================================================================= one sample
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
        truth = run.truth.sun_vector[i] if run.truth is not None else None
        has_truth = truth is not None and bool(np.all(np.isfinite(truth)))
        expected = None
        if np.all(np.isfinite(run.joints_deg[i])):
            from sail_rig.kinematics import sun_vector_from_joints

            expected = sun_vector_from_joints(np.radians(run.joints_deg[i]), self.estimator.lab)
        ref = truth if has_truth else expected
        by_method, rows, reasons = {}, [], []
        nlsq_peaks = None
        for method in an.methods():
            try:
                r = self.estimator.estimate(image, method)
            except Exception as exc:
                by_method[method] = None
                rows.append([method] + ["-"] * 7 + ["failed"])
                reasons.append(f"{method} failed: {exc}")
                continue
            by_method[method] = r.peaks
            if method == "nlsq":
                nlsq_peaks = r.peaks
            row = [method] + [f"{v:.2f}" for v in r.peaks]
            if r.valid:
                z, a = an.angles_deg(r.sun_vector)
                err = float(np.degrees(an.angle_between(r.sun_vector, ref))) if ref is not None else float("nan")
                row += [f"{z:.3f}", f"{a:.3f}", f"{err:.4f}" if np.isfinite(err) else "-", "valid"]
            else:
                row += ["-", "-", "-", "invalid"]
                reasons.append(f"{method} invalid: {r.reason}")
            rows.append(row)
        model = an.gaussian_model(prepared, nlsq_peaks, self.estimator.params) if nlsq_peaks is not None else None
        self.plot.set_image(prepared, model, image)
        self.plot.set_peaks(nlsq_peaks)
        self.plot.set_method_peaks(by_method, prepared)
        self._fill_sample_table(rows)
        self.table_caption.setText("peaks in pixels from pixel 0; zeta, az: the estimated sun; error: angle to "
                                   + ("the simulator's truth" if has_truth else
                                      f"the expected sun from the joints ({self._expected_kind()} mounting)"))
        self.invalid_label.setText(";  ".join(reasons))
        self.sample_label.setText(self._sample_text(i, truth if has_truth else None))
        if i < self.skymap.state.size:  # the sample shown is ringed on the run's sky map
            self.skymap.set_current(i)
            self.skymap.refresh()

    def _expected_kind(self) -> str:
        return "calibrated" if self.calibration is not None else "nominal"

    def _sample_text(self, i: int, truth) -> str:
        run = self.run
        ex = run.extra
        point = ex.get("point")
        retries = ex.get("retries")
        exposure = ex.get("exposure")
        img = np.asarray(run.image[i])
        parts = [f"sample {i + 1} of {run.n}"]
        if point is not None:
            parts.append(f"plan point {int(point[i])}")
        parts.append(f"ring {run.ring[i]}")
        parts.append("joints " + " ".join(f"{v:.3f}" for v in run.joints_deg[i]) + " deg")
        parts.append(f"retries {int(retries[i]) if retries is not None else 0}")
        parts.append(time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(run.time[i])))
        if exposure is not None and np.isfinite(exposure[i]):
            parts.append(f"exposure {exposure[i]:g}")
        if img.dtype.kind in "ui":
            n_sat = int(np.count_nonzero(img >= an.ADC_FULL_SCALE))
            parts.append(f"counts {int(img.min())}..{int(img.max())} of {an.ADC_FULL_SCALE}"
                         + (f", SATURATED ({n_sat} px)" if n_sat else ""))
        text = ";  ".join(parts)
        if truth is not None:
            z, a = an.angles_deg(truth)
            text += f"\nsim truth: zeta {z:.3f} deg, az {a:.3f} deg"
        if not an.ppe_available():
            text += "\n" + an.PPE_MISSING
        return text

    def _fill_sample_table(self, rows) -> None:
        t = self.sample_table
        t.setRowCount(len(rows))
        for r, row in enumerate(rows):
            for c, text in enumerate(row):
                item = QtWidgets.QTableWidgetItem(text)
                if 1 <= c <= 7:
                    item.setTextAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
                if c == 8 and text in ("invalid", "failed"):
                    item.setForeground(QtGui.QColor("#c00000"))
                t.setItem(r, c, item)
        t.resizeColumnsToContents()
        # never narrower than its columns: the splitter gives the sky map what is left, not this
        need = sum(t.columnWidth(c) for c in range(t.columnCount())) + 2 * t.frameWidth() + 4
        if t.verticalScrollBar().isVisible():
            need += t.verticalScrollBar().width()
        if need > t.minimumWidth():
            t.setMinimumWidth(need)

    def sample_table_text(self, selected_only: bool = False) -> str:
        """The per-sample table as tab-separated text with its header (what Copy puts on the clipboard)."""
        t = self.sample_table
        cols = list(range(t.columnCount()))
        rows = list(range(t.rowCount()))
        if selected_only and t.selectedRanges():
            sel = {(i.row(), i.column()) for i in t.selectedIndexes()}
            rows = sorted({r for r, _ in sel})
            cols = sorted({c for _, c in sel})
        head = [t.horizontalHeaderItem(c).text() for c in cols]
        lines = ["\t".join(head)]
        for r in rows:
            lines.append("\t".join((t.item(r, c).text() if t.item(r, c) else "") for c in cols))
        if self.path and not selected_only:
            lines.insert(0, f"# {Path(self.path).name}, sample {self.index + 1} of {self.run.n if self.run else 0}; "
                            f"{self.table_caption.text()}")
            if self.invalid_label.text():
                lines.append(f"# {self.invalid_label.text()}")
        return "\n".join(lines) + "\n"

    def copy_sample_table(self, selected_only: bool = False) -> None:
        QtWidgets.QApplication.clipboard().setText(self.sample_table_text(selected_only))
        self.message("info", "per-sample table copied to the clipboard")

    # ================================================================= sky map and residuals of the file
    def _request_errors(self) -> None:
        """(Re)compute the per-sample errors in the background: new samples only, unless the calibration changed."""
        if self.run is None or not an.ppe_available():
            return
        if self._err_job is not None:
            self._err_pending = True
            return
        run, cal = self.run, self.calibration
        key = (self.path, id(cal))
        start = self.errors.valid.size if (self.errors is not None and self._errors_key == key) else 0
        if start >= run.n:
            return
        method = "nlsq"
        self._err_job = Job(lambda: (key, start, an.run_errors(run, cal, method, start=start)), "gui-run-errors")

    def _errors_done(self, job: Job) -> None:
        if job.error is not None:
            self.message("warning", f"sky map of the run: {describe_error(job.error)}")
            return
        key, start, errs = job.result
        if key[0] != self.path:
            return  # another file meanwhile
        if start and self.errors is not None and self._errors_key == key:
            errs = self.errors.extend(errs)
        elif start:
            return
        self.errors, self._errors_key = errs, key
        run = self.run
        reference = "sim truth" if run is not None and run.truth is not None else f"expected ({self._expected_kind()})"
        self.skymap.set_reference(reference)
        zmax = run.zeta_max_deg if run is not None and run.n else None
        self.skymap.set_points(errs.zeta_deg, errs.az_deg, errs.reference_deg, zmax)
        self.skymap.set_current(self.index if 0 <= self.index < errs.zeta_deg.size else None)
        self.skymap.refresh()
        self.sky_summary.setText(self._sky_summary_text(errs, reference))
        ok = np.isfinite(errs.vs_expected_deg)
        self.residual_scatter.setData(errs.zeta_deg[ok], errs.vs_expected_deg[ok])
        rp = self.residual_plot.getPlotItem()
        src = self.cal_source or "nominal parameters (no calibration)"
        rp.setTitle(f"Residuals on this run: estimated vs Eq. 51<br><span style='font-size:8pt'>{src}</span>")
        rp.enableAutoRange()
        self._show_calibration_state()

    @staticmethod
    def _sky_summary_text(errs, reference: str) -> str:
        e = np.asarray(errs.reference_deg, dtype=float)
        ok = np.isfinite(e)
        n_ok = int(ok.sum())
        lines = [f"<b>{e.size} samples</b>" + ("" if n_ok == e.size else
                                                f", {n_ok} with an error (the others invalid or not estimated)"),
                 f"error: angle of the NLSQ estimate to the {reference}"]
        if ok.any():
            v = e[ok]
            lines.append(f"median {np.median(v):.4f} deg, rms {np.sqrt(np.mean(v ** 2)):.4f} deg, "
                         f"95% below {np.percentile(v, 95):.4f} deg, max {v.max():.4f} deg")
        return "<br>".join(lines)

    def _sky_point_clicked(self, i: int) -> None:
        """A point clicked on the run's sky map: that sample, here and in the Sample tab."""
        if self.run is None or not 0 <= i < self.run.n:
            return
        self.show_sample(i, force=True)
        self.skymap.set_current(i)
        self.skymap.refresh()
        e = self.errors
        parts = [f"<b>sample {i + 1} of {self.run.n}</b>"]
        point = self.run.extra.get("point")
        if point is not None:
            parts.append(f"plan point {int(point[i])}")
        parts.append(f"ring {self.run.ring[i]}")
        if e is not None and i < e.zeta_deg.size:
            parts.append(f"zeta {e.zeta_deg[i]:.2f} deg, az {e.az_deg[i]:.2f} deg")
            err = e.reference_deg[i]
            parts.append(f"error {err:.4f} deg" if np.isfinite(err) else "no error (invalid)")
        self.sky_point.setText(";  ".join(parts))
        self.sky_show.setEnabled(True)

    # ================================================================= calibration
    def start_calibration(self) -> bool:
        if self.run is None or self._cal_job is not None or not an.calibration_available():
            return False
        run = self.run
        self.cal_label.setText(f"calibrating {run.n} samples…")
        self.calibrate_button.setEnabled(False)
        self._cal_path = self.path
        self._cal_job = Job(lambda: an.run_calibration(run), "gui-calibrate")
        return True

    @property
    def calibrating(self) -> bool:
        return self._cal_job is not None

    def _poll(self) -> None:
        job = self._cal_job
        if job is not None and job.done:
            self._cal_job = None
            self.calibrate_button.setEnabled(self.run is not None)
            if job.error is not None:
                self.cal_label.setText(f"calibration failed: {describe_error(job.error)}")
                self.message("fault", f"calibration failed: {describe_error(job.error)}")
            else:
                self.show_outcome(job.result, source=f"calibrated on {Path(self._cal_path or '').name}")
                self.calibration_ready.emit(job.result.calibration)
        ej = self._err_job
        if ej is not None and ej.done:
            self._err_job = None
            self._errors_done(ej)
            if self._err_pending:
                self._err_pending = False
                self._request_errors()
        if self.follow.isChecked() and self.path and time.monotonic() - self._last_follow > 2.0:
            self._last_follow = time.monotonic()
            self.open_run(self.path, newest=True)

    def set_calibration(self, cal, source: str = "") -> None:
        """The calibration in use (from the window, a file or a fit here): parameters, and residuals
        recomputed on the file shown."""
        self.calibration = cal
        self.cal_source = source or (f"from {cal.source}" if getattr(cal, "source", "") else "given to the window")
        self.estimator.calibration = cal
        self._fill_param_table(cal)
        self._errors_key = None  # the errors depend on the calibration: recomputed from the first sample
        self._show_calibration_state()
        if self.run is not None:
            self.show_sample(self.index, force=True)
            self._request_errors()

    show_calibration = set_calibration  # the first round's name

    def _fill_param_table(self, cal) -> None:
        rows = an.param_rows(cal)
        self.table.setRowCount(len(rows))
        for r, (name, value, se, unit) in enumerate(rows):
            for c, text in enumerate([name, f"{value:.6g}", f"± {se:.3g}" if se > 0 else "fixed", unit]):
                item = QtWidgets.QTableWidgetItem(text)
                if c in (1, 2):
                    item.setTextAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
                note = an.PARAM_NOTES.get(name)
                if note:
                    item.setToolTip(note)
                self.table.setItem(r, c, item)
        t = self.table
        t.resizeColumnsToContents()
        need = (sum(t.columnWidth(c) for c in range(t.columnCount())) + 2 * t.frameWidth() + 4
                + t.verticalScrollBar().sizeHint().width())
        t.setMinimumWidth(max(need, t.minimumWidth()))

    def _show_calibration_state(self) -> None:
        cal = self.calibration
        if cal is None:
            self.cal_label.setText(an.CALIBRATION_MISSING or "no calibration: estimates with the nominal (Table 1) "
                                   "parameters; Calibrate fits this run, or Load one")
            return
        own = ""
        if self.outcome is not None and self.outcome.calibration is cal:
            own = (f"fit to this run: rms {cal.rms_error_deg:.4f} deg, {cal.n_used} used, "
                   f"{cal.n_rejected} rejected" + ("" if cal.converged else "; not converged (hover)"))
        else:
            own = f"rms {cal.rms_error_deg:.4f} deg on the run it was fitted to"
        here = ""
        e = self.errors
        if e is not None and self._errors_key == (self.path, id(cal)):
            ok = np.isfinite(e.vs_expected_deg)
            if ok.any():
                here = (f";  on this run: rms {np.sqrt(np.mean(e.vs_expected_deg[ok] ** 2)):.4f} deg "
                        f"over {int(ok.sum())} valid samples")
        self.cal_label.setText(f"calibration in use: {self.cal_source}; {own}{here}")
        self.cal_label.setToolTip(getattr(cal, "message", "") or "")

    def show_outcome(self, outcome: an.CalibrationOutcome, source: str = "") -> None:
        self.outcome = outcome
        self.set_calibration(outcome.calibration, source or "calibrated here")
        ok = np.isfinite(outcome.residual_deg)
        self.residual_scatter.setData(outcome.zeta_deg[ok], outcome.residual_deg[ok])
        self.residual_plot.getPlotItem().enableAutoRange()

    def _load_cal(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Load calibration", "", "JSON (*.json);;All files (*)")
        if path:
            self.load_calibration(path)

    def load_calibration(self, path) -> bool:
        try:
            cal = an.load_calibration(path)
        except Exception as exc:
            self.message("fault", f"cannot load calibration {path}: {describe_error(exc)}")
            return False
        self.outcome = None
        self.set_calibration(cal, f"loaded from {Path(path).name}")
        self.calibration_ready.emit(cal)
        return True

    def _save_cal(self) -> None:
        cal = self.calibration
        if cal is None:
            self.message("warning", "no calibration to save: Calibrate or Load one first")
            return
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Save calibration", "calibration.json", "JSON (*.json)")
        if path:
            try:
                an.save_calibration(cal, path)
                self.message("info", f"calibration saved to {path}")
            except Exception as exc:
                self.message("fault", f"cannot save the calibration: {describe_error(exc)}")

    # ================================================================= export
    def plot_widget(self, key: str):
        return {"image": self.plot, "residuals": self.residual_plot, "skymap": self.skymap}[key]

    def _export_dialog(self, key: str) -> None:
        stem = Path(self.path).stem if self.path else "run"
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, "Export plot", f"{stem}-{key}.png", EXPORT_FILTER)
        if path:
            try:
                export_plot(self.plot_widget(key), path)
                self.message("info", f"plot written to {path}")
            except Exception as exc:
                self.message("fault", f"cannot export the plot: {describe_error(exc)}")
