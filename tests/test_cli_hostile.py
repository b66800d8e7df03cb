"""Hostile input found by the qa round: each case one line on stderr, a non-zero exit, no traceback,
nothing measured lost.  One test per bug fixed (docs: /work/notes/qa.md)."""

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
