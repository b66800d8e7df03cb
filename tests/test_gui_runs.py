"""Runs that follow one another, and resume in the window (pytest-qt, offscreen)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from gui_fixtures import LONG, interrupted_run, make_window, wait_finished  # noqa: E402,F401
from sail_rig.gui.runs import RunNamer, describe_run, pattern_problem, unit_tag  # noqa: E402
from sail_rig.gui.wording import describe_error, plain  # noqa: E402
from sail_rig.runfile import read_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLASS_NAME = re.compile(r"\b[A-Z][a-z]+[A-Za-z]*(Error|Timeout|Locked|Exception)\b")


def _operator_texts(w):
    """What the operator reads: the status bar and every message."""
    return [w.statusBar().currentMessage()] + [t for _, t in w.messages.lines]


def _clean(texts):
    bad = [t for t in texts if CLASS_NAME.search(t) or "--resume" in t or "--overwrite" in t]
    assert not bad, bad


def test_run_names_from_the_pattern(tmp_path):
    n = RunNamer(tmp_path, "{unit}_{date}_{time}.h5", "SS-330 sim (in-process world, seed 1)")
    t = 1_800_000_000.0
    p = n.next_path(t)
    assert re.fullmatch(r"SS-330-sim_\d{8}_\d{6}\.h5", p.name)
    p.write_bytes(b"")
    q = n.next_path(t)  # the same second: a suffix, never the same file
    assert q != p and q.name == p.stem + "-2.h5"
    assert RunNamer(tmp_path, "fixed", "u").next_path().name == "fixed.h5"
    assert unit_tag("") == "unit" and unit_tag("SN 0423/b") == "SN-0423-b"
    assert "{colour}" in pattern_problem("{colour}.h5") and pattern_problem("a/b.h5")
    assert pattern_problem("{unit}_{n}pts_{date}.h5") == ""


def test_a_second_survey_after_the_first(make_window, qtbot):
    w = make_window(n=20, rings=4)
    assert w.start_survey()
    wait_finished(qtbot, w)
    first = w.run_path
    qtbot.mouseClick(w.survey_panel.start_button, QtCore.Qt.MouseButton.LeftButton)  # again, at once
    qtbot.waitUntil(lambda: w.run_path != first, timeout=LONG)
    wait_finished(qtbot, w)
    second = w.run_path
    assert Path(first).parent == Path(second).parent and first != second
    assert read_run(first).n == 20 and read_run(second).n == 20
    assert not any(lvl == "fault" for lvl, _ in w.messages.lines)
    _clean(_operator_texts(w))
    # both offered in Results and listed in the Runs tab as finished
    assert {first, second} <= set(w.results.recent_paths())
    w.tabs.setCurrentWidget(w.runs)
    states = {e.path.name: e.state for e in w.runs.entries}
    assert states[Path(first).name] == states[Path(second).name] == "finished"
    w.results._recent_chosen(1)  # the newest run, from the list
    assert w.results.path == second and w.results.run.n == 20


def test_resume_an_aborted_run_from_the_window(make_window, qtbot):
    w = make_window(n=30, rings=4)
    assert w.start_survey()
    w.pause_survey()  # holds after the first point
    qtbot.waitUntil(lambda: w.survey_state == "paused", timeout=LONG)
    qtbot.mouseClick(w.abort_button, QtCore.Qt.MouseButton.LeftButton)
    wait_finished(qtbot, w, state="aborted")
    n0 = read_run(w.run_path).n
    assert 1 <= n0 < 30
    sp = w.survey_panel
    assert sp.resumable == w.run_path and sp.resume_button.isEnabled()  # not disabled any more
    w.tabs.setCurrentWidget(w.runs)
    entry = {e.path.name: e for e in w.runs.entries}[Path(w.run_path).name]
    assert entry.state == "interrupted" and entry.resumable
    qtbot.mouseClick(sp.resume_button, QtCore.Qt.MouseButton.LeftButton)
    wait_finished(qtbot, w)
    run = read_run(w.run_path)
    assert sorted(run.extra["point"].tolist()) == list(range(30))  # every point once
    assert np.all(np.diff(run.time) >= 0)  # the modelled clock continued after the first part
    assert not sp.resume_button.isEnabled()
    assert any("resuming" in t for _, t in w.messages.lines)
    _clean(_operator_texts(w))


def test_resume_from_the_runs_tab_a_run_closed_mid_survey(make_window, qtbot, monkeypatch):
    import threading

    import sail_rig.runfile as runfile

    opened_on = []  # which threads read a run file (the survey thread writes it meanwhile)
    real_open = runfile._open_for_read

    def recording_open(path):
        opened_on.append(threading.current_thread().name)
        return real_open(path)
    monkeypatch.setattr(runfile, "_open_for_read", recording_open)
    w1 = make_window(n=30, rings=4)
    assert w1.start_survey()
    w1.pause_survey()
    qtbot.waitUntil(lambda: w1.survey_state == "paused", timeout=LONG)
    path = w1.run_path
    w1.close()  # asks (yes), aborts, closes the file
    assert w1._closed
    w2 = make_window(n=30, rings=4)  # a new window on the same simulated unit (seed 1)
    w2.tabs.setCurrentWidget(w2.runs)
    assert w2.runs.select(path)
    assert w2.runs.resume_button.isEnabled()
    qtbot.mouseClick(w2.runs.resume_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: w2.run_path == path, timeout=LONG)
    wait_finished(qtbot, w2)
    assert sorted(read_run(path).extra["point"].tolist()) == list(range(30))
    assert w2.skymap.state.sum() == 30  # the points recorded before are on the map too
    qtbot.waitUntil(lambda: w2._fill_job is None, timeout=LONG)
    assert np.isfinite(w2.skymap.error).sum() >= 25  # and coloured by their error (estimated in the background)
    # ... from the samples the resume read before its writer reopened the file: no thread but the
    # GUI's and the resume's own reads HDF5 while the survey writes (h5py issue 2019's deadlock)
    assert "gui-fill-resumed" not in opened_on


def test_resume_on_another_simulated_unit_asks_first(make_window, qtbot):
    path, n = interrupted_run(make_window, qtbot, n=20, rings=4, seed=5)
    w2 = make_window(n=20, rings=4)  # seed 1: another unit
    asked = []
    w2.ask_confirm = lambda title, text: asked.append(text) or False  # "no": keep this window's rig
    rig = w2.rig
    assert w2.resume_run(path)
    qtbot.waitUntil(lambda: bool(asked) and w2.runner is None, timeout=LONG)
    assert "another simulated unit" in asked[0] and "seed 5" in asked[0]
    qtbot.waitUntil(lambda: any("not resumed" in t for _, t in w2.messages.lines), timeout=LONG)
    assert w2.rig is rig and read_run(path).n == n  # nothing written, the window's rig kept
    _clean(_operator_texts(w2))


WRITER = textwrap.dedent("""
    import sys, time
    from sail_rig.config import sim_config
    from sail_rig.session import RigOptions, create_run, open_session_rig
    from sequences.plans import ring_survey
    rig = open_session_rig(sim_config(), RigOptions())
    w = create_run(sys.argv[1], rig, ring_survey(n=20, n_rings=4), RigOptions())
    print("holding", flush=True)
    sys.stdin.readline()
    w.close()
    rig.close()
