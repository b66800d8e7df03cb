"""The operator's window on the simulated rig (pytest-qt, offscreen)."""

from __future__ import annotations

import os
import threading

import h5py
import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore, QtGui  # noqa: E402

from gui_fixtures import LONG, make_window, stage_at_rest  # noqa: E402,F401
from sail_rig.gui import analysis  # noqa: E402
from sail_rig.runfile import read_run  # noqa: E402

_stage_at_rest = stage_at_rest


def _path(w):
    return w.run_path


def test_survey_progress_pause_resume_abort(make_window, qtbot):
    w = make_window(realtime=True, n=40, rings=5)
    rig = w.rig
    qtbot.mouseClick(w.survey_panel.start_button, QtCore.Qt.MouseButton.LeftButton)
    # The image plot and the progress bar follow the survey.
    qtbot.waitUntil(lambda: w._n_done >= 2, timeout=LONG)
    qtbot.waitUntil(lambda: w.live.updates > 0 and w.survey_panel.progress.value() >= 2, timeout=LONG)
    x, y = w.live.plot.image_curve.getData()
    assert x.size == 256 and np.nanmax(y) == pytest.approx(1.0)
    assert w.survey_panel.progress.maximum() == 40
    assert "ETA" in w.survey_panel.eta_label.text()
    assert int(w.skymap.state.sum()) >= 2 and w.skymap.state.size == 40

    qtbot.mouseClick(w.survey_panel.pause_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.survey_state == "paused", timeout=LONG)
    assert w.survey_panel.resume_button.isEnabled() and not w.survey_panel.pause_button.isEnabled()
    n_paused = w._n_done
    assert _stage_at_rest(rig)
    qtbot.wait(300)  # paused means paused: nothing recorded meanwhile
    assert w.runner.writer.n_samples == n_paused

    qtbot.mouseClick(w.survey_panel.resume_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w._n_done > n_paused, timeout=LONG)
    # Abort while the table is moving to the next point.
    qtbot.waitUntil(lambda: rig.stage.busy(), timeout=LONG)
    target = np.asarray(rig.stage.commanded_deg()).copy()
    qtbot.mouseClick(w.abort_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    assert w.survey_state == "aborted"
    assert _stage_at_rest(rig)
    assert 0 < w._n_done < 40
    qtbot.waitUntil(lambda: any("ABORT" in t for _, t in w.messages.lines), timeout=LONG)
    run = read_run(_path(w))
    assert run.n == w._n_done and np.all(run.extra["point"] >= 0)
    assert w.stage_panel.move_button.isEnabled()
    del target


def test_finished_run_opens_and_steps(make_window, qtbot):
    w = make_window(realtime=False, n=40, rings=5, fast=False)  # the default simulated rig
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None and w.survey_state == "finished", timeout=LONG)
    assert w._n_done == 40
    qtbot.waitUntil(lambda: w.skymap.state.sum() == 40, timeout=LONG)
    path = _path(w)
    r = w.results
    assert r.open_run(path)
    assert r.run.n == 40 and "40 of 40" in r.file_label.text()
    assert r.slider.maximum() == 39
    shown = []
    for _ in range(3):
        shown.append(r.plot.image_curve.getData()[1].copy())
        qtbot.mouseClick(r.next_button, QtCore.Qt.MouseButton.LeftButton)
    assert r.index == 3
    assert np.allclose(shown[1], analysis.prepare(r.run.image[1]))
    assert not np.allclose(shown[0], shown[1])
    assert "sample 4 of 40" in r.sample_label.text()  # the 4th recorded (index 3)
    r.slider.setValue(39)
    assert r.index == 39 and r.spin.value() == 39
    qtbot.mouseClick(r.next_button, QtCore.Qt.MouseButton.LeftButton)
    assert r.index == 39  # the last sample stays the last
    qtbot.mouseClick(r.prev_button, QtCore.Qt.MouseButton.LeftButton)
    assert r.index == 38
    assert "sim truth" in r.sample_label.text()
    if analysis.ppe_available():  # every estimator's peaks on the image, and its error vs the truth
        shown = [r.sample_table.item(i, 0).text() for i in range(r.sample_table.rowCount())]
        assert "simulator's truth" in r.table_caption.text()
        for m in analysis.methods():
            assert m in shown
            assert r.plot.method_scatter[m].getData()[0].size >= 3
        assert all(r.plot.peak_lines[n].isVisible() for n in ("x1", "x2", "y1", "y2"))
        assert r.plot.model_curve.getData()[1].size == 256


