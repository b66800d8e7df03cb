"""The 256-pixel image with its four logical peaks, the NLSQ model curve and the sun-vector readout."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from . import analysis as an

PEAK_COLOURS = {"x1": "#1f77b4", "x2": "#1f77b4", "y1": "#2ca02c", "y2": "#2ca02c"}
METHOD_COLOURS = {"peak": "#d62728", "centroid": "#9467bd", "linear_phase": "#8c564b", "nlsq": "#ff7f0e",
                  "nlsq_model": "#e377c2"}
METHOD_SYMBOLS = {"peak": "o", "centroid": "s", "linear_phase": "t", "nlsq": "d", "nlsq_model": "+"}


class ImagePlot(pg.PlotWidget):
    """Normalised image vs pixel index n (element = n + 128), peaks as labelled lines."""

    def __init__(self, parent=None, title: str = ""):
        super().__init__(parent, background="w")
        self.setMinimumHeight(220)
        pi = self.getPlotItem()
        if title:
            pi.setTitle(title)
        pi.setLabel("bottom", "pixel n (relative to pixel 0)")
        pi.setLabel("left", "image (normalised)")
        pi.showGrid(x=True, y=True, alpha=0.25)
        pi.setXRange(-128, 128, padding=0.01)
        pi.setYRange(-0.05, 1.15, padding=0)
        self.legend = pi.addLegend(offset=(-10, 10))
        self.image_curve = pi.plot([], [], pen=pg.mkPen("#222222", width=1.5), name="image")
        self.model_curve = pi.plot([], [], pen=pg.mkPen("#ff7f0e", width=1.5, style=QtCore.Qt.PenStyle.DashLine),
                                   name="NLSQ model")
        self.peak_lines = {}
        for name in an.PEAK_NAMES:
            line = pg.InfiniteLine(angle=90, movable=False, pen=pg.mkPen(PEAK_COLOURS[name], width=1),
                                   label=name, labelOpts={"position": 0.93 if name.endswith("1") else 0.85,
                                                          "color": PEAK_COLOURS[name], "fill": (255, 255, 255, 200)})
            line.setVisible(False)
            pi.addItem(line)
            self.peak_lines[name] = line
        self.method_scatter: dict[str, pg.ScatterPlotItem] = {}
        self._x = an.pixel_axis().astype(float)

    def set_image(self, prepared, model=None) -> None:
        y = np.asarray(prepared, dtype=float)
        self.image_curve.setData(self._x[: y.size], y)
        if model is None:
            self.model_curve.setData([], [])
        else:
            self.model_curve.setData(self._x[: y.size], np.asarray(model, dtype=float))

    def set_peaks(self, peaks) -> None:
        for i, name in enumerate(an.PEAK_NAMES):
            line = self.peak_lines[name]
            ok = peaks is not None and np.isfinite(peaks[i])
            line.setVisible(bool(ok))
            if ok:
                line.setValue(float(peaks[i]))

    def set_method_peaks(self, by_method: dict, prepared) -> None:
        """Markers of every estimator's peaks (the results panel), at the image's height there."""
        y = np.asarray(prepared, dtype=float)
        for method, peaks in by_method.items():
            sc = self.method_scatter.get(method)
            if sc is None:
                col = METHOD_COLOURS.get(method, "#444444")
                sc = pg.ScatterPlotItem(size=10, pen=pg.mkPen(col, width=1.5), brush=pg.mkBrush(None),
                                        symbol=METHOD_SYMBOLS.get(method, "o"))
                self.getPlotItem().addItem(sc)
                self.legend.addItem(sc, method)
                self.method_scatter[method] = sc
            if peaks is None:
                sc.setData([], [])
                continue
            m = np.asarray(peaks, dtype=float)
            m = m[np.isfinite(m)]
            h = np.interp(m, self._x[: y.size], y) + 0.04
            sc.setData(m, h)


def _fmt_angles(s0) -> str:
    if s0 is None or not np.all(np.isfinite(s0)):
        return "-"
    z, a = an.angles_deg(s0)
    return f"zeta {z:7.3f} deg   az {a:8.3f} deg"


class LiveImagePanel(QtWidgets.QWidget):
    """Live image, estimator choice and sun-vector readout."""

    method_changed = QtCore.Signal(str)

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
        lay.addWidget(self.plot, 1)
        grid = QtWidgets.QGridLayout()
        self.labels = {}
        for row, (key, text) in enumerate([("estimated", "Estimated sun"), ("expected", "Expected sun"),
                                           ("error", "Error"), ("peaks", "Peaks (px)")]):
            grid.addWidget(QtWidgets.QLabel(text + ":"), row, 0)
            lab = QtWidgets.QLabel("-")
            lab.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
            lab.setStyleSheet("font-family: monospace")
            lab.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored, QtWidgets.QSizePolicy.Policy.Preferred)
            grid.addWidget(lab, row, 1)
            self.labels[key] = lab
        grid.setColumnStretch(1, 1)
        lay.addLayout(grid)
        self.updates = 0

    def show_analysis(self, a: an.Analysis, source: str = "") -> None:
        self.updates += 1
        self.plot.set_image(a.prepared, a.model)
        self.plot.set_peaks(a.peaks)
        self.source.setText(source)
        if a.sun_vector is not None:
            self.labels["estimated"].setText(_fmt_angles(a.sun_vector))
        else:
            self.labels["estimated"].setText("invalid: " + (a.reason or a.note or "no estimate"))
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
