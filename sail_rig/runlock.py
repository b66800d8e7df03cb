"""One writer per run file: an exclusive lock that dies with the process holding it.

The lock is a sidecar file ``RUN.h5.lock`` next to the run file, locked with
``flock(LOCK_EX)`` on a descriptor the writer keeps open for as long as it
writes (a survey, ``--resume``, ``--overwrite``, the window, ``repair``).  The
file holds who writes (JSON: pid, host, command, since) so that a refusal can
name the other process.  Why not the alternatives: HDF5's own ``flock`` on the
``.h5`` is released once a writer switches to SWMR mode, and POSIX ``fcntl``
locks are dropped when *any* descriptor of the file in the process closes.

A crash (even ``kill -9``) releases the lock with the process: a lock file
left behind without a live lock is not a lock, only a sign that the writer
did not close (``repair`` or the next writer removes it).  Readers never lock:
they only probe whether a writer is live.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shlex
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from sail_rig.errors import RunFileError, RunFileLocked

LOCK_SUFFIX = ".lock"


def lock_path(path) -> Path:
    path = Path(path)
    return path.with_name(path.name + LOCK_SUFFIX)


@dataclass(frozen=True)
class Holder:
    """Who holds a run file's writer lock (as the holder wrote it)."""

    pid: int | None = None
    host: str = ""
    command: str = ""
    since: str = ""
    purpose: str = ""

    @classmethod
    def me(cls, purpose: str) -> "Holder":
        argv = list(sys.argv) or ["python"]
        prog = os.path.basename(argv[0])
        if prog in ("__main__.py", "cli.py"):
            prog = "sail-rig"
        return cls(pid=os.getpid(), host=socket.gethostname(), command=shlex.join([prog] + argv[1:]),
                   since=time.strftime("%Y-%m-%d %H:%M:%S"), purpose=purpose)

    @classmethod
    def from_json(cls, text: str) -> "Holder | None":
        try:
            d = json.loads(text)
            return cls(pid=int(d["pid"]) if d.get("pid") is not None else None, host=str(d.get("host", "")),
                       command=str(d.get("command", "")), since=str(d.get("since", "")),
                       purpose=str(d.get("purpose", "")))
        except (ValueError, TypeError, KeyError, AttributeError):
            return None

    def to_json(self) -> str:
        return json.dumps({"pid": self.pid, "host": self.host, "command": self.command, "since": self.since,
                           "purpose": self.purpose})

    def describe(self) -> str:
        if self.pid is None:
            return "another process (it has not said which yet)"
        text = f"pid {self.pid} on {self.host or '?'}"
        if self.command:
            text += f" ({self.command})"
        if self.since:
            text += f" since {self.since}"
        return text


def _read_holder(fd: int) -> Holder:
    try:
        data = os.pread(fd, 65536, 0)
    except OSError:
        data = b""
    return Holder.from_json(data.decode("utf-8", "replace")) or Holder()


def locked_message(holder: Holder) -> str:
    return (f"in use: being written by {holder.describe()}; refused, a second writer would lose points "
            "(wait for it to finish, or stop it and use --resume)")


class WriterLock:
    """The exclusive writer lock of one run file (release it, or use it as a context manager)."""

    def __init__(self, path: Path, fd: int, holder: Holder):
        self.path = Path(path)
        self._fd: int | None = fd
        self.holder = holder

    @classmethod
    def acquire(cls, path, purpose: str = "write", wait_s: float = 0.5) -> "WriterLock":
        """Take the lock of ``path`` or raise RunFileLocked naming the process that has it.

        ``wait_s``: how long to keep trying (a reader's probe holds a shared lock for a
        few microseconds; a live writer holds it for good).
        """
        path = Path(path)
        lp = lock_path(path)
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as exc:
                folder = path.parent
                if exc.errno == errno.ENOENT:
                    why = f"folder {folder} does not exist"
                elif exc.errno == errno.ENOTDIR:
                    why = f"{folder} is not a folder"
                else:
                    why = f"cannot write in folder {folder} ({exc.strerror})"
                raise RunFileError(path, why) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    os.close(fd)
                    raise RunFileError(path, f"cannot lock {lp.name}: {exc.strerror}") from None
                holder = _read_holder(fd)
                os.close(fd)
                if time.monotonic() < deadline:
                    time.sleep(0.02)
                    continue
                raise RunFileLocked(path, locked_message(holder), holder) from None
            # The holder before us may have removed the file between our open and our lock:
            # then we hold a lock on a file nobody else will see. Try again on the new one.
            try:
                st = os.stat(lp)
            except FileNotFoundError:
                st = None
            fst = os.fstat(fd)
            if st is None or (st.st_ino, st.st_dev) != (fst.st_ino, fst.st_dev):
                os.close(fd)
                continue
            holder = Holder.me(purpose)
            data = holder.to_json().encode()
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
            return cls(path, fd, holder)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give the lock up and remove the lock file (safe to call twice)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            lp = lock_path(self.path)
            try:
                st, fst = os.stat(lp), os.fstat(fd)
                if (st.st_ino, st.st_dev) == (fst.st_ino, fst.st_dev):
                    os.unlink(lp)  # while still holding it: see acquire's inode check
            except OSError:
                pass
        finally:
            os.close(fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def __del__(self):  # a writer dropped without close: do not hold the file for ever
        try:
            self.release()
        except Exception:
            pass


def current_holder(path) -> Holder | None:
    """The process writing ``path`` now, or None when no live process holds its lock.

    This process's own lock counts (a writer and a reader in one process).
    """
    lp = lock_path(path)
    try:
        fd = os.open(lp, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return _read_holder(fd)
            return None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def stale_lock(path) -> bool:
    """A lock file is there but nobody holds it: a writer of ``path`` died without closing."""
    return lock_path(path).exists() and current_holder(path) is None
