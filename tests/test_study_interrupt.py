"""Ctrl-C on `sail-rig study estimators` running on a LocalCluster, as a terminal sends it:
SIGINT to the whole foreground process group (the study and every process it started).

While the cluster is still starting: one line, exit 130, no traceback, nothing written, no
process of the study left.  After blocks have finished: those blocks written to
S.interrupted.nc marked incomplete, S.nc not created, no process left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import xarray as xr

pytestmark = pytest.mark.skipif(not hasattr(os, "killpg") or not Path("/proc").is_dir(),
                                reason="process groups and /proc (POSIX, Linux)")

SAIL_RIG = [sys.executable, "-m", "sail_rig"]


def _session_members(sid: int) -> list[int]:
    """Live processes (not zombies) of session ``sid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
        if fields[0] != "Z" and int(fields[3]) == sid:
            out.append(int(d.name))
    return out


class Study:
    """`sail-rig study estimators ...` in a session of its own (so its group can be signalled
    as a terminal would, and what it leaves behind found), SIGINT at its default disposition."""

    def __init__(self, args, cwd):
        self.proc = subprocess.Popen(SAIL_RIG + ["study", "estimators"] + args, cwd=cwd, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.out, self.err = [], []
        self._seen = threading.Condition()
        for stream, sink in ((self.proc.stdout, self.out), (self.proc.stderr, self.err)):
            threading.Thread(target=self._pump, args=(stream, sink), daemon=True).start()

    def _pump(self, stream, sink):
        for line in stream:
            with self._seen:
                sink.append(line)
                self._seen.notify_all()

    def wait_for(self, sink, text, timeout=90.0):
        end = time.monotonic() + timeout
        with self._seen:
            while not any(text in ln for ln in sink):
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"{text!r} not seen; stdout {''.join(self.out)!r} stderr {''.join(self.err)!r}")
                self._seen.wait(min(left, 0.2))

    def ctrl_c(self):
        os.killpg(self.proc.pid, signal.SIGINT)

    def finish(self, timeout=60.0):
        try:
            rc = self.proc.wait(timeout)
        finally:
            self.kill_leftovers()
        time.sleep(0.2)  # the pump threads read the last lines
        return rc

    def leftovers(self, timeout=20.0) -> list[int]:
        end = time.monotonic() + timeout
        while (left := _session_members(self.proc.pid)) and time.monotonic() < end:
            time.sleep(0.2)
        return left

    def kill_leftovers(self):
        for pid in _session_members(self.proc.pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


ARGS = ["--directions", "16000", "--noise", "0.01", "--methods", "nlsq", "--block-size", "1000",
        "--workers", "2", "--out", "s.nc"]


@pytest.mark.parametrize("delay_s", [0.0, 0.7])
def test_ctrl_c_while_the_cluster_starts(tmp_path, delay_s):
    st = Study(ARGS, tmp_path)
    try:
        st.wait_for(st.out, "estimator study:")  # printed just before the LocalCluster is started (~2 s)
        time.sleep(delay_s)
        st.ctrl_c()
        rc = st.finish()
        left = st.leftovers()
    finally:
        st.kill_leftovers()
    err = "".join(st.err)
    assert rc == 130, err
    assert "Traceback" not in err and "Error" not in err, err
    assert "sail-rig study: interrupted" in err and "nothing written" in err, err
    assert not left, f"processes of the study left: {left}"
    assert not list(tmp_path.glob("s*.nc")), list(tmp_path.iterdir())


def test_ctrl_c_after_some_blocks_writes_them_marked_incomplete(tmp_path):
    st = Study(ARGS, tmp_path)
    try:
        st.wait_for(st.err, " blocks ")  # the progress line: a block has finished
        st.ctrl_c()
        rc = st.finish()
        left = st.leftovers()
    finally:
        st.kill_leftovers()
    err = "".join(st.err)
    assert rc == 130, err
    assert "Traceback" not in err, err
    assert not left, f"processes of the study left: {left}"
    assert not (tmp_path / "s.nc").exists()
    with xr.open_dataset(tmp_path / "s.interrupted.nc") as ds:
        assert ds.attrs["status"].startswith("INTERRUPTED:"), ds.attrs["status"]
        done = int(ds.attrs["n_directions_done"])
        assert 1000 <= done < 16000
        assert int(ds["n_valid"].sum()) <= done
    assert "wrote those to s.interrupted.nc" in err, err