def test_bad_run_file_is_a_message(make_window, qtbot, tmp_path):
    w = make_window()
    bad = tmp_path / "not-a-run.h5"
    bad.write_bytes(b"hello")
    assert not w.results.open_run(bad)
    qtbot.waitUntil(lambda: any("cannot open run file" in t for _, t in w.messages.lines), timeout=LONG)
    assert w.isVisible()


def test_close_mid_survey_leaves_file_consistent(make_window, qtbot):
    w = make_window(realtime=True, n=40, rings=5)
    rig = w.rig
    asked = []
    w.ask_close = lambda: asked.append(1) or False  # first: "no, keep going"
    assert w.start_survey()
    qtbot.waitUntil(lambda: w._n_done >= 1, timeout=LONG)
    w.close()
    assert asked == [1] and w.isVisible() and w.survey_running
    w.ask_close = lambda: asked.append(2) or True
    qtbot.waitUntil(lambda: rig.stage.busy(), timeout=LONG)  # close while moving
    w.close()
    assert asked == [1, 2] and not w.isVisible() and w._closed
    assert _stage_at_rest(rig)
    # the file is closed (a plain reader opens it: not "open for write") and has only complete rows
    with h5py.File(_path(w), "r") as f:
        point = f["samples/point"][...]
        n = point.size
        assert n >= 1 and np.all(point >= 0)
        assert f["samples/image"].shape == (n, 256)
    run = read_run(_path(w))
    assert run.n == n and run.truth is not None and run.truth.sun_vector.shape == (n, 3)


def test_stage_move_and_esc_stop(make_window, qtbot):
    w = make_window(realtime=True)
    rig = w.rig
    sp = w.stage_panel
    qtbot.mouseClick(sp.enable_button, QtCore.Qt.MouseButton.LeftButton)  # moves never turn motors on
    qtbot.waitUntil(lambda: all(st.enabled for st in rig.stage.motor_state()), timeout=LONG)
    sp.targets[1].setValue(170.0)  # ~3 s at 60 deg/s: the Esc arrives on the way even on a loaded machine
    qtbot.mouseClick(sp.move_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: rig.stage.busy(), timeout=LONG)
    qtbot.waitUntil(lambda: sp.actual_labels[1].text() != "-" and float(sp.actual_labels[1].text()) > 1.0,
                    timeout=LONG)
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Escape)
    qtbot.waitUntil(lambda: _stage_at_rest(rig), timeout=LONG)
    y = rig.stage.actual_deg()[1]
    assert 1.0 < y < 169.0  # stopped on the way
    # Jog, then abort with F12 while the jog runs.
    sp.step.setValue(90.0)  # the largest jog: 1.5 s on the way
    qtbot.mouseClick(sp._jog_buttons[1], QtCore.Qt.MouseButton.LeftButton)  # axis X, +
    qtbot.waitUntil(lambda: rig.stage.busy(), timeout=LONG)
    qtbot.keyClick(w, QtCore.Qt.Key.Key_F12)
    qtbot.waitUntil(lambda: _stage_at_rest(rig), timeout=LONG)
    assert rig.stage.actual_deg()[0] < 89.0  # aborted on the way
    qtbot.waitUntil(lambda: any("ABORT" in t for _, t in w.messages.lines), timeout=LONG)
    assert "Esc" in sp.stop_button.toolTip() and "F12" in w.abort_button.toolTip()
    # A move outside the software limits is refused with a message, nothing moves.
    w.move_to([0.0, 500.0, 0.0])
    qtbot.waitUntil(lambda: any("limit" in t.lower() for lvl, t in w.messages.lines if lvl == "fault"),
                    timeout=LONG)


