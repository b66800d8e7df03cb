"""The NeXus view of a run file: what silx and nexusformat find in it, live and after a crash."""

import contextlib
import io
import json
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from sail_rig import nexus
from sail_rig.cli import main
from sail_rig.config import sim_config
from sail_rig.runfile import RunWriter, read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sail_rig.survey import ring_grid
from sequences.plans import ring_survey

ROOT = Path(__file__).resolve().parents[1]


def _rings(grid):
    return {"zeta_lo_deg": np.degrees(grid.zeta_lo), "zeta_hi_deg": np.degrees(grid.zeta_hi), "count": grid.count}


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """A short survey on the simulated rig, written the way the survey command writes it."""
    path = tmp_path_factory.mktemp("nx") / "run.h5"
    rig = open_session_rig(sim_config(), RigOptions(seed=5))
    try:
        plan = ring_survey(n=24, n_rings=4, settle_s=0.05)
        writer = create_run(path, rig, plan, RigOptions(seed=5), note="nexus check")
        try:
            make_engine(rig, plan, writer).run()
        finally:
            writer.close()
    finally:
        rig.close()
    return path


def test_nexusformat_finds_the_default_plot(sim_run):
    from nexusformat.nexus import nxload

    run = read_run(sim_run)
    root = nxload(str(sim_run))
    try:
        data = root.plottable_data
        assert data.nxpath == "/entry/data"
        assert data.nxsignal.nxname == "image" and data.nxsignal.shape == (24, 256)
        assert [a.nxname for a in data.nxaxes] == ["sample_index", "pixel"]
        np.testing.assert_array_equal(data.nxaxes[0].nxvalue, np.arange(24))
        np.testing.assert_array_equal(data.nxaxes[1].nxvalue, np.arange(-128, 128))
        np.testing.assert_array_equal(data.nxsignal.nxvalue, run.image)
        entry = root["entry"]
        assert entry.nxclass == "NXentry" and entry["instrument"].nxclass == "NXinstrument"
        assert entry["sample"].nxclass == "NXsample"
        assert entry["sample/name"].nxvalue == run.attrs["sensor_id"] and bool(entry["sample/simulated"].nxvalue)
        assert entry["notes/data"].nxvalue == "nexus check" and "nexus check" in entry["title"].nxvalue
        stage = entry["instrument/stage"]
        assert stage.nxclass == "NXpositioner"
        np.testing.assert_array_equal(stage["value"].nxvalue, run.joints_deg)
        assert stage["value"].attrs["units"] == "deg"
        limits = [a["hi_deg"] for a in json.loads(run.attrs["rig_config"])["stage"]["axes"]]
        np.testing.assert_array_equal(stage["soft_limit_max"].nxvalue, limits)
        assert entry["instrument/sensor"].nxclass == "NXdetector"
        assert entry["instrument/sensor/local_name"].nxvalue == run.attrs["sensor_id"]
        np.testing.assert_array_equal(entry["data/time"].nxvalue, run.time)
        np.testing.assert_array_equal(entry["data/ring"].nxvalue, run.ring)
    finally:
        root.nxfile.close()


def test_silx_sees_an_image_and_the_data_are_links_not_copies(sim_run):
    import silx.io
    from silx.io import nxdata

    with silx.io.open(str(sim_run)) as h:
        d = nxdata.get_default(h)
        assert d is not None and d.is_valid and d.is_image
        assert d.signal.shape == (24, 256) and d.axes_dataset_names == ["sample_index", "pixel"]
    with h5py.File(sim_run, "r") as f:
        assert nexus.problems(f) == []
        for path, target in (("entry/data/image", "/samples/image"), ("entry/instrument/stage/value",
                                                                      "/samples/joints_deg"),
                             ("entry/data/time", "/samples/time"), ("entry/data/sample_index", "/samples/index")):
            link = f.get(path, getlink=True)
            assert isinstance(link, h5py.SoftLink) and link.path == target
        # the datasets of docs/conventions.md section 8 stay where they are; nothing per-sample is stored twice
        sizes = []
        f.visititems(lambda n, o: sizes.append((n, o.id.get_storage_size())) if isinstance(o, h5py.Dataset) else None)
        assert sum(1 for n, _ in sizes if n.startswith("entry") and "image" in n) == 0


