"""The window's plots: peak labels that never overlap, the legend off the data, the raw-counts view,
the sky map's colour range, text that is not clipped, export and copy (pytest-qt, offscreen)."""

from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore, QtGui, QtWidgets  # noqa: E402

from gui_fixtures import LONG, make_window, wait_finished  # noqa: E402,F401
from sail_rig.gui import analysis as an  # noqa: E402
from sail_rig.gui.image_panel import ImagePlot, LiveImagePanel  # noqa: E402
from sail_rig.gui.plots import label_rows  # noqa: E402
from sail_rig.gui.skymap import SkyMap, nice_ceiling  # noqa: E402


def _no_overlap(rects) -> bool:
    rs = list(rects.values())
    return all(not a.intersects(b) for a, b in itertools.combinations(rs, 2))


def test_label_rows_is_optimal_for_intervals():
    # four labels on one spot need four rows; spread out, one row; a chain needs two
    assert sorted(label_rows([0, 0, 0, 0], [10] * 4)) == [0, 1, 2, 3]
    assert label_rows([0, 20, 40, 60], [10] * 4) == [0, 0, 0, 0]
    rows = label_rows([0, 8, 16, 24], [10] * 4, gap=0)
    assert max(rows) == 1 and rows[0] != rows[1] and rows[1] != rows[2]


@pytest.mark.parametrize("width", [320, 900])
def test_peak_labels_do_not_overlap_at_any_separation(qtbot, width):
    plot = ImagePlot(title="t")
    qtbot.addWidget(plot)
    plot.resize(width, 320)
    plot.show()
    qtbot.waitExposed(plot)
    plot.set_image(np.zeros(256))
    rng = np.random.default_rng(4)
    cases = [[10.0, 10.5, 11.0, 11.2], [0.0, 0.0, 0.0, 0.0], [-128.0, -127.5, 127.0, 127.9],
             [-40.0, 40.0, -39.0, 41.0], [5.0, 5.0, 30.0, 30.0]]
    cases += [list(rng.uniform(-20, 20, 4)) for _ in range(30)]  # often within a label's width
    for peaks in cases:
        plot.set_peaks(peaks)
        QtWidgets.QApplication.processEvents()
        rects = plot.label_rects()
        assert len(rects) == 4, peaks
        assert _no_overlap(rects), (peaks, {k: r.getCoords() for k, r in rects.items()})
        view = plot.getPlotItem().getViewBox().sceneBoundingRect()
        for r in rects.values():  # inside the plot area, not cut at its edges
            assert view.adjusted(-1, -1, 1, 1).contains(r), (peaks, r, view)
    # after a zoom too (the labels follow the view)
    plot.getPlotItem().getViewBox().setXRange(0, 20, padding=0)
    plot.set_peaks([10.0, 10.5, 11.0, 11.2])
    QtWidgets.QApplication.processEvents()
    assert len(plot.label_rects()) == 4 and _no_overlap(plot.label_rects())


def test_labels_stay_above_the_data_and_legend_below_the_axes(qtbot):
    plot = ImagePlot(title="t")
    qtbot.addWidget(plot)
    plot.resize(800, 400)
    plot.show()
    qtbot.waitExposed(plot)
    y = np.zeros(256)
    y[[138, 150]] = 1.0
    plot.set_image(y)
    plot.set_peaks([10.0, 22.0, 40.0, 60.0])
    QtWidgets.QApplication.processEvents()
    vb = plot.getPlotItem().getViewBox()
    top_of_data = vb.mapViewToScene(QtCore.QPointF(0, 1.0)).y()
    for r in plot.label_rects().values():  # one row of labels: above the highest data point
        assert r.bottom() <= top_of_data + 1
    assert not plot.legend.sceneBoundingRect().intersects(vb.sceneBoundingRect())


def _analysis(image, exposure=1234.0, **kw):
    est = an.Estimator()
    return est.analyse(image, np.zeros(3), None, None, exposure=exposure, **kw)


