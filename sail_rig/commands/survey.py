"""``sail-rig survey``: run the ring survey and log every image to an HDF5 run file."""

from __future__ import annotations

import argparse
import hashlib
import math
import signal
import sys
import threading
import time
from pathlib import Path

from sail_rig.cli import UserError

NAME = "survey"
HELP = "Run the 400-point ring survey (or continue one with --resume) and log it to a run file."
DESCRIPTION = """\
Run the ring survey: sun directions in rings about the boresight out to --zeta-max,
each ring's share of the points proportional to its solid angle (Eqs. 48-50). The
plan is checked against the software limits before anything moves. Every sample
(image, measured and commanded joints, telemetry, retries) is written and flushed to
the run file before the next move, so the file can be read while it grows and a
survey stopped by Ctrl-C, a fault or a crash continues with --resume.

  sail-rig survey --sim --out RUN.h5                # simulated rig, modelled time
  sail-rig survey --config RIG.toml --out RUN.h5    # the real rig
  sail-rig survey --config RIG.toml --evaluation --out EVAL.h5
  sail-rig survey --resume RUN.h5                   # continue an interrupted survey

The grid recipe, the run-file layout and the rig configuration: docs/conventions.md.
"""


def add_arguments(p):
    from ._common import input_file, integer, number, output_file, run_file, seed, text_value

    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true",
                     help="the simulated rig (in process, modelled time: a survey takes seconds)")
    src.add_argument("--config", metavar="RIG.toml", type=input_file,
                     help="the rig configuration (docs/conventions.md)")
    src.add_argument("--resume", metavar="RUN.h5", type=run_file,
                     help="continue an interrupted survey: the same plan and rig, from the file")
    p.add_argument("--out", metavar="RUN.h5", type=output_file, help="run file to write (required unless --resume)")
    p.add_argument("--n", type=integer(1, MAX_POINTS), default=400, help="number of points")
    p.add_argument("--zeta-max", type=number(0, 90, lo_open=True, hi_open=True, unit="deg",
                                             why="the sun must be in front of the sensor"),
                   default=70.0, metavar="DEG", help="largest boresight angle, deg")
    p.add_argument("--rings", type=integer(2, MAX_RINGS), default=13,
                   help="number of rings, the first on the boresight")
    p.add_argument("--az-offset", type=number(-1, 1, unit="steps"), default=0.0, metavar="STEPS",
                   help="azimuth offset of every ring in steps of that ring; 0.5 is the evaluation survey")
    p.add_argument("--evaluation", action="store_true",
                   help="the evaluation survey: --az-offset 0.5, points the calibration survey never saw")
    add_plan_arguments(p)
    p.add_argument("--no-overlap", action="store_true",
                   help="read each image before the next move (default: during it, where the sensor holds a frame)")
    p.add_argument("--settle", type=number(0, MAX_SETTLE_S, unit="s"), default=0.05, metavar="S",
                   help="extra settle time, s, after each move is reported done")
    p.add_argument("--note", default="", type=text_value, help="operator's note stored in the run file")
    p.add_argument("--wire", choices=("pty", "tcp"),
                   help="simulated rig: run the real ESP301 and SS-330 drivers against their wire-level "
                        "emulators (default: in process, no wire)")
    p.add_argument("--realtime", action="store_true", help="simulated rig: real time instead of modelled time")
    p.add_argument("--seed", type=seed,
                   help="simulated rig: random seed (default: the configuration's [sim] seed, 1)")
    p.add_argument("--fault-rate", type=number(0, 0.5, hi_open=True), default=0.0, metavar="P",
                   help="with --wire: the share of the emulators' replies dropped or corrupted, e.g. 0.01")
    p.add_argument("--paper-model", action="store_true",
                   help="simulated rig: the paper's model (Table 1 optics, its image and noise, perfect encoders)")
    p.add_argument("--unit-seed", type=seed, default=None, metavar="N",
                   help="simulated rig: draw unit N within the manufacturing tolerances "
                        "(default: the reference unit, the same in every survey)")
    p.add_argument("--home", action="store_true",
                   help="home the axes before the first point (a run recorded after a home can be resumed after a "
                        "power cycle; with --resume after lost positions: re-reference, then continue)")
    p.add_argument("--assume-referenced", action="store_true",
                   help="take the axes as referenced (the operator's word: the table stands where the run's "
                        "positions count from); with --resume after lost positions, continue without homing")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--capture-log", metavar="FILE", help=argparse.SUPPRESS)  # reliability tests: point, sha1


