"""The window with the bring-up and tour work (issue 16, phase 2): the pre-flight before Start,
resume through ``reference.plan_resume``, the plan from the table's position and limits (the
survey command's own function), the order choice and planned duration, resume on the rig a run
file names, the note edited later, motors off letting the reference lapse, the Results sky map's
room, live retry and suspension totals (pytest-qt, offscreen; every wait is on a condition)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from gui_fixtures import FAST, LONG, interrupted_run, make_window, temp_settings, wait_finished  # noqa: E402,F401
from sail_rig.config import AxisConfig, sim_config  # noqa: E402
from sail_rig.gui.survey_panel import fmt_duration  # noqa: E402
from sail_rig.rig import open_rig  # noqa: E402
from sail_rig.runfile import read_run  # noqa: E402
from sail_rig.session import plan_estimate, ring_plan  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLASS_NAME = re.compile(r"\b[A-Z][a-z]+[A-Za-z]*(Error|Timeout|Locked|Exception|Refused|Lost)\b")


def _box(w) -> str:
    """What the Survey box's check list says (its rich text as read)."""
    import html

    return html.unescape(re.sub(r"<[^>]+>", " ", w.survey_panel.checks_label.text()))


def _texts(w):
    return [w.statusBar().currentMessage(), _box(w)] + [t for _, t in w.messages.lines]


def _plain(texts):
    bad = [t for t in texts if CLASS_NAME.search(t) or "--" in t.replace("—", "") or "sail-rig stage" in t]
    assert not bad, bad


def _rig(fast=True, realtime=False, enable_on_connect=True, axes=None, **kw):
    cfg = sim_config()
    if fast:
        cfg = dataclasses.replace(cfg, sim=FAST)
    stage = dataclasses.replace(cfg.stage, enable_on_connect=enable_on_connect, **({"axes": axes} if axes else {}))
    return open_rig(dataclasses.replace(cfg, stage=stage), realtime=realtime, **kw)


def _power_cycle_at_move(rig, k: int):
    """The controller loses power just after the survey's ``k``-th move has started (an injected fault)."""
    stage, orig = rig.stage, rig.stage.move
    calls = []

    def move(target):
        status = orig(target)
        calls.append(1)
        if len(calls) == k:
            stage.power_cycle()
        return status
    stage.move = move
    return calls


def _motors(w, pred) -> bool:
    """Every axis as the Stage box shows it satisfies ``pred`` (False before the first read)."""
    st = w.stage_panel.motor_states
    return bool(st) and all(pred(s) for s in st)


def _h5_count(directory) -> int:
    return len(list(Path(directory).glob("*.h5")))


# ------------------------------------------------------------------ 1. the pre-flight before Start
def test_start_refused_by_failed_checks_says_what_to_click_and_moves_nothing(make_window, qtbot, tmp_path):
    w = make_window(n=20, rings=4, rig=_rig(enable_on_connect=False))
    rig = w.rig
    rig.stage.enable()
    rig.stage.power_cycle()  # the controller lost power: motors off, positions lost
    qtbot.waitUntil(lambda: _motors(w, lambda s: s.position_lost), timeout=LONG)
    commanded = np.asarray(rig.stage.commanded_deg()).copy()
    n_files = _h5_count(tmp_path)
    assert w.start_survey()  # accepted: the checks run off the GUI thread
    assert w.survey_state == "checking" and not w.survey_panel.start_button.isEnabled()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    box = _box(w)
    assert w.survey_panel.checks_label.isVisible() and "2 pre-flight checks failed" in box
    assert "stage motors" in box and "click Motors on in the Stage box" in box
    assert "stage reference" in box and "click Home in the Stage box" in box
    assert "sail-rig" not in box and "`" not in box  # the command line's hints became buttons
    assert _h5_count(tmp_path) == n_files  # no run file written
    np.testing.assert_array_equal(rig.stage.commanded_deg(), commanded)  # nothing moved
    assert w.survey_panel.start_button.isEnabled() and w.stage_panel.home_button.isEnabled()
    bar = w.survey_panel.progress
    assert (bar.value(), bar.maximum()) == (0, 20)  # the N field's points, not the default 400
    assert any(lvl == "fault" and "pre-flight failed: stage motors" in t for lvl, t in w.messages.lines)
    _plain(_texts(w))
    # what the box says to do is enough: Motors on, Home, Start
    w.motors_on()
    qtbot.waitUntil(lambda: _motors(w, lambda s: s.enabled), timeout=LONG)
    w.home()
    qtbot.waitUntil(lambda: _motors(w, lambda s: s.referenced), timeout=LONG)
    assert w.start_survey()
    wait_finished(qtbot, w)
    assert not w.survey_panel.checks_label.isVisible() and read_run(w.run_path).n == 20