def test_fault_does_not_freeze_or_close_the_window(make_window, qtbot):
    """Sensor errors mid-survey: retries, a spell of no answer (suspension, then on again), then
    errors that do not clear (the survey fails); the window shows it all as it happens and stays usable."""
    from drivers.errors import DeviceError, DeviceTimeout

    w = make_window(realtime=False, n=40, rings=5)
    rig = w.rig
    orig = rig.sensor.capture
    calls = []

    def capture():
        if threading.current_thread().name != "gui-survey":
            return orig()  # live captures before the survey starts
        calls.append(1)
        k = len(calls)
        if k in (6, 7) or k >= 30:
            raise DeviceError("CRC mismatch in the capture reply")
        if 12 <= k <= 20:
            raise DeviceTimeout("no reply from the sensor")
        return orig()

    rig.sensor.capture = capture
    rig.sensor.holds_frame = False  # the faults are injected into capture(): no split measure/read
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    levels = [lvl for lvl, _ in w.messages.lines]
    assert "retry" in levels and "suspended" in levels
    assert any("condition cleared" in t for _, t in w.messages.lines)
    assert w.survey_state == "failed"
    assert any(lvl == "fault" and "survey stopped" in t for lvl, t in w.messages.lines)
    assert "Messages (" in w.tabs.tabText(w.tabs.indexOf(w.messages))
    assert w.isVisible() and w.timer.isActive()
    n = len(w.tick_times)
    qtbot.waitUntil(lambda: len(w.tick_times) > n + 3, timeout=LONG)  # still redrawing
    run = read_run(_path(w))
    # captures 1-5, 8 (after two retries), 9-11, 22-29 (21 cleared the suspension; the point is taken afresh)
    assert run.n == 17
    assert int(run.extra["retries"].max()) >= 2
    assert w.survey_panel.start_button.isEnabled()


def test_screenshot_not_blank(make_window, qtbot, tmp_path):
    w = make_window(realtime=False)
    qtbot.waitUntil(lambda: w.live.updates > 0, timeout=LONG)  # a live frame arrived
    path = tmp_path / "main_window.png"
    assert w.grab().save(str(path))
    img = QtGui.QImage(str(path))
    assert img.width() > 800 and img.height() > 500
    img = img.convertToFormat(QtGui.QImage.Format.Format_RGB32)
    ptr = img.constBits()
    a = np.frombuffer(ptr, dtype=np.uint8, count=img.sizeInBytes()).reshape(img.height(), img.bytesPerLine())
    px = a[:, : img.width() * 4].reshape(img.height(), img.width(), 4)[..., :3]
    colours = np.unique(px[::4, ::4].reshape(-1, 3), axis=0)
    assert colours.shape[0] > 20  # text, plots, the red abort button: not one flat colour
    red = (px[..., 2] > 150) & (px[..., 1] < 60) & (px[..., 0] < 60)  # BGRA in memory: the abort button
    assert red.sum() > 1000


def test_ctrl_c_closes_cleanly(make_window, qtbot):
    """SIGINT in the terminal: the window closes without asking, the survey is aborted, the stage stopped."""
    import signal

    from sail_rig.commands.gui import install_sigint

    w = make_window(realtime=True, n=40, rings=5)
    rig = w.rig
    w.ask_close = lambda: pytest.fail("Ctrl-C must not ask")
    old = signal.getsignal(signal.SIGINT)
    try:
        install_sigint(QtCore.QCoreApplication.instance(), w)
        assert w.start_survey()
        qtbot.waitUntil(lambda: w._n_done >= 1 and rig.stage.busy(), timeout=LONG)
        os.kill(os.getpid(), signal.SIGINT)
        qtbot.waitUntil(lambda: w._closed, timeout=LONG)
    finally:
        signal.signal(signal.SIGINT, old)
    assert _stage_at_rest(rig)
    with h5py.File(_path(w), "r") as f:  # closed and consistent
        assert np.all(f["samples/point"][...] >= 0)


@pytest.mark.skipif(not analysis.ppe_available(), reason=analysis.PPE_MISSING or "ppe missing")
def test_live_estimate_peaks_model_and_sky_map_errors(make_window, qtbot):
    w = make_window(realtime=False, n=40, rings=5)
    qtbot.waitUntil(lambda: w.live.updates > 0, timeout=LONG)
    assert w.live.method.isEnabled() and w.live.method.currentText() == "nlsq"
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    qtbot.waitUntil(lambda: np.isfinite(w.skymap.error).sum() >= 35, timeout=LONG)
    # errors against the simulator's truth, with nominal (uncalibrated) parameters: well under 5 deg
    assert np.nanmax(w.skymap.error) < 5.0
    assert "error vs sim truth" in w.skymap.getPlotItem().titleLabel.text
    qtbot.waitUntil(lambda: w.hub.analysis is not None and w.hub.analysis.point is None
                    and w.hub.analysis.valid, timeout=LONG)  # the live view resumed
    qtbot.waitUntil(lambda: w.live.labels["estimated"].text().startswith("zeta"), timeout=LONG)
    lines = w.live.plot.peak_lines
    assert all(lines[n].isVisible() for n in ("x1", "x2", "y1", "y2"))
    a = w.hub.analysis
    assert a.model is not None and np.corrcoef(a.model, a.prepared)[0, 1] > 0.9
    assert "vs sim truth" in w.live.labels["error"].text()
    assert "nominal mounting" in w.live.labels["expected"].text()
    # another estimator is used from the next frame on
    w.live.method.setCurrentText("centroid")
    qtbot.waitUntil(lambda: w.hub.analysis.method == "centroid", timeout=LONG)


