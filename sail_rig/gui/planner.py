"""The window's survey plans, solved in a process of their own.

A tour is solved by LKH-3 (``elkai``), whose C code holds Python's interpreter
lock for the whole solve: 1.5 s for 400 points, during which no thread of the
window's process could redraw.  So the window hands each plan to one child
process (``python -m sail_rig.gui.planner``, shared by every window of the
process, started on first use) that runs the very function ``sail-rig survey``
plans with (``sail_rig.session.ring_plan``); the tours it solves go to the same
on-disk cache.  The child is a plain subprocess, not ``multiprocessing``: it
never imports the parent's main script (a script that embeds the window needs
no ``__main__`` guard).  Requests and replies are pickled, length-prefixed, on
the child's stdin and stdout.  Should the child not start or die, the plan is
made in the calling thread instead (slower to redraw meanwhile, never wrong),
and ``fallback`` says why.

No Qt here (the child imports this module).
"""

from __future__ import annotations

import atexit
import logging
import os
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger("sail_rig.gui")
_HEADER = struct.Struct("<Q")
# A reply later than this is a child gone wrong (a 400-point tour takes ~1 s, the 2000-point
# largest ~30 s on a loaded machine): it is stopped and the plan made in process.
REPLY_TIMEOUT_S = 120.0


def _ring_plan(config, start_deg, limits_deg, values: dict):
    from sail_rig.session import ring_plan

    return ring_plan(config, start_deg, limits_deg, **values)


def _send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:  # an unbuffered pipe may take part of it
        n = stream.write(view)
        view = view[len(view) if n is None else n:]
    stream.flush()


def _receive(stream, timeout_s: float | None = None):
    """One message; with ``timeout_s`` (the parent's side, an unbuffered pipe) ``TimeoutError``
    when the whole message has not come within that time."""
    read = stream.read if timeout_s is None else _reader(stream, time.monotonic() + timeout_s)
    head = read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("the planner process closed its pipe")
    (n,) = _HEADER.unpack(head)
    data = read(n)
    if len(data) < n:
        raise EOFError("the planner process closed its pipe mid-reply")
    return pickle.loads(data)


def _reader(stream, deadline: float):
    fd = stream.fileno()

    def read(n: int) -> bytes:
        parts, got = [], 0
        while got < n:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise TimeoutError("no reply from the planner process")
            chunk = os.read(fd, n - got)
            if not chunk:
                break
            parts.append(chunk)
            got += len(chunk)
        return b"".join(parts)
    return read


class PlannerGone(RuntimeError):
    pass


class Planner:
    """``plan(config, start_deg, limits_deg, values)`` -> ``sequences.plans.Plan``, off this process."""

    def __init__(self):
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()  # one request at a time
        self.fallback = ""  # why plans are made in process, if they are
        self.solved_in_child = 0
        self.reply_timeout_s = REPLY_TIMEOUT_S

    def _child(self) -> subprocess.Popen | None:
        if self.fallback:
            return None
        p = self._proc
        if p is not None and p.poll() is None:
            return p
        root = str(Path(__file__).resolve().parents[2])  # sail_rig and sequences live here
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([root] + [x for x in os.environ.get(
            "PYTHONPATH", "").split(os.pathsep) if x])}
        try:
            self._proc = subprocess.Popen([sys.executable, "-m", "sail_rig.gui.planner"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE, env=env, close_fds=True, bufsize=0)
        except OSError as exc:
            self.fallback = f"no planner process ({exc})"
            log.warning("planning in process: %s", self.fallback)
            return None
        return self._proc

    def warm_up(self) -> None:
        """Start the child now (in the background), so the first plan does not wait for its imports."""
        def warm():
            with self._lock:
                try:
                    self._ask(("warm",))
                except PlannerGone:
                    pass
        threading.Thread(target=warm, name="gui-planner-warm", daemon=True).start()

    def _ask(self, request):
        p = self._child()
        if p is None:
            raise PlannerGone(self.fallback)
        try:
            _send(p.stdin, request)
            return _receive(p.stdout, self.reply_timeout_s)
        except (OSError, EOFError, pickle.PickleError) as exc:  # TimeoutError is an OSError
            self._broken(exc)
            raise PlannerGone(self.fallback) from None

    def _broken(self, exc: BaseException) -> None:
        self.fallback = f"the planner process failed ({exc})"
        log.warning("planning in process: %s", self.fallback)
        self._stop()

    def plan(self, config, start_deg, limits_deg, values: dict):
        """The plan (``ValueError`` for values it cannot be planned with, as ``ring_plan`` raises)."""
        start, limits = [float(x) for x in start_deg], [[float(a), float(b)] for a, b in limits_deg]
        with self._lock:
            try:
                reply = self._ask(("plan", config, start, limits, dict(values)))
            except PlannerGone:
                reply = None
        if reply is None:
            return _ring_plan(config, start, limits, values)
        kind, payload = reply
        if kind == "ok":
            self.solved_in_child += 1
            return payload
        if kind == "ValueError":
            raise ValueError(payload)
        raise RuntimeError(f"the planner process failed: {payload}")

    def _stop(self) -> None:
        p, self._proc = self._proc, None
        if p is None:
            return
        try:
            p.stdin.close()
        except OSError:
            pass
        try:
            p.wait(2.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(2.0)

    def close(self) -> None:
        with self._lock:
            self._stop()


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


def serve(stdin=None, stdout=None) -> int:
    """The child: answer plan requests until the parent closes the pipe."""
    stdin = stdin or sys.stdin.buffer
    stdout = stdout or sys.stdout.buffer
    sys.stdout = sys.stderr  # anything printed by the code it runs must not corrupt the replies
    try:
        os.nice(10)  # background work: on a busy machine the window's own process gets the cores first
    except (AttributeError, OSError):
        pass
    while True:
        try:
            request = _receive(stdin)
        except EOFError:
            return 0
        if request[0] == "warm":
            import sail_rig.session  # noqa: F401  (numpy, the kinematics, the solver: imported once)

            _send(stdout, ("ok", None))
            continue
        _, config, start, limits, values = request
        try:
            reply = ("ok", _ring_plan(config, start, limits, values))
        except ValueError as exc:
            reply = ("ValueError", str(exc))
        except Exception as exc:  # noqa: BLE001 - said to the parent, which plans in process
            reply = ("error", f"{type(exc).__name__}: {exc}")
        _send(stdout, reply)


if __name__ == "__main__":
    sys.exit(serve())
