"""A survey session: the rig, the plan, the run file and the engine, put together.

Shared by the command line and the GUI so both start, record and resume a
survey the same way.  The run file keeps what ``--resume`` needs: the plan's
parameters, the rig configuration and, for a simulated rig, the simulator's
truth (so the same simulated unit is rebuilt).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from sail_rig.config import AxisConfig, RigConfig, SensorConfig, SimConfig, StageConfig
from sail_rig.reference import run_reference_attrs
from sail_rig.rig import Rig, open_rig
from sail_rig.runfile import RunFileError, RunWriter, read_run
from sequences.engine import Engine, EngineSettings
from sequences.estimate import Estimate, PlanEta, RigTiming, estimate_points
from sequences.plans import Plan, plan_from_parameters, ring_survey


@dataclass
class RigOptions:
    """How the rig was opened (stored in the run file for ``--resume``)."""

    wire: str | None = None
    realtime: bool = False
    seed: int | None = None
    paper_model: bool = False
    measurement_s: float = 0.02
    fault_rate: float = 0.0  # wire only: fraction of replies dropped or corrupted, on both links
    unit_seed: int | None = None  # simulated unit drawn within the tolerances (None: the reference unit)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def config_to_dict(config: RigConfig) -> dict:
    return dataclasses.asdict(config)


def config_from_dict(d: dict) -> RigConfig:
    st = dict(d["stage"])
    st["axes"] = tuple(AxisConfig(**a) for a in st["axes"])
    return RigConfig(stage=StageConfig(**st), sensor=SensorConfig(**d["sensor"]), sim=SimConfig(**d["sim"]),
                     path=d.get("path"))


def open_session_rig(config: RigConfig, options: RigOptions, truth: dict | None = None,
                     not_before: float | None = None) -> Rig:
    """The rig a session runs on.  ``not_before``: POSIX time of the last sample already
    recorded (resume): a simulated rig's modelled clock starts after it, so that a run
    file's /samples/time never goes backwards."""
    unit = origin = None
    if config.sensor.driver == "sim":
        from sim_backends.unit import TrueUnit, sim_unit

        if truth is not None and "sensor_params" in truth:
            unit, origin = TrueUnit.from_dict(truth), truth.get("unit_origin")
        else:  # the [sim] table's unit; --unit-seed and --paper-model over it
            unit, origin = sim_unit(config.sim, unit_seed=options.unit_seed, paper_model=options.paper_model)
    stage_faults = sensor_faults = None
    if options.fault_rate:
        from sim_backends.esp301_emulator import WireFaults
        from sim_backends.nsp_emulator import Faults

        p = float(options.fault_rate) / 2
        seed = 7 if options.seed is None else options.seed
        stage_faults = WireFaults(drop_p=p, garble_p=p, seed=seed)
        sensor_faults = Faults(drop_p=p, crc_error_p=p, seed=seed + 1)
    seed = options.seed
    if seed is None and truth is not None and isinstance(truth.get("seed"), int):
        seed = truth["seed"]  # the simulated world the file was recorded in (its noise), not the config's default
    rig = open_rig(config, wire=options.wire, realtime=options.realtime, unit=unit, unit_origin=origin, seed=seed,
                   measurement_s=options.measurement_s, stage_faults=stage_faults, sensor_faults=sensor_faults)
    if not_before is not None:
        continue_clock_after(rig, not_before)
    return rig


def options_of(rig: Rig) -> RigOptions:
    """How an open simulated rig was made, as far as it tells (for a rig opened without ``RigOptions``,
    e.g. by a script that gives the window its rig): real or modelled time, the world's seed, the wire."""
    world = rig.world
    if world is None:
        return RigOptions()
    wire = None
    if rig.servers:
        url = str(getattr(rig.servers[0], "url", ""))
        wire = "tcp" if url.startswith(("socket:", "tcp:")) else "pty"
    return RigOptions(wire=wire, realtime=bool(world.realtime), seed=getattr(world, "seed", None))


def continue_clock_after(rig: Rig, t_last: float, gap_s: float = 1e-3) -> None:
    """Move a simulated rig's modelled clock past ``t_last`` (POSIX s), if it is not already.

    Modelled time runs ahead of the wall clock (a move takes modelled seconds and no
    real ones): a survey killed and resumed would otherwise restart its clock at the
    wall time, behind the samples it recorded.  A real clock is left alone.
    """
    world = rig.world
    clock = getattr(world, "clock", None) if world is not None else None
    if clock is None or not hasattr(clock, "advance") or not np.isfinite(t_last):
        return
    behind = float(t_last) + gap_s - clock.now()
    if behind > 0:
        clock.advance(behind)