MAX_POINTS = 100_000
MAX_RINGS = 1000
MAX_SETTLE_S = 600.0
# Options --resume checks against the run file: option dest -> name stored in the file (the plan's
# parameters or the rig options).  The run continues as planned; a different value is refused.
RESUME_CHECKED = {"n": "n", "zeta_max": "zeta_max_deg", "rings": "n_rings", "az_offset": "az_offset",
                  "settle": "settle_s", "order": "order", "evaluation": "plan", "wire": "wire",
                  "realtime": "realtime", "seed": "seed", "fault_rate": "fault_rate", "paper_model": "paper_model",
                  "theta1": "theta1_deg", "no_overlap": "overlap_readout", "unit_seed": "unit_seed"}
NOT_WITH_RESUME = ("out", "overwrite", "note")


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_resume_options(args, path, info) -> None:
    """Refuse options typed with --resume that cannot apply or differ from the run file's."""
    from sail_rig.session import resume_conflicts

    from ._common import given

    typed = given(args)
    wrong = [_flag(d) for d in NOT_WITH_RESUME if d in typed]
    if wrong:
        raise UserError(f"{' and '.join(wrong)} cannot be given with --resume: it continues {path} "
                        "as it was started")
    requested = {RESUME_CHECKED[d]: getattr(args, d) for d in RESUME_CHECKED if d in typed}
    if "plan" in requested:
        requested["plan"] = "evaluation_survey" if args.evaluation else "ring_survey"
    if "theta1_deg" in requested:
        requested["theta1_deg"] = theta1_option(args.theta1)
    if "overlap_readout" in requested:
        requested["overlap_readout"] = not args.no_overlap
    differ = resume_conflicts(info, requested)
    if differ:
        back = {v: k for k, v in RESUME_CHECKED.items()}
        parts = [f"{_flag(back[k])} {mine!r} (the file has {theirs!r})" if back[k] != "evaluation"
                 else f"--evaluation (the file's plan is {theirs})" for k, (mine, theirs) in differ.items()]
        raise UserError(f"{path}: {'; '.join(parts)}: --resume continues a run as it was planned; "
                        "drop the option, or start a new run with --out")


def add_plan_arguments(p) -> None:
    """Options of the plan's visiting order (shared with ``sail-rig plan``)."""
    p.add_argument("--order", choices=("tour", "serpentine", "grid"), default="tour",
                   help="visiting order: tour (default: shortest in move time from the table's position), "
                        "serpentine (Z sweeps each ring) or grid")
    p.add_argument("--theta1", default="0", metavar="DEG|free",
                   help="the X axis: held at DEG (default 0), or 'free' for the tour to choose per point")


def theta1_option(text: str):
    """``--theta1``: a number of degrees or "free" (None)."""
    if str(text).strip().lower() == "free":
        return None
    try:
        v = float(text)
    except ValueError:
        raise UserError(f"--theta1 must be a number of degrees or 'free', got {text!r}") from None
    if not math.isfinite(v) or abs(v) >= 90:
        raise UserError(f"--theta1 must be within (-90, 90) deg, got {text}")
    return v


