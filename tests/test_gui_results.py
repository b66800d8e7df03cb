"""Results per file, follow to the newest sample, the sky map of an opened run, the note in the run
file, elapsed and ETA that stop and do not count held time, sample count vs plan point."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from gui_fixtures import LONG, make_window, wait_finished  # noqa: E402,F401
from sail_rig.gui import analysis as an  # noqa: E402
from sail_rig.runfile import read_run  # noqa: E402
from sequences.engine import Event  # noqa: E402


def _two_runs(w, qtbot):
    paths = []
    for note in ("first run: lamp at 3 A", "second run"):
        w.survey_panel.note.setText(note)
        assert w.start_survey()
        wait_finished(qtbot, w)
        paths.append(w.run_path)
    return paths


def test_note_stored_and_results_reset_per_file(make_window, qtbot):
    w = make_window(n=30, rings=4)
    a, b = _two_runs(w, qtbot)
    assert read_run(a).attrs["note"] == "first run: lamp at 3 A" and read_run(b).attrs["note"] == "second run"
    r = w.results
    assert r.open_run(a)
    assert "first run: lamp at 3 A" in r.file_label.text()
    if an.ppe_available():  # the sky map of a run opened in Results is filled
        qtbot.waitUntil(lambda: r.errors is not None and r.skymap.state.sum() == 30, timeout=LONG)
        assert np.isfinite(r.skymap.error).sum() >= 25
        assert r.residual_scatter.getData()[0].size >= 25
    # a calibration made on A, as the Calibrate button leaves it
    outcome = an.CalibrationOutcome(_cal(), np.full(30, 20.0), np.zeros(30), np.full(30, 0.01))
    r.show_outcome(outcome, source="calibrated on A")
    assert "fit to this run" in r.cal_label.text()
    r.show_sample(7, force=True)
    assert r.index == 7
    assert r.open_run(b)
    assert r.outcome is None and r.index == 0  # nothing of A beside B
    assert "fit to this run" not in r.cal_label.text() and "calibrated on A" in r.cal_label.text()
    assert "second run" in r.file_label.text() and "first run" not in r.file_label.text()
    if an.ppe_available():
        qtbot.waitUntil(lambda: r.errors is not None and r._errors_key == (b, id(r.calibration)), timeout=LONG)
        x, y = r.residual_scatter.getData()
        assert x.size >= 25 and not np.allclose(y, 0.01)  # B's residuals, not A's
        assert "on this run: rms" in r.cal_label.text()


def _cal():
    from sail_rig.calibration import PARAM_NAMES, Calibration
    from sail_rig.kinematics import LabParams
    from sail_rig.optics import SensorParams

    return Calibration(sensor=SensorParams(), lab=LabParams(), stderr={k: 1e-5 for k in PARAM_NAMES},
                       correlation=np.eye(12), rms_error_deg=0.002, n_used=30, converged=True, source="A")


def test_follow_moves_to_the_newest_sample(make_window, qtbot):
    w = make_window(realtime=True, n=40, rings=5)
    assert w.start_survey()
    qtbot.waitUntil(lambda: w._n_done >= 2, timeout=LONG)
    r = w.results
    assert r.open_run(w.run_path)
    r.show_sample(0, force=True)
    r.follow.setChecked(True)
    qtbot.waitUntil(lambda: r.run.n >= 4 and r.index == r.run.n - 1, timeout=LONG)
    n = r.run.n
    qtbot.waitUntil(lambda: r.run.n > n, timeout=LONG)  # the survey goes on: follow keeps up
    qtbot.waitUntil(lambda: r.index == r.run.n - 1, timeout=LONG)
    w.abort_all()
    wait_finished(qtbot, w, state="aborted")


def _ev(kind, t, n_done, total=40, **data):
    return Event(kind, None, n_done, total, data, t)


def test_elapsed_stops_at_the_end_and_held_time_is_not_in_the_eta(make_window, qtbot):
    w = make_window()
    t0 = 1_800_000_000.0
    w._n_total = 40
    for ev in (_ev("run_started", t0, 0, todo=40), _ev("state", t0, 0, state="running")):
        w.hub.events.append(ev)
    w._drain_events()
    w._n_done = 10
    elapsed, held, eta = w.timing(now=t0 + 20)
    assert (elapsed, held) == (20, 0) and eta == pytest.approx(30 * 20 / 10)
    w.hub.events.append(_ev("state", t0 + 20, 10, state="paused"))
    w._drain_events()
    elapsed, held, eta_paused = w.timing(now=t0 + 320)  # five minutes held
    assert elapsed == 320 and held == 300 and eta_paused == pytest.approx(eta)  # not inflated
    w.hub.events.append(_ev("state", t0 + 320, 10, state="running"))
    w._drain_events()
    w._n_done = 20
    elapsed, held, eta = w.timing(now=t0 + 340)
    assert held == 300 and eta == pytest.approx(20 * 40 / 20)
    w.hub.events.append(_ev("run_finished", t0 + 350, 22, summary=None))
    w._drain_events()
    for later in (t0 + 400, t0 + 4000):  # elapsed stops when the survey ends
        elapsed, held, eta = w.timing(now=later)
        assert elapsed == 350 and held == 300 and not np.isfinite(eta)


def test_the_live_source_says_sample_count_and_plan_point(make_window, qtbot):
    w = make_window(n=30, rings=4)
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.live.source.text().startswith("survey sample"), timeout=LONG)
    m = re.match(r"survey sample (\d+) of (\d+) \(plan point (\d+)\)", w.live.source.text())
    assert m and int(m.group(2)) == 30 and 1 <= int(m.group(1)) <= 30 and 0 <= int(m.group(3)) < 30
    wait_finished(qtbot, w)
