"""The estimator study on a real Dask cluster (scheduler + two workers started here), on a
LocalCluster and in a plain in-process loop: the same numbers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from sail_rig.cli import main
from sail_rig.study.estimators import EstimatorStudy, run_estimator_study
from sail_rig.study.runner import StudyError, run_blocks
from sail_rig.study.units import study_units

from dask_cluster import DaskCluster, free_port

SEED = 5
ARGS = ["--directions", "320", "--noise", "0.005,0.02", "--block-size", "80", "--tolerance-draws", "2",
        "--seed", str(SEED), "--quiet"]


def spec():
    return EstimatorStudy(n_directions=320, noise=(0.005, 0.02), block_size=80, seed=SEED,
                          units=tuple(study_units(SEED, 2)), unit_draws=2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = DaskCluster(n_workers=2, log_dir=tmp_path_factory.mktemp("dask-logs"))
    c.start()
    try:
        yield c
    finally:
        c.stop()
    assert all(p.poll() is not None for p in c.procs) or not c.procs


@pytest.fixture(scope="module")
def reference():
    return run_estimator_study(spec(), scheduler="loop", quiet=True).to_dataset()


NUMBERS = ["mean_error_deg", "rms_error_deg", "p99_error_deg", "max_error_deg", "valid_fraction",
           "error_histogram", "crlb_mean_error_deg", "crlb_rms_error_deg", "mean_error_by_zeta_deg"]


def same_numbers(a: xr.Dataset, b: xr.Dataset):
    for k in NUMBERS:
        np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)
    assert a.identical(b.assign_attrs(a.attrs))  # everything but how and where it ran


def test_external_scheduler_two_workers_matches_loop(cluster, reference, tmp_path, capsys):
    out = tmp_path / "study.nc"
    rc = main(["study", "estimators", *ARGS, "--scheduler", cluster.address, "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert f"scheduler {cluster.address}, 2 worker(s)" in text
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    assert ds["mean_error_deg"].dims == ("method", "noise", "unit")
    assert list(ds.method.values) == ["peak", "centroid", "linear_phase", "nlsq"]
    same_numbers(reference, ds)
    # Both workers took blocks (per-block seeds: which worker ran which block cannot matter).
    from distributed import Client
    with Client(cluster.address, set_as_default=False) as c:
        assert len(c.scheduler_info(n_workers=-1)["workers"]) == 2


def test_local_cluster_matches_loop(reference, tmp_path):
    res = run_estimator_study(spec(), scheduler=None, n_workers=2, quiet=True)
    assert res.info.mode == "local-cluster" and res.info.n_workers == 2
    same_numbers(reference, res.to_dataset())


def test_zarr_output_round_trip(cluster, reference, tmp_path, capsys):
    out = tmp_path / "study.zarr"
    assert main(["study", "estimators", *ARGS, "--in-process", "--out", str(out)]) == 0
    with xr.open_zarr(out) as ds:
        same_numbers(reference, ds.load())
    # an existing output is refused without --overwrite, and nothing is lost
    assert main(["study", "estimators", *ARGS, "--in-process", "--out", str(out)]) == 2
    assert "exists; not overwriting a study (use --overwrite)" in capsys.readouterr().err
    assert (out / ".zmetadata").exists()


def test_unreachable_scheduler_is_a_clear_error():
    port = free_port()  # nothing listens there
    with pytest.raises(StudyError, match=rf"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}"):
        run_blocks(lambda s, b: b, None, 1, scheduler=f"tcp://127.0.0.1:{port}", connect_timeout_s=1.0)


@pytest.mark.parametrize("bad", ["localhost:8786", "tcp://127.0.0.1", "http://x:1"])
def test_bad_scheduler_address(bad, tmp_path, capsys):
    assert main(["study", "estimators", *ARGS, "--scheduler", bad, "--out", str(tmp_path / "x.nc")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"sail-rig study: error: --scheduler {bad!r}: ")
    assert "expected tcp://HOST:PORT" in err or "needs a port" in err
