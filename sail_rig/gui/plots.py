"""Plot helpers shared by the panels: label rows that never overlap, and PNG/SVG export."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

EXPORT_FILTER = "PNG image (*.png);;SVG vector image (*.svg)"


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


def export_plot(plot_widget, path) -> Path:
    """Write a pyqtgraph plot (its PlotItem: axes, legend, colour bar) to PNG or SVG by suffix."""
    import pyqtgraph.exporters as ex

    path = Path(path)
    suffix = path.suffix.lower()
    item = plot_widget.getPlotItem() if hasattr(plot_widget, "getPlotItem") else plot_widget
    if suffix == ".svg":
        exporter = ex.SVGExporter(item)
    elif suffix in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"):
        exporter = ex.ImageExporter(item)
        w = int(exporter.params["width"])
        if 0 < w < 1200:  # print quality: at least 1200 px wide, same aspect
            exporter.params["width"] = 1200
    else:
        raise ValueError(f"export to .png or .svg, not '{path.suffix or path.name}'")
    exporter.export(str(path))
    if not path.exists() or path.stat().st_size == 0:
        raise OSError(f"the plot could not be written to {path}")
    return path
