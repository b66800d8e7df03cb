"""Kill -9 of a survey mid-run, then --resume: shared by the test and the long-form benchmark.

Every kill is timed from the file's own progress (a point count drawn at random
between what the file held when the process started and the end), never by a
fixed sleep, and checked to have landed mid-survey: the killed file holds
between 1 and N-1 complete points.  A killed file that does not open is a
failure, never deleted and started again.  After each kill the file is made to
open in a plain ``h5py.File(path, "r")`` by one of the three ways the project
offers (``sail-rig repair``, the project's first read, ``--resume``), and that
plain reader must see every complete row.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from sail_rig.cli import main
from sail_rig.commands.survey import image_digest
from sail_rig.runfile import read_run

ROOT = Path(__file__).resolve().parents[1]
REPAIR_WAYS = ("repair", "first read", "resume")


def _cmd(*args):
    return [sys.executable, "-m", "sail_rig", *args]


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def check_against_log(path: Path, log: Path) -> int:
    """Every recorded image equals what was captured for its point; returns rows checked."""
    run = read_run(path)
    logged: dict[int, set[str]] = {}
    for line in log.read_text().splitlines():
        p, digest = line.split()
        logged.setdefault(int(p), set()).add(digest)
    checked = 0
    for p, img in zip(run.extra["point"], run.image):
        if int(p) in logged:  # the log is written asynchronously: a kill may lose its last lines
            assert image_digest(img) in logged[int(p)], f"point {p}: recorded image differs from the capture"
            checked += 1
    return checked


def complete_points(path: Path) -> int:
    """Complete rows of a growing (or killed) run file, through a SWMR reader; 0 if not readable yet."""
    try:
        with h5py.File(path, "r", swmr=True) as f:
            point = f["samples/point"][:]
    except (OSError, KeyError, ValueError):
        return 0  # not created yet, or between creation and SWMR mode
    return int(np.count_nonzero(point >= 0))


def _complete_rows_swmr(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points, images) of the complete rows of a killed file, as a SWMR reader sees them."""
    with h5py.File(path, "r", swmr=True) as f:
        n = min(ds.shape[0] for ds in f["samples"].values())
        point = f["samples/point"][:n]
        ok = point >= 0
        return point[ok], f["samples/image"][:n][ok]


def kill_at_progress(path: Path, args: list[str], target: int, timeout_s: float = 120.0) -> int:
    """Run ``sail-rig survey *args``, kill -9 it once the file holds ``target`` complete points;
    returns the complete points the killed file holds.  Raises AssertionError if the survey
    ended before the kill."""
    proc = subprocess.Popen(_cmd("survey", *args), cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + timeout_s
    try:
        while complete_points(path) < target:
            if proc.poll() is not None:
                raise AssertionError(f"the survey ended (exit {proc.returncode}) before the kill at point "
                                     f"{target}: {proc.stderr.read().decode()[-300:]}")
            if time.monotonic() > deadline:
                raise AssertionError(f"no progress to {target} points within {timeout_s:.0f} s")
            time.sleep(0.01)  # a busy follower (100 opens/s); the kill lands within a point of target
        proc.send_signal(signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        proc.stderr.close()
    return complete_points(path)


def kill_and_resume(tmp: Path, n: int, rng: np.random.Generator, kills: int = 1) -> dict:
    """One trial: start an n-point survey, kill -9 it ``kills`` times mid-survey, make the file
    open everywhere after each kill, resume to the end, check the result."""
    path, log = tmp / "run.h5", tmp / "captures.log"
    at_kill: list[int] = []
    ways: list[str] = []
    for k in range(kills):
        before = complete_points(path) if path.exists() else 0
        left = n - before
        # A point to kill at: after this process has recorded one, well before the end.
        target = before + int(rng.integers(1, max(2, int(0.6 * left))))
        args = (["--resume", str(path)] if path.exists() else ["--sim", "--n", str(n), "--out", str(path)])
        got = kill_at_progress(path, args + ["--quiet", "--capture-log", str(log)], target)
        assert 1 <= got <= n - 1, f"kill {k + 1} did not land mid-survey: {got} of {n} complete points"
        assert got > before, f"kill {k + 1}: the resumed survey recorded nothing before the kill"
        at_kill.append(got)
        # Killed: other tools cannot open the file until it is repaired.
        try:
            h5py.File(path, "r").close()
            raise AssertionError(f"kill {k + 1}: a killed writer's file opened in plain h5py (not killed?)")
        except OSError as exc:
            assert "already open for write" in str(exc), str(exc)
        points, images = _complete_rows_swmr(path)
        way = REPAIR_WAYS[int(rng.integers(len(REPAIR_WAYS)))]
        ways.append(way)
        if way == "repair":  # the command, in this process (a process start costs more than the repair)
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                rc = main(["repair", str(path)])
            assert rc == 0 and "repaired" in out.getvalue(), err.getvalue() + out.getvalue()
        elif way == "first read":
            assert read_run(path).n == points.size
        if way != "resume":  # "resume": the next survey process repairs the file itself
            with h5py.File(path, "r") as f:  # plain h5py, as any other tool: every complete row
                np.testing.assert_array_equal(f["samples/point"][:], points)
                np.testing.assert_array_equal(f["samples/image"][:], images)
    done = subprocess.run(_cmd("survey", "--resume", str(path), "--quiet", "--capture-log", str(log)), cwd=ROOT,
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr + done.stdout
    with h5py.File(path, "r") as f:  # closed clean: opens everywhere
        assert f["samples/point"].shape == (n,)
    run = read_run(path)
    points = run.extra["point"]
    assert run.n == n and len(set(points.tolist())) == n, f"{run.n} rows, {len(set(points.tolist()))} distinct"
    dt = np.diff(run.time)
    assert np.all(dt >= 0), f"/samples/time goes back by {-dt.min():.3f} s at row {int(np.argmin(dt)) + 1}"
    checked = check_against_log(path, log)
    return {"rows": run.n, "checked": checked, "at_kill": at_kill, "ways": ways, "time_monotonic": True}
