"""Every bad command-line input is answered in one line, exit status 2, no traceback."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sail_rig.cli import main
from sail_rig.runfile import read_run

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def where(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    return tmp_path


BAD = [
    (["survey", "--sim", "--n", "0", "--out", "r.h5"], "argument --n: must be an integer from 1 to 100000, got 0"),
    (["survey", "--sim", "--n", "ten", "--out", "r.h5"], "argument --n: expected an integer, got 'ten'"),
    (["survey", "--sim", "--rings", "0", "--out", "r.h5"], "argument --rings: must be an integer from 2 to 1000"),
    (["survey", "--sim", "--rings", "500", "--out", "r.h5"], "--rings 500 is more than --n 400 points"),
    (["survey", "--sim", "--zeta-max", "95", "--out", "r.h5"], "argument --zeta-max: must be above 0 and below 90 deg"),
    (["survey", "--sim", "--zeta-max", "nan", "--out", "r.h5"], "argument --zeta-max: must be a finite number, got 'nan'"),
    (["survey", "--sim", "--zeta-max", "inf", "--out", "r.h5"], "must be a finite number, got 'inf'"),
    (["survey", "--sim", "--zeta-max", "0", "--out", "r.h5"], "must be above 0 and below 90 deg"),
    (["survey", "--sim", "--settle", "-1", "--out", "r.h5"], "argument --settle: must be at least 0 and at most 600 s"),
    (["survey", "--sim", "--az-offset", "nan", "--out", "r.h5"], "argument --az-offset: must be a finite number"),
    (["survey", "--sim", "--seed", "-3", "--out", "r.h5"], "argument --seed: must be an integer from 0 to"),
    (["survey", "--sim", "--fault-rate", "0.7", "--wire", "pty", "--out", "r.h5"],
     "argument --fault-rate: must be at least 0 and below 0.5"),
    (["survey", "--sim", "--note", "a\x00b", "--out", "r.h5"], "argument --note: must be plain text"),
    (["survey", "--sim", "--out", "nodir/r.h5"], "argument --out: folder nodir does not exist"),
    (["survey", "--sim", "--out", "afile/r.h5"], "argument --out: afile is not a folder"),
    (["survey", "--sim", "--out", "adir"], "argument --out: adir is a folder; give a file name"),
    (["survey", "--sim", "--out", "afile"], "afile exists already: continue it with --resume afile, or give --overwrite"),
    (["survey", "--sim"], "--out RUN.h5 is required"),
    (["survey", "--resume", "missing.h5"], "argument --resume: no such file: missing.h5"),
    (["survey", "--resume", "adir"], "argument --resume: adir is a folder, not a file"),
    (["survey", "--resume", "afile"], "afile: is not an HDF5 file or is damaged"),
    (["survey", "--config", "missing.toml", "--out", "r.h5"], "argument --config: no such file: missing.toml"),
    (["calibrate", "missing.h5"], "argument RUN.h5: no such file: missing.h5"),
    (["calibrate", "afile", "--zeta-max", "-5"], "argument --zeta-max: must be above 0 and at most 90 deg"),
    (["calibrate", "afile", "--local-evals", "0"], "argument --local-evals: must be an integer from 1 to"),
    (["calibrate", "afile", "--out", "nodir/c.json"], "argument --out: folder nodir does not exist"),
    (["calibrate", "afile", "--prior", "missing.json"], "argument --prior: no such file: missing.json"),
    (["evaluate", "afile", "--cal", "missing.json"], "argument --cal: no such file: missing.json"),
    (["evaluate", "afile", "--cal", "afile", "--min-valid", "1.5"], "argument --min-valid: must be at least 0 and at most 1"),
    (["evaluate", "afile", "--cal", "afile", "--methods", "best"], "--methods: unknown method(s) best"),
    (["report", "afile", "--cal", "afile", "--out", "afile"], "argument --out: afile exists and is not a folder"),
    (["report", "afile", "--cal", "afile", "--out", "r", "--methods", ","], "--methods ',' names no method"),
    (["demo", "--n", "5"], "argument --n: must be an integer from 40 to 100000"),
    (["demo", "--out", "afile"], "argument --out: afile exists and is not a folder"),
    (["emulate", "esp301", "--tcp", "nonsense"], "argument --tcp: expected HOST:PORT (e.g. 127.0.0.1:5020), got 'nonsense'"),
    (["emulate", "esp301", "--tcp", "127.0.0.1:70000"], "argument --tcp: port must be from 0 to 65535, got 70000"),
    (["emulate", "ss330", "--tcp", "127.0.0.1:-1"], "argument --tcp: port must be a number from 0 to 65535, got '-1'"),
    (["emulate", "modbus", "--tcp", "no.such.host.invalid:5020"], "argument --tcp: unknown host 'no.such.host.invalid'"),
    (["stage", "--sim", "move", "1", "2"], "the following arguments are required: THETA3"),
    (["stage", "--sim", "move", "nan", "0", "0"], "argument THETA1: must be a finite number, got 'nan'"),
    (["stage", "--sim", "move", "0", "0", "inf"], "argument THETA3: must be a finite number, got 'inf'"),
    (["stage", "--sim", "move", "1", "2", "3", "4"], "unrecognized arguments: 4"),
    (["stage", "--sim", "move", "1", "2", "3", "--timeout", "0"], "argument --timeout: must be above 0"),
    (["stage", "--sim", "move", "10", "200", "0"], "axis Y: target 200"),
    (["stage", "--config", "missing.toml", "status"], "argument --config: no such file"),
    (["gui", "--sim", "--dir", "nodir"], "argument --dir: no such folder: nodir"),
    (["gui", "--sim", "--run", "missing.h5"], "argument --run: no such file: missing.h5"),
    (["repair", "missing.h5"], "missing.h5: no such file"),
    (["repair", "adir"], "adir: is a directory, not a run file"),
]


@pytest.mark.parametrize("argv, expect", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_one_line_exit_2(where, capsys, argv, expect):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith("sail-rig ") and ": error: " in err and expect in err, err


def test_unwritable_folder(where, capsys):
    if os.geteuid() == 0:
        folder = "/proc"  # root writes anywhere a permission allows: use a folder that takes no files
    else:
        folder = str(where / "ro")
        os.mkdir(folder, 0o500)
    assert main(["survey", "--sim", "--out", f"{folder}/r.h5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"argument --out: cannot write in folder {folder}" in err, err


def test_help_after_move_and_every_command_help(capsys):
    assert main(["stage", "--sim", "move", "--help"]) == 0
    assert "THETA1 THETA2 THETA3" in capsys.readouterr().out
    for cmd in ("survey", "calibrate", "evaluate", "report", "demo", "repair", "gui", "stage"):
        assert main([cmd, "--help"]) == 0
        assert "--force" not in capsys.readouterr().out  # one flag name: --overwrite


def test_force_is_a_hidden_alias_of_overwrite(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    for flag in ("--overwrite", "--force"):
        assert main(["demo", "--out", str(out), flag]) == 2
        assert "holds files the demo did not write" in capsys.readouterr().err
    assert (out / "mine.txt").read_text() == "keep"


def test_demo_replaces_only_its_own_folder(tmp_path, capsys):
    from sail_rig.commands.demo import MARKER, prepare_folder

    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("years of work")
    assert main(["demo", "--out", str(home), "--overwrite"]) == 2
    assert "not touching it" in capsys.readouterr().err and (home / "thesis.tex").exists()
    demo = tmp_path / "demo"
    prepare_folder(demo, overwrite=False)  # a new folder gets the marker
    assert json.loads((demo / MARKER).read_text())["written_by"] == "sail-rig demo"
    (demo / "calibration.json").write_text("{}")
    (demo / "report").mkdir()
    (demo / "report" / "index.html").write_text("old")
    (demo / "notes.txt").write_text("the operator's")
    assert main(["demo", "--out", str(demo)]) == 2
    assert "earlier demo's results; give --overwrite" in capsys.readouterr().err
    prepare_folder(demo, overwrite=True)
    assert sorted(p.name for p in demo.iterdir()) == [MARKER, "notes.txt"]


def test_emulator_outside_loopback_warns_and_port_in_use_refused(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        assert main(["emulate", "esp301", "--tcp", f"127.0.0.1:{port}"]) == 2
        err = capsys.readouterr().err
        assert err == f"sail-rig emulate: error: cannot listen on 127.0.0.1:{port}: the port is in use by another program\n"
    finally:
        s.close()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "ss330", "--tcp", "0.0.0.0:0"], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("socket://0.0.0.0:")
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert "warning: listening on 0.0.0.0:0, reachable from other machines" in err


def test_resume_refuses_options_that_differ_from_the_file(tmp_path, capsys):
    path = tmp_path / "run.h5"
    assert main(["survey", "--sim", "--n", "30", "--rings", "4", "--out", str(path), "--quiet"]) == 0
    capsys.readouterr()
    for argv, expect in (
            (["--n", "10"], f"{path}: --n 10 (the file has 30): --resume continues a run as it was planned"),
            (["--zeta-max", "60", "--settle", "0.2"], "--zeta-max 60.0 (the file has 70.0); --settle 0.2 (the file has 0.05)"),
            (["--evaluation"], "--evaluation (the file's plan is ring_survey)"),
            (["--seed", "5"], "--seed 5 (the file has None)"),
            (["--out", "other.h5"], "--out cannot be given with --resume"),
            (["--overwrite"], "--overwrite cannot be given with --resume")):
        assert main(["survey", "--resume", str(path), *argv]) == 2, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expect in err, err
    # The same values as the file's are no conflict.
    assert main(["survey", "--resume", str(path), "--n", "30", "--rings", "4", "--zeta-max", "70"]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert read_run(path).n == 30


def test_plan_refuses_bad_speeds_and_settle():
    from sequences.plans import ring_survey

    for kw, expect in ((dict(velocity_deg_s=(10, 0, 20)), "velocity_deg_s must be three positive"),
                       (dict(acceleration_deg_s2=(10, np.nan, 20)), "acceleration_deg_s2 must be three positive"),
                       (dict(settle_s=-1.0), "settle_s must not be negative"),
                       (dict(n=10), "13 rings need at least 13 points")):
        with pytest.raises(ValueError, match=expect):
            ring_survey(**kw)