def test_checks_run_off_the_gui_thread(make_window, qtbot):
    """A sensor slow to answer the pre-flight capture does not stop the window's redraws."""
    import threading

    w = make_window(n=20, rings=4)
    rig = w.rig
    orig = rig.sensor.capture
    gate = threading.Event()
    seen = {}

    def capture():
        if threading.current_thread().name == "gui-survey-start" and not gate.is_set():
            seen["thread"] = threading.current_thread().name
            gate.wait(20)  # the sensor answers when the test says so (a slow line)
        return orig()
    rig.sensor.capture = capture
    assert w.start_survey()
    qtbot.waitUntil(lambda: "thread" in seen, timeout=LONG)
    n = len(w.tick_times)
    qtbot.waitUntil(lambda: len(w.tick_times) >= n + 10, timeout=LONG)  # the GUI timer kept ticking
    assert w.survey_state == "checking" and "checking the rig" in w.survey_panel.eta_label.text()
    assert w.stage_panel.stop_button.isEnabled() and w.abort_button.isEnabled()
    gate.set()
    wait_finished(qtbot, w)
    assert read_run(w.run_path).n == 20


def test_abort_during_the_checks_starts_nothing(make_window, qtbot, tmp_path):
    import threading

    w = make_window(n=20, rings=4)
    orig = w.rig.sensor.capture
    gate = threading.Event()
    waiting = threading.Event()

    def capture():
        if threading.current_thread().name == "gui-survey-start":
            waiting.set()
            gate.wait(20)
        return orig()
    w.rig.sensor.capture = capture
    n_files = _h5_count(tmp_path)
    assert w.start_survey()
    qtbot.waitUntil(waiting.is_set, timeout=LONG)
    w.abort_all()
    gate.set()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    assert "aborted before the first move" in _box(w)
    assert _h5_count(tmp_path) == n_files and w.survey_panel.start_button.isEnabled()


def test_a_sensor_that_does_not_answer_is_a_failed_check(make_window, qtbot, tmp_path):
    w = make_window(n=20, rings=4, rig=_rig(wire="pty"))
    qtbot.waitUntil(lambda: w.live.updates > 0, timeout=LONG)
    w.monitor.live.clear()
    with w.monitor.sensor_lock:
        w.rig.servers[1].stop()  # the sensor's line goes dead
    n_files = _h5_count(tmp_path)
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    text = _box(w)
    assert "sensor link" in text and "check the sensor's cable and power" in text
    assert _h5_count(tmp_path) == n_files
    assert np.allclose(w.rig.stage.commanded_deg(), 0.0)  # the table did not move to the first point


# ------------------------------------------------------------------ 2. resume after lost positions
def test_resume_after_a_power_cycle_homes_first_when_told(make_window, qtbot):
    w = make_window(n=24, rings=4, rig=_rig())
    rig = w.rig
    w.survey_panel.home_first.setChecked(True)
    _power_cycle_at_move(rig, 9)
    assert w.start_survey()
    wait_finished(qtbot, w, state="failed")
    path = w.run_path
    run = read_run(path)
    assert 5 <= run.n < 24 and run.attrs["stage_reference"] == "home"
    assert json.loads(run.attrs["stage_positions_lost"])["message"].startswith("positions lost")
    assert w.survey_panel.resumable == path
    # no answer: nothing moves, the file is unchanged
    asked = []
    w.ask_choice = lambda title, text, choices: asked.append((text, list(choices))) or None
    commanded = np.asarray(rig.stage.commanded_deg()).copy()
    assert w.resume_run(path)
    qtbot.waitUntil(lambda: bool(asked) and w.runner is None, timeout=LONG)
    text, choices = asked[0]
    assert choices == ["Home and resume", "Assume referenced…"]
    assert "Positions may be lost" in text and "count from the stage's home" in text and "Nothing has moved" in text
    qtbot.waitUntil(lambda: any("not resumed" in t for _, t in w.messages.lines), timeout=LONG)
    np.testing.assert_array_equal(rig.stage.commanded_deg(), commanded)
    assert read_run(path).n == run.n and w.survey_panel.resume_button.isEnabled()
    # "Home and resume": homed, then every point once, at its target in the homed frame
    w.ask_choice = lambda title, text, choices: "Home and resume"
    assert w.resume_run(path)
    wait_finished(qtbot, w)
    done = read_run(path)
    assert sorted(done.extra["point"].tolist()) == list(range(24))
    from sail_rig.session import read_resume_info

    targets = read_resume_info(path).plan.targets_deg()[done.extra["point"]]
    assert np.max(np.abs(done.joints_deg - targets)) < 0.05
    assert done.attrs["stage_positions_lost"] == ""
    assert json.loads(done.attrs["stage_rereferenced"])["how"] == "homed (Home and resume)"
    assert any("homing every axis" in t for _, t in w.messages.lines)
    _plain([t for _, t in w.messages.lines])


