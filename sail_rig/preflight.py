"""Pre-flight checks of a rig: can a survey start?  (``sail-rig check``; ``survey`` runs the same.)

Each check is one ``Check``: the device, what was checked, a status ("ok",
"warn", "FAIL", "info") and one line of detail.  ``ready(checks)`` is true
when none failed.  The stage: port, identity, units, software limits against
the configuration (and the controller's own), motors, drive alarms,
reference.  The sensor: port, identity (the NSP PING), one capture (exposure,
brightness, temperature, retries, time), the lamp as that capture sees it, the
line time the driver expects for one capture.  Nothing here moves the table.

``open_and_check(config)`` opens each device on its own (a stage that cannot
be opened is one FAIL line, and the sensor is still checked) for
``sail-rig check``; ``check_rig(rig)`` checks a rig already open (the survey,
the window).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from drivers.errors import DeviceError

MIN_CONTRAST_COUNTS = 150.0  # as the survey's dark-image suspender


@dataclass(frozen=True)
class Check:
    device: str  # "rig", "stage", "sensor"
    name: str
    status: str  # "ok", "warn", "FAIL", "info"
    detail: str

    @property
    def failed(self) -> bool:
        return self.status == "FAIL"

    def line(self) -> str:
        return f"{self.status:<4}  {self.device} {self.name}: {self.detail}"

    def as_dict(self) -> dict:
        return {"device": self.device, "check": self.name, "status": self.status, "detail": self.detail}


def ready(checks) -> bool:
    return not any(c.failed for c in checks)


def _axes(names, values) -> str:
    return ", ".join(f"{n} {v}" for n, v in zip(names, values))


def _stage_cmd(config) -> str:
    return f"sail-rig stage --config {config.path}" if config.path else "sail-rig stage --config RIG.toml"


# --------------------------------------------------------------------------- stage
def check_stage(stage, config, notes=(), referencing: bool = False) -> list[Check]:
    """``referencing``: the caller homes the axes (or takes them as referenced) before moving, so
    positions that were lost do not fail the check."""
    st = config.stage
    out: list[Check] = []
    real = st.driver in ("esp301", "modbus")

    def add(name, status, detail):
        out.append(Check("stage", name, status, detail))

    try:
        port = getattr(stage, "port_name", None)
        if real:
            add("port", "ok", f"{st.port} opened ({st.driver} driver, {st.baudrate} baud)")
        elif port:
            add("port", "ok", f"{port} opened (the {type(stage).__name__} driver against its emulator)")
        else:
            add("port", "ok", f"no port: {st.driver} table in process")
        add("identity", "ok", stage.identify())
        if hasattr(stage, "units"):
            units = stage.units()
            bad = [n for n, u in zip(stage.names, units) if u != 7]
            add("units", "FAIL" if bad else "ok",
                f"axis {', '.join(bad)} not in degrees (nSN? {units})" if bad else "degree on every axis (nSN? 7)")
        elif st.driver == "modbus":
            add("units", "info", "steps per degree from the configuration: "
                + ", ".join(f"{a.steps_per_deg:g}" for a in st.axes) + " (the drives count steps)")
        lim = stage.limits()
        want = [(a.lo_deg, a.hi_deg) for a in st.axes]
        have = [(l.lo_deg, l.hi_deg) for l in lim]
        if have != want:
            add("limits", "FAIL", f"the driver holds {have}, the configuration says {want}")
        else:
            detail = "software limits as configured: " + _axes(stage.names, [f"{lo:g}..{hi:g}" for lo, hi in have])
            status = "ok"
            if hasattr(stage, "controller_limits"):
                ctl = [(l.lo_deg, l.hi_deg) for l in stage.controller_limits()]
                if any(abs(a - b) > 1e-3 for c, w in zip(ctl, want) for a, b in zip(c, w)):
                    status = "warn"
                    detail += (f"; the controller's own are {', '.join(f'{lo:g}..{hi:g}' for lo, hi in ctl)} "
                               "(it forgot them: turning the motors on sends them again)")
                else:
                    detail += "; the controller holds the same"
            add("limits", status, detail)
        states = stage.motor_state()
        off = [s.axis for s in states if not s.enabled]
        if not off:
            add("motors", "ok", "on: " + ", ".join(s.axis for s in states))
        elif st.enable_on_connect:
            add("motors", "ok", f"off: {', '.join(off)}; a survey turns them on ([stage] enable_on_connect)")
        else:
            add("motors", "FAIL", f"off: {', '.join(off)}; turn them on: `{_stage_cmd(config)} enable`, "
                                  "or set [stage] enable_on_connect = true")
        alarms = [s for s in states if s.alarm_code]
        if alarms:
            add("alarms", "FAIL", "; ".join(f"axis {s.axis}: {s.alarm_code:#x} {s.alarm_text}".rstrip()
                                            for s in alarms)
                + f"; clear the cause, then `{_stage_cmd(config)} enable` resets it")
        else:
            add("alarms", "ok", "none")
        lost = [s.axis for s in states if s.position_lost]
        if lost and referencing:
            add("reference", "info", f"positions lost on {', '.join(lost)}: homed (or taken as referenced) "
                                     "before the first move")
        elif lost:
            add("reference", "FAIL", f"positions lost on {', '.join(lost)} (power cycle?): home them: "
                                     f"`{_stage_cmd(config)} home --enable`")
        elif all(s.referenced for s in states):
            add("reference", "ok", "every axis referenced" + (f" ({'; '.join(notes)})" if notes else ""))
        elif referencing:
            add("reference", "info", "not referenced yet: " + ", ".join(s.axis for s in states if not s.referenced)
                + "; homed (or taken as referenced) before the first move")
        else:
            add("reference", "warn", "not referenced: " + ", ".join(s.axis for s in states if not s.referenced)
                + " (positions count from where the table stood at power-up; a run recorded after "
                  f"`{_stage_cmd(config)} home` can be resumed after a power cycle)")
    except DeviceError as exc:
        add("link", "FAIL", str(exc))
    return out


# --------------------------------------------------------------------------- sensor
def lamp_contrast(image) -> float:
    """Brightest pixel above a running median (the survey's dark-image test)."""
    from scipy.ndimage import median_filter

    img = np.asarray(image, dtype=float)
    return float(np.max(img - median_filter(img, size=31, mode="nearest")))


def check_sensor(sensor, config) -> list[Check]:
    sc = config.sensor
    out: list[Check] = []

    def add(name, status, detail):
        out.append(Check("sensor", name, status, detail))

    try:
        if sc.driver == "ss330":
            add("port", "ok", f"{sc.port} opened (ss330 driver, {sc.baudrate} baud, address {sc.address:#04x})")
        elif hasattr(sensor, "transact"):  # the real driver against the NSP emulator
            add("port", "ok", f"{sensor.port} opened (the SS-330 driver against its emulator)")
        else:
            add("port", "ok", "no port: simulated sensor in process")
        ident = getattr(sensor, "identity", None) or sensor.identify()
        add("identity", "ok", repr(ident))
        t0 = time.monotonic()
        frame = sensor.capture()
        dt = time.monotonic() - t0
        add("capture", "ok", f"exposure {frame.exposure}, brightness {frame.min_brightness}..{frame.max_brightness}, "
                             f"{frame.temperature_c:.1f} C, {frame.retries} retries, {dt * 1000:.0f} ms")
        c = lamp_contrast(frame.image)
        if c >= MIN_CONTRAST_COUNTS:
            add("lamp", "ok", f"lit (contrast {c:.0f} counts)")
        else:
            add("lamp", "warn", f"dark image (contrast {c:.0f} counts): lamp off, or the sun out of view where the "
                                "table stands now; a survey holds at a dark point until the light is back")
        if hasattr(sensor, "expected_transfer_s"):
            add("line time", "info", f"{sensor.expected_transfer_s * 1000:.0f} ms per capture at {sensor.baudrate} "
                                     "baud (what a real RS-485 line adds; a pty does not pace bytes)")
        elif hasattr(sensor, "transfer_s"):
            add("line time", "info", f"{sensor.transfer_s * 1000:.0f} ms per capture (modelled)")
    except DeviceError as exc:
        add("link", "FAIL", str(exc))
    return out


# --------------------------------------------------------------------------- rigs
def check_rig(rig, referencing: bool = False) -> list[Check]:
    """Every check of a rig that is open (nothing moves)."""
    checks = [Check("rig", "kind", "info", rig.description or rig.kind)]
    checks += check_stage(rig.stage, rig.config, [n for n in rig.notes if "referenced" in n], referencing)
    checks += check_sensor(rig.sensor, rig.config)
    return checks


def open_and_check(config, **rig_kw) -> list[Check]:
    """``sail-rig check``: open each device on its own, check it, close it."""
    from sail_rig.rig import close_stage, open_rig, open_sensor, open_stage

    if config.sensor.driver == "sim":  # a simulated sensor renders the simulated table: one rig
        with open_rig(config, **rig_kw) as rig:
            return check_rig(rig)
    checks = [Check("rig", "kind", "info", "real rig" if config.stage.driver in ("esp301", "modbus")
                    else "simulated stage with a real sensor")]
    try:
        stage, notes = open_stage(config)
    except DeviceError as exc:
        checks.append(Check("stage", "port", "FAIL", str(exc)))
    else:
        try:
            checks += check_stage(stage, config, notes)
        finally:
            close_stage(stage, config.stage)
    try:
        sensor = open_sensor(config)
    except DeviceError as exc:
        checks.append(Check("sensor", "port", "FAIL", str(exc)))
    else:
        try:
            checks += check_sensor(sensor, config)
        finally:
            sensor.close()
    return checks
