"""Hostile input found by the qa round: each case one line on stderr, a non-zero exit, no traceback,
nothing measured lost.  One test per bug fixed."""

import argparse
import os
from pathlib import Path

import numpy as np
import pytest

from sail_rig.cli import main


def one_line(capsys, expect):
    out, err = capsys.readouterr()
    assert err.endswith("\n") and err.count("\n") == 1 and "Traceback" not in err, err
    assert expect in err, err
    return err


def test_demo_overwrite_replaces_every_file_its_steps_write(tmp_path):
    # `sail-rig demo --overwrite` failed at its export step: the CSV was not among the files it replaced.
    from sail_rig.commands.demo import OUTPUTS, demo_steps, prepare_folder

    args = argparse.Namespace(n=40, seed=1, paper_model=False, unit_seed=None, no_report=False)
    written = set()
    for _, argv in demo_steps(tmp_path, args):
        for flag in ("--out", "--csv"):
            if flag in argv:
                written.add(Path(argv[argv.index(flag) + 1]).name)
    assert written == set(OUTPUTS)
    prepare_folder(tmp_path, overwrite=False)
    for name in OUTPUTS:
        (tmp_path / name).write_text("earlier demo")
    prepare_folder(tmp_path, overwrite=True)
    assert not any((tmp_path / name).exists() for name in OUTPUTS)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A small run file and a nominal calibration file (module-wide: a survey takes a second or two)."""
    import json

    from sail_rig.calibration import PARAM_NAMES
    from sail_rig.kinematics import LabParams
    from sail_rig.optics import SensorParams

    d = tmp_path_factory.mktemp("hostile")
    run = d / "run.h5"
    assert main(["survey", "--sim", "--n", "30", "--rings", "4", "--quiet", "--out", str(run)]) == 0
    sp, lab = SensorParams(), LabParams()
    params = {k: getattr(sp, k) if hasattr(sp, k) else getattr(lab, k) for k in PARAM_NAMES}
    cal = d / "cal.json"
    cal.write_text(json.dumps({"format": "sail-rig-calibration", "format_version": 1, "params": params}))
    return d, run, cal


def test_no_output_replaces_a_run_file_or_an_input_even_with_overwrite(files, capsys, tmp_path):
    # `calibrate RUN.h5 --out RUN.h5 --overwrite` replaced the measured run file with JSON;
    # `export ... --cal CAL --csv CAL --overwrite` replaced its own input.
    d, run, cal = files
    other = tmp_path / "other.nc"
    other.write_bytes(run.read_bytes())  # another run file, under a netCDF name
    before = {p: p.read_bytes() for p in (run, cal, other)}
    cases = [
        (["calibrate", str(run), "--out", str(run), "--overwrite"], "is also what this command reads"),
        (["calibrate", str(run), "--out", str(other), "--overwrite"], "is a sail-rig run file (measured data)"),
        (["export", str(run), "--cal", str(cal), "--csv", str(cal), "--overwrite"], "is also what this command reads"),
        (["export", str(run), "--netcdf", str(other), "--overwrite"], "is a sail-rig run file (measured data)"),
        (["study", "estimators", "--directions", "10", "--noise", "0.01", "--in-process", "--out", str(other),
          "--overwrite"], "is a sail-rig run file (measured data)"),
    ]
    for argv, expect in cases:
        assert main(argv) == 2, argv
        one_line(capsys, expect)
    assert {p: p.read_bytes() for p in before} == before


def _variant(run, path, name, value):
    import shutil

    import h5py

    shutil.copy(run, path)
    with h5py.File(path, "r+") as f:
        del f[name]
        if value is None:
            f.create_group(name)
        else:
            f[name] = value
    return path


@pytest.mark.parametrize("name, value, expect", [
    ("samples/image", np.full((30, 256), b"a", "S1"), "/samples/image holds |S1 values, expected numbers"),
    ("samples/joints_deg", np.full((30, 3), b"x", "S1"), "/samples/joints_deg holds |S1 values, expected numbers"),
    ("samples/ring", np.full(30, 0.5), "/samples/ring holds float64 values, expected integers"),
    ("samples/image", np.float64(5), "/samples/image has shape (), expected (n, 256)"),
    ("samples/image", None, "/samples/image is a group, not a dataset"),
], ids=["string-image", "string-joints", "float-ring", "scalar-image", "group-image"])
def test_run_file_with_wrong_dtypes_or_shapes(files, capsys, tmp_path, name, value, expect):
    # Strings where numbers belong ended calibrate, evaluate and export in a traceback.
    _, run, cal = files
    bad = _variant(run, tmp_path / "bad.h5", name, value)
    for argv in (["calibrate", str(bad)], ["evaluate", str(bad), "--cal", str(cal)],
                 ["export", str(bad), "--csv", str(tmp_path / "x.csv")]):
        assert main(argv) == 2
        one_line(capsys, expect)


@pytest.mark.parametrize("change, expect", [
    (lambda c: c["params"].update(h="4.37e-3"), "parameter(s) h = '4.37e-3' not finite numbers"),
    (lambda c: c["params"].update(h=4.37), "h = 4.37 m (Table 1 0.00437 m): not a sensor of this class"),
    (lambda c: c["params"].update(h=1e300), "h = 1e+300 m"),
    (lambda c: c["params"].update(rho_x=0.5), "rho_x = 0.5 m (beyond the array's length"),
    (lambda c: c.update(stderr="x"), '"stderr" is malformed'),
    (lambda c: c.update(format_version=2), "has format_version 2, newer than this sail-rig reads (1)"),
], ids=["string", "metres-for-mm", "huge", "rho-off-array", "malformed-stderr", "newer-version"])
def test_calibration_file_values_checked(files, capsys, tmp_path, change, expect):
    # A string "4.37e-3" was read as a number, h = 1e300 ended evaluate in ZeroDivisionError and a
    # malformed "stderr" in AttributeError; a newer format_version was read silently.
    import json

    _, run, cal = files
    c = json.loads(cal.read_text())
    change(c)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(c))
    assert main(["evaluate", str(run), "--cal", str(bad)]) == 2
    one_line(capsys, expect)


def test_calibration_file_unknown_keys_are_ignored(files):
    import json

    from sail_rig.calibration import load

    _, _, cal = files
    c = json.loads(cal.read_text())
    c["params"]["future_optic"] = 1.0
    c["sensor_fixed"] = {"n_glass": 1.52, "future_optic": 2.0}
    c["future_section"] = {"a": [1, 2]}
    cal2 = cal.parent / "future.json"
    cal2.write_text(json.dumps(c))
    assert load(cal2).sensor.n_glass == 1.52


@pytest.mark.parametrize("text, expect", [
    (b"\xff\xfe[stage]", "not a TOML text file (not UTF-8: byte 0xff at offset 0)"),
    (b'[stage]\ndriver = "sim"\n[stage.axes.Y]\nlo_deg = nan\n[sensor]\ndriver = "sim"\n',
     "line 4: stage.axes.Y.lo_deg: must be a finite number, got nan"),
    (b'[stage]\ndriver = "sim"\n[stage.axes.Z]\nnumber = 0\n[sensor]\ndriver = "sim"\n',
     "line 4: stage.axes.Z.number: must be 1..247"),
    (b'[stage]\ndriver = "esp301"\nport = "/dev/null"\n[stage.axes.Z]\nnumber = 4\n[sensor]\ndriver = "sim"\n',
     "stage.axes.Z.number: must be 1..3 (the ESP301's axes), got 4"),
    (b'[stage]\ndriver = "sim"\nposition_tolerance_deg = 0\n[sensor]\ndriver = "sim"\n',
     "line 3: stage.position_tolerance_deg: must be above 0 and at most 10, got 0.0"),
    (b'[stage]\ndriver = "sim"\nhome_mode = 99\n[sensor]\ndriver = "sim"\n', "stage.home_mode: must be at least 0"),
    (b'[stage]\ndriver = "sim"\n[sensor]\ndriver = "sim"\nbaudrate = 0\n', "line 5: sensor.baudrate: must be at least 1"),
    (b'[stage]\ndriver = "sim"\n[sim]\nseed = -1\n[sensor]\ndriver = "sim"\n',
     "line 4: sim.seed: must be an integer from 0 to 4294967295, got -1"),  # a numpy traceback
    (b'[stage]\ndriver = "sim"\n[sim]\nsettle_s = nan\n[sensor]\ndriver = "sim"\n',
     "line 4: sim.settle_s: must be at least 0 and at most 600 s, got nan"),  # "ready: a survey can start"
], ids=["not-utf8", "nan-limit", "station-0", "esp301-axis-4", "tolerance-0", "home-mode", "baud-0", "sim-seed",
        "sim-settle-nan"])
def test_rig_toml_values_checked(tmp_path, capsys, text, expect):
    # A non-UTF-8 file was a traceback; NaN limits were "lo_deg must be below hi_deg"; station 0 (the
    # Modbus broadcast address), a zero tolerance, home mode 99 and baud rate 0 were accepted.
    rig = tmp_path / "rig.toml"
    rig.write_bytes(text)
    assert main(["check", "--config", str(rig)]) == 2
    one_line(capsys, expect)


def test_output_reader_going_away_neither_stops_a_survey_nor_prints_a_traceback(tmp_path):
    # `sail-rig calibrate ... --json | head` ended in a BrokenPipeError traceback, and a survey piped
    # into a pager that was quit stopped at the next line it printed.
    import subprocess
    import sys

    from sail_rig.runfile import read_run

    root = Path(__file__).resolve().parents[1]
    run = tmp_path / "run.h5"
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "survey", "--sim", "--n", "30", "--rings", "4",
                             "--out", str(run)], cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first line
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and b"Traceback" not in err and b"BrokenPipe" not in err, err
    assert read_run(run).n == 30


def test_calibrate_with_every_parameter_fixed(files, capsys):
    # --fix of all 12 ended in "ValueError: every parameter is held fixed" with a traceback.
    _, run, _ = files
    assert main(["calibrate", str(run), "--fix", "h,rho_x,rho_y,psi,phi,eta1,eta2", "--fix",
                 "r1_x,r1_y,r2_x,r2_y,r2_z"]) == 2
    one_line(capsys, "--fix holds every one of the 12 parameters fixed: nothing to calibrate")


def test_an_empty_list_option_is_refused_not_taken_for_all_or_none(files, capsys, tmp_path):
    # `evaluate --methods ""` ran every method and `calibrate --fix ""` held none, silently (an empty
    # shell variable, a stray comma).
    _, run, cal = files
    for argv, expect in [(["evaluate", str(run), "--cal", str(cal), "--methods", ""], "--methods '' names no method"),
                         (["report", str(run), "--cal", str(cal), "--out", str(tmp_path / "r"), "--methods", ","],
                          "--methods ',' names no method"),
                         (["calibrate", str(run), "--fix", ""], "--fix '' names no parameter")]:
        assert main(argv) == 2, argv
        one_line(capsys, expect)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("argv, expect", [
    ("esp301 --stall-axis 7", "--stall-axis: must be an integer from 1 to 3"),  # was an IndexError traceback
    ("modbus --alarm-axis 0", "--alarm-axis: must be an integer from 1 to 3"),  # was accepted, axis -1 armed
    ("esp301 --velocity 0", "--velocity: must be above 0 and at most 360 deg/s"),  # ValueError traceback
    ("esp301 --velocity 1e300", "at most 360 deg/s (the controller's maximum)"),  # served a 1e300 deg/s table
    ("esp301 --acceleration nan", "--acceleration: must be a finite number"),
    ("esp301 --seed -1", "--seed: must be an integer from 0 to 4294967295"),  # numpy traceback
    ("esp301 --drop-p 2", "--drop-p: must be at least 0 and at most 1"),  # accepted
    ("esp301 --drop-reply -3", "--drop-reply: must be an integer of at least 1"),
    ("esp301 --delay-s -1", "--delay-s: must be above 0"),
    ("esp301 --settle -1", "--settle: must be at least 0 and at most 60 s"),
    ("modbus --power-cycle-at-move 0", "--power-cycle-at-move: must be an integer of at least 1"),
    ("modbus --steps-per-deg nan", "--steps-per-deg: must be a finite number"),  # served NaN positions
    ("esp301 --baudrate 12345", "--baudrate: must be one of 19200, 921600 (the ESP301's line speeds)"),
    ("modbus --baudrate 0", "--baudrate: must be one of 9600"),  # 0 was taken for the default
    ("ss330 --baudrate 7", "--baudrate: must be a standard line speed"),  # a pty cannot model 7 baud
    ("ss330 --address 300", "--address: must be 0..255 (an NSP address is one byte)"),
    ("ss330 --measurement-ms nan", "--measurement-ms: must be a finite number"),
    ("ss330 --crc-error-p 1.5", "--crc-error-p: must be at least 0 and at most 1"),
    ("ss330 --noise-bytes -1", "--noise-bytes: must be an integer from 1 to 4096"),
    ("ss330 --stop-after -1", "--stop-after: must be an integer of at least 0"),
])
def test_emulator_options_are_range_checked(argv, expect, capsys):
    # Each was served as given (or ended in a traceback once the emulator started); parsed only, so
    # that a check that is lost fails the test instead of serving forever.
    from sail_rig.cli import build_parser

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["emulate", *argv.split()])
    assert exc.value.code == 2
    one_line(capsys, expect)


@pytest.mark.parametrize("argv, expect", [
    (["esp301", "--drop-p", "0.7", "--garble-p", "0.7"], "--drop-p 0.7 and --garble-p 0.7 add up to more than 1"),
    (["modbus", "--tcp", "127.0.0.1:0", "--baudrate", "19200"], "--baudrate is the line speed of --pty"),
])
def test_emulator_options_that_contradict_each_other(argv, expect):
    # Both were served: 0.7 + 0.7 garbled every reply not dropped; --baudrate on TCP did nothing.
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-m", "sail_rig", "emulate", *argv], cwd=root, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and expect in p.stderr, p.stderr


@pytest.mark.parametrize("name, value", [("samples/image", np.float64(5)), ("samples", np.zeros(3))],
                         ids=["scalar-dataset", "samples-not-a-group"])
def test_a_malformed_run_file_in_the_folder_does_not_stop_the_window_opening(files, tmp_path, name, value):
    # `sail-rig gui --sim` run in a folder holding such a file ended in an IndexError traceback before
    # the window showed: its run list read every .h5 there (sail_rig.gui.runs.describe_run "never raises").
    import shutil

    import h5py

    from sail_rig.gui.runs import scan_runs

    _, run, _ = files
    shutil.copy(run, tmp_path / "good.h5")
    shutil.copy(run, tmp_path / "bad.h5")
    with h5py.File(tmp_path / "bad.h5", "r+") as f:
        del f[name]
        f[name] = value
    entries = {e.name: e for e in scan_runs(tmp_path)}
    assert entries["bad.h5"].state == "unreadable" and "cannot be read" in entries["bad.h5"].problem
    assert entries["good.h5"].state == "finished"


def test_a_device_or_pipe_is_never_written_over_nor_read_as_an_input(files, capsys, tmp_path):
    # As root, `export RUN --csv /dev/full --overwrite` and `calibrate RUN --out /dev/full --overwrite`
    # replaced the device node with a regular file (outputs are written beside and renamed over), and
    # `survey --out FIFO --overwrite` the named pipe; `evaluate --cal /dev/zero` and `check --config
    # /dev/zero` read without end; `repair FIFO` and `calibrate FIFO` blocked. (A pipe stands in for the device here, and the
    # argparse checks are tried by parsing, so that a lost check replaces nothing and reads nothing.)
    from sail_rig.cli import UserError, build_parser
    from sail_rig.commands._common import refuse_overwrite

    _, run, cal = files
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for argv, expect in [(["export", str(run), "--csv", str(fifo), "--overwrite"], "is a named pipe, not a file to write"),
                         (["calibrate", str(run), "--out", str(fifo)], "is a named pipe, not a file to write"),
                         (["survey", "--sim", "--out", str(fifo), "--overwrite"], "is a named pipe, not a file to write"),
                         (["evaluate", str(run), "--cal", "/dev/zero"], "/dev/zero is a device, not a file"),
                         (["check", "--config", "/dev/zero"], "/dev/zero is a device, not a file"),
                         # a run file through a pipe: HDF5's two-line 'Illegal seek', or a blocked open
                         (["calibrate", str(fifo)], "is a named pipe; a run file must be a regular file"),
                         (["survey", "--resume", str(fifo)], "is a named pipe; a run file must be a regular file"),
                         (["gui", "--sim", "--run", str(fifo)], "is a named pipe; a run file must be a regular file")]:
        with pytest.raises(SystemExit) as exc:
            build_parser().parse_args(argv)
        assert exc.value.code == 2
        one_line(capsys, expect)
    with pytest.raises(UserError, match="is a named pipe, not a file; not replacing it"):
        refuse_overwrite(str(fifo), True, "study")  # study --out has no argparse type
    assert main(["repair", str(fifo), str(run)]) == 2
    out, err = capsys.readouterr()
    assert err == f"sail-rig repair: error: {fifo}: is a named pipe, not a run file\n" and "nothing to repair" in out
    assert fifo.is_fifo()


def test_a_tour_of_more_points_than_the_solver_takes_is_planned_serpentine(monkeypatch):
    # `plan --sim --n 100000` (an --n the survey accepts) ended in a MemoryError traceback: the tour's
    # move-time matrix wanted 224 GiB; 2000 points took LKH-3 a minute. Above the cap: serpentine, said.
    from sequences import plans

    monkeypatch.setattr(plans, "TOUR_MAX_POINTS", 50)
    p = plans.ring_survey(n=60, n_rings=4, order="tour")
    assert p.order_info["solver"] == "serpentine: 60 points are more than the tour solver takes (50)"
    assert sorted(pt.index for pt in p.points) == list(range(60))
    ref = plans.ring_survey(n=60, n_rings=4, order="serpentine")
    assert [pt.index for pt in p.points] == [pt.index for pt in ref.points]
    assert plans.ring_survey(n=40, n_rings=4, order="tour").order_info["solver"] != p.order_info["solver"]


def test_the_predicted_accuracy_of_a_large_plan_is_computed_in_blocks(monkeypatch):
    # The per-sample CRLB rendered every image of the plan at once: 6.6 GB for 100 000 points.
    from sail_rig import predicted_accuracy as pa
    from sequences.plans import ring_survey

    joints = ring_survey(n=40, n_rings=4, order="grid").targets_deg()
    whole = pa.predict_calibration_accuracy(joints, n_field=200)
    monkeypatch.setattr(pa, "CRLB_BLOCK", 7)
    blocks = pa.predict_calibration_accuracy(joints, n_field=200)
    assert blocks.per_sample_rms_deg == pytest.approx(whole.per_sample_rms_deg, rel=1e-12)
    assert blocks.model_rms_deg == pytest.approx(whole.model_rms_deg, rel=1e-9)
