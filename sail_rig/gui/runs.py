"""Run files as the window sees them: a new name per survey, and the runs of a directory.

No Qt here.  ``RunNamer`` makes the file name of each new survey from a pattern
(``{unit}_{date}_{time}.h5`` by default, as PyMeasure's window does with its
filename pattern): a second survey after the first never collides with it.
``describe_run`` reads only a run file's attributes and the length of its
sample datasets (not the images), so listing a directory of runs is quick.
"""

from __future__ import annotations

import json
import re
import string
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

DEFAULT_PATTERN = "{unit}_{date}_{time}.h5"
PLACEHOLDERS = {"unit": "the sensor under test", "date": "YYYYMMDD", "time": "HHMMSS", "n": "points",
                "plan": "plan name"}


def unit_tag(identity: str, fallback: str = "unit") -> str:
    """A file-name-safe tag for a sensor's identity ('SS-330 sim (in-process...)' -> 'SS-330-sim')."""
    text = (identity or "").split("(")[0]
    tag = re.sub(r"[^A-Za-z0-9.-]+", "-", text).strip("-.")
    return tag[:32] or fallback


def pattern_problem(pattern: str) -> str:
    """What is wrong with a file-name pattern, or "" (unknown placeholders, separators, empty)."""
    if not pattern.strip():
        return "the file-name pattern is empty"
    if "/" in pattern or "\\" in pattern:
        return "the file-name pattern must be a name, not a path (choose the folder beside it)"
    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(pattern) if f is not None]
    except ValueError as exc:
        return f"the file-name pattern has unbalanced braces ({exc})"
    bad = [f for f in fields if f not in PLACEHOLDERS]
    if bad:
        return (f"the file-name pattern names {', '.join('{' + b + '}' for b in bad)}; it may use "
                + ", ".join("{" + k + "}" for k in PLACEHOLDERS))
    return ""


@dataclass
class RunNamer:
    """File name of the next survey: ``directory / pattern``, made unique with -2, -3, ..."""

    directory: Path
    pattern: str = DEFAULT_PATTERN
    unit: str = "unit"

    def name(self, when: float | None = None, n: int = 0, plan: str = "survey") -> str:
        problem = pattern_problem(self.pattern)
        if problem:
            raise ValueError(problem)
        t = time.localtime(time.time() if when is None else when)
        name = self.pattern.format(unit=unit_tag(self.unit), date=time.strftime("%Y%m%d", t),
                                   time=time.strftime("%H%M%S", t), n=n, plan=plan)
        if not name.lower().endswith((".h5", ".hdf5")):
            name += ".h5"
        return name

    def next_path(self, when: float | None = None, n: int = 0, plan: str = "survey",
                  taken=frozenset()) -> Path:
        """A path that does not exist yet (nor is in ``taken``)."""
        first = Path(self.directory) / self.name(when, n, plan)
        path, k = first, 2
        while path.exists() or str(path) in taken or path.with_name(path.name + ".creating").exists():
            path = first.with_name(f"{first.stem}-{k}{first.suffix}")
            k += 1
        return path


@dataclass
class RunEntry:
    """What the Runs list shows of one file."""

    path: Path
    state: str  # "finished", "interrupted", "empty", "unreadable", "not a survey"
    n_recorded: int = 0
    n_total: int = 0
    created: str = ""
    note: str = ""
    plan_name: str = ""
    sensor_id: str = ""
    simulated: bool = False
    problem: str = ""  # why unreadable / not resumable
    not_closed: bool = False  # left open for write by its writer (crashed, or still being written)
    writer: str = ""  # the live process writing it now (its writer lock), "" when none

    @property
    def resumable(self) -> bool:
        return self.state in ("interrupted", "empty") and not self.problem and not self.writer

    @property
    def name(self) -> str:
        return self.path.name

    def points_text(self) -> str:
        return f"{self.n_recorded} / {self.n_total}" if self.n_total else str(self.n_recorded)


def _attr(f, key, default=""):
    v = f.attrs.get(key, default)
    return v.decode() if isinstance(v, bytes) else v


def _open(path: Path):
    """(file, not_closed): a plain read, or a SWMR read of a file still marked open for write."""
    try:
        return h5py.File(path, "r"), False
    except OSError as exc:
        if "already open for write" in str(exc) or "file locking" in str(exc).lower():
            return h5py.File(path, "r", swmr=True), True
        raise


def describe_run(path) -> RunEntry:
    """Attributes and sample count of one run file (never raises: problems become the entry's state)."""
    e = _describe(Path(path))
    try:
        from sail_rig.runlock import current_holder

        holder = current_holder(e.path)
    except Exception:  # the lock module is the run file's; a probe failure must not hide the run
        holder = None
    if holder is not None:
        e.writer = holder.describe()
    return e


def _describe(path: Path) -> RunEntry:
    try:
        f, not_closed = _open(path)
    except (OSError, ValueError) as exc:
        return RunEntry(path, "unreadable", problem=f"cannot be read ({exc})")
    with f:
        try:
            if "samples" not in f or "rings" not in f:
                return RunEntry(path, "not a survey", problem="holds no survey samples")
            s = f["samples"]
            lengths = [ds.shape[0] for ds in s.values() if isinstance(ds, h5py.Dataset)]
            rows = min(lengths) if lengths else 0
            n = int(np.count_nonzero(s["point"][:rows] >= 0)) if "point" in s else rows
            total = int(np.sum(f["rings/count"][...]))
            try:
                total = int(json.loads(_attr(f, "plan", "{}")).get("n", total)) or total
            except (TypeError, ValueError, AttributeError):
                pass
            e = RunEntry(path, "finished" if n >= total else ("interrupted" if n else "empty"), n, total,
                         created=str(_attr(f, "created")), note=str(_attr(f, "note")),
                         plan_name=str(_attr(f, "plan_name")), sensor_id=str(_attr(f, "sensor_id")),
                         simulated=bool(_attr(f, "simulated", False)), not_closed=not_closed)
            if e.state != "finished" and not all(k in f.attrs for k in ("plan", "rig_config")):
                e.problem = "holds no plan and rig configuration to continue from"
            return e
        except (KeyError, OSError, ValueError, TypeError, IndexError, AttributeError) as exc:
            # IndexError: a scalar dataset under /samples; AttributeError: /samples not a group
            return RunEntry(path, "unreadable", problem=f"cannot be read ({type(exc).__name__}: {exc})")


def scan_runs(directory, extra=()) -> list[RunEntry]:
    """Every run file in ``directory`` (not recursive) and the paths in ``extra``, newest first."""
    paths = {}
    d = Path(directory)
    if d.is_dir():
        for p in d.iterdir():
            if p.suffix.lower() in (".h5", ".hdf5") and p.is_file():
                paths[str(p.resolve())] = p
    for p in extra:
        p = Path(p)
        if p.exists():
            paths.setdefault(str(p.resolve()), p)
    entries = [describe_run(p) for p in paths.values()]

    def mtime(e):
        try:
            return e.path.stat().st_mtime
        except OSError:
            return 0.0

    entries.sort(key=mtime, reverse=True)
    return entries
