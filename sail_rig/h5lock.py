"""HDF5's own file lock, as a writer that continues a run meets it.

HDF5 (1.10 and later; ``flock`` on the ``.h5`` itself on Linux) locks a file
for as long as a process has it open: shared for a reader, SWMR readers
included (HDF5 2.0, measured: a SWMR reader open in another process makes a
writer's open fail), exclusive for a writer from its open until it switches to
SWMR mode, when HDF5 lets go.  The writer's open does not wait: it fails at
once (EAGAIN, "unable to lock file") while any reader has the file open, also
one that opens it for an instant every few milliseconds (the window's follow
mode, ``calibrate`` or a script reading a growing run, the kill tests' poll).

``open_swmr_append`` waits for that lock itself: the same ``flock`` on a
descriptor of its own, a blocking one (in a helper thread, given up after
``wait_s``), which the kernel grants the moment the last reader closes.
Retrying HDF5's open instead (as before) only samples the readers' duty cycle,
every 20 ms, and a poller that holds the file most of the time wins nearly
every sample.  Granted, it lets go and opens the file at once with HDF5's own
locking (a moment later, before a reader's next poll; one that opens in that
moment sends it back to wait), and switches to SWMR mode, when HDF5 lets go.
HDF5's locking stays on: a process that has the file open twice (the window
reads the run its survey writes) must open it with the same locking flags
("file locking flag values don't match" otherwise).  A
reader that keeps the file open for the whole wait (an HDF5 viewer) is a
refusal: ``HDF5LockBusy``, an ``OSError`` that ``hdf5_lock_error`` recognises.
Two readers whose opens overlap without a pause look like one viewer.
"""

from __future__ import annotations

import errno
import fcntl
import os
import threading
import time

import h5py

WRITER_WAIT_S = 3.0  # how long a writer waits for readers to let go before it refuses


class HDF5LockBusy(BlockingIOError):
    """Another process kept the file open (HDF5's file lock) for the whole wait."""


def flock_within(fd: int, wait_s: float) -> bool:
    """``flock(fd, LOCK_EX)`` granted within ``wait_s``; False (nothing held) if not.

    A blocking ``flock`` in a helper thread, so that the kernel wakes it the moment the last
    holder lets go.  Given up, the thread stays blocked until then and gives the lock straight
    back (it works on a duplicate of ``fd``: the same open file, so the same lock)."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        if wait_s <= 0:
            return False
    waiter = os.dup(fd)
    outcome: dict = {}
    guard = threading.Lock()
    done = threading.Event()

    def wait() -> None:
        error = None
        try:
            fcntl.flock(waiter, fcntl.LOCK_EX)
        except OSError as exc:
            error = exc
        with guard:
            if outcome.get("abandoned"):
                if error is None:
                    fcntl.flock(waiter, fcntl.LOCK_UN)  # granted too late: give it back
            else:
                outcome["error"] = error
        os.close(waiter)  # fd still holds the open file, and with it the lock if granted
        done.set()

    threading.Thread(target=wait, name="hdf5-lock-wait", daemon=True).start()
    done.wait(wait_s)
    with guard:
        if "error" in outcome:
            if outcome["error"] is not None:
                raise outcome["error"]
            return True
        outcome["abandoned"] = True
    return False


def open_swmr_append(path, wait_s: float = WRITER_WAIT_S, **kw) -> h5py.File:
    """Open an existing HDF5 file for writing and switch it to SWMR mode, waiting up to ``wait_s``
    for readers to close it (see the module doc).  ``kw`` go to ``h5py.File`` (e.g. ``libver``).

    Raises ``HDF5LockBusy`` if a reader held the file for the whole wait, and what ``h5py.File``
    raises otherwise (the file's lock released in every case)."""
    path = os.fspath(path)
    deadline = time.monotonic() + wait_s
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)  # RDWR: flock is a write lock on NFS
        try:
            held = flock_within(fd, max(0.0, deadline - time.monotonic()))
        except OSError as exc:
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                raise
            held = True  # no flock on this file system: HDF5 decides, with its own locking, as alone
        finally:
            os.close(fd)  # lets go: HDF5's open takes the same lock a moment later
        if not held:
            raise HDF5LockBusy(errno.EAGAIN, f"unable to lock file: another program kept it open for "
                                             f"{wait_s:g} s (HDF5's file lock)", path)
        try:  # HDF5's own locking, as every reader's in this process (flags must match there)
            f = h5py.File(path, "a", **kw)
        except OSError as exc:
            if _lock_refused(exc) and time.monotonic() < deadline:
                continue  # a reader opened it in that moment: wait for it to close again
            raise
        _start_swmr(f)
        return f


def _lock_refused(exc: OSError) -> bool:
    text = str(exc).lower()
    return "unable to lock file" in text


def _start_swmr(f: h5py.File) -> None:
    try:
        f.swmr_mode = True  # at once: from here a crash leaves a file a SWMR reader can copy
    except BaseException:
        f.close()
        raise
