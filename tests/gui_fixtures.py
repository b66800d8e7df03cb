"""Shared pytest-qt fixtures of the window tests: a window on the simulated rig, in a temporary
folder, with its own temporary settings file (never the user's)."""

from __future__ import annotations

import dataclasses
import gc
import os

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from sail_rig.config import SimConfig, sim_config  # noqa: E402
from sail_rig.gui.main_window import MainWindow  # noqa: E402
from sail_rig.rig import open_rig  # noqa: E402

FAST = SimConfig(velocity_deg_s=60.0, acceleration_deg_s2=240.0, settle_s=0.02)
LONG = 30_000  # ms: generous, the machine is shared


def stage_at_rest(rig) -> bool:
    m = rig.world.motion
    return not rig.stage.busy() and not any(m.is_moving(i) for i in range(m.n_axes))


def temp_settings(path) -> QtCore.QSettings:
    return QtCore.QSettings(str(path), QtCore.QSettings.Format.IniFormat)


@pytest.fixture
def make_window(qtbot, tmp_path):
    # The windows, rigs and run files of earlier tests are garbage in reference cycles: collect
    # them now, while no survey, planner or monitor thread of this test runs.  Left to the cyclic
    # collector they were finalised at a random moment on the GUI thread while this test's
    # threads wrote a run file or waited for the planner, and twice in full-suite runs the GUI
    # thread never came out of that collection (the hangs in the round-2 notes).
    gc.collect()
    made = []

    def make(realtime=False, n=40, rings=5, settle=0.05, fast=True, settings=None, rig=None, **rig_kw):
        if rig is None:
            cfg = dataclasses.replace(sim_config(), sim=FAST) if fast else sim_config()  # FAST: quick real time
            rig = open_rig(cfg, realtime=realtime, **rig_kw)
        s = settings if settings is not None else temp_settings(tmp_path / f"gui{len(made)}.ini")
        w = MainWindow(rig, owns_rig=True, default_dir=tmp_path, settings=s)
        qtbot.addWidget(w)
        w.ask_close = lambda: True

        def unexpected(*args):  # a modal dialog would hang an offscreen test: a test that expects one says so
            raise AssertionError(f"the window asked a question the test did not expect: {args}")
        w.ask_confirm = w.ask_choice = unexpected
        sp = w.survey_panel
        for field, v in ((sp.n_points, n), (sp.n_rings, rings), (sp.settle, settle)):
            if v is not None:  # None: as the window restored it
                field.setValue(v)
        w.show()
        made.append(w)
        return w

    yield make
    for w in made:
        w.force_close()
        assert w._closed
    made.clear()
    gc.collect()


def wait_finished(qtbot, w, timeout=LONG, state="finished"):
    qtbot.waitUntil(lambda: w.runner is None and w.survey_state == state, timeout=timeout)


def interrupted_run(make_window, qtbot, **kw) -> tuple[str, int]:
    """A survey started, paused and its window closed: (the run file, samples it holds)."""
    from sail_rig.runfile import read_run

    w = make_window(**kw)
    assert w.start_survey()
    w.pause_survey()
    qtbot.waitUntil(lambda: w.survey_state == "paused", timeout=LONG)
    path = w.run_path
    w.force_close()
    return path, read_run(path).n
