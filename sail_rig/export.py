"""A run file's samples as a table for other tools: CSV (one row per sample) or netCDF (xarray).

Per sample: the row index, plan point, ring, capture time, commanded and measured
joints, exposure and retries; for each of the paper's four estimators the peak
positions, whether they are valid (and why not) and the sun direction they give
(boresight angle and azimuth); with a calibration, the reference direction of
Eq. 51 and each estimator's error against it.  Peaks come from the project's one
estimation path (``sail_rig.evaluation.estimate_sun_vectors``, i.e. ``sail_rig.ppe``),
with the calibrated sensor when a calibration is given and Table 1's otherwise.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .evaluation import estimate_sun_vectors, reference_sun_vectors
from .optics import SensorParams, angle_between, boresight_azimuth

EXPORT_METHODS = ("peak", "centroid", "linear_phase", "nlsq")
PEAK_NAMES = ("m_x1", "m_x2", "m_y1", "m_y2")
JOINT_NAMES = ("theta1", "theta2", "theta3")
DEG = 180.0 / np.pi


@dataclass
class SampleExport:
    """Everything exported, as arrays (n samples, methods in ``methods`` order)."""

    index: np.ndarray  # (n,) row of the run file
    point: np.ndarray | None  # (n,) plan point; None: the file has none (another tool's minimal layout)
    ring: np.ndarray
    time_s: np.ndarray
    joints_deg: np.ndarray  # (n, 3) measured
    commanded_deg: np.ndarray | None  # (n, 3)
    exposure: np.ndarray | None
    retries: np.ndarray | None
    methods: tuple[str, ...]
    peaks_px: np.ndarray  # (n, M, 4), NaN where not valid
    valid: np.ndarray  # (n, M) bool
    reason: np.ndarray  # (n, M) str, "" where valid
    zeta_deg: np.ndarray  # (n, M) boresight angle of the estimated sun direction
    az_deg: np.ndarray  # (n, M)
    ref_zeta_deg: np.ndarray | None = None  # (n,) Eq. 51 with the calibration
    ref_az_deg: np.ndarray | None = None
    error_deg: np.ndarray | None = None  # (n, M)
    attrs: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.index.size)


def _extra(run, name, dtype):
    v = run.extra.get(name)
    return None if v is None else np.asarray(v).astype(dtype)


def build(run, cal=None, methods=EXPORT_METHODS, cal_name: str = "") -> SampleExport:
    """The export of a ``sail_rig.runfile.RunData`` (complete samples), optionally under a calibration."""
    n = run.n
    sensor = cal.sensor if cal is not None else SensorParams()
    methods = tuple(methods)
    peaks = np.full((n, len(methods), 4), np.nan)
    valid = np.zeros((n, len(methods)), dtype=bool)
    reason = np.full((n, len(methods)), "", dtype=object)
    zeta = np.full((n, len(methods)), np.nan)
    az = np.full((n, len(methods)), np.nan)
    s_ref = reference_sun_vectors(run.joints_deg, cal) if cal is not None else None
    err = np.full((n, len(methods)), np.nan) if cal is not None else None
    for j, m in enumerate(methods):
        pk, s_est, ok = estimate_sun_vectors(run.image, sensor, m)
        peaks[:, j] = np.where(ok[:, None], pk.peaks, np.nan)
        valid[:, j] = ok
        why = np.asarray(pk.reason, dtype=object)
        reason[:, j] = np.where(ok, "", np.where(pk.valid, "peaks give no sun direction (Eqs. 4-8)", why))
        z, a = boresight_azimuth(np.where(ok[:, None], s_est, [0.0, 0.0, -1.0]))
        zeta[:, j] = np.where(ok, z * DEG, np.nan)
        az[:, j] = np.where(ok, a * DEG, np.nan)
        if s_ref is not None:
            e = angle_between(np.where(ok[:, None], s_est, s_ref), s_ref) * DEG
            err[:, j] = np.where(ok, e, np.nan)
    ref_z = ref_a = None
    if s_ref is not None:
        rz, ra = boresight_azimuth(s_ref)
        ref_z, ref_a = rz * DEG, ra * DEG
    index = run.extra.get("index")
    index = np.arange(n) if index is None or np.any(np.asarray(index) < 0) else np.asarray(index)
    from sail_rig import __version__

    attrs = {"source": os.path.basename(str(run.path)), "software_version": __version__,
             "sensor_id": str(run.attrs.get("sensor_id", "")), "simulated": str(run.attrs.get("simulated", "")),
             "run_created": str(run.attrs.get("created", "")),
             "sensor_parameters": (f"calibrated ({cal_name or 'calibration of ' + (cal.source or 'a run')})"
                                   if cal is not None
                                   else "Table 1 nominal (no calibration given)")}
    return SampleExport(index=index.astype(np.int64), point=_extra(run, "point", np.int64),
                        ring=np.asarray(run.ring, dtype=np.int64), time_s=np.asarray(run.time, dtype=float),
                        joints_deg=np.asarray(run.joints_deg, dtype=float),
                        commanded_deg=_extra(run, "commanded_deg", float), exposure=_extra(run, "exposure", float),
                        retries=_extra(run, "retries", np.int64), methods=methods, peaks_px=peaks,
                        valid=valid, reason=reason, zeta_deg=zeta, az_deg=az, ref_zeta_deg=ref_z,
                        ref_az_deg=ref_a, error_deg=err, attrs=attrs)


# CSV ---------------------------------------------------------------------------------------


def columns(ex: SampleExport) -> list[tuple[str, np.ndarray]]:
    """The CSV's columns in order: (name, values (n,)); a field the run file lacks is a column of
    empty cells (the columns are the same for every run file)."""
    none = np.full(ex.n, None, dtype=object)
    cmd = ex.commanded_deg
    cols = [("index", ex.index), ("point", none if ex.point is None else ex.point), ("ring", ex.ring),
            ("time_s", ex.time_s)]
    cols += [(f"commanded_{j}_deg", none if cmd is None else cmd[:, k]) for k, j in enumerate(JOINT_NAMES)]
    cols += [(f"{j}_deg", ex.joints_deg[:, k]) for k, j in enumerate(JOINT_NAMES)]
    cols += [("exposure", none if ex.exposure is None else ex.exposure),
             ("retries", none if ex.retries is None else ex.retries)]
    if ex.ref_zeta_deg is not None:
        cols += [("ref_zeta_deg", ex.ref_zeta_deg), ("ref_az_deg", ex.ref_az_deg)]
    for j, m in enumerate(ex.methods):
        cols.append((f"{m}_valid", ex.valid[:, j].astype(np.int64)))
        cols += [(f"{m}_{p}_px", ex.peaks_px[:, j, k]) for k, p in enumerate(PEAK_NAMES)]
        cols += [(f"{m}_zeta_deg", ex.zeta_deg[:, j]), (f"{m}_az_deg", ex.az_deg[:, j])]
        if ex.error_deg is not None:
            cols.append((f"{m}_error_deg", ex.error_deg[:, j]))
        cols.append((f"{m}_invalid_reason", ex.reason[:, j]))
    return cols


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))  # shortest text that reads back exactly
    if isinstance(v, (np.integer, int)):
        return str(int(v))
    return str(v)


def _replace_atomically(path, write) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_csv(ex: SampleExport, path) -> None:
    """One header line of column names, then one row per sample (an empty cell: no value)."""
    cols = columns(ex)

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([name for name, _ in cols])
            for i in range(ex.n):
                w.writerow([_cell(v[i]) for _, v in cols])

    _replace_atomically(path, write)


def write_images_csv(run, ex: SampleExport, path) -> None:
    n_px = run.image.shape[1]

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["index"] + [f"pixel_{k - n_px // 2}" for k in range(n_px)])
            for i in range(ex.n):
                w.writerow([int(ex.index[i])] + [_cell(v) for v in run.image[i].tolist()])

    _replace_atomically(path, write)


# netCDF (xarray) ---------------------------------------------------------------------------


def to_dataset(ex: SampleExport):
    """An xarray Dataset with labelled dimensions sample, joint, estimator, peak.

    ("estimator", not "method": ``DataArray.sel`` takes a ``method`` keyword of its own.)"""
    import xarray as xr

    s, sm = ("sample",), ("sample", "estimator")
    data = {
        "point": (s, ex.point, {"long_name": "plan point"}),
        "ring": (s, ex.ring, {"long_name": "survey ring"}),
        "time": (s, ex.time_s, {"long_name": "capture time", "units": "seconds since 1970-01-01 00:00:00Z",
                                "calendar": "standard"}),
        "joints_deg": (("sample", "joint"), ex.joints_deg, {"long_name": "measured joint angles", "units": "degree"}),
        "commanded_deg": (("sample", "joint"), ex.commanded_deg,
                          {"long_name": "commanded joint angles", "units": "degree"}),
        "exposure": (s, ex.exposure, {"long_name": "exposure length (sensor telemetry units)"}),
        "retries": (s, ex.retries, {"long_name": "re-sent requests during the capture"}),
    }
    data = {k: v for k, v in data.items() if v[1] is not None}  # fields the run file lacks are left out
    data.update({
        "peaks_px": (("sample", "estimator", "peak"), ex.peaks_px,
                     {"long_name": "peak positions relative to pixel 0", "units": "pixel"}),
        "valid": (sm, ex.valid.astype(np.int8), {"long_name": "estimate valid", "flag_values": np.array([0, 1], "i1"),
                                                  "flag_meanings": "invalid valid"}),
        "invalid_reason": (sm, ex.reason.astype(str), {"long_name": "why the estimate is not valid"}),
        "zeta_deg": (sm, ex.zeta_deg, {"long_name": "boresight angle of the estimated sun direction",
                                       "units": "degree"}),
        "az_deg": (sm, ex.az_deg, {"long_name": "azimuth of the estimated sun direction", "units": "degree"}),
    })
    if ex.ref_zeta_deg is not None:
        data["ref_zeta_deg"] = (s, ex.ref_zeta_deg, {"long_name": "boresight angle from Eq. 51 (calibrated)",
                                                     "units": "degree"})
        data["ref_az_deg"] = (s, ex.ref_az_deg, {"long_name": "azimuth from Eq. 51 (calibrated)", "units": "degree"})
        data["error_deg"] = (sm, ex.error_deg, {"long_name": "angle between estimated and Eq. 51 sun directions",
                                                "units": "degree"})
    ds = xr.Dataset(data, coords={"sample": ("sample", ex.index, {"long_name": "row of the run file"}),
                                  "joint": ("joint", list(JOINT_NAMES)), "estimator": ("estimator", list(ex.methods)),
                                  "peak": ("peak", list(PEAK_NAMES))},
                    attrs={"title": f"sail-rig samples of {ex.attrs.get('source', 'run')}", **ex.attrs})
    return ds


def images_dataset(run, ex: SampleExport):
    import xarray as xr

    n_px = run.image.shape[1]
    raw = np.issubdtype(run.image.dtype, np.integer)
    return xr.Dataset({"image": (("sample", "pixel"), run.image,
                                 {"long_name": "image as read", **({"units": "counts"} if raw else {})})},
                      coords={"sample": ("sample", ex.index), "pixel": ("pixel", np.arange(n_px) - n_px // 2)},
                      attrs={"title": f"sail-rig images of {ex.attrs.get('source', 'run')}", **ex.attrs})


def write_netcdf(ds, path) -> None:
    _replace_atomically(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))
