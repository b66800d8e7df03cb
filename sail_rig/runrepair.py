"""``repair``: make a run file left open by a killed writer open everywhere again.

HDF5 marks a file "open for write" in its superblock while a writer has it
(libver "latest" files, superblock version 3).  After a crash the mark stays,
and every plain reader (h5py, HDFView, MATLAB, silx) refuses the file ("file is
already open for write (may use h5clear ...)").  ``repair`` copies the file,
object tree and attributes as they are (nothing listed by name: groups that
other tools or later versions add come along), into a new file that a clean
close has written, drops a last row the writer did not finish, and puts the
copy in place of the original atomically (temporary file, fsync, rename).

The source is read through a SWMR reader when the writer was in SWMR mode (every
sail-rig survey is); a writer killed in the instant between opening the file and
switching to SWMR leaves only the plain write mark, which a SWMR reader refuses:
then the mark is cleared in a byte copy of the file (as ``h5clear -s`` does)
and that copy is read.  The original is never modified in place.

A file whose writer is alive is never touched: ``repair`` takes the writer lock
(``sail_rig.runlock``) for as long as it works, so a live writer makes it refuse
and a writer starting meanwhile waits its turn.
"""

from __future__ import annotations

import os
import shutil
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from sail_rig.errors import RunFileError
from sail_rig.runlock import WriterLock, lock_path

OPEN_FOR_WRITE = "already open for write"
# A file marked open for write but without a sail-rig lock file may be written right now by a
# program that does not take our lock: not repaired automatically when touched this recently.
RECENT_S = 10.0


def hdf5_lock_error(exc: BaseException) -> bool:
    """HDF5 could not take its own file lock: another program has the file open for writing."""
    text = str(exc).lower()
    return "unable to lock file" in text or "file locking" in text


def open_h5(path, mode: str = "r", wait_s: float = 2.0, **kw) -> h5py.File:
    """``h5py.File(path, mode, **kw)``, retried for up to ``wait_s`` while HDF5's own file lock is
    taken: a reader opening the file (a SWMR poll, the window's follow mode) holds it for an
    instant, a writer switching to SWMR mode too.  Other errors are raised at once."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return h5py.File(path, mode, **kw)
        except OSError as exc:
            if not hdf5_lock_error(exc) or time.monotonic() >= deadline:
                raise
        time.sleep(0.02)


@dataclass(frozen=True)
class RepairReport:
    path: str
    repaired: bool  # it was marked open for write and has been rewritten clean
    rows: int  # complete rows in the file now
    dropped: int = 0  # incomplete rows dropped
    how: str = ""

    def line(self) -> str:
        if not self.repaired:
            return f"{self.path}: closed cleanly, nothing to repair ({self.rows} complete samples)"
        drop = f", {self.dropped} incomplete row{'s' if self.dropped != 1 else ''} dropped" if self.dropped else ""
        return (f"{self.path}: repaired ({self.how}): {self.rows} complete samples kept{drop}; "
                "it opens in any HDF5 tool now")


def complete_rows(f: h5py.File) -> tuple[int, int]:
    """(complete rows, rows present) of a run file's per-sample datasets.

    A killed writer may leave the per-sample datasets of unequal length, and the
    last row unmarked (``point`` -1, written last): complete rows are those present
    in every per-sample dataset up to the first unmarked one.
    """
    groups = [f[g] for g in ("samples", "truth") if g in f and isinstance(f[g], h5py.Group)]
    lengths = [ds.shape[0] for g in groups for ds in g.values() if isinstance(ds, h5py.Dataset) and ds.ndim]
    present = max(lengths) if lengths else 0
    n = min(lengths) if lengths else 0
    s = f.get("samples")
    if s is not None and isinstance(s.get("point"), h5py.Dataset):
        point = s["point"][:n]
        if np.any(point < 0):
            n = int(np.argmax(point < 0))
    return n, present


def trim_to_complete(f: h5py.File) -> tuple[int, int]:
    """Cut every per-sample dataset to the complete rows (resizable ones); (rows, dropped)."""
    n, present = complete_rows(f)
    for g in ("samples", "truth"):
        if g not in f or not isinstance(f[g], h5py.Group):
            continue
        for ds in f[g].values():
            if isinstance(ds, h5py.Dataset) and ds.ndim and ds.shape[0] > n and ds.maxshape[0] is None:
                ds.resize(n, axis=0)
    return n, present - n


def _open_state(path: Path) -> str:
    """"clean", "open-for-write" (a writer's mark) or raises RunFileError."""
    try:
        with open_h5(path, "r"):
            return "clean"
    except FileNotFoundError:
        raise RunFileError(path, "no such file") from None
    except IsADirectoryError:
        raise RunFileError(path, "is a directory, not a run file") from None
    except OSError as exc:
        if OPEN_FOR_WRITE in str(exc):
            return "open-for-write"
        if hdf5_lock_error(exc):
            raise RunFileError(path, "is open for writing in another program (it holds HDF5's file lock); "
                               "close it there first") from None
        raise RunFileError(path, f"is not an HDF5 file or is damaged: {exc}") from None


# -- the superblock's file-consistency flags (HDF5 file format, superblock v2/v3) --------------
_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 ``hashlittle``: HDF5's metadata checksum."""
    m = 0xFFFFFFFF
    a = b = c = (0xDEADBEEF + len(data) + initval) & m
    k = data
    if not k:
        return c
    while len(k) > 12:
        x, y, z = struct.unpack_from("<III", k)
        a, b, c = (a + x) & m, (b + y) & m, (c + z) & m
        a = (a - c) & m; a ^= _rot(c, 4); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 6); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 8); b = (b + a) & m  # noqa: E702
        a = (a - c) & m; a ^= _rot(c, 16); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 19); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 4); b = (b + a) & m  # noqa: E702
        k = k[12:]
    x, y, z = struct.unpack("<III", k + b"\0" * (12 - len(k)))
    a, b, c = (a + x) & m, (b + y) & m, (c + z) & m
    c ^= b; c = (c - _rot(b, 14)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 11)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 25)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 16)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 4)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 14)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 24)) & m  # noqa: E702
    return c


