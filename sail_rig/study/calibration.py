"""The calibration study: which survey plan gives the best calibration for its time.

For every candidate plan (points per pass, rings, zeta limit, theta1 passes) and
each of K simulated units (the same K units for every plan: a paired comparison),
the unit is surveyed in process on the simulated rig with modelled time (the
survey engine, the simulated table and SS-330, a run file), calibrated
(``calibration.calibrate``), and its model error measured against the truth: the
angle between the true s0 and what the calibrated sensor model (Eqs. 4-8) makes of
the unit's noiseless peaks, rms over the field (Eq. 50 weights).  Beside it: the
plan's estimated time on the real rig, and the model error the plan predicts
before it runs (``sail_rig.predicted_accuracy``) from the estimator's per-sample
noise measured on the simulator's images of the nominal unit.

Figure of merit: error x sqrt(minutes) (lower is better); plans that only repeat
points at the noise limit have the same value, so a lower one buys accuracy with
geometry rather than with time.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from ..calibration import PARAM_NAMES, CalibrationError, calibrate, params_vector
from ..predicted_accuracy import model_error_deg, predict_for_plan
from .directions import stream
from .runner import Progress, RunInfo, StudyInterrupted, run_blocks
from .units import StudyUnit, study_units

DEG = 180.0 / math.pi
STREAM_RIG = 3  # a task's rig seed: (3, plan, unit)


@dataclass(frozen=True)
class PlanSpec:
    """A candidate survey: n points per pass on ``rings`` rings to ``zeta_max_deg``, one pass per theta1."""

    n: int = 400
    rings: int = 13
    zeta_max_deg: float = 70.0
    theta1_deg: tuple[float, ...] = (0.0,)

    def __post_init__(self):
        if not (isinstance(self.n, int) and self.n >= 20):
            raise ValueError(f"plan n={self.n}: at least 20 points per pass")
        if not (isinstance(self.rings, int) and 2 <= self.rings <= self.n):
            raise ValueError(f"plan rings={self.rings}: between 2 and n")
        if not 0 < self.zeta_max_deg < 90:
            raise ValueError(f"plan zeta={self.zeta_max_deg}: must be in (0, 90) deg")
        if not self.theta1_deg or any(not (math.isfinite(t) and abs(t) < self.zeta_max_deg) for t in self.theta1_deg):
            raise ValueError(f"plan theta1={self.theta1_deg}: each |theta1| below the zeta limit "
                             f"(a pass reaches only zeta >= |theta1|)")

    @property
    def label(self) -> str:
        t = "+".join(f"{x:g}" for x in self.theta1_deg)
        return f"n={self.n},rings={self.rings},zeta={self.zeta_max_deg:g}" + (f",theta1={t}" if t != "0" else "")


def parse_plan(text: str) -> PlanSpec:
    """``n=400,rings=13,zeta=70[,theta1=0+30]`` -> PlanSpec (missing keys: the default survey's)."""
    kw, seen = {}, set()
    if not text.strip():
        raise ValueError("an empty plan: give KEY=VALUE pairs, e.g. n=400,rings=13,zeta=70")
    for item in text.split(","):
        if not item.strip():
            continue
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"plan {text!r}: {item!r} is not KEY=VALUE (keys n, rings, zeta, theta1)")
        if key in seen:
            raise ValueError(f"plan {text!r}: {key} is given twice")
        seen.add(key)
        try:
            if key == "n":
                kw["n"] = int(val)
            elif key == "rings":
                kw["rings"] = int(val)
            elif key == "zeta":
                kw["zeta_max_deg"] = float(val)
            elif key == "theta1":
                kw["theta1_deg"] = tuple(float(v) for v in val.split("+"))
            else:
                raise ValueError(f"plan {text!r}: unknown key {key!r} (keys n, rings, zeta, theta1)")
        except ValueError as exc:
            if "plan" in str(exc):
                raise
            raise ValueError(f"plan {text!r}: {key}={val!r} is not a number") from None
    return PlanSpec(**kw)