def rig_timing(config: RigConfig, options: RigOptions | None = None, *, overlap: bool = True,
               velocity_deg_s: float | None = None, acceleration_deg_s2: float | None = None) -> RigTiming:
    """The timing the estimate uses for ``config``: the table's speeds (``velocity_deg_s`` /
    ``acceleration_deg_s2`` override every axis), the stage's settle, the sensor's measurement
    and the transfer of a held frame (the NSP line time at the configured baud rate)."""
    from drivers.ss330 import SS330
    from sail_rig.rig import axis_speeds, sim_axis_params

    options = options or RigOptions()
    v, acc = axis_speeds(config)
    n = len(v)
    if velocity_deg_s is not None:
        v = [float(velocity_deg_s)] * n
    if acceleration_deg_s2 is not None:
        acc = [float(acceleration_deg_s2)] * n
    simulated = config.sensor.driver == "sim" and config.stage.driver == "sim"
    settle = max((p.settle_s for p in sim_axis_params(config)) if simulated else
                 (a.settle_s for a in config.stage.axes))
    budget = SS330(port="-", baudrate=config.sensor.baudrate).transfer_budget()
    line = budget.seconds(config.sensor.baudrate) / max(1, budget.total_bytes)  # seconds a byte
    measure_bytes = sum(a + b for what, a, b in budget.frames if what in ("go", "poll"))
    read_bytes = budget.total_bytes - measure_bytes
    if config.sensor.driver == "sim" and not options.wire:
        measurement, transfer = options.measurement_s, 0.06  # the in-process sensor's (World.sensor)
    else:
        first_poll = options.measurement_s if config.sensor.driver == "sim" else SS330(port="-").poll.first_s
        measurement, transfer = first_poll + measure_bytes * line, read_bytes * line
    return RigTiming(tuple(v), tuple(acc), stage_settle_s=float(settle), measurement_s=float(measurement),
                     transfer_s=float(transfer), overlap=bool(overlap))


def plan_estimate(plan: Plan, config: RigConfig, options: RigOptions | None = None, *, recorded: Iterable[int] = (),
                  start_deg=None, timing: RigTiming | None = None, **timing_kw) -> Estimate:
    """The plan's estimate for the points not yet ``recorded``, in visiting order, from ``start_deg``
    (default: the plan's own start).  The one estimate behind ``sail-rig plan``, the survey and the ETA."""
    if timing is None:
        timing_kw.setdefault("overlap", bool(plan.parameters.get("overlap_readout", True)))
        timing = rig_timing(config, options, **timing_kw)
    start = start_deg if start_deg is not None else plan.parameters.get("start_deg", (0.0, 0.0, 0.0))
    return estimate_points(plan.remaining(recorded), timing, start)


def estimated_duration_s(plan: Plan, config: RigConfig, options: RigOptions | None = None, **kw) -> float:
    """Estimated time of the plan on ``config``'s rig: moves, settles, measurements, transfers."""
    return plan_estimate(plan, config, options, **kw).total_s


def plan_eta(plan: Plan, config: RigConfig, options: RigOptions | None = None, *, recorded: Iterable[int] = (),
             start_deg=None, overlap: bool | None = None) -> PlanEta:
    """The ETA of a run of ``plan`` (the points not yet recorded), for a progress bar or window."""
    kw = {} if overlap is None else {"overlap": overlap}
    return PlanEta(plan_estimate(plan, config, options, recorded=recorded, start_deg=start_deg, **kw))


# ----------------------------------------------------------------------------- a survey's plan
def plan_inputs(rig: Rig) -> tuple[list[float], list[list[float]]]:
    """(start_deg, limits_deg) of a survey on ``rig``: where the table stands now (the tour starts
    there) and its software limits (every joint solution the tour may choose keeps within them)."""
    start = [float(x) for x in rig.stage.actual_deg()]
    limits = [[float(lim.lo_deg), float(lim.hi_deg)] for lim in rig.stage.limits()]
    return start, limits


