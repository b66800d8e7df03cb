"""The survey command end to end on the simulated rig: run, resume, kill -9 and resume."""

import json

import numpy as np
import pytest

from sail_rig.cli import main
from sail_rig.runfile import read_run

from survey_reliability import kill_and_resume


def test_survey_command_runs_and_resume_has_nothing_to_do(tmp_path, capsys):
    path = tmp_path / "run.h5"
    assert main(["survey", "--sim", "--n", "30", "--rings", "4", "--out", str(path), "--quiet",
                 "--note", "bench 3"]) == 0
    out = capsys.readouterr().out
    assert "estimated duration on the real rig" in out and "finished: 30/30" in out
    run = read_run(path)
    assert run.n == 30 and run.attrs["note"] == "bench 3" and run.attrs["simulated"]
    assert json.loads(run.attrs["rig_config"])["stage"]["driver"] == "sim"
    assert main(["survey", "--resume", str(path)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    # An existing file is not overwritten.
    assert main(["survey", "--sim", "--n", "30", "--out", str(path)]) == 2
    assert "--resume" in capsys.readouterr().err


def test_preflight_refuses_targets_outside_limits(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[stage]\ndriver = "sim"\n[stage.axes.Y]\nlo_deg = -45.0\nhi_deg = 45.0\n'
                   '[sensor]\ndriver = "sim"\n')
    path = tmp_path / "run.h5"
    assert main(["survey", "--config", str(cfg), "--out", str(path)]) == 2
    err = capsys.readouterr().err
    assert "outside the software limits" in err and "axis Y" in err and "nothing moved" in err
    assert not path.exists()


@pytest.mark.parametrize("trial", range(3))
def test_kill_9_then_resume(tmp_path, trial):
    # Kills timed from the file's progress and asserted mid-survey; time monotonic over the resumes.
    result = kill_and_resume(tmp_path, n=120, rng=np.random.default_rng(100 + trial), kills=2)
    assert result["rows"] == 120 and result["checked"] > 0
    assert len(result["at_kill"]) == 2 and all(1 <= k <= 119 for k in result["at_kill"])


def test_resumed_simulated_survey_continues_its_clock(tmp_path, capsys):
    # Modelled time runs far ahead of the wall clock: a resume must not restart it at the wall time.
    path = tmp_path / "run.h5"
    assert main(["survey", "--sim", "--n", "40", "--rings", "4", "--out", str(path), "--quiet"]) == 0
    import h5py

    with h5py.File(path, "a") as f:  # as if killed after 15 points
        for ds in list(f["samples"].values()) + list(f["truth"].values()):
            ds.resize(15, axis=0)
        t_last = float(f["samples/time"][14])
    assert main(["survey", "--resume", str(path), "--quiet"]) == 0
    t = read_run(path).time
    assert t.size == 40 and t[15] > t_last and np.all(np.diff(t) >= 0)


def test_two_writers_the_second_is_refused_naming_the_first(tmp_path, capsys):
    """A live survey's file: --resume, --overwrite and repair are refused in one line naming it;
    readers are not; after the writer is killed the file is the next writer's."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time
    from pathlib import Path

    import h5py

    root = Path(__file__).resolve().parents[1]
    path = tmp_path / "run.h5"
    env = dict(os.environ, PYTHONPATH=str(root))
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "survey", "--sim", "--realtime", "--n", "60",
                             "--out", str(path), "--quiet"], cwd=root, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        from survey_reliability import complete_points

        deadline = time.monotonic() + 60
        while complete_points(path) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None and complete_points(path) >= 2
        n_before = read_run(path).n  # a reader is welcome
        for argv in (["survey", "--resume", str(path)],
                     ["survey", "--sim", "--n", "30", "--out", str(path), "--overwrite"],
                     ["repair", str(path)]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip()
            assert "\n" not in err and f"pid {proc.pid} on {socket.gethostname()}" in err, err
            assert "survey --sim --realtime --n 60" in err and "since" in err and "refused" in err
        assert proc.poll() is None  # the first writer goes on, its points intact
        assert read_run(path).n >= n_before
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert main(["repair", str(path)]) == 0  # the lock died with its process
    assert "repaired" in capsys.readouterr().out
    with h5py.File(path, "r") as f:
        assert f["samples/point"].shape[0] >= n_before


def test_ctrl_c_stops_the_table_closes_the_file_and_prints_the_resume_command(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    path = tmp_path / "run.h5"
    env = dict(os.environ, PYTHONPATH=str(root))
    # SIGINT at its default in the child even when pytest itself was started in the background by
    # a non-interactive shell (which leaves SIGINT ignored, and an ignored signal is inherited).
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "survey", "--sim", "--realtime", "--n", "60",
                             "--out", str(path), "--quiet"], cwd=root, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if path.exists():
                try:
                    if read_run(path).n >= 3:
                        break
                except Exception:
                    pass
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "aborted" in out and f"sail-rig survey --resume {path}" in out
    run = read_run(path)  # closed consistent: opens without recovery
    import h5py

    with h5py.File(path, "r") as f:  # a normal (non-SWMR) open works only on a cleanly closed file
        assert f["samples/point"].shape[0] == run.n
    assert 3 <= run.n < 60


def test_the_window_gets_the_lock_through_the_session(tmp_path):
    """session.create_run (the window's way to start a survey) is refused on a file another writer holds."""
    from sail_rig.config import sim_config
    from sail_rig.errors import RunFileLocked
    from sail_rig.runlock import WriterLock
    from sail_rig.session import RigOptions, create_run, open_session_rig
    from sequences.plans import ring_survey

    path = tmp_path / "run.h5"
    other = WriterLock.acquire(path, "another writer")
    rig = open_session_rig(sim_config(), RigOptions())
    try:
        with pytest.raises(RunFileLocked, match="in use: being written by pid"):
            create_run(path, rig, ring_survey(n=20, n_rings=3), RigOptions(), overwrite=True)
        assert not path.exists()
        other.release()
        w = create_run(path, rig, ring_survey(n=20, n_rings=3), RigOptions())
        with pytest.raises(RunFileLocked):
            WriterLock.acquire(path, wait_s=0.0)  # the session's writer holds it now
        w.close()
    finally:
        rig.close()
