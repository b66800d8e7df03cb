"""The one switch between real, simulated and mock devices, and the wiring of a rig.

``make_stage(config)`` is the switch for a stage alone ("esp301" | "modbus" |
"sim" | "mock"); ``open_rig(config)`` reads a ``RigConfig`` and returns a
``Rig``: a stage and a sensor behind the ``drivers`` interfaces, and for a
simulated rig the ``World`` that holds the truth.  With ``wire="pty"`` (or
``"tcp"``) the simulated devices are served by their wire-level emulators and
the *real* drivers talk to them, so the whole driver path runs without
hardware.  ``drivers`` imports nothing from here or from ``sim_backends``.

A real device that cannot be used raises ``PortError``: one line naming the
device, the port and the likely cause (``drivers.probe`` asks the port who is
there when the device did not answer as expected: the other device, or the
right device at another baud rate).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from drivers.errors import DeviceError, PortError
from drivers.stage import AxisLimits, MotionSettings, Stage
from sail_rig.config import ConfigError, RigConfig

log = logging.getLogger("sail_rig.rig")

SIM_REFERENCE_NOTE = "simulated table: a new simulated world stands at its reference"


@dataclass
class Rig:
    stage: Any
    sensor: Any
    config: RigConfig
    world: Any = None  # sim_backends.world.World for a simulated rig
    servers: list = field(default_factory=list)
    emulators: dict = field(default_factory=dict)
    description: str = ""
    notes: list = field(default_factory=list)  # what opening the rig did or found (for the operator)

    @property
    def simulated(self) -> bool:
        return self.world is not None

    @property
    def kind(self) -> str:
        """Which rig this is, in a few words (for the run file and every summary)."""
        if self.world is not None:
            return "simulated rig" + (" on the wire" if self.servers else "")
        if self.config.stage.driver in ("sim", "mock"):
            return "simulated stage with a real sensor"
        return "real rig"

    def truth(self, frame):
        return self.world.truth_for_frame(frame) if self.world is not None else None

    def safe_stop(self) -> None:
        """Stop the table, whatever state it is in (never raises)."""
        for action in ("stop", "abort"):
            try:
                getattr(self.stage, action)()
                return
            except Exception:
                log.exception("stage %s failed", action)

    def enable_motors(self, why: str = "enable_on_connect") -> str | None:
        """Turn on every motor that is off; returns what was done (None if all were on already)."""
        off = [s.axis for s in self.stage.motor_state() if not s.enabled or s.alarm_code]
        if not off:
            return None
        self.stage.enable()
        remember_stage(self.stage, self.config.stage)
        return (f"motors on: axis {', '.join(off)} ({why}; the controller got its software limits and speeds "
                "again)")

    def close(self) -> None:
        self.safe_stop()
        remember_stage(self.stage, self.config.stage)
        for obj in (self.sensor, self.stage):
            try:
                obj.close()
            except Exception:
                log.exception("closing %r failed", obj)
        for srv in self.servers:
            try:
                srv.stop()
            except Exception:
                log.exception("stopping emulator %r failed", srv)
        self.servers.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------- the stage switch
def make_stage(config, *, clock=None, rng=None, sim=None) -> Stage:
    """The one switch: ``driver`` in "esp301" | "modbus" | "sim" | "mock".

    ``config`` is a ``sail_rig.config.RigConfig`` (its ``stage`` and ``sim``
    sections are used) or a ``StageConfig``.  ``clock`` (default: a new
    ``SimClock``), ``rng`` (default: seeded from ``[sim] seed``) and ``sim``
    (a ``SimConfig``) matter for "sim" only.
    """
    if hasattr(config, "stage"):
        sim = sim if sim is not None else getattr(config, "sim", None)
        config = config.stage
    driver = config.driver
    if driver == "esp301":
        from drivers.esp301 import Esp301Stage
        return Esp301Stage.from_config(config)
    if driver == "modbus":
        from drivers.azmodbus import AzModbusStage
        return AzModbusStage.from_config(config)
    if driver == "sim":
        from sim_backends.sim_stage import SimStage
        stage = SimStage.from_config(config, clock=clock, rng=rng, sim=sim)
        stage.mark_referenced()  # a new simulated table stands at its true zero
        return stage
    if driver == "mock":
        from sim_backends.sim_stage import MockStage
        return MockStage.from_config(config)
    raise ValueError(f"unknown stage driver {driver!r}")


EXPECTED = {"esp301": "esp301", "modbus": "modbus", "ss330": "ss330"}


def diagnose(exc: PortError, port: str, baudrate: int | None, expected: str, key: str,
             nsp_address: int = 0x39, host_address: int = 0x11) -> PortError:
    """A better cause for a device that did not answer as expected: ask the port who is there."""
    if not exc.opened or not port:
        return exc
    from drivers import probe

    try:
        found = probe.probe(port, baudrate, expected, nsp_address=nsp_address, host_address=host_address)
    except Exception:  # a diagnosis must never hide the failure
        log.exception("probing %s failed", port)
        return exc
    if found is None:
        return exc
    if found.kind != expected:
        question = ("are the stage and sensor ports swapped?" if "ss330" in (found.kind, expected)
                    else f"is `{key.split('.')[0]}.driver` right?")
        return exc.with_cause(f"{found.describe()} here, not {probe.KIND_NAMES.get(expected, expected)}: {question}")
    if found.baudrate and baudrate and found.baudrate != baudrate:
        return exc.with_cause(f"{found.describe()}, not at the configured {baudrate}: set {key} = {found.baudrate}")
    return exc


def open_stage(config: RigConfig) -> tuple[Stage, list[str]]:
    """The configured stage, opened, and notes for the operator.  A real stage that cannot be
    used raises ``PortError`` (one line); its remembered reference is applied (``sail_rig.reference``)."""
    st = config.stage
    notes: list[str] = []
    try:
        stage = make_stage(config)
    except PortError as exc:
        raise diagnose(exc, st.port, st.baudrate, EXPECTED.get(st.driver, st.driver), "stage.baudrate",
                       config.sensor.address, config.sensor.host_address) from None
    if st.driver == "sim":
        notes.append(SIM_REFERENCE_NOTE)
    from sail_rig.reference import recall

    try:
        notes += recall(stage, st)
    except DeviceError:
        stage.close()
        raise
    return stage, notes


def remember_stage(stage, stage_config) -> None:
    from sail_rig.reference import remember

    try:
        remember(stage, stage_config)
    except Exception:  # pragma: no cover - memory is a convenience, never a failure
        log.exception("remembering the stage state failed")


def close_stage(stage, stage_config) -> None:
    """Close a stage opened with ``open_stage`` (its state is remembered first)."""
    remember_stage(stage, stage_config)
    stage.close()


def open_sensor(config: RigConfig):
    """The configured SS-330, its port opened and its identity asked (one line on any failure)."""
    from drivers.ss330 import DEVICE, SS330
    from drivers.sensor import SensorGone, SensorPortError
    from drivers.nsp import NspError

    sc = config.sensor
    sensor = SS330.from_config(sc)
    try:
        sensor.connect()
        sensor.identity = sensor.ping()
    except SensorPortError:
        sensor.close()
        raise
    except SensorGone:
        sensor.close()
        exc = SensorPortError(DEVICE, sc.port, f"no reply to PING ({sensor.retries + 1} tries, {sensor.timeout_s:g} s "
                                               "each)", "sensor off, cable unplugged, wrong port, address or baud "
                                                        f"rate ({sc.baudrate})?")
        raise diagnose(exc, sc.port, sc.baudrate, "ss330", "sensor.baudrate", sc.address, sc.host_address) from None
    except NspError as exc0:
        sensor.close()
        exc = SensorPortError(DEVICE, sc.port, "garbled replies to PING",
                              f"wrong baud rate ({sc.baudrate}), or another kind of device? {exc0}")
        raise diagnose(exc, sc.port, sc.baudrate, "ss330", "sensor.baudrate", sc.address, sc.host_address) from None
    return sensor


# --------------------------------------------------------------------------- rigs
def _limits(config: RigConfig) -> list[AxisLimits]:
    return [AxisLimits(a.lo_deg, a.hi_deg) for a in config.stage.axes]


def sim_axis_params(config: RigConfig):
    """Motion of the simulated table: the ``[sim]`` speeds where given, else the emulators' defaults."""
    from sim_backends.motion import AxisParams

    s, d = config.sim, AxisParams()
    return [AxisParams(velocity_deg_s=s.velocity_deg_s or d.velocity_deg_s,
                       acceleration_deg_s2=s.acceleration_deg_s2 or d.acceleration_deg_s2,
                       settle_s=d.settle_s if s.settle_s is None else s.settle_s) for _ in config.stage.axes]


