"""End to end: rendered survey images in a minimal-layout run file through the CLI."""

import json

import h5py
import numpy as np
import pytest

from sail_rig.calibration import PARAM_NAMES, load
from sail_rig.cli import main
from sail_rig.optics import IMAGE_MODEL_FIELDS, SensorParams, angle_between, solve_sun_vector
from sail_rig.ppe import estimate_batch
from sail_rig.runfile import read_run
from sail_rig.survey import weighted_stats

from _calib_data import survey, write_run

METHOD = "nlsq"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    cal_run, ev_run = d / "cal.h5", d / "eval.h5"
    ev = survey(0.5, seed=2)  # other points than the calibration survey
    write_run(cal_run, survey(0.0, seed=1), image_dtype="uint16")  # raw counts with a dark level
    write_run(ev_run, ev)
    return d, cal_run, ev_run, ev


@pytest.fixture(scope="module")
def calibrated(runs):
    d, cal_run, _, _ = runs
    cal_file = d / "unit.cal.json"
    return cal_file, _run_main(["calibrate", str(cal_run), "--json", "--out", str(cal_file), "--method", METHOD])


def _run_main(argv):
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def test_minimal_run_calibrates_with_conventions_json(calibrated):
    cal_file, (rc, out, err) = calibrated
    assert rc == 0, err
    d = json.loads(out)
    # The 12 of Eq. 51, and the optics the image model fitted under their SensorParams names.
    assert set(d["params"]) == set(PARAM_NAMES) | set(IMAGE_MODEL_FIELDS)
    assert all(isinstance(v, float) for v in d["params"].values())
    nominal = SensorParams()  # a Table 1 unit: the fitted optics are Table 1's
    assert d["params"]["w"] == pytest.approx(nominal.w, rel=0.005)
    assert d["params"]["d_x"] == pytest.approx(nominal.d_x, abs=0.1e-6)
    assert d["params"]["d_y"] == pytest.approx(nominal.d_y, abs=0.1e-6)
    assert d["params"]["xi_max"] == pytest.approx(nominal.xi_max, rel=0.05)
    # the optics held fixed, and what nothing fits (per-slit widths, the lamp's gradient); only the
    # optics are in the identifiability
    assert set(d["error_budget"]) == {"n_glass", "pixel_pitch", "slit_widths", "lamp_gradient"}
    assert set(d["identifiability"]["optics"]) == {"n_glass", "pixel_pitch"} and d["identifiability"]["singular_values"]
    assert isinstance(d["rms_error_deg"], float) and d["rms_error_deg"] < 0.02
    assert d["n_used"] >= 390 and d["n_used"] + d["n_rejected"] == 400
    assert d["converged"] is True and d["evaluations"]["global"] > 0 and d["evaluations"]["local"] > 0
    cal = load(cal_file)
    assert {**cal.params, **cal.optics} == pytest.approx(d["params"], rel=0, abs=0)
    assert cal.sensor.w == d["params"]["w"] and cal.sensor.amp_y2 == d["params"]["amp_y2"]


