"""Polar sky map of a survey's sun directions: radius = boresight angle zeta, angle = azimuth.

Points to do are hollow, done points are coloured by their estimation error on a colour
bar with a fixed, stated range: set by the operator, or ("auto") kept while a survey runs
and fitted to the errors when it ends, so colours never change meaning mid-survey.
"""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore

from .plots import plain_axis

DEFAULT_RANGE_DEG = 0.1
AUTO_PERCENTILE = 95.0


def polar_xy(zeta_deg, az_deg) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(zeta_deg, dtype=float)
    a = np.radians(np.asarray(az_deg, dtype=float))
    return z * np.cos(a), z * np.sin(a)


def nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k not below x (a colour-bar top that reads well)."""
    if not (x > 0 and math.isfinite(x)):
        return DEFAULT_RANGE_DEG
    k = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        v = m * 10.0**k
        if v >= x * (1 - 1e-9):
            return float(f"{v:.6g}")
    return 10.0 ** (k + 1)


class SkyMap(pg.PlotWidget):
    """Points to do (hollow), done (coloured by error on the bar; grey while unknown), current (red ring)."""

    N_COLOURS = 64
    point_clicked = QtCore.Signal(int)  # a done point was clicked: its index (plan point, or sample of a run)

    def __init__(self, parent=None, zeta_max_deg: float = 70.0, title: str = "Sky map", bar: str = "vertical"):
        super().__init__(parent, background="w")
        self.setMinimumSize(220, 220)
        pi = self.getPlotItem()
        self.title = title
        pi.setTitle(title)
        pi.setAspectLocked(True)
        pi.hideAxis("left")
        pi.hideAxis("bottom")
        pi.hideButtons()
        pi.setMouseEnabled(False, False)
        self._grid_items = []
        self.cmap = pg.colormap.get("viridis")
        # quantised colours, brushes made once (a redraw makes no QBrush per point)
        self._lut = [pg.mkBrush(c) for c in self.cmap.map(np.linspace(0, 1, self.N_COLOURS), mode="qcolor")]
        self._grey = pg.mkBrush("#bbbbbb")
        self.todo = pg.ScatterPlotItem(size=6, pen=pg.mkPen("#999999"), brush=pg.mkBrush(None))
        self.done = pg.ScatterPlotItem(size=8, pen=pg.mkPen("#333333", width=0.5))
        self.current = pg.ScatterPlotItem(size=16, pen=pg.mkPen("#d62728", width=2.5), brush=pg.mkBrush(None))
        for item in (self.todo, self.done, self.current):
            pi.addItem(item)
        self.done.sigClicked.connect(self._clicked)
        self.range_deg = DEFAULT_RANGE_DEG
        self.auto_range = True
        self.reference = "expected"  # what the error is measured against (set by the window)
        # beside the map (vertical) where the map is wide, below it (horizontal) where it is narrow:
        # either way outside the plot area, covering no point and no label
        self.colour_bar = pg.ColorBarItem(values=(0.0, self.range_deg), colorMap=self.cmap, interactive=False,
                                          width=12, label="error (deg)", orientation=bar)
        plain_axis(self.colour_bar.axis)
        if bar == "horizontal":
            pi.layout.addItem(self.colour_bar, 4, 1)
        else:
            pi.layout.addItem(self.colour_bar, 2, 3)
            # the title over the map and the bar both: its width must not push the bar out of view
            pi.layout.removeItem(pi.titleLabel)
            pi.layout.addItem(pi.titleLabel, 0, 1, 1, 3)
        self.status = pg.LabelItem("", color="#333333", size="8pt")
        pi.layout.addItem(self.status, 5, 1, 1, 1 if bar == "horizontal" else 3)

        self.zeta = np.zeros(0)
        self.az = np.zeros(0)
        self.state = np.zeros(0, dtype=np.int8)  # 0 to do, 1 done
        self.error = np.zeros(0)
        self.current_point: int | None = None
        self._fitted_early = False
        self._dirty = True
        self.set_grid(zeta_max_deg)
        self._update_bar()

    def sizeHint(self):  # noqa: N802 (Qt's name) - small: in a scrolled side panel it takes what is left
        from PySide6 import QtCore

        return QtCore.QSize(320, 300)

    # ------------------------------------------------------------------ compatibility
    @property
    def status_text(self) -> str:
        return self.status.text

    # ------------------------------------------------------------------ grid
    def set_grid(self, zeta_max_deg: float) -> None:
        pi = self.getPlotItem()
        for it in self._grid_items:
            pi.removeItem(it)
        self._grid_items = []
        pen = pg.mkPen("#cccccc", width=1)
        step = 10.0 if zeta_max_deg > 20 else 5.0
        rings = np.arange(step, zeta_max_deg + 1e-9, step)
        if rings.size == 0 or rings[-1] < zeta_max_deg - 1e-9:
            rings = np.append(rings, zeta_max_deg)
        t = np.linspace(0, 2 * np.pi, 181)
        for k, r in enumerate(rings):
            c = pg.PlotCurveItem(r * np.cos(t), r * np.sin(t), pen=pen)
            pi.addItem(c)
            self._grid_items.append(c)
            if k % 2 == 1 or r == rings[-1]:  # every other ring labelled: readable on a small map
                lab = pg.TextItem(f"{r:g}", color="#888888", anchor=(0.5, 0.5))
                lab.setPos(r * np.cos(np.radians(105)), r * np.sin(np.radians(105)))
                pi.addItem(lab)
                self._grid_items.append(lab)
        for az in range(0, 360, 30):
            a = np.radians(az)
            c = pg.PlotCurveItem([0, zeta_max_deg * np.cos(a)], [0, zeta_max_deg * np.sin(a)], pen=pen)
            lab = pg.TextItem(f"{az}°", color="#888888", anchor=(0.5, 0.5))
            lab.setPos(1.1 * zeta_max_deg * np.cos(a), 1.1 * zeta_max_deg * np.sin(a))
            pi.addItem(c)
            pi.addItem(lab)
            self._grid_items += [c, lab]
        lim = zeta_max_deg * 1.25
        pi.setRange(xRange=(-lim, lim), yRange=(-lim, lim), padding=0)

    # ------------------------------------------------------------------ colour range
    def _bar_label(self) -> str:
        return (f"colour: error vs {self.reference}, 0 to {self.range_deg:g} deg"
                + (" (auto)" if self.auto_range else " (fixed)"))

    def set_reference(self, reference: str) -> None:
        self.reference = reference
        self._update_bar()

    def set_range(self, hi_deg: float | None) -> None:
        """A fixed colour range 0..hi_deg; None: auto (kept during a survey, fitted at its end)."""
        if hi_deg is None:
            self.auto_range = True
            self.fit_range()
        else:
            if not (hi_deg > 0 and math.isfinite(hi_deg)):
                raise ValueError(f"colour range must be a positive number of degrees, got {hi_deg}")
            self.auto_range = False
            self.range_deg = float(hi_deg)
        self._update_bar()

    def fit_range(self) -> None:
        """With auto: the range becomes the errors' 95th percentile rounded up to 1, 2 or 5 x 10^k
        (a few outliers do not wash out the rest; the points above take the top colour and are counted)."""
        if not self.auto_range:
            return
        known = self.error[np.isfinite(self.error)]
        if known.size:
            self.range_deg = nice_ceiling(float(np.percentile(known, AUTO_PERCENTILE)))
            self._update_bar()

    def fit_early(self, n_first: int = 10) -> bool:
        """With auto, during a survey: the range is fitted once, to the first ``n_first`` errors known,
        and then kept to the end (True when it was fitted now)."""
        if not self.auto_range or self._fitted_early:
            return False
        if int(np.count_nonzero(np.isfinite(self.error))) >= min(n_first, max(self.state.size, 1)):
            self._fitted_early = True
            self.fit_range()
            return True
        return False

    def _update_bar(self) -> None:
        self.colour_bar.setLevels((0.0, self.range_deg))
        self.setToolTip(f"{self._bar_label()}."
                        + (" Auto: set once at the 10th error known and kept for the rest of a survey, so "
                           "colours keep their meaning; fitted to 95% of the errors when it ends."
                           if self.auto_range else ""))
        self.getPlotItem().setTitle(f"{self.title}: radius = boresight angle (deg)<br>"
                                    f"<span style='font-size:8pt'>{self._bar_label()}</span>", size="10pt")
        self.getPlotItem().titleLabel.setMinimumWidth(0)  # LabelItem sets its text width as minimum:
        # a long line would widen the map's column and push the colour bar out of view
        self._dirty = True

    # ------------------------------------------------------------------ points
    def set_plan(self, zeta_deg, az_deg, zeta_max_deg: float | None = None) -> None:
        self.zeta = np.asarray(zeta_deg, dtype=float)
        self.az = np.asarray(az_deg, dtype=float)
        self.state = np.zeros(self.zeta.size, dtype=np.int8)
        self.error = np.full(self.zeta.size, np.nan)
        self.current_point = None
        self._fitted_early = False
        if zeta_max_deg is not None:
            self.set_grid(zeta_max_deg)
        self._dirty = True

    def set_points(self, zeta_deg, az_deg, error_deg, zeta_max_deg: float | None = None) -> None:
        """Every point done at once (a run opened from a file), the range fitted if auto."""
        self.set_plan(zeta_deg, az_deg, zeta_max_deg)
        self.state[:] = 1
        self.error = np.asarray(error_deg, dtype=float).copy()
        self.fit_range()
        self._dirty = True

    def mark_done(self, point: int, error_deg: float = float("nan")) -> None:
        if 0 <= point < self.state.size:
            self.state[point] = 1
            if np.isfinite(error_deg):
                self.error[point] = error_deg
            self._dirty = True

    def set_current(self, point: int | None) -> None:
        if point != self.current_point:
            self.current_point = point
            self._dirty = True

    def _clicked(self, _item, points, *_) -> None:
        if len(points):
            self.point_clicked.emit(int(points[0].data()))

    def levels(self, err: np.ndarray) -> np.ndarray:
        """Colour index of each error on the fixed range (values above it take the top colour)."""
        return np.clip(np.nan_to_num(err / self.range_deg, nan=0.0) * (self.N_COLOURS - 1), 0,
                       self.N_COLOURS - 1).astype(int)

    def refresh(self) -> bool:
        """Redraw if anything changed (called from the GUI timer)."""
        if not self._dirty:
            return False
        self._dirty = False
        x, y = polar_xy(self.zeta, self.az)
        todo = self.state == 0
        self.todo.setData(x[todo], y[todo])
        done = ~todo
        err = self.error[done]
        known = np.isfinite(err)
        level = self.levels(err)
        brushes = [self._lut[i] if k else self._grey for i, k in zip(level, known)]
        self.done.setData(x[done], y[done], brush=brushes, data=np.flatnonzero(done))
        if self.current_point is not None and 0 <= self.current_point < x.size:
            self.current.setData([x[self.current_point]], [y[self.current_point]])
        else:
            self.current.setData([], [])
        n_done, n_known = int(done.sum()), int(known.sum())
        parts = [f"{n_done} of {self.state.size} done"] if self.state.size else ["no points"]
        if n_done > n_known:
            parts.append(f"{n_done - n_known} grey (no error yet or invalid)")
        above = int(np.count_nonzero(err[known] > self.range_deg))
        if above:
            parts.append(f"{above} above {self.range_deg:g} deg (top colour)")
        if n_known:
            parts.append(f"max {np.nanmax(err):.3g} deg")
        self.status.setText(";  ".join(parts))
        self.status.setMinimumWidth(0)
        return True
