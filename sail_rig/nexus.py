"""The NeXus view of a run file: a default plot and descriptions for silx, nexpy, HDFView.

Written by ``RunWriter.create`` with the file, before SWMR mode starts (SWMR
forbids new groups and attributes afterwards).  It adds groups beside the
layout of docs/conventions.md section 8 and copies no data: every per-sample
field is a *soft link* to its ``/samples`` dataset, so the view grows with the
file and survives a copy of the file object by object (``recover``/``repair``)::

    /                     @default = "entry"
    /entry                NXentry   @default = "data"; title, start_time, program_name
      data                NXdata    @signal = "image", @axes = ["sample_index", "pixel"]
        image         ->  /samples/image          (n, 256) the default plot: sample x pixel
        sample_index  ->  /samples/index          (n,) row of the file, written with each row
        pixel             (256,) int32            pixel n = -128 .. 127 (element n + 128)
        point, ring, time  -> /samples/...        alternative axes of the sample dimension
      instrument          NXinstrument  name = the rig's description
        stage             NXpositioner  value -> /samples/joints_deg, target_value -> commanded_deg,
                                        soft limits and speeds of the three joints
        sensor            NXdetector    data -> /samples/image, exposure, temperature, sun vector
        configuration     NXnote        the rig configuration (JSON)
      sample              NXsample      name = the unit's identity (sensor_id), simulated or real
      plan                NXcollection  the ring bounds and the plan's points (links), parameters
      notes               NXnote        the operator's note

The sample-index axis is its own per-sample dataset (``/samples/index``, the row
number, written with every row) rather than a link to ``/samples/point``: the
plan point is not monotonic when a plan is visited out of order or resumed,
and is -1 in a row being written, while an axis should count the rows.
"""

from __future__ import annotations

import json

import h5py
import numpy as np

ENTRY = "entry"
DATA = "data"
SIGNAL = "image"
AXES = ("sample_index", "pixel")

# /samples dataset -> (units or None, long name).  Units follow NeXus/UDUNITS spelling.
SAMPLE_UNITS: dict[str, tuple[str | None, str]] = {
    "index": (None, "sample (row of the run file)"),
    "point": (None, "plan point of the sample (-1: row not complete)"),
    "joints_deg": ("deg", "measured joint angles theta1..theta3 (X, Y, Z) at capture"),
    "commanded_deg": ("deg", "commanded joint angles theta1..theta3"),
    "ring": (None, "survey ring"),
    "time": ("s", "capture time, POSIX seconds"),
    "exposure": (None, "exposure length (sensor telemetry units)"),
    "brightness": (None, "brightness telemetry: min, max, integrated, target (counts)"),
    "temperature_c": ("degC", "sensor temperature"),
    "sensor_sun_vector": (None, "the sensor's own sun vector s0 (unit vector, sensor frame)"),
    "has_sensor_sun_vector": (None, "1 where the sensor reported a sun vector"),
    "retries": (None, "re-sent requests during the capture"),
}


def _str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _attrs_json(attrs, key) -> dict:
    try:
        return json.loads(_str(attrs.get(key, "{}")))
    except (TypeError, ValueError):
        return {}


def _link(group: h5py.Group, name: str, target: str) -> None:
    group[name] = h5py.SoftLink(target)


def describe_samples(f: h5py.File) -> None:
    """Units and long names on the /samples datasets (shared by every link to them)."""
    s = f["samples"]
    for name, (units, long_name) in SAMPLE_UNITS.items():
        if name in s:
            if units:
                s[name].attrs["units"] = units
            s[name].attrs["long_name"] = long_name
    if "time" in s:
        s["time"].attrs["start"] = "1970-01-01T00:00:00+00:00"
    if "image" in s:
        img = s["image"]
        raw = np.issubdtype(img.dtype, np.integer)
        img.attrs["long_name"] = "image as read (raw detector counts)" if raw else "image (normalised, peak about 1)"
        if raw:
            img.attrs["units"] = "counts"


