import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from sail_rig.h5lock import WRITER_WAIT_S
from sail_rig.runfile import RunFileError, RunFileLocked, RunWriter, read_run, recover, write_minimal_run
from sail_rig.runlock import WriterLock, current_holder, lock_path
from sail_rig.runrepair import lookup3, repair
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


def _start_writer(path, script=WRITER):
    proc = subprocess.Popen([sys.executable, "-c", script.format(root=str(ROOT), path=str(path))],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "started"
    return proc


def _kill(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_readable_while_written_and_after_kill_9(tmp_path):
    path = tmp_path / "live.h5"
    proc = _start_writer(path)
    try:
        seen = []
        for _ in range(3):  # another process reads the growing file (and never "repairs" it)
            seen.append(read_run(path).n)
            time.sleep(0.05)
        assert seen[0] >= 6 and seen[-1] > seen[0]
        assert proc.poll() is None
    finally:
        _kill(proc)
    # Killed: HDF5's open-for-write mark stays, and a plain reader (any other tool) refuses the file.
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    assert lock_path(path).exists() and current_holder(path) is None  # a stale lock file is no lock
    run = read_run(path)  # the project's first read repairs it
    n = run.n
    assert n >= seen[-1]
    for i, img in zip(run.extra["point"], run.image):
        np.testing.assert_array_equal(img, np.random.default_rng(i).integers(0, 4096, 256))
    with h5py.File(path, "r") as f:  # ... and now every tool opens it, with every complete row
        assert f["samples/point"].shape == (n,)
        np.testing.assert_array_equal(f["samples/point"][:], np.arange(n))
    assert not lock_path(path).exists()
    assert recover(path) is False
    w = RunWriter.reopen(path)
    assert w.n_samples == n
    np.testing.assert_array_equal(w.recorded_points(), np.arange(n))
    w.close()


def test_second_writer_is_refused_naming_the_first(tmp_path):
    grid = ring_grid()
    path = tmp_path / "live.h5"
    proc = _start_writer(path)
    try:
        for attempt in (lambda: RunWriter.create(path, rings=rings_of(grid), overwrite=True),
                        lambda: RunWriter.reopen(path), lambda: recover(path),
                        lambda: WriterLock.acquire(path, wait_s=0.0)):
            with pytest.raises(RunFileLocked) as exc:
                attempt()
            msg = str(exc.value)
            assert f"pid {proc.pid} on {socket.gethostname()}" in msg and "since" in msg and "\n" not in msg
            assert exc.value.holder.pid == proc.pid and "-c" in exc.value.holder.command
        assert read_run(path).n > 0  # readers are not refused
        assert proc.poll() is None
    finally:
        _kill(proc)
    n = read_run(path).n
    w = RunWriter.reopen(path)  # the lock died with its process: the file can be continued
    assert w.n_samples == n
    w.append(sample(n, grid))
    w.close()
    assert read_run(path).n == n + 1


def test_writer_lock_in_one_process(tmp_path):
    path = tmp_path / "x.h5"
    lock_path(path).write_text("junk left by something else")  # a file without a held lock is no lock
    lock = WriterLock.acquire(path, "test")
    h = current_holder(path)
    assert h.pid == os.getpid() and h.purpose == "test"
    with pytest.raises(RunFileLocked, match=f"pid {os.getpid()}"):
        WriterLock.acquire(path, wait_s=0.05)  # a second writer in the same process too
    lock.release()
    lock.release()
    assert not lock_path(path).exists() and current_holder(path) is None
    with WriterLock.acquire(path):
        pass
    with pytest.raises(RunFileError, match="folder .*nodir does not exist"):
        WriterLock.acquire(tmp_path / "nodir" / "x.h5")


EXTRAS = textwrap.dedent("""
    import sys, time, h5py, numpy as np
    sys.path.insert(0, {root!r})
    from sail_rig.runfile import RunWriter
    from sail_rig.survey import ring_grid
    g = ring_grid()
    rings = {{"zeta_lo_deg": np.degrees(g.zeta_lo), "zeta_hi_deg": np.degrees(g.zeta_hi), "count": g.count}}
    w = RunWriter.create({path!r}, rings=rings, truth={{"h": 1.0}}, attrs={{"operator": "ada"}})
    f = w._f
    # Besides the NeXus view (soft links, written by create): what other code might add,
    # groups, attributes, hard and soft links to the samples.
    f.require_group("extra").attrs["kind"] = "added"
    f["extra"]["image"] = f["samples/image"]                # a hard link
    f["extra"]["time"] = h5py.SoftLink("/samples/time")
    f.create_dataset("extra/table", data=np.arange(7.0)).attrs["unit"] = "s"
    for i in range(5):
        w.append({{"point": i, "image": np.full(256, i), "ring": g.ring[i], "time": 10.0 + i,
                   "joints_deg": [0, 0, i]}}, truth={{"sun_vector": [0, 0, -1], "joints_deg": [0, 0, i]}})
    for ds in list(w._samples.values()) + list(w._truth.values()):  # a sixth row begun, not finished
        ds.resize(6, axis=0)
    w._samples["image"][5] = 99
    f.flush()
    print("started", flush=True)
    time.sleep(60)
""")


def test_repair_keeps_every_group_attribute_and_complete_row(tmp_path, capsys):
    from sail_rig.cli import main

    path = tmp_path / "run.h5"
    _kill(_start_writer(path, EXTRAS))
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    assert main(["repair", str(path)]) == 0
    out = capsys.readouterr().out.strip()
    assert out.endswith("5 complete samples kept, 1 incomplete row dropped; it opens in any HDF5 tool now")
    with h5py.File(path, "r") as f:
        assert f.attrs["operator"] == "ada" and f.attrs["format"] == "sail-rig-run"
        assert f["samples/point"].shape == (5,) and f["truth/sun_vector"].shape == (5, 3)
        np.testing.assert_array_equal(f["samples/image"][:, 0], np.arange(5))
        assert f["entry"].attrs["NX_class"] == "NXentry" and f["entry/data"].attrs["NX_class"] == "NXdata"
        assert f.get("entry/data/image", getlink=True).path == "/samples/image"  # the NeXus view's links
        assert f["entry/data/image"].shape == (5, 256) and f.attrs["default"] == "entry"
        assert f["extra/image"].id == f["samples/image"].id  # still one dataset, two names
        assert f.get("extra/time", getlink=True).path == "/samples/time" and f["extra"].attrs["kind"] == "added"
        np.testing.assert_array_equal(f["extra/table"][:], np.arange(7.0))
        assert f["extra/table"].attrs["unit"] == "s"
        assert f["samples/image"].maxshape == (None, 256)  # still appendable
    assert main(["repair", str(path)]) == 0
    assert "closed cleanly, nothing to repair (5 complete samples)" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.recovering*")) and not lock_path(path).exists()


PLAIN_WRITE = textwrap.dedent("""
    import sys, time, h5py
    sys.path.insert(0, {root!r})
    from sail_rig.runlock import WriterLock
    lock = WriterLock.acquire({path!r})
    f = h5py.File({path!r}, "a", libver="latest")  # a writer killed before it switched to SWMR mode
    print("started", flush=True)
    time.sleep(60)
""")


def test_repair_of_a_file_killed_before_swmr_mode(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=rings_of(grid)) as w:
        for i in range(4):
            w.append(sample(i, grid))
    _kill(_start_writer(path, PLAIN_WRITE))
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    with pytest.raises(OSError):
        h5py.File(path, "r", swmr=True)  # not a SWMR writer's mark: a SWMR reader refuses it too
    report = repair(path)
    assert report.repaired and report.rows == 4 and "write mark cleared" in report.how
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["samples/point"][:], np.arange(4))


def test_repair_leaves_a_file_another_program_may_be_writing(tmp_path):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    RunWriter.create(path, rings=rings_of(grid)).close()
    _kill(_start_writer(path, PLAIN_WRITE.replace("lock = WriterLock", "# lock = WriterLock")))  # no lock file
    with pytest.raises(RunFileError, match="modified 0 s ago by a program that holds no sail-rig lock"):
        repair(path)
    old = time.time() - 60
    os.utime(path, (old, old))
    assert repair(path).repaired


def test_lookup3_matches_hdf5_superblock_checksum(tmp_path):
    path = tmp_path / "x.h5"
    with h5py.File(path, "w", libver="latest") as f:
        f["x"] = 1
    head = path.read_bytes()[:48]
    assert head[8] == 3
    n = 12 + 4 * head[9]
    assert int.from_bytes(head[n:n + 4], "little") == lookup3(head[:n])
    assert lookup3(b"") == 0xDEADBEEF and lookup3(b"Four score and seven years ago") == 0x17770551


def test_format_is_checked(tmp_path):
    grid = ring_grid(40, 70, 5)
    path = tmp_path / "f.h5"
    write_minimal_run(path, np.zeros((40, 3)), np.ones((40, 256)), grid.ring, np.arange(40.0),
                      np.degrees(grid.zeta_lo), np.degrees(grid.zeta_hi), grid.count)
    for value, message in (("other-format", r"has format 'other-format', not a sail-rig run file"),
                           (None, r"has no 'format' attribute")):
        with h5py.File(path, "a") as f:
            if value is None:
                del f.attrs["format"]
            else:
                f.attrs["format"] = value
        with pytest.raises(RunFileError, match=message):
            read_run(path)
    with h5py.File(path, "a") as f:
        f.attrs["format"] = "sail-rig-run"
        f.attrs["format_version"] = 2
    with pytest.raises(RunFileError, match=r"format_version 2, newer than this sail-rig reads \(1\)"):
        read_run(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = "one"
    with pytest.raises(RunFileError, match=r"format_version 'one', expected an integer"):
        read_run(path)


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


BRIEF_READER = textwrap.dedent("""
    import time, h5py
    f = h5py.File({path!r}, "r")  # a plain reader: HDF5's shared file lock
    print("open", flush=True)
    time.sleep({hold})
    f.close()
    print("closed", flush=True)
    time.sleep(30)
""")


@pytest.mark.parametrize("hold, ok", [(0.4, True), (5.0, False)])
def test_writer_waits_out_a_brief_reader_but_not_a_viewer(tmp_path, hold, ok):
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=rings_of(grid)) as w:
        w.append(sample(0, grid))
    proc = subprocess.Popen([sys.executable, "-c", BRIEF_READER.format(path=str(path), hold=hold)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "open"
        t0 = time.monotonic()
        if ok:  # e.g. read_run polling for a new file just as the survey opens it for writing
            with RunWriter.reopen(path) as w:
                w.append(sample(1, grid))
            assert read_run(path).n == 2
        else:
            with pytest.raises(RunFileError, match="holds HDF5's file lock"):
                RunWriter.reopen(path)
            assert time.monotonic() - t0 >= WRITER_WAIT_S
    finally:
        proc.kill()
        proc.wait()


BUSY_POLLER = textwrap.dedent("""
    import random, select, sys, time, h5py
    rng = random.Random(1)
    reads = 0
    while not select.select([sys.stdin], [], [], 0)[0]:  # until the test closes stdin
        try:
            with h5py.File({path!r}, "r", swmr=True) as f:  # HDF5's shared lock while open
                f["samples/point"][:]
                time.sleep(rng.uniform(0.1, 0.5))
            reads += 1
            if reads == 1:
                print("reading", flush=True)
        except OSError:
            pass  # the writer holds the lock for a moment
        time.sleep(rng.uniform(0.001, 0.003))
    print(reads, flush=True)
""")


def test_writer_gets_in_between_a_busy_pollers_reads(tmp_path):
    # A follower that has the file open 99 % of the time, for longer than the writer's wait: the
    # writer takes HDF5's lock in one of its pauses of 1-3 ms, and the reader reads on through SWMR.
    # (The writer's open retried every 20 ms for 2 s, as before, failed 3 reopens in 15 against it.)
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=rings_of(grid)) as w:
        w.append(sample(0, grid))
    proc = subprocess.Popen([sys.executable, "-c", BUSY_POLLER.format(path=str(path))],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "reading"
        for i in range(1, 4):
            with RunWriter.reopen(path) as w:
                w.append(sample(i, grid))
            time.sleep(0.05)
        proc.stdin.close()
        assert proc.wait(timeout=30) == 0 and int(proc.stdout.read()) >= 3
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert read_run(path).n == 4



def test_the_writers_own_process_reads_the_run_it_writes(tmp_path):
    # the window reads the run its survey writes, in one process: HDF5 wants the same locking flags
    # for the two opens ("file locking flag values don't match" when the writer opened without)
    grid = ring_grid()
    path = tmp_path / "run.h5"
    with RunWriter.create(path, rings=rings_of(grid)) as w:
        w.append(sample(0, grid))
        assert read_run(path).n == 1
    with RunWriter.reopen(path) as w:
        w.append(sample(1, grid))
        assert read_run(path).n == 2

def test_a_lock_wait_given_up_leaves_no_lock_behind(tmp_path):
    import fcntl

    from sail_rig.h5lock import flock_within

    path = tmp_path / "f"
    path.write_bytes(b"x")
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, os, time
        fd = os.open({str(path)!r}, os.O_RDONLY)
        fcntl.flock(fd, fcntl.LOCK_SH)
        print("held", flush=True)
        time.sleep(1.0)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        fd = os.open(path, os.O_RDWR)
        t0 = time.monotonic()
        assert not flock_within(fd, 0.2) and time.monotonic() - t0 >= 0.2
        os.close(fd)
        holder.wait(timeout=30)
        # the waiter given up was granted the lock once the holder let go, and gave it back
        fd = os.open(path, os.O_RDWR)
        deadline = time.monotonic() + 5
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                assert time.monotonic() < deadline, "the abandoned waiter kept the lock"
                time.sleep(0.01)
        os.close(fd)
    finally:
        holder.kill()
        holder.wait()