def test_calibrated_model_matches_truth_on_another_survey(calibrated, runs):
    cal = load(calibrated[0])
    _, _, ev_run, ev = runs
    run = read_run(ev_run)  # the evaluation survey's images, as written
    pk = estimate_batch(run.image, cal.sensor, METHOD)
    s_est, ok = solve_sun_vector(cal.sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    st = weighted_stats(np.degrees(angle_between(s_est, ev.sun_vector)), run.weights, ok & pk.valid)
    assert st.n_valid >= 395
    assert st.rms <= 0.015


def test_evaluate_json_has_conventions_keys(calibrated, runs):
    _, _, ev_run, _ = runs
    rc, out, err = _run_main(["evaluate", str(ev_run), "--cal", str(calibrated[0]), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert d["n"] == 400
    for m in ("peak", "centroid", "linear_phase", "nlsq"):
        assert {"mean_error_deg", "rms_error_deg", "max_error_deg", "n_valid"} <= set(d["methods"][m])
    assert 0.5 < d["fidelity"]["weighted_mean_percent"] < 2.0  # sigma_g = 1% noise, same model


def test_zeta_max_and_fix_options(runs, tmp_path):
    rc, out, err = _run_main(["calibrate", str(runs[1]), "--json", "--zeta-max", "45", "--fix", "h,r2_z",
                              "--method", METHOD, "--global-evals", "100"])
    assert rc == 0, err
    d = json.loads(out)
    assert d["n_used"] < 300 and d["rejected"]["beyond 45 deg"] >= 100
    assert d["params"]["h"] == 4.37e-3 and d["params"]["r2_z"] == 0.0  # held at the prior (Table 1)
    assert d["stderr"]["h"] == 0.0 and d["fixed"] == ["h", "r2_z"]
    rc, _, err = _run_main(["calibrate", str(runs[1]), "--fix", "height"])
    assert rc == 2 and "unknown parameter(s) height" in err


def test_unconverged_fit_is_refused(runs, tmp_path):
    out_cal = tmp_path / "cal.json"
    rc, out, err = _run_main(["calibrate", str(runs[1]), "--out", str(out_cal), "--method", METHOD,
                              "--global-evals", "0", "--local-evals", "1"])
    assert rc == 2 and "did not converge" in err and str(runs[1]) in err and "nothing written" in err
    assert not out_cal.exists()


def test_out_refuses_to_overwrite(calibrated, runs):
    cal_file, _ = calibrated
    before = cal_file.read_bytes()
    rc, out, err = _run_main(["calibrate", str(runs[1]), "--out", str(cal_file)])
    assert rc == 2 and "exists" in err and "--overwrite" in err and out == ""
    assert cal_file.read_bytes() == before


def test_report_writes_pngs_and_html(calibrated, runs, tmp_path):
    out_dir = tmp_path / "report"
    rc, out, err = _run_main(["report", str(runs[2]), "--cal", str(calibrated[0]), "--out", str(out_dir)])
    assert rc == 0, err
    pngs = sorted(p.name for p in out_dir.glob("*.png"))
    assert pngs == ["cumulative_error.png", "error_map.png", "fidelity.png", "residual_vectors.png"]
    for p in out_dir.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    page = (out_dir / "index.html").read_text()
    assert all(n in page for n in pngs) and "r2_z" in page and "Table 3" in page
    # the optics section: the fitted image model, the error budget and identifiability
    assert "Error budget" in page and "Identifiability" in page and "n_glass" in page and "amp_y1" in page
    rc, _, err = _run_main(["report", str(runs[2]), "--cal", str(calibrated[0]), "--out", str(out_dir)])
    assert rc == 2 and "--overwrite" in err


def _copy_without(src, dst, drop=None, replace=None):
    with h5py.File(src, "r") as f, h5py.File(dst, "w") as g:
        for k, v in f.attrs.items():
            g.attrs[k] = v
        for name in ("samples/joints_deg", "samples/image", "samples/ring", "samples/time",
                     "rings/zeta_lo_deg", "rings/zeta_hi_deg", "rings/count"):
            if name == drop:
                continue
            g[name] = (replace or {}).get(name, f[name][...])


@pytest.mark.parametrize("case, expect", [
    ("missing", r"has no dataset /samples/ring"),
    ("shape", r"/samples/image has shape \(400, 128\)"),
    ("few", r"too few to calibrate 12 parameters"),
    ("not_hdf5", r"not an HDF5 file"),
    ("absent", r"no such file"),
])
def test_bad_files_give_clear_messages(runs, tmp_path, case, expect):
    _, cal_run, _, _ = runs
    bad = tmp_path / f"{case}.h5"
    if case == "missing":
        _copy_without(cal_run, bad, drop="samples/ring")
    elif case == "shape":
        with h5py.File(cal_run, "r") as f:
            img = f["samples/image"][:, :128]
        _copy_without(cal_run, bad, replace={"samples/image": img})
    elif case == "few":
        with h5py.File(cal_run, "r") as f:
            img = f["samples/image"][...]
        img[20:] = 500  # dark frames: no sun in 380 of the images
        _copy_without(cal_run, bad, replace={"samples/image": img})
    elif case == "not_hdf5":
        bad.write_text("joints,image\n")
    out_cal = tmp_path / "never.json"
    rc, out, err = _run_main(["calibrate", str(bad), "--out", str(out_cal), "--method", METHOD])
    assert rc == 2 and "Traceback" not in err
    assert str(bad) in err
    import re

    assert re.search(expect, err), err
    assert not out_cal.exists()


def _variant(src, dst, joints=None, image=None, rows=None):
    """A copy of run file ``src`` with its joints or images replaced, or only its first ``rows``."""
    with h5py.File(src, "r") as f:
        data = {k: f[k][...] for k in ("samples/joints_deg", "samples/image", "samples/ring", "samples/time")}
        rings = {k: f[k][...] for k in ("rings/zeta_lo_deg", "rings/zeta_hi_deg", "rings/count")}
        attrs = dict(f.attrs)
    if joints is not None:
        data["samples/joints_deg"] = joints(data["samples/joints_deg"].copy())
    if image is not None:
        data["samples/image"] = image(data["samples/image"].copy())
    if rows is not None:
        data = {k: v[:rows] for k, v in data.items()}
    with h5py.File(dst, "w") as g:
        g.attrs.update(attrs)
        for k, v in {**data, **rings}.items():
            g[k] = v
    return dst


def test_evaluate_and_report_refuse_unusable_runs(calibrated, runs, tmp_path):
    cal = str(calibrated[0])
    zeros = _variant(runs[2], tmp_path / "zeros.h5", image=lambda im: np.zeros_like(im))
    five = _variant(runs[2], tmp_path / "five.h5", rows=5)
    for run, expect in ((zeros, "only 0 of 400 planned samples valid (0.0%; not valid: 400 no signal (flat image)): "
                                "fewer than the 90% needed for results (--min-valid); nothing reported"),
                        (five, "only 5 of 400 planned samples valid (1.2%; not valid: 395 not recorded): fewer")):
        for cmd in (["evaluate", str(run), "--cal", cal], ["report", str(run), "--cal", cal, "--out",
                                                           str(tmp_path / "rep")]):
            rc, out, err = _run_main(cmd)
            assert rc == 2 and out == "" and err.count("\n") == 1 and expect in err, err
    assert not (tmp_path / "rep" / "index.html").exists()


def test_nan_joints_are_rejected_with_their_reason_and_warned_about(calibrated, runs, tmp_path):
    cal = str(calibrated[0])
    bad_rows = [0, 10, 11, 12, 13, 14, 15, 16, 17, 399]

    def nan_joints(j):
        j[bad_rows] = np.nan
        return j

    run = _variant(runs[2], tmp_path / "nan.h5", joints=nan_joints)
    rc, out, err = _run_main(["evaluate", str(run), "--cal", cal, "--json", "--methods", METHOD, "--no-synthetic"])
    assert rc == 0, err
    assert err.startswith("sail-rig evaluate: warning: results from ") and "10 non-finite joint angles" in err
    d = json.loads(out)
    assert d["usable"]["not_valid"]["non-finite joint angles"] == 10 and d["usable"]["n_valid"] <= 390
    assert "10 non-finite joint angles" in d["warnings"][0] and d["methods"][METHOD]["n_valid"] <= 390
    rc, out, err = _run_main(["evaluate", str(run), "--cal", cal, "--methods", METHOD, "--min-valid", "0.99"])
    assert rc == 2 and "fewer than the 99% needed" in err
    rc, out, err = _run_main(["report", str(run), "--cal", cal, "--out", str(tmp_path / "rep"), "--methods", METHOD])
    assert rc == 0, err
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "results from" in page and "10 non-finite joint angles" in page
    assert "WARNING: results from" in out and out.count("10 non-finite joint angles") == 1
    # Calibration names the reason: NaN joints are not "no valid peaks".
    cal_run = _variant(runs[1], tmp_path / "cal_nan.h5", joints=nan_joints)
    rc, out, err = _run_main(["calibrate", str(cal_run), "--json", "--method", METHOD, "--global-evals", "100"])
    assert rc == 0, err
    rej = json.loads(out)["rejected"]
    assert rej.get("non-finite joint angles") == 10 and "no valid peaks" not in rej, rej


def test_non_finite_calibration_values_are_refused(calibrated, runs, tmp_path):
    d = json.loads(calibrated[0].read_text())
    d["params"]["r1_x"] = float("nan")
    d["params"]["eta1"] = float("inf")
    bad = tmp_path / "bad.cal.json"
    bad.write_text(json.dumps(d))  # NaN, Infinity: what json.dumps writes for them
    expect = "not a usable calibration: parameter(s) eta1 = inf, r1_x = nan not finite numbers"
    for argv in (["evaluate", str(runs[2]), "--cal", str(bad)],
                 ["report", str(runs[2]), "--cal", str(bad), "--out", str(tmp_path / "rep")],
                 ["calibrate", str(runs[1]), "--prior", str(bad)]):
        rc, out, err = _run_main(argv)
        assert rc == 2 and err.count("\n") == 1 and expect in err and "Error" not in err, err