def write_view(f: h5py.File) -> None:
    """Add the NeXus groups to a run file being created (its /samples, /rings, /plan exist)."""
    from sail_rig import __version__

    attrs = f.attrs
    describe_samples(f)
    s = f["samples"]
    f.attrs["default"] = ENTRY
    f.attrs["creator"] = "sail-rig"
    f.attrs["creator_version"] = __version__
    f.attrs["HDF5_Version"] = h5py.version.hdf5_version
    f.attrs["h5py_version"] = h5py.version.version
    f.attrs["file_time"] = _str(attrs.get("created", ""))

    entry = f.create_group(ENTRY)
    entry.attrs["NX_class"] = "NXentry"
    entry.attrs["default"] = DATA
    plan_name = _str(attrs.get("plan_name", "survey"))
    sensor_id = _str(attrs.get("sensor_id", "unknown sensor"))
    note = _str(attrs.get("note", ""))
    simulated = bool(attrs.get("simulated", False))
    entry["title"] = f"{plan_name}: {sensor_id}" + (f" ({note})" if note else "")
    entry["start_time"] = _str(attrs.get("created", ""))
    entry["program_name"] = "sail-rig"
    entry["program_name"].attrs["version"] = __version__
    entry["experiment_description"] = (
        "Sun-sensor survey on a three-axis rotary table under a sun-simulator lamp: one 256-pixel image per "
        "sun direction (" + ("simulated rig" if simulated else "real rig") + ")")

    data = entry.create_group(DATA)
    data.attrs["NX_class"] = "NXdata"
    data.attrs["signal"] = SIGNAL
    data.attrs["axes"] = np.array(AXES, dtype=h5py.string_dtype())
    data.attrs["sample_index_indices"] = 0
    data.attrs["pixel_indices"] = 1
    _link(data, SIGNAL, "/samples/image")
    _link(data, "sample_index", "/samples/index")
    n_px = int(s["image"].shape[1])
    px = data.create_dataset("pixel", data=np.arange(n_px, dtype="i4") - n_px // 2)
    px.attrs["long_name"] = f"pixel n (array element n + {n_px // 2})"
    for name in ("point", "ring", "time"):
        if name in s:
            _link(data, name, f"/samples/{name}")
            data.attrs[f"{name}_indices"] = 0
    data["title"] = f"Images, sample x pixel ({plan_name})"

    inst = entry.create_group("instrument")
    inst.attrs["NX_class"] = "NXinstrument"
    inst["name"] = _str(attrs.get("rig_description", "")) or ("simulated rig" if simulated else "rig")
    config = _attrs_json(attrs, "rig_config")
    stage_cfg, sensor_cfg = config.get("stage", {}), config.get("sensor", {})
    stage = inst.create_group("stage")
    stage.attrs["NX_class"] = "NXpositioner"
    stage["name"] = "three-axis rotary table, joints X (outer), Y, Z (inner, carries the sensor)"
    stage["description"] = (f"driver {stage_cfg.get('driver', '?')}"
                            + (f" on {stage_cfg['port']}" if stage_cfg.get("port") else ""))
    _link(stage, "value", "/samples/joints_deg")
    if "commanded_deg" in s:
        _link(stage, "target_value", "/samples/commanded_deg")
    axes = stage_cfg.get("axes") or []
    if axes:
        stage["axis_names"] = np.array([str(a.get("name", "?")) for a in axes], dtype=h5py.string_dtype())
        for key, field, units in (("lo_deg", "soft_limit_min", "deg"), ("hi_deg", "soft_limit_max", "deg"),
                                  ("velocity_deg_s", "velocity", "deg/s"),
                                  ("acceleration_deg_s2", "acceleration", "deg/s^2")):
            vals = [a.get(key) for a in axes]
            if all(isinstance(v, (int, float)) for v in vals):
                stage[field] = np.asarray(vals, dtype="f8")
                stage[field].attrs["units"] = units

    sensor = inst.create_group("sensor")
    sensor.attrs["NX_class"] = "NXdetector"
    sensor["description"] = ("two-axis digital sun sensor, four slits over one linear array (SS-330 class); "
                             f"driver {sensor_cfg.get('driver', '?')}"
                             + (f" on {sensor_cfg['port']}" if sensor_cfg.get("port") else "")
                             + (f", NSP address 0x{int(sensor_cfg['address']):02x}" if "address" in sensor_cfg else ""))
    sensor["local_name"] = sensor_id
    sensor["type"] = "linear photodiode array"
    from sail_rig.optics import SensorParams

    sensor["x_pixel_size"] = SensorParams().pixel_pitch  # Table 1
    sensor["x_pixel_size"].attrs["units"] = "m"
    sensor["x_pixel_offset"] = np.arange(n_px, dtype="f8") - n_px // 2
    sensor["x_pixel_offset"].attrs["units"] = "pixel"
    _link(sensor, "data", "/samples/image")
    for name, target in (("exposure", "exposure"), ("temperature", "temperature_c"),
                         ("sun_vector", "sensor_sun_vector")):
        if target in s:
            _link(sensor, name, f"/samples/{target}")
    if config:
        cfg = inst.create_group("configuration")
        cfg.attrs["NX_class"] = "NXnote"
        cfg["type"] = "application/json"
        cfg["description"] = "rig configuration (stage, sensor, simulator settings)"
        cfg["data"] = json.dumps(config, sort_keys=True)

    smp = entry.create_group("sample")
    smp.attrs["NX_class"] = "NXsample"
    smp["name"] = sensor_id
    smp["description"] = ("unit under test: " + ("a simulated unit; the simulator's truth is in /truth"
                                                  if simulated else "a real unit"))
    smp["simulated"] = simulated
    if "truth" in f and "sun_vector" in f["truth"]:
        _link(smp, "true_sun_vector", "/truth/sun_vector")

    plan = entry.create_group("plan")
    plan.attrs["NX_class"] = "NXcollection"
    for name in ("zeta_lo_deg", "zeta_hi_deg", "count"):
        if name in f["rings"]:
            _link(plan, f"ring_{name}", f"/rings/{name}")
    if "plan" in f:
        for name in f["plan"]:
            _link(plan, name, f"/plan/{name}")
    plan["parameters"] = _str(attrs.get("plan", "{}"))

    notes = entry.create_group("notes")
    notes.attrs["NX_class"] = "NXnote"
    notes["type"] = "text/plain"
    notes["data"] = note


def problems(f: h5py.File) -> list[str]:
    """What is missing or broken in a run file's NeXus view (empty when it is complete)."""
    out = []
    entry_name = _str(f.attrs.get("default", ""))
    if entry_name not in f:
        return [f"root @default {entry_name!r} names no group"]
    entry = f[entry_name]
    if _str(entry.attrs.get("NX_class", "")) != "NXentry":
        out.append(f"/{entry_name} is not an NXentry")
    data_name = _str(entry.attrs.get("default", ""))
    if data_name not in entry:
        return out + [f"/{entry_name} @default {data_name!r} names no group"]
    data = entry[data_name]
    if _str(data.attrs.get("NX_class", "")) != "NXdata":
        out.append(f"{data.name} is not an NXdata")
    signal = _str(data.attrs.get("signal", ""))
    if signal not in data:
        return out + [f"{data.name} @signal {signal!r} names no field"]
    sig = data[signal]
    axes = [_str(a) for a in np.atleast_1d(data.attrs.get("axes", []))]
    if len(axes) != sig.ndim:
        out.append(f"{data.name} @axes has {len(axes)} names for a {sig.ndim}-D signal")
    for dim, ax in enumerate(axes):
        if ax == ".":
            continue
        if ax not in data:
            out.append(f"{data.name} axis {ax!r} is missing (dangling link?)")
        elif data[ax].shape[0] != sig.shape[dim]:
            out.append(f"{data.name}/{ax} has length {data[ax].shape[0]}, the signal {sig.shape[dim]}")
    for path in ("instrument", "sample"):
        if path not in entry:
            out.append(f"/{entry_name}/{path} is missing")
    for grp in (g for g in _walk(entry)):
        for name in grp:
            link = grp.get(name, getlink=True)
            if isinstance(link, h5py.SoftLink) and link.path not in f:
                out.append(f"{grp.name}/{name} -> {link.path} dangles")
    return out


def _walk(group: h5py.Group):
    yield group
    for name in group:
        if isinstance(group.get(name, getlink=True), h5py.HardLink) and isinstance(group[name], h5py.Group):
            yield from _walk(group[name])