def test_resume_of_a_run_counted_from_power_up_needs_the_operators_word(make_window, qtbot):
    w = make_window(n=20, rings=4, rig=_rig())
    rig = w.rig
    w.motors_on()
    qtbot.waitUntil(lambda: _motors(w, lambda s: s.enabled), timeout=LONG)
    w.motors_off()  # motors off: the reference lapses
    qtbot.waitUntil(lambda: _motors(w, lambda s: not (s.enabled or s.referenced)), timeout=LONG)
    _power_cycle_at_move(rig, 8)
    assert w.start_survey()
    wait_finished(qtbot, w, state="failed")
    path = w.run_path
    assert read_run(path).attrs["stage_reference"] == "power-up"
    assert any("pre-flight: stage reference: not referenced" in t for _, t in w.messages.lines)
    # What the operator's word affirms, made true: the table stands where the run's positions count
    # from (the simulated controller's count is put back on the true angles; without this the next
    # moves go to the wrong angles, as they would on a real table).
    rig.stage.zero[:] = 0.0
    asked, confirmed = [], []
    w.ask_choice = lambda title, text, choices: asked.append((text, list(choices))) or "Assume referenced…"
    w.ask_confirm = lambda title, text: confirmed.append(text) or True
    assert w.resume_run(path)
    wait_finished(qtbot, w)
    text, choices = asked[0]
    assert choices == ["Assume referenced…"]  # a home cannot bring a power-up frame back
    assert "a home cannot bring that frame back" in text
    assert "your word" in confirmed[0] and "two frames" in confirmed[0]
    done = read_run(path)
    assert sorted(done.extra["point"].tolist()) == list(range(20))
    assert json.loads(done.attrs["stage_rereferenced"])["how"].startswith("Assume referenced")


# ------------------------------------------------------------------ 3. the plan, the order, the duration
Y_LIMITED = (AxisConfig("X", 1), AxisConfig("Y", 2, lo_deg=-50.0, hi_deg=50.0), AxisConfig("Z", 3, lo_deg=-100.0,
                                                                                         hi_deg=100.0))


def test_the_plan_starts_where_the_table_stands_within_its_limits_as_the_cli_plans(make_window, qtbot):
    w = make_window(n=40, rings=5, rig=_rig(axes=Y_LIMITED))
    w.survey_panel.zeta_max.setValue(45.0)
    w.motors_on()
    qtbot.waitUntil(lambda: _motors(w, lambda s: s.enabled), timeout=LONG)
    w.move_to([0.0, 12.5, -30.0])
    qtbot.waitUntil(lambda: w.hub.joints_deg is not None and abs(w.hub.joints_deg[2] + 30.0) < 0.01
                    and not w.hub.moving, timeout=LONG)
    start = [float(x) for x in w.rig.stage.actual_deg()]
    qtbot.waitUntil(lambda: w.survey_panel.plan_label.text().startswith("next survey")
                    and "from 0.0, 12.5, -30.0" in w.survey_panel.plan_label.text(), timeout=LONG)
    assert w.start_survey()
    wait_finished(qtbot, w)
    run = read_run(w.run_path)
    params = run.plan
    assert params["order"] == "tour" and np.allclose(params["start_deg"], start, atol=1e-9)
    limits = [[-180.0, 180.0], [-50.0, 50.0], [-100.0, 100.0]]
    assert params["limits_deg"] == limits
    # the very plan sail-rig survey makes from there (session.ring_plan: one function)
    cli = ring_plan(w.rig.config, start, limits, n=40, n_rings=5, zeta_max_deg=45.0, settle_s=0.05, order="tour")
    with h5py.File(w.run_path, "r") as f:
        order = f["plan/order"][...].tolist()
        targets = f["plan/targets_deg"][...]
    assert order == [p.index for p in cli.points]
    np.testing.assert_allclose(targets, cli.targets_deg(), atol=1e-9)
    assert np.all((targets[:, 1] >= -50) & (targets[:, 1] <= 50) & (targets[:, 2] >= -100) & (targets[:, 2] <= 100))
    assert w.planner.solved_in_child >= 1 and not w.planner.fallback  # solved off this process
    # the planned duration the panel showed is the shared estimate's
    est = plan_estimate(cli, w.rig.config, w.options, start_deg=start)
    assert w.survey_panel.plan_label.text().startswith(f"planned {fmt_duration(est.total_s)} for 40 points")


