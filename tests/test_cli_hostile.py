"""Hostile input found by the qa round: each case one line on stderr, a non-zero exit, no traceback,
nothing measured lost.  One test per bug fixed."""

import argparse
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
], ids=["not-utf8", "nan-limit", "station-0", "esp301-axis-4", "tolerance-0", "home-mode", "baud-0"])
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
