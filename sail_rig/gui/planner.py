"""The window's survey plans, solved in a process of their own.

A tour is solved by LKH-3 (``elkai``), whose C code holds Python's interpreter
lock for the whole solve: 1.5 s for 400 points, during which a thread of the
window's process could not redraw.  So the window hands the plan to one child
process (spawned, shared by every window of the process, started on first use)
that runs the very function ``sail-rig survey`` plans with
(``sail_rig.session.ring_plan``); the tours it solves go to the same on-disk
cache.  Should the child not start or die, the plan is made in the calling
thread instead (slower to redraw meanwhile, never wrong), and ``fallback``
says why.
"""

from __future__ import annotations

import atexit
import logging
import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

log = logging.getLogger("sail_rig.gui")


def _warm() -> bool:
    import sail_rig.session  # noqa: F401  (imports numpy, the kinematics and the solver once)
    import sequences.ordering  # noqa: F401

    return True


def _ring_plan(config, start_deg, limits_deg, values: dict):
    from sail_rig.session import ring_plan

    return ring_plan(config, start_deg, limits_deg, **values)


class Planner:
    """``plan(config, start_deg, limits_deg, values)`` -> ``sequences.plans.Plan``, off this process."""

    def __init__(self):
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.fallback = ""  # why plans are made in process, if they are

    def _executor(self) -> ProcessPoolExecutor | None:
        with self._lock:
            if self._pool is None and not self.fallback:
                try:
                    self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
                except (OSError, ValueError) as exc:
                    self.fallback = f"no planner process ({exc})"
            return self._pool

    def warm_up(self) -> None:
        """Start the child now (in the background), so the first plan does not wait for it."""
        pool = self._executor()
        if pool is not None:
            try:
                pool.submit(_warm)
            except (RuntimeError, BrokenProcessPool) as exc:
                self._broken(exc)

    def _broken(self, exc: BaseException) -> None:
        with self._lock:
            self.fallback = f"the planner process failed ({exc!r})"
            pool, self._pool = self._pool, None
        log.warning("planning in process: %s", self.fallback)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def plan(self, config, start_deg, limits_deg, values: dict, timeout: float | None = 600.0):
        """The plan (``ValueError`` for values it cannot be planned with, as ``ring_plan`` raises)."""
        pool = self._executor()
        if pool is not None:
            try:
                return pool.submit(_ring_plan, config, list(start_deg), [list(x) for x in limits_deg],
                                   dict(values)).result(timeout)
            except (BrokenProcessPool, RuntimeError) as exc:
                self._broken(exc)
        return _ring_plan(config, start_deg, limits_deg, values)

    def close(self) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


_shared: Planner | None = None
_shared_lock = threading.Lock()


def shared() -> Planner:
    """The process's planner (one child for every window)."""
    global _shared
    with _shared_lock:
        if _shared is None:
            _shared = Planner()
            atexit.register(_shared.close)
        return _shared