def test_targets_the_limits_forbid_refuse_the_start(make_window, qtbot, tmp_path):
    w = make_window(n=40, rings=5, rig=_rig(axes=Y_LIMITED))  # zeta max 70 needs Y beyond 50 deg
    n_files = _h5_count(tmp_path)
    assert w.start_survey()
    qtbot.waitUntil(lambda: w.runner is None, timeout=LONG)
    text = _box(w)
    assert "outside the software limits" in text and "axis Y" in text and "nothing moved" in text
    assert _h5_count(tmp_path) == n_files


def test_order_choice_reaches_the_run_file_and_is_kept(make_window, qtbot, tmp_path):
    ini = tmp_path / "order.ini"
    w = make_window(n=20, rings=4, settings=temp_settings(ini))
    sp = w.survey_panel
    assert [sp.order.itemData(i) for i in range(sp.order.count())] == ["tour", "serpentine", "grid"]
    sp.order.setCurrentIndex(sp.order.findData("serpentine"))
    qtbot.waitUntil(lambda: ", serpentine" in sp.plan_label.text(), timeout=LONG)
    assert w.start_survey()
    wait_finished(qtbot, w)
    run = read_run(w.run_path)
    assert run.plan["order"] == "serpentine"
    cli = ring_plan(w.rig.config, run.plan["start_deg"], run.plan["limits_deg"], n=20, n_rings=4,
                    settle_s=0.05, order="serpentine")
    with h5py.File(w.run_path, "r") as f:
        assert f["plan/order"][...].tolist() == [p.index for p in cli.points]
    w.close()
    w2 = make_window(settings=temp_settings(ini), n=None, rings=None, settle=None)
    assert w2.survey_panel.order.currentData() == "serpentine"


# ------------------------------------------------------------------ 4. a run from another simulated rig
def test_resume_reopens_the_simulated_rig_the_file_names(make_window, qtbot):
    path, n = interrupted_run(make_window, qtbot, n=20, rings=4, seed=5)
    w2 = make_window(n=20, rings=4)  # seed 1
    old = w2.rig
    w2.ask_confirm = lambda title, text: True
    assert w2.resume_run(path)
    wait_finished(qtbot, w2)
    run = read_run(path)
    assert sorted(run.extra["point"].tolist()) == list(range(20)) and run.n > n
    here = json.loads(json.dumps(w2.rig.world.describe(), sort_keys=True, default=str))
    assert w2.rig is not old and here == json.loads(json.dumps(run.truth.parameters, sort_keys=True, default=str))
    assert here.get("seed") == 5  # the unit the file was recorded on: the points of one unit only
    assert any("now runs" in t for _, t in w2.messages.lines)
    assert w2.monitor.rig is w2.rig
    qtbot.waitUntil(lambda: w2.live.updates > 0 and w2.monitor.captures > 0, timeout=LONG)  # live again, new rig


