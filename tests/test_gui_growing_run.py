"""The Results tab reads a run file that another process is still writing (SWMR)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("PySide6")
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore  # noqa: E402

from sail_rig.gui.results_panel import ResultsPanel  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from sail_rig.optics import SensorParams, render
    from sail_rig.runfile import RunWriter
    from sequences.plans import ring_survey

    plan = ring_survey(n=20, n_rings=4)
    p = SensorParams()
    w = RunWriter.create(sys.argv[1], rings=plan.rings, plan=plan.parameters, plan_points=plan.plan_points())
    rng = np.random.default_rng(0)
    from sail_rig.optics import sun_from_angles
    pts = sorted(plan.points, key=lambda q: q.index)
    k = 0
    print("ready", flush=True)
    for line in sys.stdin:
        if line.strip() == "close":
            break
        for _ in range(int(line)):
            q = pts[k]
            s0 = sun_from_angles(np.radians(q.zeta_deg), np.radians(q.az_deg))
            img = np.clip(render(p, s0, rng) * 3000 + 200, 0, 65535).astype(np.uint16)
            w.append({"point": q.index, "ring": q.ring, "image": img, "joints_deg": q.target_deg, "time": 1.8e9 + k})
            k += 1
        print("wrote", k, flush=True)
    w.close()
    print("closed", flush=True)
""")


@pytest.fixture
def writer_process(tmp_path):
    path = tmp_path / "growing.h5"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT)

    def command(cmd: str) -> str:
        proc.stdin.write(cmd + "\n")
        proc.stdin.flush()
        return proc.stdout.readline().strip()

    assert proc.stdout.readline().strip() == "ready"
    yield path, command
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def test_open_a_run_still_being_written(qtbot, writer_process):
    path, command = writer_process
    panel = ResultsPanel()
    qtbot.addWidget(panel)
    assert command("3") == "wrote 3"
    assert panel.open_run(path)
    assert panel.run.n == 3 and "(growing)" in panel.file_label.text()
    qtbot.mouseClick(panel.next_button, QtCore.Qt.MouseButton.LeftButton)
    qtbot.mouseClick(panel.next_button, QtCore.Qt.MouseButton.LeftButton)
    assert panel.index == 2
    assert command("4") == "wrote 7"
    qtbot.mouseClick(panel.reload_button, QtCore.Qt.MouseButton.LeftButton)
    assert panel.run.n == 7 and panel.index == 2 and panel.slider.maximum() == 6
    panel.follow.setChecked(True)  # reloads by itself
    assert command("5") == "wrote 12"
    qtbot.waitUntil(lambda: panel.run.n == 12, timeout=20_000)
    assert command("close") == "closed"
    panel.reload()  # the writer closed the file: a plain reader now
    assert panel.run.n == 12
    assert "12 of 20" in panel.file_label.text()