def ring_plan(config: RigConfig, start_deg, limits_deg, *, n: int = 400, zeta_max_deg: float = 70.0,
              n_rings: int = 13, az_offset: float = 0.0, settle_s: float = 0.05, order: str = "tour",
              theta1_deg: float | None = 0.0, overlap_readout: bool = True, evaluation: bool = False) -> Plan:
    """The ring survey (or, ``evaluation``, the evaluation survey at half-step azimuth offsets) on the
    table ``config`` drives, at its speeds, from ``start_deg`` within ``limits_deg``.

    The one plan of ``sail-rig survey`` and the window (``survey_plan``); plain data in and out, so
    the window can solve a tour in a process of its own (LKH-3 holds the interpreter while it runs).
    """
    from sail_rig.rig import axis_speeds

    v, acc = axis_speeds(config)
    return ring_survey(n=n, zeta_max_deg=zeta_max_deg, n_rings=n_rings, az_offset=0.5 if evaluation else az_offset,
                       settle_s=settle_s, order=order, velocity_deg_s=v, acceleration_deg_s2=acc,
                       theta1_deg=theta1_deg, start_deg=start_deg, limits_deg=limits_deg,
                       overlap_readout=overlap_readout, name="evaluation_survey" if evaluation else "ring_survey")


def survey_plan(rig: Rig, **values) -> Plan:
    """``ring_plan`` from where ``rig``'s table stands, within its software limits."""
    start, limits = plan_inputs(rig)
    return ring_plan(rig.config, start, limits, **values)


def note_lost_positions(summary, writer, engine) -> bool:
    """A run stopped because the controller lost its positions: say so in the run file (a resume reads
    it: ``reference.plan_resume``).  Returns whether it did."""
    from drivers.errors import PositionLost
    from sail_rig.reference import positions_lost_attr

    err = getattr(summary, "error", None)
    if not isinstance(err, PositionLost) or writer is None:
        return False
    point = engine.current_point.index if engine.current_point is not None else None
    try:
        writer.set_attrs(stage_positions_lost=positions_lost_attr(
            f"positions lost on axis {', '.join(err.axes)}: {err.detail}", point))
    except Exception:  # the file stays consistent without the note; a resume still checks the stage
        pass
    return True


def create_run(path, rig: Rig, plan: Plan, options: RigOptions, note: str = "", overwrite: bool = False,
               lock=None) -> RunWriter:
    """A new run file for ``plan`` on ``rig``, holding its writer lock (refused with a line naming
    the other process while one writes ``path``; ``lock``: one the caller took already)."""
    try:
        sensor_id = rig.sensor.identify()
    except Exception as exc:  # identification is metadata: never worth losing a run over
        sensor_id = f"(identify failed: {exc})"
    attrs = {"note": note, "rig_config": json.dumps(config_to_dict(rig.config)),
             "rig_options": json.dumps(options.as_dict()), "rig_description": rig.description,
             "rig_kind": rig.kind, "sensor_id": sensor_id, "simulated": bool(rig.simulated), "plan_name": plan.name,
             "plan_order": json.dumps(plan.order_info, default=float), **run_reference_attrs(rig.stage)}
    return RunWriter.create(path, rings=plan.rings, plan=plan.parameters, plan_points=plan.plan_points(),
                            attrs=attrs, truth=rig.world.describe() if rig.simulated else None,
                            overwrite=overwrite, lock=lock)


@dataclass
class Resumed:
    config: RigConfig
    options: RigOptions
    plan: Plan
    truth: dict | None
    n_recorded: int
    last_time: float | None = None  # POSIX s of the latest sample recorded (modelled clock continues after it)
    attrs: dict = field(default_factory=dict)  # the run file's root attributes (the stage's reference, ...)
    run: object = field(default=None, repr=False, compare=False)  # the samples as read (``read_run``)


def read_resume_info(path) -> Resumed:
    """What a run file says about how to continue it (the same plan, rig and simulated unit)."""
    run = read_run(path)
    try:
        params = json.loads(run.attrs["plan"])
        config = config_from_dict(json.loads(run.attrs["rig_config"]))
        options = RigOptions(**json.loads(run.attrs.get("rig_options", "{}")))
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFileError(path, f"holds no sail-rig plan and rig configuration to resume from ({exc})") from None
    try:
        plan = plan_from_parameters(params, stored=run.plan_points)  # the stored order: no new solve
    except (ValueError, TypeError) as exc:
        raise RunFileError(path, f"its plan cannot be rebuilt: {exc}") from None
    truth = run.truth.parameters if run.truth is not None else None
    t = run.time[np.isfinite(run.time)]
    return Resumed(config, options, plan, truth, run.n, float(t.max()) if t.size else None, dict(run.attrs), run)


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return bool(np.isclose(float(a), float(b), rtol=1e-12, atol=0.0))
    return a == b


