"""Kill -9 of a survey at random moments, then --resume: shared by the test and the long-form script."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sail_rig.commands.survey import image_digest
from sail_rig.runfile import RunFileError, read_run

ROOT = Path(__file__).resolve().parents[1]


def _cmd(*args):
    return [sys.executable, "-m", "sail_rig", "survey", *args]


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


def kill_and_resume(tmp: Path, n: int, rng: np.random.Generator, kills: int = 1,
                    window_s: tuple[float, float] = (0.8, 3.0)) -> dict:
    """One trial: start a survey, kill -9 it ``kills`` times at random moments, resume to the end."""
    path, log = tmp / "run.h5", tmp / "captures.log"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    opens_after_kill = 0
    for k in range(kills):
        args = (["--resume", str(path)] if path.exists() else ["--sim", "--n", str(n), "--out", str(path)])
        proc = subprocess.Popen(_cmd(*args, "--quiet", "--capture-log", str(log)), cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(rng.uniform(*window_s))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        if path.exists():
            try:
                read_run(path)  # the file opens after every kill
                opens_after_kill += 1
            except RunFileError as exc:  # a file killed while being created is recreated
                if "no dataset" in str(exc) or "not an HDF5" in str(exc):
                    path.unlink()
                else:
                    raise
            if path.with_name(path.name + ".creating").exists():
                path.with_name(path.name + ".creating").unlink()
    args = ["--resume", str(path)] if path.exists() else ["--sim", "--n", str(n), "--out", str(path)]
    done = subprocess.run(_cmd(*args, "--quiet", "--capture-log", str(log)), cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr + done.stdout
    run = read_run(path)
    points = run.extra["point"]
    assert run.n == n and len(set(points.tolist())) == n, f"{run.n} rows, {len(set(points.tolist()))} distinct"
    checked = check_against_log(path, log)
    return {"rows": run.n, "checked": checked, "opens_after_kill": opens_after_kill}
