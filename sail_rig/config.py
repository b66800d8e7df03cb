"""The rig configuration (TOML): ``[stage]``, ``[sensor]``, optional ``[sim]``.

A file holding only the minimum keys of docs/conventions.md section 10 works;
everything else has a default, except ``driver`` in ``[stage]`` and
``[sensor]``: a file must say which devices it names (the simulated rig is
chosen only by ``--sim`` or an explicit ``driver = "sim"``, never by an empty
file).  Errors (TOML syntax, unknown keys, wrong types, missing drivers or
ports, values that are physically impossible) raise ``ConfigError`` naming the
dotted key and the file's line.

Physical sanity, per axis: ``lo_deg < hi_deg`` within the stage's travel
(``travel_lo_deg``, ``travel_hi_deg``, default -180..180), ``settle_s >= 0``,
``0 < velocity_deg_s <= max_velocity_deg_s`` and
``0 < acceleration_deg_s2 <= max_acceleration_deg_s2`` (the device's
maximum, default 360 deg/s and 3600 deg/s^2; set them to your stage's).

Full ``[stage]`` example::

    [stage]
    driver = "esp301"          # "esp301" | "modbus" | "sim" | "mock"
    port = "/dev/ttyUSB0"      # device path or pyserial URL; modbus TCP: "tcp://HOST:PORT"
    baudrate = 19200
    enable_on_connect = true   # surveys and the window turn the motors on (and say so)
    timeout_s = 0.5            # every read
    retries = 2                # queries only; moves are never retried
    rtscts = true               # ESP301 hardware handshake
    parity = "N"               # Modbus RTU (AZ default is even: "E")
    poll_interval_s = 0.005
    timeout_factor = 1.5       # stall timeout = factor * profile time + margin
    timeout_margin_s = 1.0
    position_tolerance_deg = 0.05
    home_mode = 0              # ESP301 nOR mode
    [stage.axes.X]             # also Y, Z
    number = 1                 # ESP301 axis number / Modbus station id
    lo_deg = -180.0            # software limits, within the travel
    hi_deg = 180.0
    travel_lo_deg = -180.0     # what the stage can physically turn to
    travel_hi_deg = 180.0
    velocity_deg_s = 20.0
    acceleration_deg_s2 = 40.0
    max_velocity_deg_s = 360.0       # the device's maximum
    max_acceleration_deg_s2 = 3600.0
    settle_s = 0.05
    steps_per_deg = 100.0      # Modbus drives
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sail_rig.errors import UserError

AXIS_NAMES = ("X", "Y", "Z")


class ConfigError(UserError):
    """A bad rig configuration; the message names the key and the line."""

    def __init__(self, message: str, key: str | None = None, line: int | None = None,
                 path: str | None = None):
        self.key, self.line, self.path = key, line, path
        where = path or "config"
        if line:
            where += f", line {line}"
        super().__init__(f"{where}: {key + ': ' if key else ''}{message}")


@dataclass(frozen=True)
class AxisConfig:
    name: str = "X"
    number: int = 1  # ESP301 axis number or Modbus station id
    lo_deg: float = -180.0
    hi_deg: float = 180.0
    velocity_deg_s: float = 20.0
    acceleration_deg_s2: float = 40.0
    settle_s: float = 0.05
    steps_per_deg: float = 100.0
    travel_lo_deg: float = -180.0  # the stage's physical travel: the software limits lie inside it
    travel_hi_deg: float = 180.0
    max_velocity_deg_s: float = 360.0  # the device's maximum speed and acceleration
    max_acceleration_deg_s2: float = 3600.0


def _default_axes() -> tuple[AxisConfig, ...]:
    return tuple(AxisConfig(name=n, number=i + 1) for i, n in enumerate(AXIS_NAMES))


@dataclass(frozen=True)
class StageConfig:
    driver: str = "sim"
    port: str | None = None
    baudrate: int = 19200
    timeout_s: float = 0.5
    retries: int = 2
    rtscts: bool = True  # ESP301: RTS/CTS (docs/protocols.md section 2)
    parity: str = "N"  # Modbus RTU; "N" | "E" | "O"
    poll_interval_s: float = 0.005
    timeout_factor: float = 1.5
    timeout_margin_s: float = 1.0
    position_tolerance_deg: float = 0.05
    home_mode: int = 0
    enable_on_connect: bool = True  # surveys and the window turn the motors on (docs/protocols.md: off at power-up)
    axes: tuple[AxisConfig, ...] = field(default_factory=_default_axes)


@dataclass(frozen=True)
class SensorConfig:
    driver: str = "sim"  # "ss330" | "sim"
    port: str | None = None
    baudrate: int = 115200
    address: int = 0x39
    host_address: int = 0x11
    timeout_s: float = 3.0
    retries: int = 2


@dataclass(frozen=True)
class SimConfig:
    """The simulated rig: noise seed; speeds, when given, replace every axis's for driver "sim";
    the simulated unit (``sim_backends.unit.sim_unit``): drawn (``unit_seed``, within
    ``tolerances``) or the reference unit, the paper's model, the lamp's apparent radius and the
    detector noise (``sigma_g`` alone, or read and shot noise)."""

    seed: int = 1
    velocity_deg_s: float | None = None
    acceleration_deg_s2: float | None = None
    settle_s: float | None = None
    unit_seed: int | None = None  # draw the unit within the tolerances (None: the reference unit)
    paper_model: bool = False  # the unit's construction and mounting, the paper's model for the rest
    lamp_radius_deg: float | None = None  # the lamp's apparent radius (None: 0.285; the paper model's 0.26)
    sigma_g: float | None = None  # white Gaussian noise, fraction of the auto-exposure target (no shot noise)
    read_noise_counts: float | None = None  # read noise, counts rms (default 32: 1 % of the target)
    electrons_per_count: float | None = None  # shot noise: variance = signal / this (default 8; inf: none)
    tolerances: dict = field(default_factory=dict)  # [sim.tolerances]: sim_backends.unit.Tolerances fields


@dataclass(frozen=True)
class RigConfig:
    stage: StageConfig = field(default_factory=StageConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    path: str | None = None


STAGE_DRIVERS = ("esp301", "modbus", "sim", "mock")
SENSOR_DRIVERS = ("ss330", "sim")


def sim_config() -> RigConfig:
    """The all-simulated rig (``--sim``)."""
    return RigConfig(stage=StageConfig(driver="sim"), sensor=SensorConfig(driver="sim"))


# --------------------------------------------------------------------------- line lookup
_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-\"'.]+?)\s*=")


def _norm(k: str) -> str:
    return ".".join(p.strip().strip("\"'") for p in k.split("."))


def line_of(text: str, dotted: str) -> int | None:
    """1-based line of a dotted key (or of its table header); None if not found."""
    table = ""
    header_line = None
    for n, line in enumerate(text.splitlines(), 1):
        m = _HEADER.match(line)
        if m:
            table = _norm(m.group(1))
            if table == dotted:
                return n
            if header_line is None and dotted.startswith(table + "."):
                pass
            continue
        m = _KEY.match(line)
        if m:
            full = _norm(m.group(1)) if not table else table + "." + _norm(m.group(1))
            if full == dotted:
                return n
    # fallback: a table that holds the key, or the last component anywhere
    parent = dotted.rpartition(".")[0]
    if parent:
        return line_of(text, parent)
    return header_line


# --------------------------------------------------------------------------- parsing
class _Reader:
    def __init__(self, text: str, path: str | None):
        self.text, self.path = text, path

    def error(self, key: str, msg: str) -> ConfigError:
        return ConfigError(msg, key, line_of(self.text, key), self.path)

    def build(self, cls, data: dict, prefix: str, skip: tuple[str, ...] = (), **fixed):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kw: dict[str, Any] = dict(fixed)
        for key, value in data.items():
            dotted = f"{prefix}.{key}"
            if key in skip:
                continue
            if key not in fields or key in fixed or key == "path":
                known = ", ".join(k for k in fields if k not in fixed and k != "path")
                raise self.error(dotted, f"unknown key (known: {known})")
            kw[key] = self.check_type(dotted, value, fields[key])
        return cls(**kw)

    def check_type(self, dotted: str, value, f: dataclasses.Field):
        t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        ok = {
            "str": isinstance(value, str),
            "str | None": isinstance(value, str),
            "int": isinstance(value, int) and not isinstance(value, bool),
            "int | None": isinstance(value, int) and not isinstance(value, bool),
            "float": isinstance(value, (int, float)) and not isinstance(value, bool),
            "float | None": isinstance(value, (int, float)) and not isinstance(value, bool),
            "bool": isinstance(value, bool),
        }.get(t)
        if ok is None:  # pragma: no cover - a field type the table does not know
            raise self.error(dotted, f"cannot read a value of type {t}")
        if not ok:
            want = {"str | None": "a string", "str": "a string", "int": "an integer", "int | None": "an integer",
                    "float": "a number", "float | None": "a number", "bool": "true or false"}[t]
            raise self.error(dotted, f"expected {want}, got {type(value).__name__} {value!r}")
        return float(value) if t.startswith("float") else value


def parse_config(text: str, path: str | None = None) -> RigConfig:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ConfigError(f"not valid TOML: {exc}", None, int(m.group(1)) if m else None, path) from None
    r = _Reader(text, path)
    for key in data:
        if key not in ("stage", "sensor", "sim"):
            raise r.error(key, "unknown section (known: stage, sensor, sim)")
        if not isinstance(data[key], dict):
            raise r.error(key, "expected a table")
    for sec, known in (("stage", STAGE_DRIVERS), ("sensor", SENSOR_DRIVERS)):
        if "driver" not in data.get(sec, {}):
            where = f"[{sec}] " if sec not in data else ""
            raise r.error(f"{sec}.driver", f"missing: {where}driver = " + " | ".join(f'"{d}"' for d in known)
                          + " (a rig file names its devices; the simulated rig only with driver = \"sim\" "
                            "or --sim)")
    stage = _parse_stage(r, data.get("stage", {}))
    sensor = r.build(SensorConfig, data.get("sensor", {}), "sensor")
    if sensor.driver not in SENSOR_DRIVERS:
        raise r.error("sensor.driver", f"unknown driver {sensor.driver!r} (known: {', '.join(SENSOR_DRIVERS)})")
    if sensor.driver != "sim" and not sensor.port:
        raise r.error("sensor.port", f"missing: driver {sensor.driver!r} needs a port")
    for k in ("address", "host_address"):
        if not 0 <= getattr(sensor, k) <= 255:
            raise r.error(f"sensor.{k}", "must be 0..255")
    _check_ranges(r, sensor, "sensor", SENSOR_RANGES)
    sim = _parse_sim(r, data.get("sim", {}))
    if not 0 <= sim.seed <= 2**32 - 1:  # a negative seed was a numpy traceback when the rig opened
        raise r.error("sim.seed", f"must be an integer from 0 to 4294967295, got {sim.seed}")
    for k, mk in (("velocity_deg_s", "max_velocity_deg_s"), ("acceleration_deg_s2", "max_acceleration_deg_s2")):
        v = getattr(sim, k)
        if v is not None and not v > 0:
            raise r.error(f"sim.{k}", "must be > 0")
        if v is not None and stage.driver == "sim":
            top = min(getattr(a, mk) for a in stage.axes)
            if v > top:
                raise r.error(f"sim.{k}", f"{v:g} is above the stage's maximum {top:g} (stage.axes.*.{mk})")
    if sim.settle_s is not None and not 0 <= sim.settle_s <= 600:  # NaN and inf were taken
        raise r.error("sim.settle_s", f"must be at least 0 and at most 600 s, got {sim.settle_s!r}")
    return RigConfig(stage=stage, sensor=sensor, sim=sim, path=path)


def _parse_sim(r: _Reader, data: dict) -> SimConfig:
    """[sim] and [sim.tolerances]; the unit's settings checked as the simulator would use them."""
    tol_data = data.get("tolerances", {})
    if not isinstance(tol_data, dict):
        raise r.error("sim.tolerances", "expected a table of tolerances ([sim.tolerances])")
    sim = r.build(SimConfig, data, "sim", skip=("tolerances",))
    _check_ranges(r, sim, "sim", SIM_RANGES)
    if sim.sigma_g is not None:
        for k in ("read_noise_counts", "electrons_per_count"):
            if getattr(sim, k) is not None:
                raise r.error(f"sim.{k}", "give either sigma_g (the paper's white Gaussian noise alone) or the "
                                          "read and shot noise, not both")
    if sim.electrons_per_count is not None and not sim.electrons_per_count > 0:  # inf: no shot noise
        raise r.error("sim.electrons_per_count", f"must be above 0 (inf: no shot noise), got {sim.electrons_per_count!r}")
    if tol_data:
        from sim_backends.unit import Tolerances, tolerance_problem

        known = [f.name for f in dataclasses.fields(Tolerances) if f.name != "lamp_radius_deg"]
        tol = {}
        for k, v in tol_data.items():
            key = f"sim.tolerances.{k}"
            if k == "lamp_radius_deg":
                raise r.error(key, "the lamp's radius is not drawn: set sim.lamp_radius_deg")
            if k not in known:
                raise r.error(key, f"unknown tolerance (known: {', '.join(known)})")
            why = tolerance_problem(k, v)
            if why:
                raise r.error(key, why)
            tol[k] = float(v)
        if sim.unit_seed is None:
            raise r.error("sim.tolerances", "tolerances are what a unit is drawn within: set sim.unit_seed to draw "
                                            "one (--unit-seed then overrides it); the reference unit is not drawn")
        sim = dataclasses.replace(sim, tolerances=tol)
    return sim