@pytest.mark.skipif(not (analysis.ppe_available() and analysis.calibration_available()),
                    reason=analysis.CALIBRATION_MISSING or analysis.PPE_MISSING or "missing")
def test_calibrate_from_the_results_tab(make_window, qtbot, tmp_path):
    w = make_window(realtime=False, n=60, rings=5)
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None and w.survey_state == "finished", timeout=LONG)
    r = w.results
    assert r.open_run(_path(w))
    qtbot.mouseClick(r.calibrate_button, QtCore.Qt.MouseButton.LeftButton)
    assert r.calibrating
    qtbot.waitUntil(lambda: not r.calibrating, timeout=120_000)
    assert r.table.rowCount() == 12
    assert r.table.item(0, 0).text() == "h" and r.table.item(0, 2).text().startswith("±")
    cal = r.estimator.calibration
    assert cal is not None and cal.rms_error_deg < 0.05
    x, y = r.residual_scatter.getData()
    assert x.size >= 50 and np.all(y >= 0)
    assert w.estimator.calibration is cal  # the live view uses it
    qtbot.waitUntil(lambda: "calibration)" in w.live.labels["expected"].text(), timeout=LONG)
    # save and load it back
    path = tmp_path / "cal.json"
    analysis.save_calibration(cal, path)
    assert r.load_calibration(path)


def test_a_run_closed_mid_survey_resumes_on_the_command_line(make_window, qtbot, capsys):
    from sail_rig.cli import main

    w = make_window(realtime=False, n=40, rings=5)
    assert w.start_survey()
    w.pause_survey()  # takes effect after the first point
    qtbot.waitUntil(lambda: w.survey_state == "paused", timeout=LONG)
    w.close()
    assert w._closed
    n_before = read_run(_path(w)).n
    assert 1 <= n_before < 40
    assert main(["survey", "--resume", _path(w), "--quiet"]) == 0
    run = read_run(_path(w))
    assert run.n == 40 and sorted(run.extra["point"].tolist()) == list(range(40))
    assert "resuming" in capsys.readouterr().out


def test_esc_during_a_survey_stops_the_table_and_leaves_the_survey_to_resume(make_window, qtbot):
    """Esc stops the table only: the survey is not ended (it holds at its point, stage at rest),
    and Resume goes on from there, recording no point twice."""
    w = make_window(realtime=True, n=40, rings=5)
    rig = w.rig
    assert w.start_survey()
    qtbot.waitUntil(lambda: w._n_done >= 1 and rig.stage.busy(), timeout=LONG)
    w.activateWindow()
    qtbot.keyClick(w, QtCore.Qt.Key.Key_Escape)
    qtbot.waitUntil(lambda: w.survey_state == "paused", timeout=LONG)
    qtbot.waitUntil(lambda: _stage_at_rest(rig), timeout=LONG)
    assert w.survey_running and w.runner is not None  # not ended
    n_held = w._n_done
    qtbot.wait(300)
    assert w._n_done == n_held and w.survey_state == "paused"
    assert not any("aborted" in t for _, t in w.messages.lines)
    assert w.survey_panel.resume_button.isEnabled() and w.survey_panel.abort_button.isEnabled()
    qtbot.mouseClick(w.survey_panel.resume_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w._n_done >= n_held + 1, timeout=LONG)
    assert w.survey_state == "running"
    qtbot.mouseClick(w.abort_button, QtCore.Qt.MouseButton.LeftButton)  # only ABORT / Abort survey end it
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    assert w.survey_state == "aborted"
    run = read_run(_path(w))
    points = run.extra["point"].tolist()
    assert len(points) == len(set(points)) == w._n_done >= n_held + 1
    w.tabs.setCurrentWidget(w.messages)
    assert w.tabs.tabText(w.tabs.indexOf(w.messages)) == "Messages"
