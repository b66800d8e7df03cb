"""The one switch between real, simulated and wire-simulated rigs (the app's wiring).

``open_rig(config)`` reads a ``RigConfig`` and returns a ``Rig``: a stage and a
sensor behind the ``drivers`` interfaces, and for a simulated rig the
``World`` that holds the truth.  With ``wire="pty"`` (or ``"tcp"``) the
simulated devices are served by their wire-level emulators and the *real*
drivers talk to them, so the whole driver path runs without hardware.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from drivers.stage import AxisLimits, MotionSettings, make_stage
from sail_rig.config import ConfigError, RigConfig

log = logging.getLogger("sail_rig.rig")


@dataclass
class Rig:
    stage: Any
    sensor: Any
    config: RigConfig
    world: Any = None  # sim_backends.world.World for a simulated rig
    servers: list = field(default_factory=list)
    emulators: dict = field(default_factory=dict)
    description: str = ""

    @property
    def simulated(self) -> bool:
        return self.world is not None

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

    def close(self) -> None:
        self.safe_stop()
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
             seed: int | None = None, stage_faults=None, sensor_faults=None, measurement_s: float = 0.02) -> Rig:
    """Build the rig that ``config`` names. ``wire``: None, "pty" or "tcp" (simulated rigs only)."""
    sim_stage = config.stage.driver in ("sim", "mock")
    sim_sensor = config.sensor.driver == "sim"
    if sim_sensor and not sim_stage:
        raise ConfigError("a simulated sensor needs the simulated stage (it renders what the simulated table does)",
                          key="sensor.driver", path=config.path)
    if not sim_stage and not sim_sensor:
        if wire:
            raise ConfigError("--wire runs simulated devices on emulators; this config names real ones",
                              path=config.path)
        from drivers.ss330 import SS330

        stage = make_stage(config.stage)
        sensor = SS330.from_config(config.sensor)
        return Rig(stage, sensor, config, description=f"stage {config.stage.driver} on {config.stage.port}, "
                                                      f"sensor ss330 on {config.sensor.port}")
    if not sim_sensor:
        # Simulated table with a real sensor (bench tests of the sensor link).
        from drivers.ss330 import SS330

        stage = make_stage(config.stage)
        return Rig(stage, SS330.from_config(config.sensor), config, description="simulated stage, real sensor")

    from sim_backends.motion import RealClock
    from sim_backends.world import World

    axis_params = sim_axis_params(config)
    clock = RealClock() if (realtime or wire) else None
    world = World(unit, seed=config.sim.seed if seed is None else seed, clock=clock, axis_params=axis_params)
    if not wire:
        stage = world.stage(_limits(config), [a.name for a in config.stage.axes],
                            MotionSettings(poll_interval_s=0.01, timeout_factor=config.stage.timeout_factor,
                                           timeout_margin_s=config.stage.timeout_margin_s,
                                           position_tolerance_deg=config.stage.position_tolerance_deg))
        sensor = world.sensor(measurement_s=measurement_s)
        return Rig(stage, sensor, config, world=world, description="simulated rig (in process, modelled time)"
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
        sensor = SS330(servers[1].url, baudrate=config.sensor.baudrate, timeout_s=config.sensor.timeout_s,
                       retries=config.sensor.retries, poll_first_s=measurement_s)
    except BaseException:
        for srv in servers:
            srv.stop()
        raise
    return Rig(stage, sensor, config, world=world, servers=servers, emulators={"esp301": esp, "ss330": nsp_dev},
               description=f"simulated rig on the wire ({wire}): ESP301 {servers[0].url}, SS-330 {servers[1].url}")