def build_plan(ps: PlanSpec, config=None):
    """The survey plan for ``ps``: one ring survey per theta1 pass, rings numbered on (a pass
    leaves out the directions it cannot reach, zeta < |theta1|)."""
    from sail_rig.config import sim_config
    from sail_rig.rig import axis_speeds
    from sequences.plans import Plan, Point, ring_survey

    config = config or sim_config()
    v, acc = axis_speeds(config)
    points, lo, hi, count = [], [], [], []
    for k, t1 in enumerate(ps.theta1_deg):
        if t1 == 0:
            part = ring_survey(ps.n, ps.zeta_max_deg, ps.rings, settle_s=0.05, theta1_deg=0.0,
                               velocity_deg_s=v, acceleration_deg_s2=acc)
        else:
            part = _pass_at_theta1(ps, t1, v, acc)
        base_ring = len(count)
        for p in part.points:
            points.append(Point(index=len(points), ring=p.ring + base_ring, target_deg=p.target_deg,
                                zeta_deg=p.zeta_deg, az_deg=p.az_deg, settle_s=p.settle_s))
        lo += list(part.rings["zeta_lo_deg"])
        hi += list(part.rings["zeta_hi_deg"])
        count += list(part.rings["count"])
    params = {"plan": "study_plan", "label": ps.label, "n": ps.n, "n_rings": ps.rings,
              "zeta_max_deg": ps.zeta_max_deg, "theta1_deg": list(ps.theta1_deg)}
    return Plan(name="study_plan", parameters=params, points=points,
                rings={"zeta_lo_deg": np.array(lo), "zeta_hi_deg": np.array(hi), "count": np.array(count)})


def _pass_at_theta1(ps: PlanSpec, t1: float, v, acc):
    from sail_rig.kinematics import LabParams, joints_for_sun
    from sail_rig.survey import ring_grid
    from sequences.ordering import order_points
    from sequences.plans import Plan, Point

    grid = ring_grid(ps.n, ps.zeta_max_deg, ps.rings)
    reach = grid.zeta >= math.radians(abs(t1)) + 1e-9
    s = grid.sun_vectors[reach]
    joints = np.degrees(joints_for_sun(s, LabParams(), theta1=math.radians(t1)))
    idx = np.flatnonzero(reach)
    pts = [Point(index=j, ring=int(grid.ring[i]), target_deg=tuple(float(x) for x in joints[j]),
                 zeta_deg=float(np.degrees(grid.zeta[i])), az_deg=float(np.degrees(grid.az[i])), settle_s=0.05)
           for j, i in enumerate(idx)]
    counts = np.bincount(grid.ring[reach], minlength=grid.zeta_lo.size)
    return Plan(name="pass", parameters={}, points=order_points(pts, "serpentine", v, acc),
                rings={"zeta_lo_deg": np.degrees(grid.zeta_lo), "zeta_hi_deg": np.degrees(grid.zeta_hi),
                       "count": counts})


def planned_time_s(plan, config=None) -> float:
    """The plan's estimated time (``sail-rig plan``'s estimate) on ``config``'s rig (default: the simulated one)."""
    from sail_rig.config import sim_config
    from sail_rig.session import estimated_duration_s

    return float(estimated_duration_s(plan, config or sim_config()))


@dataclass(frozen=True)
class CalibrationStudy:
    plans: tuple[PlanSpec, ...]
    n_units: int = 20
    seed: int = 0
    method: str = "nlsq"
    field_deg: float = 70.0
    draw_units: bool = True
    timing_config: str | None = None  # rig TOML whose table the planned times are for (None: the simulated one)

    def __post_init__(self):
        if not self.plans:
            raise ValueError("give at least one plan")
        if len(set(self.plans)) != len(self.plans):
            raise ValueError("plans repeat")
        if not (isinstance(self.n_units, int) and self.n_units >= 1):
            raise ValueError(f"units must be >= 1, got {self.n_units}")

    def units(self) -> list[StudyUnit]:
        if not self.draw_units:
            from sim_backends.world import TrueUnit
            u = TrueUnit()
            return [StudyUnit(params=u.params, lab=u.lab, amplitudes=tuple(u.realism.slit_amplitudes),
                              source="the simulator's default unit", simulator_unit=u.as_dict())] * self.n_units
        return study_units(self.seed, self.n_units)

    def task(self, b: int) -> tuple[int, int]:
        return divmod(b, self.n_units)


@dataclass
class UnitOutcome:
    plan: int
    unit: int
    model_rms_deg: float = float("nan")
    model_max_deg: float = float("nan")
    residual_rms_deg: float = float("nan")
    n_used: int = 0
    converged: bool = False
    stderr: np.ndarray = field(default_factory=lambda: np.full(len(PARAM_NAMES), np.nan))
    param_error: np.ndarray = field(default_factory=lambda: np.full(len(PARAM_NAMES), np.nan))
    rig_time_s: float = float("nan")
    wall_s: float = 0.0
    error: str = ""