class Progress:
    """Progress bar observer (runs on the engine's event thread).

    The retry and suspension counts are the engine's running totals carried by every
    event, so the bar shows the same figures the summary prints at the end.  ``eta``: a
    ``PlanEta`` (the plan's estimate of what remains, corrected by actual over planned so far).
    """

    def __init__(self, stream=None, quiet: bool = False, eta=None):
        self.stream = stream if stream is not None else sys.stderr  # the stderr of now, not of import time
        self.quiet = quiet
        self.eta = eta
        self.tty = self.stream.isatty()
        self.t0 = time.monotonic()
        self.first_done = None
        self.n_start = 0
        self.retries = 0
        self.suspensions = 0
        self.last_pct = -1
        self._drawn = None  # (retries, suspensions) of the last bar drawn

    def __call__(self, ev) -> None:
        self.retries = getattr(ev, "retries", self.retries)
        self.suspensions = getattr(ev, "suspensions", self.suspensions)
        if ev.kind == "run_started":
            self.t0 = time.monotonic()
            self.n_start = ev.n_done
        elif ev.kind == "notice":
            self._line(ev.data.get("message", ""))
        elif ev.kind in ("suspended", "unsuspended", "fault"):
            msg = ev.data.get("reason") or ev.data.get("message") or ""
            self._line(f"{ev.kind} at point {ev.point}: {msg}" if msg else f"{ev.kind} at point {ev.point}")
        elif ev.kind == "recorded" and not self.quiet:
            self._bar(ev.n_done, ev.n_total)
        elif ev.kind == "run_finished" and not self.quiet and self._drawn != (self.retries, self.suspensions):
            self._bar(ev.n_done, ev.n_total, force=True)  # counts changed after the last point

    def _line(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\033[K")
        self.stream.write(text + "\n")
        self.stream.flush()

    def _bar(self, done: int, total: int, force: bool = False) -> None:
        elapsed = time.monotonic() - self.t0
        this_run = done - self.n_start
        rate = this_run / elapsed if elapsed > 0 else 0.0
        if self.eta is not None:
            eta = self.eta.eta_s(this_run, elapsed)
        else:
            eta = (total - done) / rate if rate > 0 else math.inf
        pct = int(100 * done / total) if total else 100
        width = 30
        fill = int(width * done / total) if total else width
        text = (f"[{'#' * fill}{'.' * (width - fill)}] {done}/{total} {pct:3d}%  {rate:6.1f} pt/s  "
                f"ETA {_fmt(eta)}  retries {self.retries}  suspensions {self.suspensions}")
        if self.tty:
            self.stream.write("\r" + text)
            self.stream.flush()
        elif force or pct // 10 != self.last_pct // 10 or done == total:
            self.stream.write(text + "\n")
            self.stream.flush()
        self.last_pct = pct
        self._drawn = (self.retries, self.suspensions)


class CaptureLog:
    """Appends ``point sha1(image)`` for every recorded sample (for the kill -9 reliability checks)."""

    def __init__(self, path):
        self.f = open(path, "a", buffering=1)

    def __call__(self, ev) -> None:
        if ev.kind == "recorded":
            self.f.write(f"{ev.point} {image_digest(ev.data['image'])}\n")
            self.f.flush()


def image_digest(image) -> str:
    import numpy as np

    return hashlib.sha1(np.ascontiguousarray(image, dtype=np.uint16).tobytes()).hexdigest()


def _fmt(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--"
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _print_prediction(plan) -> None:
    """What a calibration from this plan should give (sail_rig.predicted_accuracy); never stops a survey."""
    try:
        from sail_rig.predicted_accuracy import predict_for_plan

        for line in predict_for_plan(plan).lines():
            print(line)
    except Exception as exc:  # noqa: BLE001 - a forecast is advice, the survey is the job
        print(f"predicted calibration: not available ({type(exc).__name__}: {exc})")


def _new_run(args):
    """(rig, plan, options, path, lock) of a new run: options checked, the file's writer lock held."""
    from sail_rig.config import load_config, sim_config
    from sail_rig.rig import axis_speeds
    from sail_rig.runlock import WriterLock
    from sail_rig.session import RigOptions, open_session_rig, survey_plan
    from sequences.plans import ring_survey

    if not args.out:
        raise UserError("--out RUN.h5 is required (the run file to write)")
    path = Path(args.out)
    if path.exists() and not args.overwrite:
        raise UserError(f"{path} exists already: continue it with --resume {path}, or give --overwrite")
    config = sim_config() if args.sim else load_config(args.config)
    if args.rings > args.n:
        raise UserError(f"--rings {args.rings} is more than --n {args.n} points: every ring needs at least one")
    if (args.wire or args.realtime or args.paper_model or args.unit_seed is not None) \
            and config.sensor.driver != "sim":
        raise UserError("--wire, --realtime, --paper-model and --unit-seed are for the simulated rig")
    if args.fault_rate and not args.wire:
        raise UserError("--fault-rate injects faults on the wire: give --wire pty or --wire tcp")
    options = RigOptions(wire=args.wire, realtime=args.realtime, seed=args.seed, paper_model=args.paper_model,
                         fault_rate=args.fault_rate, unit_seed=args.unit_seed)
    theta1 = theta1_option(args.theta1)
    v, acc = axis_speeds(config)
    try:  # every value was checked above; this refuses a combination before anything is touched
        ring_survey(n=args.n, zeta_max_deg=args.zeta_max, n_rings=args.rings, az_offset=args.az_offset,
                    settle_s=args.settle, order="grid", velocity_deg_s=v, acceleration_deg_s2=acc,
                    theta1_deg=theta1)
    except ValueError as exc:
        raise UserError(f"cannot plan this survey: {exc}") from None
    lock = WriterLock.acquire(path, "survey")  # refused while another process writes the file
    rig = None
    try:
        rig = open_session_rig(config, options)
        # the tour starts from where the table is, within its limits (the window plans the same way)
        plan = survey_plan(rig, n=args.n, zeta_max_deg=args.zeta_max, n_rings=args.rings, az_offset=args.az_offset,
                           settle_s=args.settle, order=args.order, theta1_deg=theta1,
                           overlap_readout=not args.no_overlap, evaluation=args.evaluation)
        return rig, plan, options, path, lock
    except BaseException:
        if rig is not None:
            rig.close()
        lock.release()
        raise


def run(args) -> int:
    from sail_rig.runfile import RunWriter, recover
    from sail_rig.runlock import WriterLock
    from sail_rig.session import Session, create_run, make_engine, open_session_rig, plan_estimate, read_resume_info
    from sequences.engine import State
    from sequences.estimate import PlanEta

    lock = None
    rig = None
    writer = None
    try:
        if args.resume:
            path = Path(args.resume)
            # The writer lock first: a file another process writes is refused before the rig is touched.
            lock = WriterLock.acquire(path, "survey")
            info = read_resume_info(path)
            check_resume_options(args, path, info)
            config, options, plan, truth = info.config, info.options, info.plan, info.truth
            if info.n_recorded >= plan.n:
                recover(path, lock=lock)  # a run killed after its last point: leave it clean
                print(f"{path}: all {plan.n} points are recorded already; nothing to do")
                lock.release()
                return 0
            rig = open_session_rig(config, options, truth, not_before=info.last_time)
            writer = RunWriter.reopen(path, lock=lock)
            print(f"resuming {path}: {writer.n_samples} of {plan.n} points recorded")
        else:
            rig, plan, options, path, lock = _new_run(args)
    except BaseException:
        if writer is not None:
            writer.close()
        elif lock is not None:
            lock.release()
        if rig is not None:
            rig.close()
        raise
    try:
        resume_plan = _preflight(args, rig, path, info if args.resume else None, writer is None)
        bad = plan.preflight(rig.stage.limits(), [a.name for a in rig.config.stage.axes])
        if bad:
            lines = "\n  ".join(str(b) for b in bad[:20])
            more = f"\n  ... and {len(bad) - 20} more" if len(bad) > 20 else ""
            raise UserError(f"pre-flight check: {len(bad)} target(s) outside the software limits, "
                            f"nothing moved:\n  {lines}{more}")
        _reference(args, rig, resume_plan, writer)
        if writer is None:
            writer = create_run(path, rig, plan, options, note=args.note, overwrite=args.overwrite, lock=lock)
    except BaseException:
        if writer is not None:
            writer.close()
        else:
            lock.release()
        rig.close()
        raise

    try:
        here = [float(x) for x in rig.stage.actual_deg()]
    except Exception:  # the estimate is advice: fall back to the plan's start
        here = None
    est = plan_estimate(plan, rig.config, options, recorded=writer.recorded_points(), start_deg=here)
    print(f"rig: {rig.description}")
    order = plan.parameters.get("order", "?")
    print(f"plan: {plan.name}, {plan.n} points to {plan.parameters.get('zeta_max_deg', 0):g} deg, order {order}; "
          f"estimated duration on the real rig {_fmt(est.total_s)} for {est.n} points "
          f"(moves {_fmt(est.motion_s)})")
    _print_prediction(plan)
    progress = Progress(quiet=args.quiet, eta=PlanEta(est))
    observers = [progress]
    if args.capture_log:
        observers.append(CaptureLog(args.capture_log))
    engine = make_engine(rig, plan, writer, observers=observers)
    session = Session(rig, plan, writer, engine, path, options)
    result: dict = {}
    finished = threading.Event()

    def work():
        try:
            result["summary"] = engine.run()
        except BaseException as exc:  # reported below; the engine stopped the stage
            result["error"] = exc
        finally:
            finished.set()

    old_term = signal.signal(signal.SIGTERM, lambda *_: engine.abort())
    worker = threading.Thread(target=work, name="survey", daemon=True)
    worker.start()
    interrupted = False
    # Wait on an Event, not Thread.join: a join interrupted by Ctrl-C can leave the thread
    # looking finished to later joins (CPython 3.11), and the summary would be missing.
    try:
        while not finished.wait(0.2):
            pass
    except KeyboardInterrupt:
        interrupted = True
        engine.abort()
        if not finished.wait(60):
            print("the survey did not stop within 60 s of the abort; the stage was told to abort",
                  file=sys.stderr)
    finally:
        signal.signal(signal.SIGTERM, old_term)
        lost = _note_lost_positions(result.get("summary"), writer, engine)
        session.close()
    if progress.tty and not args.quiet:
        sys.stderr.write("\n")
    if "error" in result:
        raise result["error"]
    if "summary" not in result:
        print(f"interrupted; continue with:  sail-rig survey --resume {path}")
        return 130
    s = result["summary"]
    print(f"{s.state.value}: {s.n_recorded}/{s.n_total} points recorded in {path} on the {rig.kind} "
          f"({s.n_this_run} this run, {_fmt(s.elapsed_s)} wall, {_fmt(s.modelled_s)} rig time, "
          f"{s.retries} retries, {s.suspensions} suspensions)")
    if s.state is not State.FINISHED:
        if s.message:
            print(f"reason: {s.message}")
        if lost:
            print(f"the run file is consistent and says the stage lost its positions; home the axes and continue "
                  f"with:  sail-rig survey --resume {path} --home")
        else:
            print(f"the run file is consistent; continue with:  sail-rig survey --resume {path}")
        return 130 if interrupted else 1
    return 0


def _stage_cmd(config) -> str:
    return f"sail-rig stage --config {config.path}" if config.path else "sail-rig stage --config RIG.toml"


def _preflight(args, rig, path, info, new_run: bool):
    """The checks of ``sail-rig check`` before anything moves (the sensor answers, the stage is ready),
    and, for --resume, how the run can go on without moving on lost positions."""
    from drivers.errors import DeviceError
    from sail_rig.preflight import check_rig
    from sail_rig.reference import ReferenceRefused, plan_resume

    resume_plan = None
    if info is not None:
        try:
            resume_plan = plan_resume(rig.stage, info.attrs, info.n_recorded, home=args.home,
                                      assume=args.assume_referenced, path=path, stage_cmd=_stage_cmd(rig.config))
        except ReferenceRefused as exc:
            raise UserError(str(exc)) from None
        except DeviceError as exc:
            raise UserError(f"pre-flight: {exc}") from None
    referencing = args.home or args.assume_referenced or (resume_plan is not None and resume_plan.action != "continue")
    checks = check_rig(rig, referencing=referencing)
    failed = [c for c in checks if c.failed]
    for c in checks:
        if c.status in ("warn", "FAIL"):
            print(f"pre-flight {c.line()}")
    if not failed:
        n_ok = sum(c.status == "ok" for c in checks)
        n_warn = sum(c.status == "warn" for c in checks)
        ident = {c.device: c.detail for c in checks if c.name == "identity"}
        print(f"pre-flight: {n_ok} checks passed" + (f", {n_warn} warning{'s' if n_warn > 1 else ''}" if n_warn else "")
              + f" (stage {ident.get('stage', '?')}; sensor {ident.get('sensor', '?')}; `sail-rig check` lists them)")
    if failed:
        where = "no run file written" if new_run else f"{path} unchanged"
        raise UserError(f"pre-flight: {len(failed)} check{'s' if len(failed) > 1 else ''} failed "
                        f"({'; '.join(f'{c.device} {c.name}' for c in failed)}): nothing moved, {where}")
    return resume_plan


def _reference(args, rig, resume_plan, writer) -> None:
    """Home, or take the axes as referenced, as the options and the run file ask (after the checks)."""
    from sail_rig.reference import rereference

    action = resume_plan.action if resume_plan is not None else (
        "assume" if args.assume_referenced else "home" if args.home else "continue")
    rereference(rig, action, resume_plan.why if resume_plan is not None else "", writer,
                say=lambda text: print(text, flush=True))


def _note_lost_positions(summary, writer, engine) -> bool:
    """A run stopped because the controller lost its positions: say so in the run file (--resume reads it)."""
    from sail_rig.session import note_lost_positions

    return note_lost_positions(summary, writer, engine)
