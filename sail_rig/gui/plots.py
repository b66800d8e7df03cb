"""Plot helpers shared by the panels: label rows that never overlap, and PNG/SVG export."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

EXPORT_FILTER = "PNG image (*.png);;SVG vector image (*.svg)"


def plain_axis(axis) -> None:
    """Ticks in the axis's own unit: no SI prefix scaling.  (pyqtgraph 0.14 scales the ticks of a
    unit-less axis spanning 0..1 by 1000 even after ``enableAutoSIPrefix(False)``: "5 .. 45" on a
    0..0.05 deg colour bar.  An empty list of prefix ranges turns the scaling off.)"""
    axis.enableAutoSIPrefix(False)
    axis.setSIPrefixEnableRanges(())
    axis.updateAutoSIPrefix()


def plain_axes(plot_item) -> None:
    for name in ("left", "bottom", "right", "top"):
        plain_axis(plot_item.getAxis(name))


def label_rows(centres: Sequence[float], widths: Sequence[float], gap: float = 3.0) -> list[int]:
    """A row for each label (centre, width; any one unit) so no two labels of a row overlap.

    Greedy colouring of intervals taken by their left edge: optimal for intervals, so the
    number of rows is the largest number of labels over any one point (at most len(centres)).
    """
    c = np.asarray(centres, dtype=float)
    w = np.asarray(widths, dtype=float)
    left = c - w / 2
    right = c + w / 2
    rows = [0] * c.size
    row_right: list[float] = []
    for i in np.argsort(left, kind="stable"):
        for r, edge in enumerate(row_right):
            if left[i] >= edge + gap:
                rows[i] = r
                row_right[r] = right[i]
                break
        else:
            rows[i] = len(row_right)
            row_right.append(right[i])
    return rows


def _export_svg(item, path: Path) -> None:
    """SVG through Qt's own generator: pyqtgraph 0.14's SVG exporter fails on the closed paths Qt 6
    writes ("... L0,0 Z", pyqtgraph issue 3495), so the scene is painted into a QSvgGenerator."""
    from PySide6 import QtCore, QtGui, QtSvg

    src = item.sceneBoundingRect()
    gen = QtSvg.QSvgGenerator()
    gen.setFileName(str(path))
    gen.setSize(src.size().toSize())
    gen.setViewBox(QtCore.QRectF(0, 0, src.width(), src.height()))
    gen.setTitle(path.stem)
    gen.setDescription("sail-rig plot")
    painter = QtGui.QPainter(gen)
    try:
        painter.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        item.scene().render(painter, QtCore.QRectF(0, 0, src.width(), src.height()), src)
    finally:
        painter.end()


def export_plot(plot_widget, path) -> Path:
    """Write a pyqtgraph plot (its PlotItem: axes, legend, colour bar) to PNG or SVG by suffix."""
    import pyqtgraph.exporters as ex

    path = Path(path)
    suffix = path.suffix.lower()
    item = plot_widget.getPlotItem() if hasattr(plot_widget, "getPlotItem") else plot_widget
    if suffix == ".svg":
        _export_svg(item, path)
    elif suffix in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"):
        exporter = ex.ImageExporter(item)
        w = int(exporter.params["width"])
        if 0 < w < 1200:  # print quality: at least 1200 px wide, same aspect
            exporter.params["width"] = 1200
        exporter.export(str(path))
    else:
        raise ValueError(f"export to .png or .svg, not '{path.suffix or path.name}'")
    if not path.exists() or path.stat().st_size == 0:
        raise OSError(f"the plot could not be written to {path}")
    return path