def test_a_run_of_the_real_rig_is_not_reopened_from_a_simulated_window(make_window, qtbot, tmp_path):
    w1 = make_window(n=20, rings=4)
    assert w1.start_survey()
    w1.pause_survey()
    qtbot.waitUntil(lambda: w1.survey_state == "paused", timeout=LONG)
    path = w1.run_path
    w1.force_close()
    with h5py.File(path, "r+") as f:  # as the real rig would have written it
        cfg = json.loads(f.attrs["rig_config"])
        cfg["stage"].update(driver="esp301", port="/dev/ttyUSB-sail-rig-none")
        cfg["sensor"].update(driver="ss330", port="/dev/ttyUSB-sail-rig-none2")
        f.attrs["rig_config"] = json.dumps(cfg)
    w2 = make_window(n=20, rings=4)
    assert w2.resume_run(path)
    qtbot.waitUntil(lambda: w2.runner is None, timeout=LONG)
    text = _box(w2)
    assert "recorded on the real rig (esp301 stage on /dev/ttyUSB-sail-rig-none)" in text
    assert "does not open real devices" in text and "cannot open" not in text


# ------------------------------------------------------------------ 5. the note, later
WRITER = textwrap.dedent("""
    import sys
    from sail_rig.runlock import WriterLock
    lock = WriterLock.acquire(sys.argv[1], "survey")
    print("holding", flush=True)
    sys.stdin.readline()
    lock.release()
""")
READER = textwrap.dedent("""
    import sys, h5py
    f = h5py.File(sys.argv[1], "r")
    print("reading", flush=True)
    sys.stdin.readline()
    f.close()
""")


def _child(code, path, ready):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT)
    assert proc.stdout.readline().strip() == ready
    return proc


def _end(proc):
    proc.stdin.write("\n")
    proc.stdin.flush()
    proc.wait(20)


def test_note_edited_after_the_survey(make_window, qtbot):
    w = make_window(n=20, rings=4)
    w.survey_panel.note.setText("lamp 3 A")
    assert w.start_survey()
    wait_finished(qtbot, w)
    path = w.run_path
    w.tabs.setCurrentWidget(w.runs)
    assert w.runs.select(path) and w.runs.note_button.isEnabled()
    w.ask_text = lambda title, label, text: text + "; lamp 3.2 A in fact"
    w.runs.note_button.click()
    qtbot.waitUntil(lambda: any("saved in the file" in t for _, t in w.messages.lines), timeout=LONG)
    run = read_run(path)
    assert run.attrs["note"] == "lamp 3 A; lamp 3.2 A in fact"
    assert json.loads(run.attrs["note_history"])[-1]["note"] == "lamp 3 A"  # what it replaced is kept
    with h5py.File(path, "r") as f:  # the NeXus view says the same
        assert f["entry/notes/data"][()].decode() == "lamp 3 A; lamp 3.2 A in fact"
        assert f["entry/title"][()].decode().endswith("(lamp 3 A; lamp 3.2 A in fact)")
    notes = {e.path.name: e.note for e in w.runs.entries}
    assert notes[Path(path).name] == "lamp 3 A; lamp 3.2 A in fact"
    assert w.results.open_run(path) and "lamp 3.2 A in fact" in w.results.file_label.text()


def test_note_of_a_file_another_process_writes_or_holds_is_refused(make_window, qtbot, tmp_path):
    w = make_window(n=20, rings=4)
    assert w.start_survey()
    wait_finished(qtbot, w)
    path = w.run_path
    proc = _child(WRITER, path, "holding")
    try:
        assert w.edit_note(path, "changed")
        qtbot.waitUntil(lambda: any("was not changed" in t for _, t in w.messages.lines), timeout=LONG)
        line = [t for _, t in w.messages.lines if "was not changed" in t][-1]
        assert f"pid {proc.pid}" in line and "once that survey has ended" in line
    finally:
        _end(proc)
    proc = _child(READER, path, "reading")  # an HDF5 viewer with the file open
    try:
        assert w.edit_note(path, "changed")
        qtbot.waitUntil(lambda: sum("was not changed" in t for _, t in w.messages.lines) >= 2, timeout=LONG)
        line = [t for _, t in w.messages.lines if "was not changed" in t][-1]
        assert "another program" in line and "close it there first" in line
    finally:
        _end(proc)
    assert read_run(path).attrs["note"] == ""
    _plain([t for _, t in w.messages.lines])


# ------------------------------------------------------------------ 6. motors off: the reference lapses
def test_motors_off_lets_the_reference_lapse(make_window, qtbot):
    from sail_rig.gui.stage_panel import StagePanel  # noqa: F401

    w = make_window()
    sp = w.stage_panel
    w.motors_on()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, ref"] * 3, timeout=LONG)
    w.motors_off()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["OFF"] * 3, timeout=LONG)
    w.motors_on()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, no ref"] * 3, timeout=LONG)
    assert "reference lapses" in sp.disable_button.toolTip()
    assert not any(s.referenced or s.position_lost for s in w.rig.stage.motor_state())
    w.home()
    qtbot.waitUntil(lambda: [lab.text() for lab in sp.motor_labels] == ["on, ref"] * 3, timeout=LONG)


