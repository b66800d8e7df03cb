"""``sail-rig export``: the CSV and netCDF hold every sample with the run file's values."""

import contextlib
import csv
import io
import math

import numpy as np
import pytest

from sail_rig.calibration import N_PARAMS, Calibration, save
from sail_rig.cli import main
from sail_rig.config import sim_config
from sail_rig.evaluation import reference_sun_vectors
from sail_rig.optics import SensorParams, inverse_sun_vector
from sail_rig.runfile import RunWriter, read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sequences.plans import ring_survey
from sim_backends.world import TrueUnit

METHODS = ("peak", "centroid", "linear_phase", "nlsq")


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def run_and_cal(tmp_path_factory):
    """A simulated survey plus one dark row (no peaks), and the simulated unit's true calibration."""
    d = tmp_path_factory.mktemp("export")
    path = d / "run.h5"
    rig = open_session_rig(sim_config(), RigOptions(seed=4))
    try:
        plan = ring_survey(n=30, n_rings=4, settle_s=0.05)
        writer = create_run(path, rig, plan, RigOptions(seed=4))
        try:
            make_engine(rig, plan, writer).run()
        finally:
            writer.close()
    finally:
        rig.close()
    with RunWriter.reopen(path) as w:
        w.append({"point": 30, "image": np.full(256, 40, np.uint16), "ring": 0, "time": 1.8e9,
                  "joints_deg": [0.0, 0.0, 0.0], "commanded_deg": [0.0, 0.0, 0.0], "exposure": 20000.0,
                  "retries": 2})
    run = read_run(path)
    unit = TrueUnit.from_dict(run.truth.parameters)
    cal = Calibration(sensor=unit.params, lab=unit.lab, stderr={}, correlation=np.eye(N_PARAMS), converged=True)
    cal_path = d / "true.cal.json"
    save(cal, cal_path)
    return path, cal_path, run, cal


def _num(text):
    return math.nan if text == "" else float(text)


def test_csv_round_trip_holds_every_sample(run_and_cal, tmp_path):
    path, cal_path, run, cal = run_and_cal
    out = tmp_path / "samples.csv"
    rc, stdout, err = _main(["export", str(path), "--csv", str(out), "--cal", str(cal_path)])
    assert rc == 0, err
    assert f"export: {run.n} samples" in stdout
    with open(out, newline="") as fh:
        lines = fh.read().splitlines()
    header = lines[0].split(",")
    assert header[:4] == ["index", "point", "ring", "time_s"] and "nlsq_error_deg" in header
    rows = list(csv.DictReader(io.StringIO("\n".join(lines))))
    assert len(rows) == run.n == 31  # one header line, one row per sample
    col = lambda name: np.array([_num(r[name]) for r in rows])  # noqa: E731
    np.testing.assert_array_equal(col("index"), np.arange(run.n))
    np.testing.assert_array_equal(col("point"), run.extra["point"])
    np.testing.assert_array_equal(col("ring"), run.ring)
    np.testing.assert_array_equal(col("time_s"), run.time)  # exact: full precision text
    for k, j in enumerate(("theta1", "theta2", "theta3")):
        np.testing.assert_array_equal(col(f"{j}_deg"), run.joints_deg[:, k])
        np.testing.assert_array_equal(col(f"commanded_{j}_deg"), run.extra["commanded_deg"][:, k])
    np.testing.assert_array_equal(col("exposure"), run.extra["exposure"])
    np.testing.assert_array_equal(col("retries"), run.extra["retries"])
    # Peaks: the same estimator as a single-image call of sail_rig.ppe with the calibrated sensor.
    from sail_rig.ppe import estimate

    for i in (0, 7, 29):
        r = estimate(run.image[i], cal.sensor, method="nlsq")
        got = [_num(rows[i][f"nlsq_{p}_px"]) for p in ("m_x1", "m_x2", "m_y1", "m_y2")]
        np.testing.assert_allclose(got, r.peaks, atol=1e-9)
    # The error against Eq. 51 with the (true) calibration: the estimators' own accuracy.
    s_ref = reference_sun_vectors(run.joints_deg, cal)
    for m in METHODS:
        valid = col(f"{m}_valid")
        assert valid[:30].all() and valid[30] == 0 and rows[30][f"{m}_invalid_reason"] != ""
        assert rows[30][f"{m}_m_x1_px"] == "" and rows[30][f"{m}_error_deg"] == ""
        assert rows[0][f"{m}_invalid_reason"] == ""
    err_nlsq = col("nlsq_error_deg")[:30]
    assert np.all(err_nlsq < 0.1)
    z = np.radians(col("ref_zeta_deg"))
    np.testing.assert_allclose(np.cos(z), -s_ref[:, 2], atol=1e-12)


