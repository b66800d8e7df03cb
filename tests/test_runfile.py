import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from sail_rig.runfile import RunFileError, RunWriter, read_run, recover, write_minimal_run
from sail_rig.survey import ring_grid

ROOT = Path(__file__).resolve().parents[1]


def rings_of(grid):
    return {"zeta_lo_deg": np.degrees(grid.zeta_lo), "zeta_hi_deg": np.degrees(grid.zeta_hi), "count": grid.count}


def sample(i, grid):
    rng = np.random.default_rng(i)
    return {"point": i, "joints_deg": [0.0, -np.degrees(grid.zeta[i]), 1.0 * i], "commanded_deg": [0, 0, 0],
            "image": rng.integers(0, 4096, 256), "ring": grid.ring[i], "time": 1.7e9 + i, "retries": i % 3}


def test_write_and_read_back(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=rings_of(grid), plan={"n": 400}, attrs={"note": "first light"},
                          truth={"h": 4.3e-3}) as w:
        for i in range(10):
            w.append(sample(i, grid), truth={"sun_vector": grid.sun_vectors[i], "joints_deg": [0, 0, i]})
    run = read_run(path)
    assert run.n == 10
    np.testing.assert_array_equal(run.image[3], sample(3, grid)["image"])
    np.testing.assert_array_equal(run.extra["retries"], [i % 3 for i in range(10)])
    assert run.attrs["note"] == "first light" and run.plan == {"n": 400}
    assert run.truth.parameters == {"h": 4.3e-3}
    np.testing.assert_allclose(run.truth.sun_vector, grid.sun_vectors[:10])
    np.testing.assert_allclose(run.weights, grid.weights[:10])


def test_refuses_to_overwrite(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    RunWriter.create(path, rings=rings_of(grid)).close()
    with pytest.raises(RunFileError, match="exists already"):
        RunWriter.create(path, rings=rings_of(grid))


def test_minimal_layout_reads(tmp_path):
    grid = ring_grid(40, 70, 5)
    path = tmp_path / "min.h5"
    write_minimal_run(path, np.zeros((40, 3)), np.ones((40, 256), "f4"), grid.ring, np.arange(40.0),
                      np.degrees(grid.zeta_lo), np.degrees(grid.zeta_hi), grid.count)
    run = read_run(path)
    assert run.n == 40 and run.truth is None and run.image.dtype == np.float32
    assert run.weights.sum() == pytest.approx(grid.total_solid_angle)


def test_bad_files_name_the_problem(tmp_path):
    grid = ring_grid(40, 70, 5)
    path = tmp_path / "bad.h5"
    write_minimal_run(path, np.zeros((40, 3)), np.ones((40, 256)), grid.ring, np.arange(40.0),
                      np.degrees(grid.zeta_lo), np.degrees(grid.zeta_hi), grid.count)
    with h5py.File(path, "a") as f:
        del f["samples/time"]
    with pytest.raises(RunFileError, match=r"bad.h5: has no dataset /samples/time"):
        read_run(path)
    with h5py.File(path, "a") as f:
        f["samples/time"] = np.arange(40.0)
        del f["samples/joints_deg"]
        f["samples/joints_deg"] = np.zeros((40, 2))
    with pytest.raises(RunFileError, match="joints_deg has shape"):
        read_run(path)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(RunFileError, match="junk.h5"):
        read_run(tmp_path / "junk.h5")
    with pytest.raises(RunFileError, match="no such file"):
        read_run(tmp_path / "missing.h5")


WRITER = textwrap.dedent("""
    import sys, time, numpy as np
    sys.path.insert(0, {root!r})
    from sail_rig.runfile import RunWriter
    from sail_rig.survey import ring_grid
    g = ring_grid()
    rings = {{"zeta_lo_deg": np.degrees(g.zeta_lo), "zeta_hi_deg": np.degrees(g.zeta_hi), "count": g.count}}
    w = RunWriter.create({path!r}, rings=rings)
    for i in range(400):
        img = np.random.default_rng(i).integers(0, 4096, 256)
        w.append({{"point": i, "image": img, "ring": g.ring[i], "time": float(i), "joints_deg": [0, 0, i]}})
        if i == 5:
            print("started", flush=True)
        time.sleep(0.002)
    print("finished", flush=True)
    time.sleep(60)
""")


def test_readable_while_written_and_after_kill_9(tmp_path):
    path = tmp_path / "live.h5"
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(root=str(ROOT), path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        seen = []
        for _ in range(3):  # another process reads the growing file
            seen.append(read_run(path).n)
            time.sleep(0.05)
        assert seen[0] >= 6 and seen[-1] >= seen[0]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    run = read_run(path)  # a killed writer's file still reads
    n = run.n
    assert n >= seen[-1]
    for i, img in zip(run.extra["point"], run.image):
        np.testing.assert_array_equal(img, np.random.default_rng(i).integers(0, 4096, 256))
    assert recover(path) is True and recover(path) is False
    w = RunWriter.reopen(path)
    assert w.n_samples == n
    np.testing.assert_array_equal(w.recorded_points(), np.arange(n))
    w.close()


def test_reopen_drops_incomplete_last_row(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    w = RunWriter.create(path, rings=rings_of(grid))
    for i in range(3):
        w.append(sample(i, grid))
    # Simulate a crash after the row was extended but before its point was written.
    for ds in w._samples.values():
        ds.resize(4, axis=0)
    w._samples["image"][3] = 7
    w.close()
    assert read_run(path).n == 3
    w = RunWriter.reopen(path)
    assert w.n_samples == 3
    w.append(sample(3, grid))
    w.close()
    run = read_run(path)
    np.testing.assert_array_equal(run.extra["point"], [0, 1, 2, 3])
    np.testing.assert_array_equal(run.image[3], sample(3, grid)["image"])


def test_unequal_extents_after_a_crash_drop_the_last_row(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    w = RunWriter.create(path, rings=rings_of(grid), truth={"h": 4.3e-3})
    for i in range(3):
        w.append(sample(i, grid), truth={"sun_vector": grid.sun_vectors[i], "joints_deg": [0, 0, i]})
    # A writer killed mid-row: samples extended (and even marked), truth not.
    for ds in w._samples.values():
        ds.resize(4, axis=0)
    w._samples["point"][3] = 3
    w.close()
    run = read_run(path)
    assert run.n == 3 and run.truth.sun_vector.shape == (3, 3)
    w = RunWriter.reopen(path)
    assert w.n_samples == 3
    w.append(sample(3, grid), truth={"sun_vector": grid.sun_vectors[3], "joints_deg": [0, 0, 3]})
    w.close()
    run = read_run(path)
    assert run.n == 4 and run.truth.sun_vector.shape == (4, 3)
