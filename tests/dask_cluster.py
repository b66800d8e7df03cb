"""A real Dask cluster for tests: `dask scheduler` and `dask worker` processes on 127.0.0.1.

The processes are the venv's own ``dask`` executable (the one the package installs),
on free ports chosen here; ``start`` waits until the scheduler answers and every
worker has registered, and ``stop`` always ends them (terminate, then kill).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path


def dask_executable() -> str:
    exe = Path(sys.executable).parent / "dask"
    if not exe.exists():
        raise FileNotFoundError(f"{exe}: `dask` is not installed beside {sys.executable}")
    return str(exe)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DaskCluster:
    def __init__(self, n_workers: int = 2, log_dir: Path | None = None):
        self.n_workers = n_workers
        self.log_dir = Path(log_dir) if log_dir else None
        self.procs: list[subprocess.Popen] = []
        self.address = ""

    def _spawn(self, args, name):
        out = open(self.log_dir / f"{name}.log", "w") if self.log_dir else subprocess.DEVNULL
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([dask_executable(), *args], stdout=out, stderr=subprocess.STDOUT, env=env,
                             start_new_session=True)
        self.procs.append(p)
        return p

    def start(self, timeout_s: float = 60.0) -> "DaskCluster":
        from distributed import Client

        try:
            port = free_port()
            self.address = f"tcp://127.0.0.1:{port}"
            sched = self._spawn(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                "scheduler")
            deadline = time.monotonic() + timeout_s
            while True:  # the scheduler listens
                if sched.poll() is not None:
                    raise RuntimeError(f"dask scheduler exited with {sched.returncode} before listening")
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"dask scheduler not listening on {self.address}") from None
                    time.sleep(0.1)
            for i in range(self.n_workers):
                self._spawn(["worker", self.address, "--host", "127.0.0.1", "--nthreads", "1",
                             "--no-dashboard", "--death-timeout", "30", "--name", f"test-worker-{i}"],
                            f"worker{i}")
            with Client(self.address, timeout="20s", set_as_default=False) as c:
                c.wait_for_workers(self.n_workers, timeout=max(deadline - time.monotonic(), 1.0))
            return self
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in reversed(self.procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=5)
        self.procs.clear()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
