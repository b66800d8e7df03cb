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
    result = kill_and_resume(tmp_path, n=120, rng=np.random.default_rng(100 + trial), kills=2)
    assert result["rows"] == 120 and result["checked"] > 0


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
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "survey", "--sim", "--realtime", "--n", "60",
                             "--out", str(path), "--quiet"], cwd=root, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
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
