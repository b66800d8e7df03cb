"""The 256-pixel image with its four logical peaks, the NLSQ model curve and the sun-vector readout.

The image is shown normalised (as the estimators see it) or as raw counts with
the exposure, the saturation flag and the 12-bit range.  Peak labels sit in a
band above the data, in as many rows as it takes for none to overlap another
(``plots.label_rows``), at any separation of the peaks and any zoom; the
legend sits below the plot, where it covers nothing.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from . import analysis as an
from .plots import label_rows, plain_axes

PEAK_COLOURS = {"x1": "#1f77b4", "x2": "#17becf", "y1": "#2ca02c", "y2": "#8c8c00"}
METHOD_COLOURS = {"peak": "#d62728", "centroid": "#9467bd", "linear_phase": "#8c564b", "nlsq": "#ff7f0e",
                  "nlsq_model": "#e377c2"}
METHOD_SYMBOLS = {"peak": "o", "centroid": "s", "linear_phase": "t", "nlsq": "d", "nlsq_model": "+"}
MODES = ("normalised", "raw counts")
LABEL_ROWS_RESERVED = 2  # rows of peak labels kept clear of the data above it


class ImagePlot(pg.PlotWidget):
    """Image vs pixel index n (element = n + 128), peaks as lines labelled above the data."""

    def __init__(self, parent=None, title: str = ""):
        super().__init__(parent, background="w")
        self.setMinimumHeight(220)
        pi = self.getPlotItem()
        if title:
            pi.setTitle(title)
        pi.setLabel("bottom", "pixel n (relative to pixel 0)")
        pi.showGrid(x=True, y=True, alpha=0.25)
        plain_axes(pi)
        pi.hideButtons()  # the "A" button would fit the data and drop the label band: Reset view instead
        self.mode = "normalised"
        # The legend below the axes (row 4 of the PlotItem's grid), in columns: it never covers a peak.
        self.legend = pg.LegendItem(colCount=4, labelTextColor="#222222", brush=None, pen=None)
        pi.layout.addItem(self.legend, 4, 1)
        self.image_curve = pi.plot([], [], pen=pg.mkPen("#222222", width=1.5))
        self.model_curve = pi.plot([], [], pen=pg.mkPen("#ff7f0e", width=1.5, style=QtCore.Qt.PenStyle.DashLine))
        self.legend.addItem(self.image_curve, "image")
        self.legend.addItem(self.model_curve, "NLSQ model")
        self.saturation_line = pg.InfiniteLine(
            pos=an.ADC_FULL_SCALE, angle=0, movable=False,
            pen=pg.mkPen((192, 0, 0, 160), width=1),  # solid: a dotted line across the plot costs 1.5 ms a paint
            label=f"saturation ({an.ADC_FULL_SCALE})", labelOpts={"position": 0.02, "color": "#c00000",
                                                                 "anchors": [(0, 1), (0, 1)]})
        self.saturation_line.setVisible(False)
        pi.addItem(self.saturation_line)
        self.peak_lines: dict[str, pg.InfiniteLine] = {}
        self.peak_labels: dict[str, pg.TextItem] = {}
        for name in an.PEAK_NAMES:
            line = pg.InfiniteLine(angle=90, movable=False, pen=pg.mkPen(PEAK_COLOURS[name], width=1))
            line.setVisible(False)
            pi.addItem(line)
            self.peak_lines[name] = line
            lab = pg.TextItem(name, color=PEAK_COLOURS[name], anchor=(0.5, 0), fill=(255, 255, 255, 220),
                              border=pg.mkPen(PEAK_COLOURS[name], width=1))
            f = lab.textItem.font()
            f.setBold(True)
            lab.setFont(f)
            lab.setVisible(False)
            lab.setZValue(20)
            pi.addItem(lab, ignoreBounds=True)
            self.peak_labels[name] = lab
        self.status_text = pg.TextItem("", color="#c00000", anchor=(0, 0))
        self.status_text.setZValue(21)
        pi.addItem(self.status_text, ignoreBounds=True)
        self.method_scatter: dict[str, pg.ScatterPlotItem] = {}
        self._x = an.pixel_axis().astype(float)
        self._peaks = None
        self._y = np.zeros(0)
        self._user_range = False
        vb = pi.getViewBox()
        vb.sigResized.connect(self._apply_range)
        vb.sigRangeChanged.connect(self._relayout)
        vb.sigRangeChangedManually.connect(self._manual_range)
        self._apply_range()

    # ------------------------------------------------------------------ view
    def set_mode(self, mode: str) -> None:
        """"normalised" (0..1, as estimated) or "raw counts" (the 12-bit counts as read)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}")
        self.mode = mode
        raw = mode == "raw counts"
        self.getPlotItem().setLabel("left", "counts (12-bit, as read)" if raw else "image (normalised)")
        self.saturation_line.setVisible(raw)
        self._user_range = False
        self._apply_range()

    def _data_span(self) -> tuple[float, float]:
        if self.mode == "raw counts":
            return -0.02 * an.ADC_FULL_SCALE, 1.03 * an.ADC_FULL_SCALE
        return -0.05, 1.08

    def _manual_range(self, *_):
        self._user_range = True

    def reset_view(self) -> None:
        self._user_range = False
        self._apply_range()

    def _row_height_px(self) -> float:
        return float(self.peak_labels["x1"].textItem.boundingRect().height())

    def _apply_range(self, *_):
        """The x range of the array; y from the mode's data span plus a clear band for the labels."""
        if self._user_range:
            self._relayout()
            return
        vb = self.getPlotItem().getViewBox()
        lo, top = self._data_span()
        h = max(float(vb.height()), 1.0)
        band = LABEL_ROWS_RESERVED * self._row_height_px() + 6
        f = min(band / h, 0.4)
        hi = (top - lo * f) / (1 - f)
        vb.setRange(xRange=(-129, 129), yRange=(lo, hi), padding=0, update=True)
        self._relayout()

    def _relayout(self, *_):
        """Place the peak labels: clamped inside the view, rows so that none overlaps another."""
        vb = self.getPlotItem().getViewBox()
        (x0, x1), (y0, y1) = vb.viewRange()
        px, py = vb.viewPixelSize()
        if not (px > 0 and py > 0):
            return
        names, centres, widths = [], [], []
        peaks = self._peaks
        for i, name in enumerate(an.PEAK_NAMES):
            lab = self.peak_labels[name]
            ok = peaks is not None and np.isfinite(peaks[i]) and x0 <= peaks[i] <= x1
            lab.setVisible(bool(ok))
            if not ok:
                continue
            w_px = float(lab.textItem.boundingRect().width())
            half = w_px / 2 * px
            c = float(min(max(peaks[i], x0 + half), x1 - half))
            names.append(name)
            centres.append(c / px)
            widths.append(w_px)
        rows = label_rows(centres, widths, gap=3.0)
        row_h = self._row_height_px() * py
        for name, c, r in zip(names, centres, rows):
            self.peak_labels[name].setPos(c * px, y1 - 2 * py - r * row_h)
        self.status_text.setPos(x0 + 4 * px, y1 - 2 * py - LABEL_ROWS_RESERVED * row_h)

    def label_rects(self) -> dict[str, QtCore.QRectF]:
        """Scene rectangles of the visible peak labels (tests: none may intersect another)."""
        return {n: lab.mapRectToScene(lab.boundingRect()) for n, lab in self.peak_labels.items() if lab.isVisible()}

    # ------------------------------------------------------------------ data
    def _shown(self, prepared, raw) -> np.ndarray:
        if self.mode == "raw counts" and raw is not None:
            return np.asarray(raw, dtype=float)
        return np.asarray(prepared, dtype=float)

    def set_image(self, prepared, model=None, raw=None) -> None:
        y = self._shown(prepared, raw)
        self._y = y
        self.image_curve.setData(self._x[: y.size], y)
        if model is None:
            self.model_curve.setData([], [])
        else:
            m = np.asarray(model, dtype=float)
            if self.mode == "raw counts" and raw is not None:
                r = np.asarray(raw, dtype=float)
                m = m * (r.max() - r.min()) + r.min()  # prepared = (raw - min) / (max - min)
            self.model_curve.setData(self._x[: m.size], m)

    def set_status(self, text: str) -> None:
        self.status_text.setText(text)

    def set_peaks(self, peaks) -> None:
        self._peaks = None if peaks is None else np.asarray(peaks, dtype=float)
        for i, name in enumerate(an.PEAK_NAMES):
            line = self.peak_lines[name]
            ok = self._peaks is not None and np.isfinite(self._peaks[i])
            line.setVisible(bool(ok))
            if ok:
                line.setValue(float(self._peaks[i]))
        self._relayout()

    def set_method_peaks(self, by_method: dict, prepared=None) -> None:
        """Markers of every estimator's peaks (the results panel), just above the image there."""
        y = self._y if self._y.size else np.asarray(prepared, dtype=float)
        lift = 0.04 * (an.ADC_FULL_SCALE if self.mode == "raw counts" else 1.0)
        for method, peaks in by_method.items():
            sc = self.method_scatter.get(method)
            if sc is None:
                col = METHOD_COLOURS.get(method, "#444444")
                sc = pg.ScatterPlotItem(size=10, pen=pg.mkPen(col, width=1.5), brush=pg.mkBrush(None),
                                        symbol=METHOD_SYMBOLS.get(method, "o"))
                self.getPlotItem().addItem(sc)
                self.legend.addItem(sc, method)
                self.method_scatter[method] = sc
            if peaks is None or y.size == 0:
                sc.setData([], [])
                continue
            m = np.asarray(peaks, dtype=float)
            m = m[np.isfinite(m)]
            sc.setData(m, np.interp(m, self._x[: y.size], y) + lift)


