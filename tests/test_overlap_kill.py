"""kill -9 during a readout that runs while the table moves to the next point: the point being
read is not recorded, nothing recorded is lost or doubled, and --resume measures it again there."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from sail_rig.runfile import RunWriter, read_run
from sail_rig.session import make_engine, open_session_rig, read_resume_info
from sequences.engine import State

ROOT = Path(__file__).resolve().parents[1]

SURVEY = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from sail_rig.config import sim_config
    from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
    from sequences.plans import ring_survey

    path, marker = Path(sys.argv[1]), Path(sys.argv[2])
    opts = RigOptions(seed=3, realtime=True)
    rig = open_session_rig(sim_config(), opts)
    plan = ring_survey(n=12, n_rings=3, settle_s=0.0, velocity_deg_s=[120.0] * 3, acceleration_deg_s2=[1800.0] * 3)
    writer = create_run(path, rig, plan, opts)
    engine = make_engine(rig, plan, writer)
    read = rig.sensor.read
    reads = []

    def slow_read(m):  # a long transfer: the kill lands in it, the next move under way
        reads.append(engine.current_point.index)
        marker.write_text(f"{len(reads)} {reads[-1]}")
        time.sleep(1.0)
        return read(m)

    rig.sensor.read = slow_read
    engine.run()
""")


def test_kill_9_during_an_overlapped_readout_then_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("SAIL_RIG_CACHE_DIR", str(tmp_path / "tours"))
    path, marker = tmp_path / "run.h5", tmp_path / "reading"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", SURVEY, str(path), str(marker)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if marker.exists() and marker.read_text().split()[:1] == ["3"]:
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.4)  # in the third readout; the move to the fourth point started
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    n_reads, reading = (int(x) for x in marker.read_text().split())
    assert n_reads == 3
    info = read_resume_info(path)
    killed = read_run(path)
    assert killed.n == 2 and reading not in killed.extra["point"]  # not recorded: its image was not in
    first = killed.extra["point"].copy()
    plan = info.plan
    assert [p.index for p in plan.points][:3] == list(first) + [reading]  # same order, not solved again
    rig = open_session_rig(info.config, info.options, info.truth)
    writer = RunWriter.reopen(path)
    try:
        summary = make_engine(rig, plan, writer).run()
    finally:
        writer.close()
        rig.close()
    assert summary.state is State.FINISHED and summary.n_this_run == 10
    run = read_run(path)
    points = run.extra["point"]
    assert sorted(points) == list(range(12)) and list(points[:2]) == list(first)
    assert points[2] == reading  # measured again first: the table went back to it
    np.testing.assert_array_equal(run.image[:2], killed.image)  # nothing recorded was lost or changed
    assert np.max(np.abs(run.joints_deg - plan.targets_deg()[points])) < 0.02
    assert np.all(np.diff(run.time) > 0)