def resume_conflicts(info: Resumed, requested: dict) -> dict:
    """Of the values ``requested`` for a resume, those that differ from what the run file holds:
    name -> (requested, stored).  Names as stored: the plan's parameters ("n", "zeta_max_deg",
    "n_rings", "az_offset", "settle_s", "order"), "plan" (its name) and the rig options
    ("wire", "realtime", "seed", "fault_rate", "paper_model").  A resume continues the run
    as it was planned and rigged: a differing value is for the caller to refuse."""
    stored = dict(info.plan.parameters)
    stored["plan"] = info.plan.name
    stored.update(info.options.as_dict())
    # the unit as it was made: a rig file's [sim] unit_seed / paper_model count as the options would
    # (sim_backends.unit.sim_unit reads them the same way)
    sim = getattr(info.config, "sim", None)
    if stored.get("unit_seed") is None:
        stored["unit_seed"] = getattr(sim, "unit_seed", None)
    stored["paper_model"] = bool(stored.get("paper_model") or getattr(sim, "paper_model", False))
    return {k: (v, stored.get(k)) for k, v in requested.items() if not _same(v, stored.get(k))}


@dataclass
class Session:
    rig: Rig
    plan: Plan
    writer: RunWriter
    engine: Engine
    path: Path
    options: RigOptions = field(default_factory=RigOptions)

    def close(self) -> None:
        """Stop the table and close the run file consistent (safe to call twice)."""
        self.rig.safe_stop()
        self.writer.close()
        self.rig.close()


def make_engine(rig: Rig, plan: Plan, writer: RunWriter, observers: Iterable = (),
                settings: EngineSettings | None = None) -> Engine:
    clock = rig.world.clock if rig.world is not None and not rig.world.realtime else None
    if settings is None:
        settings = EngineSettings(enable_motors=rig.config.stage.enable_on_connect)
    if not plan.parameters.get("overlap_readout", True):
        settings = dataclasses.replace(settings, overlap_readout=False)
    return Engine(plan, rig.stage, rig.sensor, writer, clock=clock, observers=observers, settings=settings,
                  truth=rig.truth if rig.simulated else None)


def resume_mismatch(info: Resumed, rig: Rig, sensor_id: str | None = None, run_sensor_id: str = "") -> str:
    """Why the rig already open (the window's) cannot continue the run ``info`` describes; "" if it can.

    ``sail-rig survey --resume`` opens the rig the run file names; the window continues on its own
    rig, so that rig must be the same: the same simulated unit (its truth parameters), or for a
    real rig the same kind of stage and sensor, and the same sensor identity when both are known.
    """
    simulated = info.config.sensor.driver == "sim"
    if simulated != bool(rig.simulated):
        made = "a simulated rig" if simulated else "the real rig"
        here = "a simulated rig" if rig.simulated else "the real rig"
        return f"it was recorded on {made}, and this window runs {here}"
    if simulated:
        # the unit itself, not the record of how it was made (files before it was kept have none)
        here = json.loads(json.dumps(rig.world.describe(), sort_keys=True, default=str))
        there = json.loads(json.dumps(info.truth or {}, sort_keys=True, default=str))
        here.pop("unit_origin", None), there.pop("unit_origin", None)
        if here != there:
            return (f"it was recorded on another simulated unit (seed {there.get('seed', '?')}; this "
                    f"window's is seed {here.get('seed', '?')}): its points would mix two units")
        return ""
    if info.config.stage.driver != rig.config.stage.driver:
        return (f"it was recorded with a {info.config.stage.driver} stage, and this rig's stage is "
                f"{rig.config.stage.driver}")
    if sensor_id and run_sensor_id and sensor_id != run_sensor_id and "identify failed" not in run_sensor_id:
        return f"it was recorded with sensor '{run_sensor_id}', and the sensor here is '{sensor_id}'"
    return ""