def _fmt_angles(s0) -> str:
    if s0 is None or not np.all(np.isfinite(s0)):
        return "-"
    z, a = an.angles_deg(s0)
    return f"zeta {z:7.3f} deg   az {a:8.3f} deg"


def counts_text(a: an.Analysis) -> str:
    """Exposure, brightest pixel of the 12-bit range and the saturation flag of a frame."""
    img = np.asarray(a.image)
    if img.dtype.kind not in "ui":
        return "image given normalised (no raw counts)"
    exp = f"exposure {a.exposure:g}" if np.isfinite(a.exposure) else "exposure -"
    top = int(img.max()) if img.size else 0
    sat = (f"SATURATED: {a.n_saturated} pixels at {an.ADC_FULL_SCALE}" if a.n_saturated
           else "not saturated")
    return f"{exp};  counts {int(img.min())} .. {top} of {an.ADC_FULL_SCALE} (12-bit);  {sat}"


class LiveImagePanel(QtWidgets.QWidget):
    """Live image, estimator choice, view (normalised / raw counts) and the sun-vector readout."""

    method_changed = QtCore.Signal(str)
    mode_changed = QtCore.Signal(str)
    export_requested = QtCore.Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        lay = QtWidgets.QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        top = QtWidgets.QHBoxLayout()
        top.addWidget(QtWidgets.QLabel("Estimator:"))
        self.method = QtWidgets.QComboBox()
        self.method.addItems(list(an.methods()))
        if "nlsq" in an.methods():
            self.method.setCurrentText("nlsq")
        self.method.setToolTip("peak-position estimator used for the live image and the sky map")
        self.method.currentTextChanged.connect(self.method_changed)
        top.addWidget(self.method)
        top.addWidget(QtWidgets.QLabel("  View:"))
        self.mode = QtWidgets.QComboBox()
        self.mode.addItems(list(MODES))
        self.mode.setToolTip("normalised as the estimators see it (minus the minimum, over the maximum), or the "
                             f"raw counts as read with the 12-bit range 0..{an.ADC_FULL_SCALE}")
        self.mode.currentTextChanged.connect(self._mode)
        top.addWidget(self.mode)
        self.reset_button = QtWidgets.QToolButton()
        self.reset_button.setText("Reset view")
        self.reset_button.setToolTip("the whole array and the full range again (after zooming with the mouse)")
        top.addWidget(self.reset_button)
        self.export_button = QtWidgets.QToolButton()
        self.export_button.setText("Export…")
        self.export_button.setToolTip("save the plot as PNG or SVG")
        self.export_button.clicked.connect(self.export_requested)
        top.addWidget(self.export_button)
        self.note = QtWidgets.QLabel(an.PPE_MISSING)
        self.note.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Preferred)
        self.note.setStyleSheet("color: #a05000")
        top.addWidget(self.note, 1)
        self.source = QtWidgets.QLabel("")
        top.addWidget(self.source)
        lay.addLayout(top)
        if not an.ppe_available():
            self.method.setEnabled(False)
            self.method.setToolTip(an.PPE_MISSING)
        self.plot = ImagePlot(title="Live image")
        self.reset_button.clicked.connect(self.plot.reset_view)
        lay.addWidget(self.plot, 1)
        grid = QtWidgets.QGridLayout()
        self.labels = {}
        for row, (key, text) in enumerate([("estimated", "Estimated sun"), ("expected", "Expected sun"),
                                           ("error", "Error"), ("peaks", "Peaks (px)"), ("counts", "Counts")]):
            grid.addWidget(QtWidgets.QLabel(text + ":"), row, 0)
            lab = QtWidgets.QLabel("-")
            lab.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
            lab.setFont(QtGui.QFontDatabase.systemFont(QtGui.QFontDatabase.SystemFont.FixedFont))
            lab.setWordWrap(True)
            grid.addWidget(lab, row, 1)
            self.labels[key] = lab
        grid.setColumnStretch(1, 1)
        lay.addLayout(grid)
        self.updates = 0
        self._last: an.Analysis | None = None
        self._last_source = ""

    def _mode(self, mode: str) -> None:
        self.plot.set_mode(mode)
        if self._last is not None:
            self.show_analysis(self._last, self._last_source, count=False)
        self.mode_changed.emit(mode)

    def show_analysis(self, a: an.Analysis, source: str = "", count: bool = True) -> None:
        if count:
            self.updates += 1
        self._last, self._last_source = a, source
        self.plot.set_image(a.prepared, a.model, a.image)
        self.plot.set_peaks(a.peaks)
        self.source.setText(source)
        est = self.labels["estimated"]
        if a.sun_vector is not None:
            est.setText(_fmt_angles(a.sun_vector))
            est.setStyleSheet("")
            self.plot.set_status("")
        else:
            why = a.reason or a.note or "no estimate"
            est.setText(f"invalid frame ({a.method}): {why}")
            est.setStyleSheet("color: #c00000; font-weight: bold")
            self.plot.set_status(f"invalid: {why}")
        exp = _fmt_angles(a.expected)
        if a.expected is not None:
            exp += f"  ({a.expected_source})"
        self.labels["expected"].setText(exp)
        parts = []
        if np.isfinite(a.error_deg):
            parts.append(f"{a.error_deg:.4f} deg vs expected")
        if np.isfinite(a.truth_error_deg):
            parts.append(f"{a.truth_error_deg:.4f} deg vs sim truth")
        self.labels["error"].setText(";  ".join(parts) or "-")
        if a.peaks is not None:
            self.labels["peaks"].setText("  ".join(f"{n} {v:7.2f}" for n, v in zip(an.PEAK_NAMES, a.peaks)))
        else:
            self.labels["peaks"].setText("-")
        cnt = self.labels["counts"]
        cnt.setText(counts_text(a))
        cnt.setStyleSheet("color: #c00000; font-weight: bold" if a.n_saturated else "")