# ------------------------------------------------------------------ 7. the Results sky map has room
def test_results_sky_map_has_a_tab_of_its_own_and_comes_back(make_window, qtbot, tmp_path):
    from sail_rig.gui import analysis as an

    ini = tmp_path / "sky.ini"
    w = make_window(n=40, rings=5, settings=temp_settings(ini))
    w.resize(1600, 1000)
    assert w.start_survey()
    wait_finished(qtbot, w)
    r = w.results
    w.tabs.setCurrentWidget(r)
    assert r.open_run(w.run_path)
    r.views.setCurrentIndex(r.views.indexOf(r.skymap.parentWidget()))
    qtbot.waitUntil(lambda: r.skymap.isVisible() and r.skymap.width() > 0, timeout=LONG)
    assert r.skymap.width() >= 600 and r.skymap.height() >= 600  # at 1600x1000 (it was about 300 x 280)
    if an.ppe_available():
        qtbot.waitUntil(lambda: r.errors is not None and r.skymap.state.sum() == 40, timeout=LONG)
        assert "median" in r.sky_summary.text()
        r.skymap.point_clicked.emit(17)  # what a click on a point sends
        assert r.index == 17 and r.skymap.current_point == 17 and "sample 18 of 40" in r.sky_point.text()
    sky = r.splitters["results_sky"]
    sky.setSizes([700, 400])
    sizes = sky.sizes()
    w.close()
    w2 = make_window(settings=temp_settings(ini))
    r2 = w2.results
    assert r2.views.currentIndex() == 1  # the Sky map view comes back
    assert abs(r2.splitters["results_sky"].sizes()[1] - sizes[1]) <= 4


# ------------------------------------------------------------------ 8. live retries and suspensions
def test_live_totals_of_retries_and_suspensions(make_window, qtbot):
    import threading

    from drivers.errors import DeviceError, DeviceTimeout

    w = make_window(n=30, rings=4)
    rig = w.rig
    orig = rig.sensor.capture
    calls = []

    def capture():
        if threading.current_thread().name != "gui-survey":
            return orig()  # live captures and the pre-flight's
        calls.append(1)
        k = len(calls)
        if k in (4, 5):
            raise DeviceError("CRC mismatch in the capture reply")
        if 10 <= k <= 14:
            raise DeviceTimeout("no reply from the sensor")
        return orig()
    rig.sensor.capture = capture
    rig.sensor.holds_frame = False
    shown = []
    assert w.start_survey()
    qtbot.waitUntil(lambda: (shown.append(w.survey_panel.counts_label.text()) or w.runner is None), timeout=LONG)
    summary = [t for _, t in w.messages.lines if re.search(r"survey \w+: \d+/30", t)][-1]
    retries, suspensions = (int(x) for x in re.search(r"(\d+) retries, (\d+) suspensions", summary).groups())
    assert retries >= 2 and suspensions >= 1
    assert w.survey_panel.counts_label.text() == f"retries {retries}, suspensions {suspensions}"
    assert any(t.startswith("retries ") and t != shown[-1] for t in shown)  # it counted up while it ran


def test_the_plan_line_never_says_minus_zero():
    """A table homed to -0.00001 deg reads 0.0 in the planned line, not -0.0."""
    from types import SimpleNamespace

    from sail_rig.gui.main_window import plan_text
    plan = SimpleNamespace(order_info={"solver": "LKH-3"}, parameters={"order": "tour"}, n=60)
    est = SimpleNamespace(total_s=16.0, motion_s=11.0, settle_s=1.0, measurement_s=3.0, transfer_s=1.0)
    line, detail = plan_text(plan, est, 12, [0.0, -1e-5, -0.04])
    assert line.endswith("for 48 of 60 points (moves 0:11), tour from 0.0, 0.0, 0.0")
    assert "-0.0" not in detail
    line, _ = plan_text(plan, est, 0, [-0.06, 12.5, -30.0])
    assert line.endswith("from -0.1, 12.5, -30.0")