def survey_and_calibrate(spec: CalibrationStudy, b: int) -> UnitOutcome:
    """Task ``b``: survey unit u with plan k on the in-process simulated rig, calibrate, score."""
    from sail_rig.config import sim_config
    from sail_rig.runfile import read_run
    from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig

    t0 = time.perf_counter()
    k, u = spec.task(b)
    out = UnitOutcome(plan=k, unit=u)
    unit = spec.units()[u]
    truth = unit.true_unit()
    seed = int(np.random.SeedSequence(spec.seed, spawn_key=(STREAM_RIG, k, u)).generate_state(1)[0] % 2**31)
    config = sim_config()
    plan = build_plan(spec.plans[k], config)
    options = RigOptions(seed=seed)
    with tempfile.TemporaryDirectory(prefix="sail-rig-study-") as tmp:
        path = os.path.join(tmp, "survey.h5")
        rig = open_session_rig(config, options, truth=truth.as_dict())
        writer = None
        try:
            bad = plan.preflight(rig.stage.limits(), [a.name for a in rig.config.stage.axes])
            if bad:
                out.error = f"pre-flight: {len(bad)} target(s) outside the software limits ({bad[0]})"
                return out
            writer = create_run(path, rig, plan, options)
            summary = make_engine(rig, plan, writer).run()
            out.rig_time_s = float(summary.modelled_s)
        finally:
            if writer is not None:
                writer.close()
            rig.close()
        run = read_run(path)
        if run.n < plan.n:
            out.error = f"survey recorded {run.n} of {plan.n} points ({summary.state.value}: {summary.message})"
            return out
        try:
            cal = calibrate(run.joints_deg, run.image, method=spec.method, weights=run.weights,
                            name=f"plan {k} unit {u}")
        except CalibrationError as exc:
            out.error = str(exc)
            return out
    err, w = model_error_deg(truth.params, cal.sensor, spec.field_deg)
    ok = np.isfinite(err)
    out.model_rms_deg = float(np.sqrt(np.sum(w[ok] * err[ok] ** 2) / np.sum(w[ok]))) if ok.any() else float("nan")
    out.model_max_deg = float(np.max(err[ok])) if ok.any() else float("nan")
    if not ok.all():
        out.error = f"{int((~ok).sum())} field directions beyond the model's reach"
    out.residual_rms_deg = cal.rms_error_deg
    out.n_used = cal.n_used
    out.converged = bool(cal.converged)
    out.stderr = np.array([cal.stderr[p] for p in PARAM_NAMES])
    out.param_error = cal.vector - params_vector(truth.params, truth.lab)
    out.wall_s = time.perf_counter() - t0
    return out


def measured_noise_deg(plan, method: str, n_max: int = 400, seed: int = 0) -> float:
    """The estimator's rms angle error per sample on the simulator's images of its default
    (nominal) unit at the plan's directions: the measured figure the prediction uses."""
    from sail_rig.kinematics import sun_vector_from_joints
    from sail_rig.optics import angle_between
    from sail_rig.ppe import estimate_batch
    from sim_backends.sensor_physics import SensorPhysics
    from sim_backends.world import TrueUnit

    unit = TrueUnit()
    targets = plan.targets_deg()
    pick = np.linspace(0, len(targets) - 1, min(n_max, len(targets))).astype(int)
    s = sun_vector_from_joints(np.radians(targets[pick]), unit.lab)
    phys = SensorPhysics(unit.params, unit.realism)
    rng = np.random.default_rng(seed)
    img = np.stack([phys.expose(v, rng).image for v in s])
    r = estimate_batch(img, unit.params, method)
    e = angle_between(np.where(r.valid[:, None], r.sun_vector, s), s)[r.valid]
    return float(np.degrees(np.sqrt(np.mean(e**2))))