def test_csv_without_calibration_has_no_errors_and_nominal_sun_angles(run_and_cal, tmp_path):
    path, _, run, _ = run_and_cal
    out = tmp_path / "nominal.csv"
    rc, stdout, err = _main(["export", str(path), "--csv", str(out)])
    assert rc == 0, err
    assert "Table 1 nominal" in stdout
    header = out.read_text().splitlines()[0].split(",")
    assert not any("error" in h or h.startswith("ref_") for h in header)
    rows = list(csv.DictReader(open(out, newline="")))
    # The sun angles are Eqs. 4-8 of the exported peaks with Table 1's sensor ...
    peaks = np.array([[float(r[f"nlsq_{p}_px"]) for p in ("m_x1", "m_x2", "m_y1", "m_y2")] for r in rows[:30]])
    s0 = inverse_sun_vector(SensorParams(), peaks)
    zeta = np.array([float(r["nlsq_zeta_deg"]) for r in rows[:30]])
    np.testing.assert_allclose(zeta, np.degrees(np.arccos(-s0[:, 2])), atol=1e-9)
    # ... which is not the unit's (h, rho, psi, phi and the mounting differ): degrees off, not more.
    zeta_true = np.degrees(np.arccos(-run.truth.sun_vector[:30, 2]))
    assert np.all(np.abs(zeta - zeta_true) < 3.0) and np.max(np.abs(zeta - zeta_true)) > 0.05


def test_netcdf_has_labelled_dimensions_and_the_run_values(run_and_cal, tmp_path):
    import xarray as xr

    path, cal_path, run, cal = run_and_cal
    out, images = tmp_path / "samples.nc", tmp_path / "images.nc"
    rc, _, err = _main(["export", str(path), "--netcdf", str(out), "--cal", str(cal_path), "--images", str(images)])
    assert rc == 0, err
    with xr.open_dataset(out, decode_times=False) as ds:
        assert dict(ds.sizes) == {"sample": 31, "joint": 3, "estimator": 4, "peak": 4}
        assert list(ds["estimator"].values) == list(METHODS) and list(ds["peak"].values) == ["m_x1", "m_x2", "m_y1",
                                                                                          "m_y2"]
        assert ds["peaks_px"].dims == ("sample", "estimator", "peak")
        np.testing.assert_array_equal(ds["time"].values, run.time)
        np.testing.assert_array_equal(ds["joints_deg"].values, run.joints_deg)
        assert ds["joints_deg"].attrs["units"] == "degree"
        assert int(ds["valid"].sel(estimator="nlsq").sum()) == 30
        e = ds["error_deg"].sel(estimator="linear_phase").values
        assert np.isnan(e[30]) and np.all(e[:30] < 0.1)
        assert ds.attrs["sensor_id"] == run.attrs["sensor_id"]
    with xr.open_dataset(out) as ds:  # CF time: decodes to datetimes
        assert np.issubdtype(ds["time"].dtype, np.datetime64)
    with xr.open_dataset(images) as im:
        np.testing.assert_array_equal(im["image"].values, run.image)
        np.testing.assert_array_equal(im["pixel"].values, np.arange(-128, 128))


def test_bad_requests_are_refused(run_and_cal, tmp_path):
    path, _, run, _ = run_and_cal
    out = tmp_path / "a.csv"
    rc, _, err = _main(["export", str(path), "--csv", str(out), "--images", str(tmp_path / "img.png")])
    assert rc == 2 and "--images" in err and ".npy" in err and not out.exists()
    rc, _, _ = _main(["export", str(path), "--csv", str(out), "--images", str(tmp_path / "img.npy")])
    assert rc == 0 and np.array_equal(np.load(tmp_path / "img.npy"), run.image)
    before = out.read_bytes()
    rc, _, err = _main(["export", str(path), "--csv", str(out)])
    assert rc == 2 and "--overwrite" in err and out.read_bytes() == before
    rc, _, err = _main(["export", str(path), "--csv", str(path)])
    assert rc == 2 and "is also what this command reads" in err
    rc, _, err = _main(["export", str(tmp_path / "missing.h5"), "--csv", str(tmp_path / "b.csv")])
    assert rc == 2 and "no such file" in err
    rc, _, err = _main(["export", str(path), "--csv", str(out), "--netcdf", str(tmp_path / "c.nc")])
    assert rc == 2 and "not allowed with argument" in err and err.count("\n") == 1  # one line, exit 2


def test_a_minimal_layout_file_exports_with_empty_cells_for_what_it_lacks(tmp_path):
    import xarray as xr

    from _calib_data import survey, write_run

    path = tmp_path / "other_tool.h5"
    write_run(path, survey(0.0, seed=2, n=40), image_dtype="uint16")  # the minimum layout only (docs/conventions.md)
    run = read_run(path)
    out = tmp_path / "min.csv"
    rc, _, err = _main(["export", str(path), "--csv", str(out)])
    assert rc == 0, err
    rows = list(csv.DictReader(open(out, newline="")))
    assert len(rows) == 40 and [int(r["index"]) for r in rows] == list(range(40))
    assert all(r["point"] == "" and r["retries"] == "" and r["commanded_theta1_deg"] == "" for r in rows)
    np.testing.assert_array_equal([float(r["theta2_deg"]) for r in rows], run.joints_deg[:, 1])
    assert sum(r["nlsq_valid"] == "1" for r in rows) >= 38
    nc = tmp_path / "min.nc"
    rc, _, err = _main(["export", str(path), "--netcdf", str(nc)])
    assert rc == 0, err
    with xr.open_dataset(nc) as ds:
        assert "point" not in ds and "retries" not in ds and ds.sizes["sample"] == 40