def axis_speeds(config: RigConfig) -> tuple[list[float], list[float]]:
    """(velocity_deg_s, acceleration_deg_s2) per axis of the table ``config`` drives."""
    if config.stage.driver == "sim" and config.sensor.driver == "sim":
        ps = sim_axis_params(config)
        return [p.velocity_deg_s for p in ps], [p.acceleration_deg_s2 for p in ps]
    return ([a.velocity_deg_s for a in config.stage.axes], [a.acceleration_deg_s2 for a in config.stage.axes])


def open_rig(config: RigConfig, *, wire: str | None = None, realtime: bool = False, unit=None,
             unit_origin: dict | None = None, seed: int | None = None, stage_faults=None, sensor_faults=None,
             measurement_s: float = 0.02) -> Rig:
    """Build the rig that ``config`` names. ``wire``: None, "pty" or "tcp" (simulated rigs only).
    A simulated rig's unit: ``unit`` (with ``unit_origin``, how it was made), else the ``[sim]``
    table's (``sim_backends.unit.sim_unit``)."""
    if not config.stage.driver or not config.sensor.driver:
        raise ConfigError("missing: the rig needs a stage and a sensor driver", key="stage.driver"
                          if not config.stage.driver else "sensor.driver", path=config.path)
    sim_stage = config.stage.driver in ("sim", "mock")
    sim_sensor = config.sensor.driver == "sim"
    if sim_sensor and not sim_stage:
        raise ConfigError("a simulated sensor needs the simulated stage (it renders what the simulated table does)",
                          key="sensor.driver", path=config.path)
    if not sim_sensor:
        if wire:
            raise ConfigError("--wire runs simulated devices on emulators; this config names real ones",
                              path=config.path)
        stage, notes = open_stage(config)
        try:
            sensor = open_sensor(config)
        except BaseException:
            close_stage(stage, config.stage)
            raise
        what = (f"stage {config.stage.driver} on {config.stage.port}" if not sim_stage
                else f"simulated stage ({config.stage.driver})")
        return Rig(stage, sensor, config, notes=notes,
                   description=f"{'real rig' if not sim_stage else 'simulated stage with a real sensor'}: "
                               f"{what}, sensor ss330 on {config.sensor.port}")

    from sim_backends.motion import RealClock
    from sim_backends.world import World

    axis_params = sim_axis_params(config)
    clock = RealClock() if (realtime or wire) else None
    if unit is None:
        from sim_backends.unit import sim_unit

        unit, unit_origin = sim_unit(config.sim)
    world = World(unit, seed=config.sim.seed if seed is None else seed, clock=clock, axis_params=axis_params,
                  unit_origin=unit_origin)
    notes = [SIM_REFERENCE_NOTE]
    if not wire:
        stage = world.stage(_limits(config), [a.name for a in config.stage.axes],
                            MotionSettings(poll_interval_s=0.01, timeout_factor=config.stage.timeout_factor,
                                           timeout_margin_s=config.stage.timeout_margin_s,
                                           position_tolerance_deg=config.stage.position_tolerance_deg))
        stage.mark_referenced()
        sensor = world.sensor(measurement_s=measurement_s)
        return Rig(stage, sensor, config, world=world, notes=notes,
                   description="simulated rig (in process, modelled time)"
                   if clock is None else "simulated rig (in process, real time)")

    from drivers.esp301 import Esp301Stage
    from drivers.ss330 import SS330
    from sim_backends.link import PtyServer, TcpServer

    esp = world.esp301(stage_faults)
    nsp_dev = world.nsp(sensor_faults, measurement_s=measurement_s, baudrate=config.sensor.baudrate)
    make = (lambda d: PtyServer(d)) if wire == "pty" else (lambda d: TcpServer(d, "127.0.0.1", 0))
    servers = [make(esp).start(), make(nsp_dev).start()]
    try:
        st_cfg = config.stage
        stage = Esp301Stage(servers[0].url, baudrate=st_cfg.baudrate, timeout_s=st_cfg.timeout_s,
                            retries=st_cfg.retries, names=[a.name for a in st_cfg.axes], limits=_limits(config),
                            velocity_deg_s=[p.velocity_deg_s for p in axis_params],
                            acceleration_deg_s2=[p.acceleration_deg_s2 for p in axis_params],
                            settle_s=[p.settle_s for p in axis_params],
                            settings=MotionSettings(st_cfg.poll_interval_s, st_cfg.timeout_factor,
                                                    st_cfg.timeout_margin_s, st_cfg.position_tolerance_deg))
        stage.mark_referenced()
        sensor = SS330(servers[1].url, baudrate=config.sensor.baudrate, timeout_s=config.sensor.timeout_s,
                       retries=config.sensor.retries, poll_first_s=measurement_s)
    except BaseException:
        for srv in servers:
            srv.stop()
        raise
    return Rig(stage, sensor, config, world=world, servers=servers, emulators={"esp301": esp, "ss330": nsp_dev},
               notes=notes,
               description=f"simulated rig on the wire ({wire}): ESP301 {servers[0].url}, SS-330 {servers[1].url}")