def test_raw_counts_view_shows_counts_exposure_and_saturation(qtbot):
    from sail_rig.optics import SensorParams, render, sun_from_angles

    panel = LiveImagePanel()
    qtbot.addWidget(panel)
    panel.resize(900, 600)
    panel.show()
    s0 = sun_from_angles(np.radians(20.0), np.radians(30.0))
    img = np.clip(render(SensorParams(), s0, np.random.default_rng(1)) * 3000 + 100, 0, 4095).astype(np.uint16)
    panel.show_analysis(_analysis(img))
    x, y = panel.plot.image_curve.getData()
    assert np.nanmax(y) == pytest.approx(1.0)  # normalised
    panel.mode.setCurrentText("raw counts")
    x, y = panel.plot.image_curve.getData()
    assert np.array_equal(y, img.astype(float))  # the counts as read
    assert panel.plot.saturation_line.isVisible() and panel.plot.saturation_line.value() == 4095
    (_, _), (y0, y1) = panel.plot.getPlotItem().getViewBox().viewRange()
    assert y0 < 0 and y1 > 4095  # the whole 12-bit range
    text = panel.labels["counts"].text()
    assert "exposure 1234" in text and "of 4095" in text and "not saturated" in text
    # a saturated frame: flagged, and the estimator's reason shown
    sat = img.copy()
    top = int(np.argmax(sat))
    sat[top - 3: top + 4] = 4095
    a = _analysis(sat, exposure=99999.0)
    panel.show_analysis(a)
    assert "SATURATED: 7 pixels at 4095" in panel.labels["counts"].text()
    if an.ppe_available() and not a.valid:
        assert a.reason in panel.labels["estimated"].text() and "invalid" in panel.labels["estimated"].text()
        assert a.reason in panel.plot.status_text.toPlainText()


def test_invalid_frame_shows_the_estimators_reason(qtbot):
    panel = LiveImagePanel()
    qtbot.addWidget(panel)
    dark = np.full(256, 120, dtype=np.uint16)
    a = _analysis(dark)
    panel.show_analysis(a)
    if an.ppe_available():
        assert not a.valid and a.reason
        assert panel.labels["estimated"].text().endswith(a.reason)


def test_sky_map_colour_range_fixed_and_auto(qtbot):
    m = SkyMap()
    qtbot.addWidget(m)
    m.set_plan([10, 20, 30, 40], [0, 90, 180, 270], 45)
    assert m.auto_range and m.range_deg == 0.1
    m.mark_done(0, 0.05)
    m.mark_done(1, 0.37)
    m.refresh()
    assert m.range_deg == 0.1  # auto: kept while the survey runs, colours keep their meaning
    assert m.levels(np.array([0.05]))[0] == 31 and m.levels(np.array([0.37]))[0] == 63
    assert "1 above 0.1 deg" in m.status_text
    m.fit_range()  # the survey ended
    assert m.range_deg == 0.5 == nice_ceiling(np.percentile([0.05, 0.37], 95))
    assert "0 to 0.5 deg (auto" in m.getPlotItem().titleLabel.text
    assert m.colour_bar.levels() == (0.0, 0.5)
    m.set_range(0.2)
    m.fit_range()
    assert m.range_deg == 0.2 and not m.auto_range and "(fixed)" in m.getPlotItem().titleLabel.text
    with pytest.raises(ValueError):
        m.set_range(float("nan"))
    # auto during a survey: fitted once at the 10th error known, then kept to the end
    m.set_range(None)
    m.set_plan(np.full(40, 30.0), np.arange(40) * 9.0, 45)
    for i in range(9):
        m.mark_done(i, 1.3)
        assert not m.fit_early()
    m.mark_done(9, 1.3)
    assert m.fit_early() and m.range_deg == 2.0
    for i in range(10, 40):
        m.mark_done(i, 7.0)
        assert not m.fit_early()
    assert m.range_deg == 2.0  # the colours keep their meaning to the end of the survey
    m.fit_range()
    assert m.range_deg == 10.0
    assert [nice_ceiling(v) for v in (0.03, 0.1, 0.11, 4.2, 7.0)] == [0.05, 0.1, 0.2, 5.0, 10.0]