def clear_status_flags(path) -> bool:
    """Clear the superblock's file-consistency flags of ``path`` in place (``h5clear -s``).

    Only for a superblock of version 2 or 3 whose checksum verifies; returns False
    (and changes nothing) otherwise.
    """
    with open(path, "r+b") as fh:
        for base in (0, 512, 1024, 2048, 4096, 8192, 16384, 32768, 65536):
            fh.seek(base)
            head = fh.read(12)
            if head[:8] != _SIGNATURE:
                continue
            version, size_off = head[8], head[9]
            if version not in (2, 3) or size_off not in (2, 4, 8):
                return False
            n = 12 + 4 * size_off
            fh.seek(base)
            blob = bytearray(fh.read(n + 4))
            if len(blob) != n + 4 or struct.unpack_from("<I", blob, n)[0] != lookup3(bytes(blob[:n])):
                return False
            blob[11] = 0
            struct.pack_into("<I", blob, n, lookup3(bytes(blob[:n])))
            fh.seek(base)
            fh.write(blob)
            fh.flush()
            os.fsync(fh.fileno())
            return True
    return False


def fsync_path(path: Path) -> None:
    """fsync a file or a folder by its path (a rename is durable once its folder is)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _copy_tree(src: h5py.File, dst: h5py.File) -> None:
    """Everything of ``src`` into the empty ``dst``: one H5Ocopy of the root (so objects linked
    from two places stay one object), its members moved up, the root's attributes."""
    src.copy(src["/"], dst, name="__repair_copy__")
    tree = dst["__repair_copy__"]
    for name in list(tree):
        dst.move(f"__repair_copy__/{name}", name)
    del dst["__repair_copy__"]
    for k, v in src.attrs.items():
        dst.attrs[k] = v


def repair(path, lock: WriterLock | None = None) -> RepairReport:
    """Make ``path`` open in any HDF5 reader again, keeping every complete row (see module doc).

    Takes the writer lock unless ``lock`` (held by the caller) is given: raises
    RunFileLocked while a live writer has the file.
    """
    path = Path(path)
    if path.is_dir():
        raise RunFileError(path, "is a directory, not a run file")
    if not path.exists():
        raise RunFileError(path, "no such file")
    ours = lock is not None or lock_path(path).exists()
    own = lock is None
    if own:
        lock = WriterLock.acquire(path, "repair")
    try:
        state = _open_state(path)
        if state == "clean":
            with open_h5(path, "r") as f:
                rows, _ = complete_rows(f)
            return RepairReport(str(path), False, rows)
        age = time.time() - path.stat().st_mtime
        if not ours and age < RECENT_S:
            raise RunFileError(path, f"is marked open for write and was modified {age:.0f} s ago by a program "
                               "that holds no sail-rig lock; not repairing a file that may be live "
                               "(try again once that program has stopped)")
        tmp = path.with_name(path.name + ".recovering")
        raw = path.with_name(path.name + ".recovering.raw")
        how = "copied through a SWMR reader"
        try:
            try:
                src = open_h5(path, "r", swmr=True)
            except OSError:
                # Marked open for plain (non-SWMR) write: clear the mark in a byte copy.
                shutil.copyfile(path, raw)
                if not clear_status_flags(raw):
                    raise RunFileError(path, "is marked open for write and its superblock could not be "
                                       "cleared (not an HDF5 1.10+ superblock, or damaged)") from None
                try:
                    src = h5py.File(raw, "r")
                except OSError as exc:
                    raise RunFileError(path, f"is damaged beyond repair: {exc}") from None
                how = "write mark cleared in a copy, then copied"
            with src, h5py.File(tmp, "w", libver="latest") as dst:
                _copy_tree(src, dst)
                rows, dropped = trim_to_complete(dst)
            fsync_path(tmp)
            os.replace(tmp, path)
            fsync_path(path.parent)
        finally:
            tmp.unlink(missing_ok=True)
            raw.unlink(missing_ok=True)
        if _open_state(path) != "clean":  # pragma: no cover - the copy is written by a clean close
            raise RunFileError(path, "still marked open for write after the repair")
        return RepairReport(str(path), True, rows, dropped, how)
    finally:
        if own:
            lock.release()