@dataclass
class CalibrationStudyResult:
    spec: CalibrationStudy
    outcomes: list  # UnitOutcome per task, in task order
    planned_s: np.ndarray  # (plan,)
    n_points: np.ndarray  # (plan,)
    predicted: list  # PredictedAccuracy per plan (measured noise)
    predicted_crlb: list  # PredictedAccuracy per plan (CRLB x efficiency)
    noise_deg: np.ndarray  # (plan,) the measured per-sample figure
    info: RunInfo = field(default_factory=lambda: RunInfo("loop"))
    tasks_done: int | None = None  # tasks that ran (None: all of them)

    @property
    def complete(self) -> bool:
        return self.tasks_done is None or self.tasks_done == len(self.outcomes)

    def status(self) -> str:
        if self.complete:
            return "complete"
        return f"INTERRUPTED: {self.tasks_done} of {len(self.outcomes)} (plan, unit) tasks ran"

    def _grid(self, attr) -> np.ndarray:
        k, u = len(self.spec.plans), self.spec.n_units
        first = getattr(self.outcomes[0], attr)
        shape = (k, u) + np.shape(first)
        out = np.empty(shape, dtype=np.asarray(first).dtype if not isinstance(first, str) else object)
        for o in self.outcomes:
            out[o.plan, o.unit] = getattr(o, attr)
        return out

    @property
    def model_rms(self) -> np.ndarray:
        return self._grid("model_rms_deg")

    def achieved(self):
        m = self.model_rms
        with np.errstate(all="ignore"):
            return np.nanmedian(m, axis=1), np.nanpercentile(m, 90, axis=1)

    @property
    def all_ok(self) -> bool:
        return all(not o.error and math.isfinite(o.model_rms_deg) for o in self.outcomes)

    def table(self) -> str:
        med, p90 = self.achieved()
        lines = ([] if self.complete else [f"{self.status()} (the others are rows marked 'not run')"]) + [
                 f"Calibration study: {self.spec.n_units} unit(s) per plan, peaks by {self.spec.method}; model error "
                 f"= angle from the true s0 of the calibrated sensor model, rms over the {self.spec.field_deg:g} deg "
                 f"field; {self.info.describe()}, {self.info.wall_s:.0f} s; time = `sail-rig plan`'s estimate for """
                 f"{self.spec.timing_config or 'the simulated rig'}",
                 f"  {'plan':38s} {'points':>6s} {'time':>7s} {'median':>8s} {'p90':>8s} {'predicted':>9s} "
                 f"{'ach/pred':>8s} {'(crlb)':>8s} {'err*sqrt(min)':>13s} {'failed':>6s}"]
        for k, ps in enumerate(self.spec.plans):
            mins = self.planned_s[k] / 60
            pred = self.predicted[k].model_rms_deg
            fails = sum(1 for o in self.outcomes if o.plan == k and (o.error or not math.isfinite(o.model_rms_deg)))
            lines.append(f"  {ps.label:38s} {self.n_points[k]:6d} {mins:6.1f}m {med[k]:8.4f} {p90[k]:8.4f} "
                         f"{pred:9.4f} {med[k] / pred:8.2f} {self.predicted_crlb[k].model_rms_deg:8.4f} "
                         f"{med[k] * math.sqrt(mins):13.4f} {fails:6d}")
        lines.append("  (deg; predicted from the per-sample noise measured on the "
                     "simulator's images: " + ", ".join(f"{x:.4f}" for x in self.noise_deg) + " deg)")
        not_run = [o for o in self.outcomes if o.error.startswith("not run")]
        for o in self.outcomes:
            if o.error and not o.error.startswith("not run"):
                lines.append(f"  plan {o.plan} unit {o.unit}: {o.error}")
        if not_run:
            lines.append(f"  {len(not_run)} (plan, unit) task(s) not run: the study was interrupted")
        return "\n".join(lines)

    def to_dataset(self):
        import xarray as xr

        import sail_rig

        spec = self.spec
        med, p90 = self.achieved()
        labels = [p.label for p in spec.plans]
        pred_se = np.array([[p.stderr[n] for n in PARAM_NAMES] for p in self.predicted])
        ds = xr.Dataset(
            {
                "model_rms_error_deg": (("plan", "unit"), self.model_rms),
                "model_max_error_deg": (("plan", "unit"), self._grid("model_max_deg")),
                "calibration_residual_rms_deg": (("plan", "unit"), self._grid("residual_rms_deg")),
                "n_used": (("plan", "unit"), self._grid("n_used")),
                "converged": (("plan", "unit"), self._grid("converged")),
                "rig_time_modelled_s": (("plan", "unit"), self._grid("rig_time_s")),
                "failure": (("plan", "unit"), self._grid("error").astype(object)),
                "stderr_reported": (("plan", "unit", "param"), self._grid("stderr")),
                "param_error": (("plan", "unit", "param"), self._grid("param_error")),
                "model_error_median_deg": (("plan",), med),
                "model_error_p90_deg": (("plan",), p90),
                "predicted_model_rms_deg": (("plan",), [p.model_rms_deg for p in self.predicted]),
                "predicted_model_rms_crlb_deg": (("plan",), [p.model_rms_deg for p in self.predicted_crlb]),
                "predicted_stderr": (("plan", "param"), pred_se),
                "measured_noise_deg": (("plan",), self.noise_deg),
                "planned_time_s": (("plan",), self.planned_s),
                "n_points": (("plan",), self.n_points),
            },
            coords={"plan": ("plan", np.array(labels, dtype=object)), "unit": ("unit", np.arange(spec.n_units)),
                    "param": ("param", np.array(PARAM_NAMES, dtype=object))},
            attrs={"title": "sail-rig calibration study", "sail_rig_version": sail_rig.__version__,
                   "seed": spec.seed, "method": spec.method, "field_deg": spec.field_deg,
                   "units": "the same units for every plan; " + ("drawn with tolerances" if spec.draw_units
                                                                   else "the simulator's default unit"),
                   "model_error": "angle between the true s0 and the calibrated sensor model's s0 for the true "
                                  "noiseless peaks, rms over a ring grid of the field with Eq. 48 weights",
                   "stderr_units": "SI (m, rad, lamp distances)",
                   "planned_time": f"sail-rig plan's estimate for {spec.timing_config or 'the simulated rig'}", "run": self.info.describe(),
                   "status": self.status(),
                   "wall_time_s": self.info.wall_s})
        for k in ds.data_vars:
            if k.endswith("_deg"):
                ds[k].attrs["units"] = "deg"
        return ds