def _fits(table: QtWidgets.QTableWidget) -> list[str]:
    """Cells and headers whose text is wider than their column (what the eye sees as clipped)."""
    bad = []
    fm_cell = QtGui.QFontMetrics(table.font())
    fm_head = QtGui.QFontMetrics(table.horizontalHeader().font())
    for c in range(table.columnCount()):
        w = table.columnWidth(c)
        head = table.horizontalHeaderItem(c).text()
        if fm_head.horizontalAdvance(head) + 8 > w:
            bad.append(f"header {head!r} in {w} px")
        for r in range(table.rowCount()):
            it = table.item(r, c)
            if it is not None and fm_cell.horizontalAdvance(it.text()) + 6 > w:
                bad.append(f"{it.text()!r} in {w} px")
    total = sum(table.columnWidth(c) for c in range(table.columnCount()))
    if total > table.viewport().width() + 1:
        bad.append(f"columns {total} px in a {table.viewport().width()} px table")
    return bad


def _calibration():
    from sail_rig.calibration import PARAM_NAMES, Calibration
    from sail_rig.kinematics import LabParams
    from sail_rig.optics import SensorParams

    return Calibration(sensor=SensorParams(), lab=LabParams(), stderr={k: 1.234e-5 for k in PARAM_NAMES},
                       correlation=np.eye(12), rms_error_deg=0.0012, n_used=40, converged=True, source="test")


def test_results_text_not_clipped_at_the_default_size(make_window, qtbot):
    w = make_window(n=40, rings=5)
    assert w.size().width() >= 1400
    assert w.start_survey()
    wait_finished(qtbot, w)
    r = w.results
    w.tabs.setCurrentWidget(r)
    assert r.open_run(w.run_path)
    r.set_calibration(_calibration(), "a test calibration")
    r.show_sample(5, force=True)
    QtWidgets.QApplication.processEvents()
    qtbot.waitUntil(lambda: r.sample_table.rowCount() >= 4 and r.sample_table.viewport().width() > 0,
                    timeout=LONG)
    assert _fits(r.sample_table) == []
    assert _fits(r.table) == []
    for lab in (r.sample_label, r.cal_label, r.file_label):  # wrapped labels: all lines shown
        assert lab.height() >= lab.heightForWidth(lab.width()), lab.text()
    units = {r.table.item(i, 0).text(): r.table.item(i, 3).text() for i in range(r.table.rowCount())}
    assert units["rho_x"] == "µm" and units["r1_x"] == "mrad" and units["psi"] == "mrad"  # never "um", "1e-3"
    psi = float(r.table.item(3, 1).text())
    assert psi == pytest.approx(-790.0)  # Table 1's -0.790 rad, in the unit of the report and terminal


def test_export_and_copy(make_window, qtbot, tmp_path):
    w = make_window(n=40, rings=5)
    qtbot.waitUntil(lambda: w.live.updates > 0, timeout=LONG)
    for which in ("live", "skymap"):
        for suffix in (".png", ".svg"):
            p = tmp_path / f"{which}{suffix}"
            assert w.export_plot(which, p)
            data = p.read_bytes()
            if suffix == ".png":
                img = QtGui.QImage(str(p))
                assert img.width() >= 1200 and img.height() > 100
            else:
                assert b"<svg" in data[:2000]
                from PySide6 import QtSvg

                r = QtSvg.QSvgRenderer(str(p))  # a valid SVG that draws the plot
                assert r.isValid()
                img = QtGui.QImage(400, 300, QtGui.QImage.Format.Format_RGB32)
                img.fill(QtGui.QColor("white"))
                painter = QtGui.QPainter(img)
                r.render(painter)
                painter.end()
                assert img.pixelColor(200, 150) != QtGui.QColor("white") or any(
                    img.pixelColor(x, y) != QtGui.QColor("white") for x in range(0, 400, 7) for y in range(0, 300, 7))
    assert not w.export_plot("live", tmp_path / "x.pdf")
    qtbot.waitUntil(lambda: any("png or .svg" in t for _, t in w.messages.lines), timeout=LONG)
    assert w.start_survey()
    wait_finished(qtbot, w)
    r = w.results
    assert r.open_run(w.run_path)
    r.copy_sample_table()
    text = QtWidgets.QApplication.clipboard().text()
    lines = text.strip().splitlines()
    assert lines[0].startswith("# ") and lines[1].split("\t")[:3] == ["estimator", "x1 (px)", "x2 (px)"]
    assert len(lines) == 2 + r.sample_table.rowCount()
    assert all(len(line.split("\t")) == len(lines[1].split("\t")) for line in lines[1:])