def _check_axis(r: _Reader, a: AxisConfig, key: str) -> None:
    """Physical sanity of one axis; each error names the key (and its line)."""
    for f in dataclasses.fields(a):
        v = getattr(a, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise r.error(f"{key}.{f.name}", f"must be a finite number, got {v!r}")
    if not 1 <= a.number <= 247:
        raise r.error(f"{key}.number", f"must be 1..247 (an axis or station number; 0 is Modbus broadcast), "
                                       f"got {a.number}")
    if not a.travel_lo_deg < a.travel_hi_deg:
        raise r.error(f"{key}.travel_lo_deg", "travel_lo_deg must be below travel_hi_deg")
    if not a.lo_deg < a.hi_deg:
        raise r.error(f"{key}.lo_deg", "lo_deg must be below hi_deg")
    if a.hi_deg > a.travel_hi_deg:
        raise r.error(f"{key}.hi_deg", f"{a.hi_deg:g} deg is beyond the stage's travel ({a.travel_hi_deg:g} deg; "
                                       f"set {key}.travel_hi_deg if the stage turns further)")
    if a.lo_deg < a.travel_lo_deg:
        raise r.error(f"{key}.lo_deg", f"{a.lo_deg:g} deg is beyond the stage's travel ({a.travel_lo_deg:g} deg; "
                                       f"set {key}.travel_lo_deg if the stage turns further)")
    if not a.settle_s >= 0:
        raise r.error(f"{key}.settle_s", "must be >= 0")
    for k, mk in (("velocity_deg_s", "max_velocity_deg_s"), ("acceleration_deg_s2", "max_acceleration_deg_s2")):
        v, top = getattr(a, k), getattr(a, mk)
        if not top > 0:
            raise r.error(f"{key}.{mk}", "must be > 0")
        if not v > 0:
            raise r.error(f"{key}.{k}", "must be > 0")
        if v > top:
            raise r.error(f"{key}.{k}", f"{v:g} is above the device's maximum {top:g} ({key}.{mk})")
    if not a.steps_per_deg > 0:
        raise r.error(f"{key}.steps_per_deg", "must be > 0")


# (key, low, high, low open): what each number may be; an error names the key and its line.
STAGE_RANGES = (("baudrate", 1, 4_000_000, False), ("timeout_s", 0, 3600, True), ("retries", 0, 10, False),
                ("poll_interval_s", 0, 10, True), ("timeout_factor", 1, 100, False),
                ("timeout_margin_s", 0, 3600, False), ("position_tolerance_deg", 0, 10, True),
                ("home_mode", 0, 6, False))  # ESP301 nOR modes 0..6
SENSOR_RANGES = (("baudrate", 1, 4_000_000, False), ("timeout_s", 0, 3600, True), ("retries", 0, 10, False))
# [sim]: a key left out (None) keeps the simulator's default; the speeds are checked against the stage's maximum
# (seed and settle_s: parse_config's own checks)
SIM_RANGES = (("unit_seed", 0, 2**32 - 1, False),
              ("lamp_radius_deg", 0, 5, True),  # deg: the sun is 0.26
              ("sigma_g", 0, 1, True),  # fraction of the auto-exposure target
              ("read_noise_counts", 0, 4095, False))  # counts rms (12-bit)


def _check_ranges(r: _Reader, cfg, section: str, ranges) -> None:
    for k, lo, hi, lo_open in ranges:
        v = getattr(cfg, k)
        if v is None:  # not given: the default
            continue
        if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
            raise r.error(f"{section}.{k}", f"must be {'above' if lo_open else 'at least'} {lo} and at most "
                                            f"{hi}, got {v!r}")


def _parse_stage(r: _Reader, data: dict) -> StageConfig:
    axes_data = data.get("axes", {})
    if not isinstance(axes_data, dict):
        raise r.error("stage.axes", "expected a table of axes X, Y, Z")
    axes = list(_default_axes())
    for name, ad in axes_data.items():
        if name not in AXIS_NAMES:
            raise r.error(f"stage.axes.{name}", "unknown axis (known: X, Y, Z)")
        if not isinstance(ad, dict):
            raise r.error(f"stage.axes.{name}", "expected a table")
        i = AXIS_NAMES.index(name)
        base = dataclasses.asdict(axes[i])
        base.pop("name")
        ax = r.build(AxisConfig, ad, f"stage.axes.{name}", name=name)
        merged = {**base, **{k: getattr(ax, k) for k in ad}}
        axes[i] = AxisConfig(name=name, **merged)
        _check_axis(r, axes[i], f"stage.axes.{name}")
    st = r.build(StageConfig, data, "stage", skip=("axes",), axes=tuple(axes))
    if st.driver not in STAGE_DRIVERS:
        raise r.error("stage.driver", f"unknown driver {st.driver!r} (known: {', '.join(STAGE_DRIVERS)})")
    if st.driver in ("esp301", "modbus") and not st.port:
        raise r.error("stage.port", f"missing: driver {st.driver!r} needs a port")
    if st.parity not in ("N", "E", "O"):
        raise r.error("stage.parity", "must be \"N\", \"E\" or \"O\"")
    _check_ranges(r, st, "stage", STAGE_RANGES)
    if st.driver == "esp301":
        bad = [a for a in st.axes if not 1 <= a.number <= 3]
        if bad:
            raise r.error(f"stage.axes.{bad[0].name}.number", f"must be 1..3 (the ESP301's axes), got {bad[0].number}")
    numbers = [a.number for a in st.axes]
    if len(set(numbers)) != len(numbers):
        raise r.error("stage.axes", f"axis numbers must differ, got {numbers}")
    return st


def load_config(path: str | Path) -> RigConfig:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc.strerror}", path=str(p)) from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not a TOML text file (not UTF-8: byte {exc.object[exc.start]:#04x} at offset "
                          f"{exc.start})", path=str(p)) from None
    return parse_config(text, str(p))
