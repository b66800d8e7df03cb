"""The operator's note of a run file, changed after the survey.

A run's ``note`` (root attribute, and the NeXus view's ``/entry/notes/data`` and title) is
written with the file; ``set_note`` replaces it later, under the file's writer lock, so a
file another process writes is refused (``RunFileLocked`` names that process) and a file
an HDF5 viewer holds open is refused with a line saying so.  The notes it replaced are
kept (``note_history``, JSON: time and text of each), so nothing an operator wrote is lost.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import h5py

from sail_rig.errors import RunFileError

MAX_NOTE = 2000


def clean_note(text) -> str:
    """A note as stored: text, control characters other than newlines and tabs dropped, at most
    ``MAX_NOTE`` characters (refused beyond: never cut silently)."""
    t = "".join(ch for ch in str(text) if ch in "\n\t" or ch.isprintable()).strip()
    if len(t) > MAX_NOTE:
        raise ValueError(f"the note has {len(t)} characters; at most {MAX_NOTE}")
    return t


def _text(v) -> str:
    return v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)


def set_note(path, note: str, purpose: str = "edit the note") -> str:
    """Replace the note of the run file ``path``; returns the note it replaced."""
    from sail_rig.runlock import WriterLock
    from sail_rig.runrepair import hdf5_lock_error, open_h5, repair

    path = Path(path)
    note = clean_note(note)
    if not path.is_file():
        raise RunFileError(path, "no such file")
    with WriterLock.acquire(path, purpose) as lock:  # refused while another process writes it
        repair(path, lock=lock)  # a file its writer did not close: made whole first (no-op when clean)
        try:
            f = open_h5(path, "r+")
        except OSError as exc:
            if hdf5_lock_error(exc):
                raise RunFileError(path, "is open in another program that holds HDF5's file lock (an HDF5 "
                                   "viewer, a script); close it there first") from None
            raise RunFileError(path, f"cannot be opened for writing: {exc}") from None
        with f:
            if "samples" not in f:
                raise RunFileError(path, "is not a sail-rig run file (no /samples)")
            old = _text(f.attrs.get("note", ""))
            if old == note:
                return old
            try:
                history = json.loads(_text(f.attrs.get("note_history", "[]")))
                if not isinstance(history, list):
                    history = []
            except ValueError:
                history = []
            history.append({"replaced": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "note": old})
            f.attrs["note"] = note
            f.attrs["note_history"] = json.dumps(history)
            _nexus_note(f, note)
            f.flush()
    return old


def _nexus_note(f: h5py.File, note: str) -> None:
    """The NeXus view says the same (``sail_rig.nexus``: /entry/notes/data, the entry's title)."""
    entry = f.get("entry")
    if not isinstance(entry, h5py.Group):
        return
    notes = entry.get("notes")
    if isinstance(notes, h5py.Group):
        if "data" in notes:
            del notes["data"]
        notes["data"] = note
    if "title" in entry:
        plan_name = _text(f.attrs.get("plan_name", "survey"))
        sensor_id = _text(f.attrs.get("sensor_id", "unknown sensor"))
        del entry["title"]
        entry["title"] = f"{plan_name}: {sensor_id}" + (f" ({note})" if note else "")