""")


def test_a_run_another_process_writes_is_refused_in_plain_words(make_window, qtbot, tmp_path):
    path = tmp_path / "held.h5"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "holding"
        w = make_window(n=20, rings=4)
        w.tabs.setCurrentWidget(w.runs)
        entry = {e.path.name: e for e in w.runs.entries}["held.h5"]
        assert entry.writer and f"pid {proc.pid}" in entry.writer and not entry.resumable
        w.resume_run(path)  # accepted, then refused off the GUI thread: the lock is another process's
        qtbot.waitUntil(lambda: "in use" in w.statusBar().currentMessage(), timeout=LONG)
        line = w.statusBar().currentMessage()
        assert f"pid {proc.pid}" in line and "Resume" in line
        _clean(_operator_texts(w))
    finally:
        proc.stdin.write("\n")
        proc.stdin.flush()
        proc.wait(20)


def test_plain_words_for_the_core_messages():
    from sail_rig.errors import RunFileError

    e = RunFileError("/tmp/r.h5", "exists already (use --resume to continue it, or choose another name)")
    text = describe_error(e)
    assert "--resume" not in text and "Resume" in text
    assert plain("SensorTimeout at point 5: no reply") == "point 5: no reply"
    assert plain("DeviceError: CRC mismatch") == "CRC mismatch"
    assert not CLASS_NAME.search(describe_error(KeyError("x")))


def test_bad_plan_values_refuse_to_start(make_window, qtbot):
    w = make_window(n=20, rings=4)
    w.survey_panel.n_rings.setText("250")
    assert not w.start_survey()
    qtbot.waitUntil(lambda: "survey not started" in w.statusBar().currentMessage(), timeout=LONG)
    assert "250" in w.statusBar().currentMessage() and w.survey_panel.n_rings.text() == "250"
    w.survey_panel.n_rings.setValue(4)
    w.survey_panel.directory.setText(str(Path(w.survey_panel.directory.text()) / "missing"))
    assert not w.start_survey()
    qtbot.waitUntil(lambda: "does not exist" in w.statusBar().currentMessage(), timeout=LONG)
    assert describe_run(Path("/nonexistent.h5")).state == "unreadable"
