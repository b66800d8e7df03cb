"""Running a study's blocks: a Dask cluster (local or remote) or a plain in-process loop.

``run_blocks(fn, spec, n_blocks)`` calls ``fn(spec, b)`` for every block ``b`` and
returns the results in block order.  ``scheduler=None`` starts a
``dask.distributed.LocalCluster`` sized to the machine (one single-threaded worker
process per core: the blocks are numpy work that holds the GIL in places);
``scheduler="tcp://host:port"`` uses that cluster (its workers need only this package
installed); ``scheduler="loop"`` runs the blocks one after the other in this process,
which is the reference the distributed runs must reproduce exactly.

Ctrl-C: the LocalCluster's worker processes are started with SIGINT blocked (they
inherit the mask of the thread that spawns them), so a terminal's Ctrl-C reaches
only this process, which cancels the blocks, stops the cluster (SIGINT held back
meanwhile, so a second Ctrl-C cannot break the teardown) and raises
``StudyInterrupted`` with the blocks that had finished.  A Ctrl-C while the cluster
is still starting takes effect as soon as it has started (it is then closed at once).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from urllib.parse import urlparse

LOOP = "loop"
SCHEMES = ("tcp", "tls", "ucx", "inproc")


class StudyError(RuntimeError):
    """A study could not run (bad scheduler address, unreachable cluster, a failed block)."""


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C during a study: ``results`` holds every finished block's result (None for the others)."""

    def __init__(self, results: list, info: "RunInfo"):
        super().__init__("interrupted")
        self.results = results
        self.info = info

    @property
    def done(self) -> list[int]:
        return [b for b, r in enumerate(self.results) if r is not None]


@contextlib.contextmanager
def sigint_held(discard: bool = False):
    """SIGINT blocked in this thread (and in threads and processes started from it) inside the
    block; a Ctrl-C meanwhile is delivered when it ends (dropped with ``discard``: a second
    Ctrl-C while an interrupted study shuts down).  Only in the main thread, where Python
    handles signals; elsewhere (or without pthread_sigmask) it changes nothing."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        if discard and signal.SIGINT in signal.sigpending():
            signal.sigwait({signal.SIGINT})  # pending: returns at once, and the signal is consumed
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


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
    wall_s: float = 0.0  # everything: starting the cluster, connecting, computing, closing
    compute_s: float = 0.0  # from the first block submitted to the last result in
    start_s: float = 0.0  # starting (LocalCluster) or reaching the cluster, until the first submit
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


# Worker settings of the LocalCluster a study starts: no statistical profiler (it samples the
# task thread's stack every 10 ms, taking the GIL from the block each time; the study has no use
# for the dashboard's profile).  A cluster given by --scheduler keeps its own settings.
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False}


def _local_cluster(n_workers: int | None):
    """A LocalCluster of single-threaded worker processes; call with SIGINT held (``sigint_held``)
    so that the workers it spawns never see a terminal's Ctrl-C."""
    import dask
    from distributed import LocalCluster

    n = n_workers or os.cpu_count() or 1
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                            silence_logs=logging.ERROR), n


def run_blocks(fn, spec, n_blocks: int, scheduler: str | None = None, n_workers: int | None = None,
               progress: Progress | None = None, connect_timeout_s: float = 10.0):
    """``[fn(spec, b) for b in range(n_blocks)]``, computed where ``scheduler`` says; (results, RunInfo).

    Ctrl-C raises ``StudyInterrupted`` carrying the finished blocks' results, after the cluster
    (if this call started one) has been closed.
    """
    t0 = time.perf_counter()
    results = [None] * n_blocks
    if scheduler == LOOP:
        try:
            for b in range(n_blocks):
                results[b] = fn(spec, b)
                if progress:
                    progress.update(b)
        except KeyboardInterrupt:
            wall = time.perf_counter() - t0
            raise StudyInterrupted(results, RunInfo("loop", wall_s=wall, compute_s=wall,
                                                    worker_versions={"local": _worker_versions()})) from None
        wall = time.perf_counter() - t0
        return results, RunInfo("loop", wall_s=wall, compute_s=wall, worker_versions={"local": _worker_versions()})

    cluster = client = None
    mode = "local-cluster" if scheduler is None else "scheduler"
    address = "" if scheduler is None else check_scheduler_address(scheduler)
    info = RunInfo(mode, address=address)
    t_submit = None
    interrupted = False
    try:
        try:
            from distributed import Client, as_completed
        except ImportError as exc:  # a dependency of the package: only a broken install gets here
            raise StudyError(f"dask.distributed is not installed ({exc}); reinstall sail-rig") from None
        if scheduler is None:
            # multiprocessing's resource tracker is started first: launching it (which the nanny's
            # queues would do) ends with SIG_UNBLOCK of SIGINT in the launching thread, which would
            # undo the hold below for the workers spawned after it.
            from multiprocessing import resource_tracker
            resource_tracker.ensure_running()
            with sigint_held():  # the workers inherit the blocked SIGINT; a Ctrl-C waits until `cluster` is set
                cluster, _ = _local_cluster(n_workers)
            address = info.address = cluster.scheduler_address
        try:
            client = Client(cluster if cluster is not None else address, timeout=f"{connect_timeout_s}s",
                            set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"cannot reach the Dask scheduler at {address} within {connect_timeout_s:g} s "
                             f"({type(exc).__name__}: {exc}); is `dask scheduler` running there?") from None
        if mode == "scheduler":
            try:
                client.wait_for_workers(1, timeout=connect_timeout_s)
            except (TimeoutError, OSError):
                raise StudyError(f"the Dask scheduler at {address} has no workers (waited "
                                 f"{connect_timeout_s:g} s); start some with `dask worker {address}`") from None
        sinfo = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) else client.scheduler_info()
        workers = sinfo.get("workers", {})
        info.n_workers = len(workers)
        info.threads = sum(w.get("nthreads", 1) for w in workers.values())
        try:
            versions = client.run(_worker_versions)
        except Exception as exc:  # noqa: BLE001 - a worker without the package says so here
            raise StudyError(f"the workers at {address} cannot import sail_rig ({type(exc).__name__}: {exc}); "
                             "install the package on every worker") from None
        info.worker_versions = versions
        local = _worker_versions()
        odd = {w: v for w, v in versions.items() if v != local}
        if odd:
            print(f"warning: workers with other versions than this process ({local}): {odd}; "
                  "results may differ in the last digits", file=sys.stderr)
        token = uuid.uuid4().hex[:8]
        t_submit = time.perf_counter()
        info.start_s = t_submit - t0
        futures = {client.submit(fn, spec, b, key=f"sail-rig-study-{token}-{b:06d}", pure=False): b
                   for b in range(n_blocks)}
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
        except BaseException as exc:
            with sigint_held(discard=isinstance(exc, KeyboardInterrupt)):
                client.cancel(list(futures))
            raise
        info.compute_s = time.perf_counter() - t_submit
        return results, info
    except KeyboardInterrupt:
        interrupted = True
        if t_submit is not None:
            info.compute_s = time.perf_counter() - t_submit
        info.wall_s = time.perf_counter() - t0
        raise StudyInterrupted(results, info) from None
    finally:
        with sigint_held(discard=interrupted):  # a second Ctrl-C waits: the teardown must not be cut short
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        info.wall_s = time.perf_counter() - t0


def _takes_n_workers(client) -> bool:
    import inspect

    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False
