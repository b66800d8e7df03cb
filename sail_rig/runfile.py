"""The HDF5 run file: one survey's samples, written point by point (the only I/O of the core).

Layout (docs/conventions.md section 8: the minimum, then what sail-rig adds)::

    /                     attrs format="sail-rig-run", format_version=1, software_version,
                          created, note, plan (JSON), rig_config (JSON), sensor_id, simulated
    /samples/joints_deg   (n, 3) float64  measured joint angles at capture
    /samples/image        (n, 256) uint16 (or float32) the image as read
    /samples/ring         (n,) int32
    /samples/time         (n,) float64    POSIX seconds at capture
    /samples/point        (n,) int32      plan point of the sample; written last, -1 = incomplete
    /samples/index        (n,) int32      the row number (the NeXus view's sample axis)
    /samples/...          further per-sample fields (commanded joints, telemetry, retries)
    /rings/zeta_lo_deg, /rings/zeta_hi_deg (K,) float64, /rings/count (K,) int32
    /plan/...             the plan's points by point index (targets_deg: the joint solution the
                          tour chose, ring, zeta_deg, az_deg) and order (the visiting order, point
                          indices; --resume continues it without solving again); root attr
                          plan_order (JSON: order kind, solver, planned motion_s)
    /truth/...            simulated runs only: the simulator's truth per sample, and its parameters
    /entry/...            the NeXus view (root @default): soft links to the above, no copies
                          (see sail_rig.nexus)

Every sample is written and flushed before the next move, in SWMR mode so that
another process can read the file while it grows.  One process writes a file at
a time: ``RunWriter`` holds the file's writer lock (``sail_rig.runlock``, the
sidecar ``RUN.h5.lock``) from before it creates or reopens the file until it
closes it, and a second writer is refused with a line naming the first.
A writer killed mid-sample leaves at most one last row with ``point == -1``;
readers ignore it and ``RunWriter.reopen`` drops it.  A file left open by a
killed writer is marked "open for write" by HDF5, which other tools refuse;
``repair`` (``sail_rig.runrepair``) rewrites it clean in place, and so do
``RunWriter.reopen`` and the first ``read_run`` after the crash.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from sail_rig import nexus
from sail_rig.errors import RunFileError, RunFileLocked  # noqa: F401  (re-exported)
from sail_rig.h5lock import WRITER_WAIT_S, open_swmr_append
from sail_rig.runlock import WriterLock, current_holder, stale_lock
from sail_rig.runrepair import fsync_path, hdf5_lock_error, open_h5

FORMAT = "sail-rig-run"
FORMAT_VERSION = 1
N_PIXELS = 256

REQUIRED = {
    "samples/joints_deg": (2, 3),
    "samples/image": (2, None),
    "samples/ring": (1, None),
    "samples/time": (1, None),
    "rings/zeta_lo_deg": (1, None),
    "rings/zeta_hi_deg": (1, None),
    "rings/count": (1, None),
}
# Datasets read as indices: integer dtypes only (docs/conventions.md section 8: int32).
INTEGER_DATASETS = ("samples/ring", "rings/count")

log = logging.getLogger("sail_rig.runfile")


@dataclass(frozen=True)
class SampleField:
    """A per-sample dataset: trailing shape, dtype and the fill of a row not yet written."""

    shape: tuple[int, ...]
    dtype: Any
    fill: Any = 0


# The per-sample datasets sail-rig writes; ``point`` is always written last.
SAMPLE_FIELDS: dict[str, SampleField] = {
    "joints_deg": SampleField((3,), "f8", np.nan),
    "commanded_deg": SampleField((3,), "f8", np.nan),
    "image": SampleField((N_PIXELS,), "u2", 0),
    "ring": SampleField((), "i4", -1),
    "time": SampleField((), "f8", np.nan),
    "exposure": SampleField((), "f8", np.nan),
    "brightness": SampleField((4,), "f8", np.nan),  # min, max, integrated, target
    "temperature_c": SampleField((), "f8", np.nan),
    "sensor_sun_vector": SampleField((3,), "f8", np.nan),
    "has_sensor_sun_vector": SampleField((), "u1", 0),
    "retries": SampleField((), "i4", 0),
    "index": SampleField((), "i4", -1),  # the row number, written by append (the NeXus sample axis)
    "point": SampleField((), "i4", -1),
}

TRUTH_FIELDS: dict[str, SampleField] = {
    "sun_vector": SampleField((3,), "f8", np.nan),
    "joints_deg": SampleField((3,), "f8", np.nan),
}


def _json(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


class RunWriter:
    """Appends samples to a run file, flushing each one (use as a context manager)."""

    def __init__(self, h5: h5py.File, path: Path, lock: WriterLock | None = None):
        self._f = h5
        self.path = path
        self._lock = lock  # released by close()
        self._samples = h5["samples"]
        self._truth = h5["truth"] if "truth" in h5 else None
        self._n = int(self._samples["point"].shape[0])

    # Creation ------------------------------------------------------------
    @classmethod
    def create(cls, path, *, rings: Mapping[str, Any], plan: Mapping[str, Any] | None = None,
               plan_points: Mapping[str, Any] | None = None, attrs: Mapping[str, Any] | None = None,
               truth: Mapping[str, Any] | None = None, image_dtype="u2",
               overwrite: bool = False, lock: WriterLock | None = None) -> "RunWriter":
        """A new run file. ``rings``: zeta_lo_deg, zeta_hi_deg, count; ``plan``: JSON-able
        parameters; ``plan_points``: per-point arrays of the plan; ``truth``: JSON-able
        simulator parameters (makes the /truth group).

        Takes the file's writer lock first (or uses ``lock``, which the writer then owns):
        a file another process writes is refused (RunFileLocked), also with ``overwrite``.
        """
        path = Path(path)
        lock = lock if lock is not None else WriterLock.acquire(path, "create")
        try:
            if path.is_dir():
                raise RunFileError(path, "is a directory; give a file name for the run file")
            if path.exists() and not overwrite:
                raise RunFileError(path, "exists already (use --resume to continue it, or choose another name)")
            cls._write_new(path, rings, plan, plan_points, attrs, truth, image_dtype)
            return cls._open_for_append(path, lock)
        except BaseException:
            lock.release()
            raise

    @staticmethod
    def _write_new(path: Path, rings, plan, plan_points, attrs, truth, image_dtype) -> None:
        tmp = path.with_name(path.name + ".creating")
        try:
            f = h5py.File(tmp, "w", libver="latest")
        except OSError as exc:
            raise RunFileError(path, f"cannot be created: {getattr(exc, 'strerror', None) or exc}") from None
        try:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            from sail_rig import __version__

            f.attrs["software_version"] = __version__
            f.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            f.attrs["plan"] = _json(dict(plan or {}))
            for k, v in (attrs or {}).items():
                f.attrs[k] = v if isinstance(v, (str, int, float, bool, np.ndarray)) else _json(v)
            g = f.create_group("rings")
            g["zeta_lo_deg"] = np.asarray(rings["zeta_lo_deg"], dtype="f8")
            g["zeta_hi_deg"] = np.asarray(rings["zeta_hi_deg"], dtype="f8")
            g["count"] = np.asarray(rings["count"], dtype="i4")
            pg = f.create_group("plan")
            for k, v in (plan_points or {}).items():
                pg[k] = np.asarray(v)
            s = f.create_group("samples")
            for name, fld in SAMPLE_FIELDS.items():
                dtype = image_dtype if name == "image" else fld.dtype
                s.create_dataset(name, shape=(0,) + fld.shape, maxshape=(None,) + fld.shape, dtype=dtype,
                                 chunks=(64,) + fld.shape, fillvalue=fld.fill)
            if truth is not None:
                t = f.create_group("truth")
                t.attrs["parameters"] = _json(dict(truth))
                for name, fld in TRUTH_FIELDS.items():
                    t.create_dataset(name, shape=(0,) + fld.shape, maxshape=(None,) + fld.shape, dtype=fld.dtype,
                                     chunks=(64,) + fld.shape, fillvalue=fld.fill)
            nexus.write_view(f)  # links and attributes: only possible before SWMR starts
            f.close()
            fsync_path(tmp)
        except BaseException:
            f.close()
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)
        fsync_path(path.parent)

    @classmethod
    def _open_for_append(cls, path: Path, lock: WriterLock) -> "RunWriter":
        try:  # waits out readers' instants on HDF5's lock; in SWMR mode at once (a crash leaves
            f = open_swmr_append(path, libver="latest")  # a file a SWMR reader can copy)
        except OSError as exc:
            if hdf5_lock_error(exc):
                raise RunFileError(path, f"is open in another program that holds HDF5's file lock "
                                   f"(waited {WRITER_WAIT_S:g} s; an HDF5 viewer, a script?); close it there "
                                   "first") from None
            raise RunFileError(path, f"cannot be opened for writing: {exc}") from None
        return cls(f, path, lock)

    @classmethod
    def reopen(cls, path, lock: WriterLock | None = None) -> "RunWriter":
        """Open an existing run to continue it: take its writer lock (refused while another
        process writes it), repair a crashed file, drop an incomplete last row."""
        from sail_rig.runrepair import repair, trim_to_complete

        path = Path(path)
        lock = lock if lock is not None else WriterLock.acquire(path, "resume")
        try:
            repair(path, lock=lock)
            with open_h5(path, "r") as f:
                check_format(path, f)
                if "samples" not in f or "point" not in f["samples"]:
                    raise RunFileError(path, "was not written by sail-rig's survey: it cannot be resumed")
            w = cls._open_for_append(path, lock)
        except BaseException:
            lock.release()
            raise
        try:
            trim_to_complete(w._f)  # in SWMR mode: a crash here leaves a file repair can copy
            w._f.flush()
            w._n = int(w._samples["point"].shape[0])
        except BaseException:
            w.close()
            raise
        return w

    # Writing ---------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return self._n

    def recorded_points(self) -> np.ndarray:
        return self._samples["point"][: self._n]

    def append(self, sample: Mapping[str, Any], truth: Mapping[str, Any] | None = None) -> int:
        """Write one sample (the fields of SAMPLE_FIELDS; ``point`` required) and flush.

        Returns the row index.  ``point`` is written after everything else, so a row
        is complete exactly when its point is set.
        """
        if "point" not in sample:
            raise ValueError("a sample needs its plan point")
        unknown = set(sample) - (set(SAMPLE_FIELDS) - {"index"})
        if unknown:
            raise ValueError(f"unknown sample fields {sorted(unknown)}")
        image = np.asarray(sample.get("image"))
        if image.shape != (N_PIXELS,):
            raise ValueError(f"image must have shape ({N_PIXELS},), got {image.shape}")
        i = self._n
        groups = [self._samples] + ([self._truth] if self._truth is not None else [])
        for g in groups:
            for ds in g.values():
                ds.resize(i + 1, axis=0)
        for name, value in sample.items():
            if name != "point" and value is not None:
                self._samples[name][i] = value
        if "index" in self._samples:
            self._samples["index"][i] = i
        if self._truth is not None and truth:
            for name, value in truth.items():
                self._truth[name][i] = value
        for g in groups:
            for ds in g.values():
                ds.flush()
        self._f.flush()  # every extent and value on disk before the row is marked complete
        self._samples["point"][i] = int(sample["point"])
        self._samples["point"].flush()
        self._f.flush()
        self._n = i + 1
        return i

    def set_attrs(self, **attrs: str) -> None:
        """Write (or replace) root attributes and flush (e.g. the stage's lost positions, for --resume)."""
        for k, v in attrs.items():
            self._f.attrs[k] = v
        self._f.flush()

    def close(self) -> None:
        """Close the file (clean: it opens everywhere) and release the writer lock."""
        try:
            if self._f.id.valid:
                self._f.flush()
                self._f.close()
        finally:
            if self._lock is not None:
                self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _common_rows(f: h5py.File) -> int:
    """Rows present in every per-sample dataset (a killed writer may leave extents unequal)."""
    lengths = [ds.shape[0] for ds in f["samples"].values() if isinstance(ds, h5py.Dataset)]
    if "truth" in f:
        lengths += [ds.shape[0] for ds in f["truth"].values() if isinstance(ds, h5py.Dataset)]
    return min(lengths) if lengths else 0


def recover(path, lock: WriterLock | None = None) -> bool:
    """Make a file left open by a killed writer openable everywhere (True if it was needed).

    See ``sail_rig.runrepair.repair``: refused (RunFileLocked) while a live writer has it.
    """
    from sail_rig.runrepair import repair

    return repair(path, lock=lock).repaired


def check_format(path, f: h5py.File) -> int:
    """The file's ``format_version`` if its ``format`` is sail-rig's and the version one this
    code reads; RunFileError saying what was found otherwise."""
    fmt = f.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    if fmt is None:
        raise RunFileError(path, f"has no 'format' attribute: not a sail-rig run file "
                           f"(expected format = {FORMAT!r}, format_version = {FORMAT_VERSION})")
    if fmt != FORMAT:
        raise RunFileError(path, f"has format {fmt!r}, not a sail-rig run file (expected {FORMAT!r})")
    ver = f.attrs.get("format_version")
    try:
        v = int(np.asarray(ver).item())
        if v != np.asarray(ver).item():
            raise ValueError
    except (TypeError, ValueError):
        raise RunFileError(path, f"has format_version {ver!r}, expected an integer (this sail-rig reads "
                           f"version {FORMAT_VERSION})") from None
    if v > FORMAT_VERSION:
        raise RunFileError(path, f"has format_version {v}, newer than this sail-rig reads ({FORMAT_VERSION}): "
                           "update sail-rig")
    if v < 1:
        raise RunFileError(path, f"has format_version {v}, expected {FORMAT_VERSION}")
    return v


# Reading -------------------------------------------------------------------


@dataclass
class Truth:
    sun_vector: np.ndarray
    joints_deg: np.ndarray
    parameters: dict


@dataclass
class RunData:
    """A run file's samples (complete rows only) and metadata."""

    path: str
    joints_deg: np.ndarray
    image: np.ndarray
    ring: np.ndarray
    time: np.ndarray
    zeta_lo_deg: np.ndarray
    zeta_hi_deg: np.ndarray
    count: np.ndarray
    attrs: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # further per-sample datasets
    plan_points: dict = field(default_factory=dict)
    truth: Truth | None = None

    @property
    def n(self) -> int:
        return int(self.ring.size)

    @property
    def weights(self) -> np.ndarray:
        """Eq. 48 solid angle of each sample, from its ring's bounds and planned count."""
        lo = np.radians(self.zeta_lo_deg)
        hi = np.radians(self.zeta_hi_deg)
        per_ring = 2 * np.pi / np.maximum(self.count, 1) * (np.cos(lo) - np.cos(hi))
        return per_ring[self.ring]

    @property
    def zeta_max_deg(self) -> float:
        return float(np.max(self.zeta_hi_deg))

    @property
    def plan(self) -> dict:
        try:
            return json.loads(self.attrs.get("plan", "{}"))
        except (TypeError, ValueError):
            return {}


def _open_for_read(path: Path) -> h5py.File:
    if path.is_dir():
        raise RunFileError(path, "is a directory, not a run file")
    try:
        return open_h5(path, "r", wait_s=1.0)
    except FileNotFoundError:
        raise RunFileError(path, "no such file") from None
    except OSError as exc:
        if "already open for write" in str(exc) and stale_lock(path):
            # A sail-rig writer died without closing (its lock file is there, nobody holds
            # it): the first read repairs the file, so that every other tool opens it too.
            from sail_rig.runrepair import repair

            try:
                report = repair(path)
                log.warning("%s", report.line())
                return open_h5(path, "r")
            except RunFileLocked:
                pass  # a writer has just started on it: read it as it grows
            except (RunFileError, OSError) as exc2:  # e.g. a read-only copy: read it as it is
                log.warning("%s: not repaired (%s); reading it through a SWMR reader", path, exc2)
        if "already open for write" in str(exc) or hdf5_lock_error(exc):
            try:
                return open_h5(path, "r", wait_s=1.0, swmr=True)  # being written by a survey, or crashed
            except OSError as exc2:
                raise RunFileError(path, f"cannot be opened: {exc2}") from exc2
        raise RunFileError(path, f"is not an HDF5 file or is damaged: {exc}") from exc


def writer_of(path) -> str | None:
    """A description of the live process writing ``path`` (pid, host, command, since), or None."""
    h = current_holder(path)
    return h.describe() if h is not None else None


def read_run(path) -> RunData:
    """Read a run file (the minimum layout of docs/conventions.md section 8 suffices); complete samples only."""
    path = Path(path)
    with _open_for_read(path) as f:
        check_format(path, f)
        for name, (ndim, width) in REQUIRED.items():
            if name not in f:
                raise RunFileError(path, f"has no dataset /{name}")
            ds = f[name]
            if name == "samples/image":
                width = N_PIXELS
            if not isinstance(ds, h5py.Dataset):
                raise RunFileError(path, f"/{name} is a group, not a dataset")
            if ds.ndim != ndim or (width and ds.shape[-1] != width):
                want = f"(n, {width or 'n'})" if ndim == 2 else "(n,)"
                raise RunFileError(path, f"/{name} has shape {ds.shape}, expected {want}")
            kinds = "iu" if name in INTEGER_DATASETS else "iuf"
            if ds.dtype.kind not in kinds:
                want = "integers" if kinds == "iu" else "numbers"
                raise RunFileError(path, f"/{name} holds {ds.dtype} values, expected {want}")
        s = f["samples"]
        image = s["image"][...]
        if image.ndim != 2 or image.shape[1] != N_PIXELS:
            raise RunFileError(path, f"/samples/image has shape {image.shape}, expected (n, {N_PIXELS})")
        n = image.shape[0]
        if "point" in s:
            # sail-rig's own file: rows are complete when marked; a crash may leave the
            # last row's datasets of unequal length, and that row is not complete.
            n = _common_rows(f)
            image = image[:n]
            complete = s["point"][:n] >= 0
        else:
            complete = np.ones(n, dtype=bool)
        lengths = {k: s[k].shape[0] for k in ("joints_deg", "ring", "time")}
        if any(v < n for v in lengths.values()):
            raise RunFileError(path, f"sample datasets disagree in length: image {n}, "
                               + ", ".join(f"{k} {v}" for k, v in lengths.items()))
        rings = f["rings"]
        k = rings["count"].shape[0]
        if rings["zeta_lo_deg"].shape[0] != k or rings["zeta_hi_deg"].shape[0] != k:
            raise RunFileError(path, "/rings datasets disagree in length")
        ring = s["ring"][:n][complete].astype(np.int64)
        if ring.size and (ring.min() < 0 or ring.max() >= k):
            raise RunFileError(path, f"/samples/ring refers to rings outside 0..{k - 1}")
        extra = {name: s[name][:n][complete] for name in s if name not in ("joints_deg", "image", "ring", "time")}
        truth = None
        if "truth" in f:
            t = f["truth"]
            params = json.loads(t.attrs.get("parameters", "{}"))
            truth = Truth(sun_vector=t["sun_vector"][:n][complete], joints_deg=t["joints_deg"][:n][complete],
                          parameters=params)
        plan_points = {name: f["plan"][name][...] for name in f["plan"]} if "plan" in f else {}
        return RunData(
            path=str(path),
            joints_deg=s["joints_deg"][:n][complete].astype(float),
            image=image[complete],
            ring=ring,
            time=s["time"][:n][complete].astype(float),
            zeta_lo_deg=rings["zeta_lo_deg"][...].astype(float),
            zeta_hi_deg=rings["zeta_hi_deg"][...].astype(float),
            count=rings["count"][...].astype(np.int64),
            attrs={k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()},
            extra=extra,
            plan_points=plan_points,
            truth=truth,
        )


def write_minimal_run(path, joints_deg, image, ring, time, zeta_lo_deg, zeta_hi_deg, count) -> None:
    """Write exactly the minimum layout of docs/conventions.md section 8 (what another tool would write)."""
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f["samples/joints_deg"] = np.asarray(joints_deg, dtype="f8")
        f["samples/image"] = np.asarray(image)
        f["samples/ring"] = np.asarray(ring, dtype="i4")
        f["samples/time"] = np.asarray(time, dtype="f8")
        f["rings/zeta_lo_deg"] = np.asarray(zeta_lo_deg, dtype="f8")
        f["rings/zeta_hi_deg"] = np.asarray(zeta_hi_deg, dtype="f8")
        f["rings/count"] = np.asarray(count, dtype="i4")
