"""Study building blocks: directions uniform in solid angle, per-block seeds, the reduction."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sail_rig.cli import main
from sail_rig.optics import forward_peaks
from sail_rig.ppe import crlb
from sail_rig.study.directions import STREAM_DIRECTIONS, stream, uniform_directions
from sail_rig.study.estimators import EstimatorStudy, run_block, run_estimator_study
from sail_rig.study.reduce import BIN_RATIO, ErrorAccumulator, quantile_from_histogram
from sail_rig.study.units import StudyUnit, draw_unit, study_units


def test_directions_uniform_in_solid_angle():
    s0 = uniform_directions(np.random.default_rng(1), 20000, 70.0)
    assert np.allclose(np.linalg.norm(s0, axis=1), 1.0)
    cz = -s0[:, 2]
    assert cz.min() >= np.cos(np.radians(70.0)) - 1e-12 and cz.max() <= 1.0
    # cos(zeta) uniform on [cos 70, 1], azimuth uniform on [0, 2 pi)
    lo = np.cos(np.radians(70.0))
    assert stats.kstest((cz - lo) / (1 - lo), "uniform").pvalue > 1e-3
    az = np.mod(np.arctan2(-s0[:, 1], -s0[:, 0]), 2 * np.pi)
    assert stats.kstest(az / (2 * np.pi), "uniform").pvalue > 1e-3
    # ... and not uniform in zeta (that would crowd the boresight)
    z = np.degrees(np.arccos(cz))
    assert stats.kstest(z / 70.0, "uniform").pvalue < 1e-6


def test_block_results_depend_on_block_index_not_on_the_number_of_blocks():
    small = EstimatorStudy(n_directions=300, noise=(0.01,), methods=("peak", "nlsq"), block_size=100, seed=9)
    big = EstimatorStudy(n_directions=900, noise=(0.01,), methods=("peak", "nlsq"), block_size=100, seed=9)
    a, b = run_block(small, 2), run_block(big, 2)
    np.testing.assert_array_equal(a.errors.sum, b.errors.sum)
    np.testing.assert_array_equal(a.errors.hist, b.errors.hist)
    c = run_block(big, 3)
    assert not np.array_equal(a.errors.sum, c.errors.sum)  # another block, other directions


def test_accumulator_matches_numpy_and_p99_within_a_bin():
    rng = np.random.default_rng(3)
    parts, all_e = [], []
    for _ in range(5):
        e = rng.lognormal(np.log(0.01), 0.8, 4000)
        valid = rng.random(e.size) > 0.02
        reason = np.where(valid, -1, 2)
        acc = ErrorAccumulator.empty((1,), 4, 3)
        acc.add(0, np.where(valid, e, np.nan), valid, reason, rng.integers(0, 3, e.size))
        parts.append(acc)
        all_e.append(e[valid])
    tot = ErrorAccumulator.combine(parts)
    e = np.concatenate(all_e)
    assert tot.n_valid[0] == e.size and tot.n[0] == 20000
    assert tot.reasons[0, 2] == 20000 - e.size
    assert tot.mean[0] == pytest.approx(e.mean(), rel=1e-12)
    assert tot.rms[0] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    assert tot.maximum[0] == e.max()
    assert tot.mean_stderr[0] == pytest.approx(e.std(ddof=1) / np.sqrt(e.size), rel=1e-9)
    for q in (0.5, 0.9, 0.99):
        exact = np.quantile(e, q)
        assert abs(np.log(tot.quantile(q)[0] / exact)) < np.log(BIN_RATIO), q
    assert np.isnan(quantile_from_histogram(np.zeros((1, tot.hist.shape[-1]), dtype=int), 0.99)[0])


def test_study_reduces_the_crlb_of_its_own_directions():
    spec = EstimatorStudy(n_directions=250, noise=(0.005, 0.02), methods=("centroid",), block_size=100, seed=4)
    res = run_estimator_study(spec, scheduler="loop", quiet=True)
    s0 = np.concatenate([uniform_directions(stream(4, STREAM_DIRECTIONS, b), hi - lo, 70.0)
                         for b, (lo, hi) in enumerate(spec.blocks)])
    c = crlb(spec.units[0].params, s0, sigma_g=0.02)
    ds = res.to_dataset()
    assert ds["crlb_mean_error_deg"].sel(noise=0.02).item() == pytest.approx(np.degrees(c.angle_mean).mean(), rel=1e-9)
    assert ds["crlb_rms_error_deg"].sel(noise=0.005).item() == pytest.approx(
        0.25 * np.degrees(np.sqrt(np.mean(c.angle_rms**2))), rel=1e-9)
    assert ds["valid_fraction"].sel({"method": "centroid"}).values.tolist() == [1.0, 1.0]
    assert int(ds["n_valid_by_zeta"].sum()) == 2 * 250


def test_drawn_units_are_reproducible_and_differ():
    a, b = study_units(7, 3), study_units(7, 3)
    assert a == b
    assert len({u.params.h for u in a}) == 3
    assert study_units(7, 0) == [StudyUnit()]
    u = draw_unit(np.random.default_rng(0))
    assert u.estimator_params().h == u.params.h and u.estimator_params().w == StudyUnit().params.w
    # the drawn unit's peaks stay on the array over the field (a usable unit)
    s0 = uniform_directions(np.random.default_rng(1), 500, 70.0)
    m = forward_peaks(u.params, s0)
    assert np.all(np.abs(m) < 128)


@pytest.mark.parametrize("argv, message", [
    (["--noise", "0.01,abc"], "--noise: expected comma-separated numbers, got '0.01,abc'"),
    (["--noise", "-0.01"], "noise level sigma_G -0.01 must be in [0, 1]"),
    (["--noise", "0.01", "--methods", "nlsq,fancy"], "unknown method(s) fancy; choose from"),
    (["--noise", "0.01", "--directions", "0"], "--directions must be >= 1, got 0"),
    (["--noise", "0.01", "--zeta-max", "95"], "the field's limit must be in (0, 90) deg, got 95.0"),
    (["--noise", "0.01", "--in-process", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
    (["--noise", "0.01", "--lamp-radius-deg", "0.26,7"], "lamp radius 7.0 deg must be in (0, 5) deg"),
    (["--noise", "0.01", "--lamp-radius-deg", "0.3,0.3"], "lamp radii repeat"),
    (["--noise", "0.01", "--lamp-radius-deg", "big"], "--lamp-radius-deg: expected comma-separated numbers"),
])
def test_bad_options_are_one_line_errors(argv, message, tmp_path, capsys):
    base = ["study", "estimators", "--directions", "10", "--out", str(tmp_path / "s.nc")]
    merged = base + argv if "--directions" not in argv else base[:2] + argv + ["--out", str(tmp_path / "s.nc")]
    assert main(merged) == 2
    err = capsys.readouterr().err
    assert err.startswith("sail-rig study: error: ") and message in err, err
    assert not (tmp_path / "s.nc").exists()


def test_output_extension_chooses_the_format(tmp_path, capsys):
    assert main(["study", "estimators", "--directions", "10", "--noise", "0.01", "--out",
                 str(tmp_path / "s.csv")]) == 2
    assert "FILE.nc (netCDF) or DIR.zarr (zarr)" in capsys.readouterr().err
    assert main(["study", "estimators", "--directions", "10", "--noise", "0.01", "--out",
                 str(tmp_path / "nowhere" / "s.nc")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_sub_batches_do_not_change_a_block(monkeypatch):
    """A block is estimated in sub-batches of CHUNK directions: the same per-direction results
    as one batch (counts and histogram exactly; sums to rounding)."""
    import sail_rig.study.estimators as est

    spec = EstimatorStudy(n_directions=600, noise=(0.005, 0.02), methods=("centroid", "linear_phase", "nlsq"),
                          block_size=600, seed=4)
    monkeypatch.setattr(est, "CHUNK", 10**6)
    whole = run_block(spec, 0)
    monkeypatch.setattr(est, "CHUNK", 64)
    parts = run_block(spec, 0)
    np.testing.assert_array_equal(whole.errors.hist, parts.errors.hist)
    np.testing.assert_array_equal(whole.errors.n_valid, parts.errors.n_valid)
    np.testing.assert_allclose(whole.errors.sum, parts.errors.sum, rtol=1e-12)
    np.testing.assert_allclose(whole.crlb_rms2_sum, parts.crlb_rms2_sum, rtol=1e-12)


FAULTS_SCRIPT = """
from sail_rig.study.estimators import EstimatorStudy, run_block
spec = EstimatorStudy(n_directions=3072, noise=(0.01,), methods=("linear_phase", "nlsq"), block_size=1024, seed=1)
r = [run_block(spec, b) for b in range(3)]
print(r[-1].minor_faults, r[-1].allocator)
"""


def test_allocator_keeps_a_block_free_of_page_faults_where_a_dask_nanny_set_malloc_trim():
    """A Dask nanny starts its worker with MALLOC_TRIM_THRESHOLD_=65536, which makes glibc mmap
    and unmap every temporary above 128 KiB: 5-7x the page faults and 1.5x the CPU per block
    (issue 15).  The study's own allocator settings keep a block (after the first) at almost
    none, in such a process as in any other; without them (SAIL_RIG_STUDY_MALLOC=off) it takes
    tens of thousands."""
    import os
    import subprocess
    import sys

    from sail_rig.study import malloc

    if malloc._libc() is None:
        pytest.skip("glibc's mallopt only")

    def faults(**env):
        e = {k: v for k, v in os.environ.items() if k != "SAIL_RIG_STUDY_MALLOC"}
        out = subprocess.run([sys.executable, "-c", FAULTS_SCRIPT], env={**e, "MALLOC_TRIM_THRESHOLD_": "65536", **env},
                             capture_output=True, text=True, check=True).stdout.split(maxsplit=1)
        return int(out[0]), out[1]

    tuned, text = faults()
    untuned, text_off = faults(SAIL_RIG_STUDY_MALLOC="off")
    assert "mallopt" in text and "unchanged" in text_off
    assert untuned > 20_000, untuned  # the effect is there to remove (the test can fail)
    assert tuned < 1_000, (tuned, untuned)


def test_lamp_sizes_are_a_dimension_and_the_suns_equals_the_plain_study():
    """--lamp-radius-deg: a lamp_radius dimension; Table 1's own source radius (0.26 deg) gives
    the study without the dimension exactly (the same directions and noise); a larger lamp
    widens the peaks, which raises the CRLB and NLSQ's error."""
    base = dict(n_directions=240, noise=(0.01, 0.02), methods=("linear_phase", "nlsq"), block_size=120, seed=3)
    plain = run_estimator_study(EstimatorStudy(**base), scheduler="loop", quiet=True).to_dataset()
    lamps = run_estimator_study(EstimatorStudy(**base, lamp_radius_deg=(0.26, 1.0)), scheduler="loop",
                                quiet=True)
    ds = lamps.to_dataset()
    assert ds["mean_error_deg"].dims == ("method", "noise", "lamp_radius")
    assert ds["crlb_rms_error_deg"].dims == ("noise", "lamp_radius")
    assert list(ds["lamp_radius"].values) == [0.26, 1.0]
    sun = ds.sel(lamp_radius=0.26)
    for k in ("mean_error_deg", "rms_error_deg", "error_histogram", "crlb_rms_error_deg", "invalid_count"):
        np.testing.assert_array_equal(sun[k].values, plain[k].values, err_msg=k)
    big = ds.sel(lamp_radius=1.0)
    assert np.all(big["crlb_rms_error_deg"].values > 1.05 * sun["crlb_rms_error_deg"].values)  # x1.14
    cell = {"method": "nlsq", "noise": 0.02}  # a dict: sel(method=...) is xarray's own keyword
    assert float(big["rms_error_deg"].sel(cell)) > float(sun["rms_error_deg"].sel(cell))
    table = lamps.table()
    assert "lamp" in table.splitlines()[2] and " 1.000 " in table


def test_lamp_sizes_through_the_command_line(tmp_path, capsys):
    import xarray as xr

    out = tmp_path / "lamps.nc"
    assert main(["study", "estimators", "--directions", "40", "--noise", "0.01", "--methods", "nlsq",
                 "--lamp-radius-deg", "0.26,0.5", "--tolerance-draws", "2", "--in-process", "--quiet",
                 "--out", str(out)]) == 0
    assert "x 2 lamp size(s) x 2 unit(s)" in capsys.readouterr().out
    with xr.open_dataset(out) as ds:
        assert ds["mean_error_deg"].dims == ("method", "noise", "lamp_radius", "unit")
        assert ds["lamp_radius"].attrs["units"] == "deg"
        assert int(ds["n_samples"].sum()) == 40 * 2 * 2