WRITER = textwrap.dedent("""
    import sys, time, numpy as np
    sys.path.insert(0, {root!r})
    from sail_rig.runfile import RunWriter
    from sail_rig.survey import ring_grid
    g = ring_grid()
    rings = {{"zeta_lo_deg": np.degrees(g.zeta_lo), "zeta_hi_deg": np.degrees(g.zeta_hi), "count": g.count}}
    w = RunWriter.create({path!r}, rings=rings, attrs={{"sensor_id": "unit 7", "simulated": False}})
    for i in range(400):
        img = np.random.default_rng(i).integers(0, 4096, 256)
        w.append({{"point": 399 - i, "image": img, "ring": g.ring[i], "time": float(i), "joints_deg": [0, 0, i]}})
        if i == 5:
            print("started", flush=True)
        time.sleep(0.003)
    print("finished", flush=True)
    time.sleep(60)
""")


def _check_view(path, n):
    from nexusformat.nexus import nxload

    with h5py.File(path, "r") as f:
        assert nexus.problems(f) == []
        assert f.attrs["default"] == "entry" and f["entry"].attrs["default"] == "data"
        np.testing.assert_array_equal(f["entry/data/sample_index"][...], np.arange(n))
        for i in (0, n - 1):
            np.testing.assert_array_equal(f["entry/data/image"][i], np.random.default_rng(i).integers(0, 4096, 256))
    root = nxload(str(path))
    try:
        assert root.plottable_data.nxsignal.shape == (n, 256)
        assert root["entry/sample/name"].nxvalue == "unit 7"
    finally:
        root.nxfile.close()


def test_links_follow_the_growing_file_and_survive_kill_9_and_repair(tmp_path):
    path = tmp_path / "live.h5"
    proc = subprocess.Popen([sys.executable, "-c", WRITER.format(root=str(ROOT), path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        with h5py.File(path, "r", swmr=True) as f:  # a second process follows the view as it grows
            img = f["entry/data/image"]
            axis = f["entry/data/sample_index"]
            seen = []
            for _ in range(4):
                img.refresh()
                axis.refresh()
                seen.append(img.shape[0])
                assert axis.shape[0] in (img.shape[0], img.shape[0] - 1, img.shape[0] + 1)
                time.sleep(0.05)
        assert seen[0] >= 6 and seen[-1] > seen[0]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")  # what silx, nexpy or HDFView meet before the repair
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["repair", str(path)]) == 0
    n = int(re.search(r"repaired .*: (\d+) complete samples kept", out.getvalue()).group(1))
    assert n >= seen[-1]
    _check_view(path, n)  # links, attributes, axes: all there after repair's copy
    with RunWriter.reopen(path) as w:  # and the view grows on when the survey resumes
        assert w.n_samples == n
        w.append({"point": 0, "image": np.random.default_rng(n).integers(0, 4096, 256), "ring": 0, "time": 1e3,
                  "joints_deg": [0, 0, 0]})
    _check_view(path, n + 1)


def test_resumed_rows_continue_the_sample_axis(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=_rings(grid), attrs={"sensor_id": "unit 7"}) as w:
        for i in range(3):
            w.append({"point": 10 + i, "image": np.random.default_rng(i).integers(0, 4096, 256), "ring": 0,
                      "time": 1.0 * i, "joints_deg": [0, 0, 0]})
    with RunWriter.reopen(path) as w:
        w.append({"point": 2, "image": np.random.default_rng(3).integers(0, 4096, 256), "ring": 0, "time": 3.0,
                  "joints_deg": [0, 0, 0]})
    _check_view(path, 4)
    np.testing.assert_array_equal(read_run(path).extra["point"], [10, 11, 12, 2])
