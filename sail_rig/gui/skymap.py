"""Polar sky map of a survey's sun directions: radius = boresight angle zeta, angle = azimuth."""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg


def polar_xy(zeta_deg, az_deg) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(zeta_deg, dtype=float)
    a = np.radians(np.asarray(az_deg, dtype=float))
    return z * np.cos(a), z * np.sin(a)


class SkyMap(pg.PlotWidget):
    """Points to do (grey), done (coloured by estimation error once known), current (red ring)."""

    def __init__(self, parent=None, zeta_max_deg: float = 70.0):
        super().__init__(parent, background="w")
        self.setMinimumSize(220, 220)
        pi = self.getPlotItem()
        pi.setTitle("Sky map (radius: boresight angle, deg)")
        pi.setAspectLocked(True)
        pi.hideAxis("left")
        pi.hideAxis("bottom")
        pi.setMouseEnabled(False, False)
        self._grid_items = []
        self.cmap = pg.colormap.get("viridis")
        # 64 quantised colours, brushes made once (a redraw makes no QBrush per point)
        self._lut = [pg.mkBrush(c) for c in self.cmap.map(np.linspace(0, 1, 64), mode="qcolor")]
        self._grey = pg.mkBrush("#bbbbbb")
        self._blue = pg.mkBrush("#1f77b4")
        self.todo = pg.ScatterPlotItem(size=6, pen=pg.mkPen("#999999"), brush=pg.mkBrush(None))
        self.done = pg.ScatterPlotItem(size=8, pen=pg.mkPen("#333333", width=0.5))
        self.current = pg.ScatterPlotItem(size=16, pen=pg.mkPen("#d62728", width=2.5), brush=pg.mkBrush(None))
        for item in (self.todo, self.done, self.current):
            pi.addItem(item)
        self.scale_label = pg.TextItem("", color="#333333", anchor=(0, 1))
        pi.addItem(self.scale_label)
        self.zeta = np.zeros(0)
        self.az = np.zeros(0)
        self.status = np.zeros(0, dtype=np.int8)  # 0 to do, 1 done
        self.error = np.zeros(0)
        self.current_point: int | None = None
        self.reference = "expected"  # what the error is measured against (set by the window)
        self._dirty = True
        self.set_grid(zeta_max_deg)

    def set_grid(self, zeta_max_deg: float) -> None:
        pi = self.getPlotItem()
        for it in self._grid_items:
            pi.removeItem(it)
        self._grid_items = []
        pen = pg.mkPen("#cccccc", width=1)
        step = 10.0
        rings = np.arange(step, zeta_max_deg + 1e-9, step)
        if rings.size == 0 or rings[-1] < zeta_max_deg - 1e-9:
            rings = np.append(rings, zeta_max_deg)
        t = np.linspace(0, 2 * np.pi, 181)
        for r in rings:
            c = pg.PlotCurveItem(r * np.cos(t), r * np.sin(t), pen=pen)
            pi.addItem(c)
            lab = pg.TextItem(f"{r:g}", color="#888888", anchor=(0, 1))
            lab.setPos(r * np.cos(np.radians(105)), r * np.sin(np.radians(105)))
            pi.addItem(lab)
            self._grid_items += [c, lab]
        for az in range(0, 360, 30):
            a = np.radians(az)
            c = pg.PlotCurveItem([0, zeta_max_deg * np.cos(a)], [0, zeta_max_deg * np.sin(a)], pen=pen)
            lab = pg.TextItem(f"{az}°", color="#888888", anchor=(0.5, 0.5))
            lab.setPos(1.08 * zeta_max_deg * np.cos(a), 1.08 * zeta_max_deg * np.sin(a))
            pi.addItem(c)
            pi.addItem(lab)
            self._grid_items += [c, lab]
        lim = zeta_max_deg * 1.15
        pi.setRange(xRange=(-lim, lim), yRange=(-lim, lim), padding=0)
        self.scale_label.setPos(-lim, -lim)

    def set_plan(self, zeta_deg, az_deg, zeta_max_deg: float | None = None) -> None:
        self.zeta = np.asarray(zeta_deg, dtype=float)
        self.az = np.asarray(az_deg, dtype=float)
        self.status = np.zeros(self.zeta.size, dtype=np.int8)
        self.error = np.full(self.zeta.size, np.nan)
        self.current_point = None
        if zeta_max_deg is not None:
            self.set_grid(zeta_max_deg)
        self._dirty = True

    def mark_done(self, point: int, error_deg: float = float("nan")) -> None:
        if 0 <= point < self.status.size:
            self.status[point] = 1
            if np.isfinite(error_deg):
                self.error[point] = error_deg
            self._dirty = True

    def set_current(self, point: int | None) -> None:
        if point != self.current_point:
            self.current_point = point
            self._dirty = True

    def refresh(self) -> bool:
        """Redraw if anything changed (called from the GUI timer)."""
        if not self._dirty:
            return False
        self._dirty = False
        x, y = polar_xy(self.zeta, self.az)
        todo = self.status == 0
        self.todo.setData(x[todo], y[todo])
        done = ~todo
        err = self.error[done]
        known = np.isfinite(err)
        if known.any():
            hi = max(float(np.nanmax(err)), 1e-6)
            level = np.clip(np.nan_to_num(err / hi, nan=0.0) * 63, 0, 63).astype(int)
            brushes = [self._lut[i] if k else self._grey for i, k in zip(level, known)]
            self.scale_label.setText(f"colour: error vs {self.reference}, 0 (dark) .. {hi:.3g} deg (yellow)")
        else:
            brushes = [self._blue] * int(done.sum())
            self.scale_label.setText("done: blue (error not known yet)" if done.any() else "")
        self.done.setData(x[done], y[done], brush=brushes)
        if self.current_point is not None and 0 <= self.current_point < x.size:
            self.current.setData([x[self.current_point]], [y[self.current_point]])
        else:
            self.current.setData([], [])
        return True
