"""Running a study's blocks: a Dask cluster (local or remote) or a plain in-process loop.

``run_blocks(fn, spec, n_blocks)`` calls ``fn(spec, b)`` for every block ``b`` and
returns the results in block order.  ``scheduler=None`` starts a
``dask.distributed.LocalCluster`` sized to the machine (one single-threaded worker
process per core: the blocks are numpy work that holds the GIL in places);
``scheduler="tcp://host:port"`` uses that cluster (its workers need only this package
installed); ``scheduler="loop"`` runs the blocks one after the other in this process,
which is the reference the distributed runs must reproduce exactly.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from urllib.parse import urlparse

LOOP = "loop"
SCHEMES = ("tcp", "tls", "ucx", "inproc")


class StudyError(RuntimeError):
    """A study could not run (bad scheduler address, unreachable cluster, a failed block)."""


def check_scheduler_address(address: str) -> str:
    """``tcp://HOST:PORT`` (or tls://, ucx://): the address, or a StudyError saying what is wrong."""
    if address == LOOP:
        return address
    u = urlparse(address)
    if u.scheme not in SCHEMES or not u.hostname:
        raise StudyError(f"--scheduler {address!r}: expected tcp://HOST:PORT (a running `dask scheduler`)")
    try:
        port = u.port
    except ValueError:
        port = None
    if port is None or not 0 < port < 65536:
        raise StudyError(f"--scheduler {address!r}: needs a port, e.g. tcp://{u.hostname}:8786")
    return address


@dataclass
class RunInfo:
    """How a study ran: where, on how many workers, how long."""

    mode: str  # "loop", "local-cluster" or "scheduler"
    address: str = ""
    n_workers: int = 1
    threads: int = 1
    wall_s: float = 0.0
    worker_versions: dict = field(default_factory=dict)

    def describe(self) -> str:
        where = {"loop": "in-process loop", "local-cluster": f"LocalCluster {self.address}",
                 "scheduler": f"scheduler {self.address}"}[self.mode]
        return f"{where}, {self.n_workers} worker(s), {self.threads} thread(s) in all"


class Progress:
    """A one-line progress bar on stderr while blocks finish (quiet: nothing)."""

    def __init__(self, total_blocks: int, items_per_block, unit: str = "directions", stream=sys.stderr,
                 quiet: bool = False, what: str = "blocks"):
        self.what = what
        self.total = total_blocks
        self.items = items_per_block  # callable block -> items
        self.unit = unit
        self.stream = stream
        self.quiet = quiet
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.t0 = time.monotonic()
        self.done = 0
        self.done_items = 0
        self.total_items = sum(items_per_block(b) for b in range(total_blocks))
        self._last_decile = -1

    def update(self, block: int) -> None:
        self.done += 1
        self.done_items += self.items(block)
        if self.quiet:
            return
        el = time.monotonic() - self.t0
        rate = self.done_items / el if el > 0 else 0.0
        eta = (self.total_items - self.done_items) / rate if rate > 0 else math.inf
        fill = int(30 * self.done / self.total) if self.total else 30
        eta_s = "--" if not math.isfinite(eta) else f"{int(eta) // 60}m{int(eta) % 60:02d}s"
        rate_s = f"{rate:,.0f}/s" if rate >= 100 else f"{rate:.3g}/s"
        text = (f"[{'#' * fill}{'.' * (30 - fill)}] {self.done}/{self.total} {self.what}  "
                f"{self.done_items}/{self.total_items} {self.unit}  {rate_s}  ETA {eta_s}")
        if self.tty:
            self.stream.write("\r" + text + ("\n" if self.done == self.total else ""))
            self.stream.flush()
        else:
            decile = 10 * self.done // max(self.total, 1)
            if decile != self._last_decile or self.done == self.total:
                self.stream.write(text + "\n")
                self.stream.flush()
            self._last_decile = decile


def _worker_versions() -> dict:
    import numpy

    import sail_rig
    return {"sail_rig": sail_rig.__version__, "numpy": numpy.__version__, "python": sys.version.split()[0]}


def _local_cluster(n_workers: int | None):
    from distributed import LocalCluster

    n = n_workers or os.cpu_count() or 1
    return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                        silence_logs=logging.ERROR), n


def run_blocks(fn, spec, n_blocks: int, scheduler: str | None = None, n_workers: int | None = None,
               progress: Progress | None = None, connect_timeout_s: float = 10.0):
    """``[fn(spec, b) for b in range(n_blocks)]``, computed where ``scheduler`` says; (results, RunInfo)."""
    t0 = time.perf_counter()
    if scheduler == LOOP:
        out = []
        for b in range(n_blocks):
            out.append(fn(spec, b))
            if progress:
                progress.update(b)
        return out, RunInfo("loop", wall_s=time.perf_counter() - t0, worker_versions={"local": _worker_versions()})

    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # a dependency of the package: only a broken install gets here
        raise StudyError(f"dask.distributed is not installed ({exc}); reinstall sail-rig") from None
    cluster = None
    if scheduler is None:
        cluster, _ = _local_cluster(n_workers)
        address, mode = cluster.scheduler_address, "local-cluster"
    else:
        address, mode = check_scheduler_address(scheduler), "scheduler"
    try:
        try:
            client = Client(cluster if cluster is not None else address, timeout=f"{connect_timeout_s}s",
                            set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"cannot reach the Dask scheduler at {address} within {connect_timeout_s:g} s "
                             f"({type(exc).__name__}: {exc}); is `dask scheduler` running there?") from None
        try:
            if mode == "scheduler":
                try:
                    client.wait_for_workers(1, timeout=connect_timeout_s)
                except (TimeoutError, OSError):
                    raise StudyError(f"the Dask scheduler at {address} has no workers (waited "
                                     f"{connect_timeout_s:g} s); start some with `dask worker {address}`") from None
            info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) else client.scheduler_info()
            workers = info.get("workers", {})
            threads = sum(w.get("nthreads", 1) for w in workers.values())
            try:
                versions = client.run(_worker_versions)
            except Exception as exc:  # noqa: BLE001 - a worker without the package says so here
                raise StudyError(f"the workers at {address} cannot import sail_rig ({type(exc).__name__}: {exc}); "
                                 "install the package on every worker") from None
            local = _worker_versions()
            odd = {w: v for w, v in versions.items() if v != local}
            if odd:
                print(f"warning: workers with other versions than this process ({local}): {odd}; "
                      "results may differ in the last digits", file=sys.stderr)
            token = uuid.uuid4().hex[:8]
            futures = {client.submit(fn, spec, b, key=f"sail-rig-study-{token}-{b:06d}", pure=False): b
                       for b in range(n_blocks)}
            results = [None] * n_blocks
            try:
                for fut in as_completed(list(futures), loop=client.loop):
                    b = futures[fut]
                    try:
                        results[b] = fut.result()
                    except Exception as exc:
                        raise StudyError(f"block {b} failed on the cluster: {type(exc).__name__}: {exc}") from exc
                    fut.release()
                    if progress:
                        progress.update(b)
            except BaseException:
                client.cancel(list(futures))
                raise
            return results, RunInfo(mode, address=address, n_workers=len(workers), threads=threads,
                                    wall_s=time.perf_counter() - t0, worker_versions=versions)
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _takes_n_workers(client) -> bool:
    import inspect

    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False