def run_calibration_study(spec: CalibrationStudy, scheduler: str | None = None, n_workers: int | None = None,
                          quiet: bool = False) -> CalibrationStudyResult:
    from sail_rig.config import load_config

    timing = load_config(spec.timing_config) if spec.timing_config else None
    plans = [build_plan(p) for p in spec.plans]
    planned = np.array([planned_time_s(build_plan(ps, timing) if timing else p, timing)
                        for ps, p in zip(spec.plans, plans)])
    noise = np.array([measured_noise_deg(p, spec.method, seed=spec.seed) for p in plans])
    predicted = [predict_for_plan(p, noise=float(s), field_deg=spec.field_deg) for p, s in zip(plans, noise)]
    predicted_crlb = [predict_for_plan(p, field_deg=spec.field_deg) for p in plans]
    if not quiet:
        for ps, pa in zip(spec.plans, predicted):
            print(f"{ps.label}: {pa.lines()[0]}", flush=True)
    n_tasks = len(plans) * spec.n_units
    prog = Progress(n_tasks, lambda b: 1, unit="units", what="tasks", quiet=quiet)
    def result(outcomes, info, done=None):
        return CalibrationStudyResult(spec=spec, outcomes=outcomes, planned_s=planned,
                                      n_points=np.array([p.n for p in plans]), predicted=predicted,
                                      predicted_crlb=predicted_crlb, noise_deg=noise, info=info, tasks_done=done)

    try:
        outcomes, info = run_blocks(survey_and_calibrate, spec, n_tasks, scheduler=scheduler, n_workers=n_workers,
                                    progress=prog)
    except StudyInterrupted as exc:
        done = exc.done
        if done:
            filled = [r if r is not None else UnitOutcome(*spec.task(b), error="not run (study interrupted)")
                      for b, r in enumerate(exc.results)]
            exc.partial = result(filled, exc.info, len(done))
        exc.total, exc.unit = n_tasks, "(plan, unit) tasks"
        raise
    return result(outcomes, info)


def plot_study(res: CalibrationStudyResult, path) -> None:
    """Model error (median, 10-90 % band of the units) and the prediction against planned minutes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    mins = res.planned_s / 60
    m = res.model_rms
    with np.errstate(all="ignore"):
        med, lo, hi = np.nanmedian(m, axis=1), np.nanpercentile(m, 10, axis=1), np.nanpercentile(m, 90, axis=1)
    for k, ps in enumerate(res.spec.plans):
        ax.scatter(np.full(m.shape[1], mins[k]), m[k], s=8, color="0.6", zorder=1)
        ax.errorbar(mins[k], med[k], yerr=[[med[k] - lo[k]], [hi[k] - med[k]]], fmt="o", color="C0", capsize=4,
                    zorder=3, label="achieved: median, 10-90 % of units" if k == 0 else None)
        ax.plot(mins[k], res.predicted[k].model_rms_deg, "D", color="C3", mfc="none", ms=8, zorder=4,
                label="predicted (measured per-sample noise)" if k == 0 else None)
        ax.annotate(ps.label, (mins[k], med[k]), textcoords="offset points", xytext=(6, 6), fontsize=7)
    ax.set_yscale("log")
    ax.set_xlim(0, max(float(np.max(mins)), 1e-3) * 1.25)
    ax.set_xlabel(f"planned survey time (min), {res.spec.timing_config or 'simulated rig'}")
    ax.set_ylabel(f"model error, rms over {res.spec.field_deg:g} deg field (deg)")
    ax.set_title(f"Calibration accuracy per survey plan ({res.spec.n_units} simulated units, {res.spec.method})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
