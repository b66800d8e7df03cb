"""The window's background threads and the one place they hand data to the GUI thread.

Nothing here touches a widget.  Background threads (the engine's dispatcher,
the rig monitor, the analysis thread, stage commands) only *stash* the latest
data in a ``Hub`` or append to its thread-safe deques; a QTimer on the GUI
thread reads the hub and redraws.  A fast sensor therefore can never flood the
Qt event queue: whatever arrives between two ticks collapses into one redraw.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass

import numpy as np

from sail_rig.errors import UserError

from .analysis import Analysis, Estimator
from .wording import describe_error, plain

log = logging.getLogger("sail_rig.gui")


@dataclass(frozen=True)
class Message:
    time: float
    level: str  # "info", "retry", "warning", "fault"
    text: str


class Hub:
    """Latest data from every background thread, read by the GUI timer."""

    def __init__(self, max_messages: int = 5000):
        self.messages: collections.deque[Message] = collections.deque(maxlen=max_messages)
        self.events: collections.deque = collections.deque(maxlen=100000)
        self.joints_deg: np.ndarray | None = None
        self.joints_time = 0.0
        self.moving = False
        self.motor_states: tuple | None = None  # drivers.stage.MotorState per axis, when the stage reports it
        self.motor_time = 0.0
        self.analysis: Analysis | None = None  # latest estimated image
        self.point_results: collections.deque[Analysis] = collections.deque()  # every recorded point
        self._seq = 0
        self._lock = threading.Lock()

    def message(self, level: str, text: str) -> None:
        self.messages.append(Message(time.time(), level, text))
        (log.warning if level in ("fault", "warning") else log.info)("%s: %s", level, text)

    def set_analysis(self, a: Analysis) -> None:
        with self._lock:
            self._seq += 1
            a.seq = self._seq
            self.analysis = a
            if a.point is not None:
                self.point_results.append(a)

    def engine_observer(self, ev) -> None:
        """An Engine observer: runs on the engine's dispatcher thread, only stashes."""
        self.events.append(ev)


class AnalysisThread:
    """Estimates frames off the GUI thread: every recorded survey point, the latest live frame."""

    def __init__(self, hub: Hub, estimator: Estimator):
        self.hub = hub
        self.estimator = estimator
        self._cond = threading.Condition()
        self._points: collections.deque = collections.deque()
        self._live = None
        self._stop = False
        self.busy = False  # estimating a job now
        self.busy_s = 0.0
        self._thread = threading.Thread(target=self._loop, name="gui-analysis", daemon=True)
        self._thread.start()

    def submit(self, image, joints_deg=None, truth=None, point=None, exposure=float("nan"),
               sample: int | None = None) -> None:
        with self._cond:
            if point is None:
                self._live = (image, joints_deg, truth, None, exposure, None)
            else:
                self._points.append((image, joints_deg, truth, point, exposure, sample))
            self._cond.notify()

    @property
    def backlog(self) -> int:
        return len(self._points)

    @property
    def idle(self) -> bool:
        """No survey point waiting or being estimated (its result, if any, is in the hub already)."""
        with self._cond:
            return not self._points and not self.busy

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._stop and not self._points and self._live is None:
                    self._cond.wait()
                if self._stop:
                    return
                if self._points:
                    job = self._points.popleft()
                    # the model curve only for the frame the operator will see
                    with_model = not self._points
                else:
                    job, self._live = self._live, None
                    with_model = True
                self.busy = job[3] is not None  # a survey point (live frames never end)
            t0 = time.perf_counter()
            try:
                image, joints, truth, point, exposure, sample = job
                a = self.estimator.analyse(image, joints, truth, point, with_model=with_model, exposure=exposure,
                                           sample=sample)
            except Exception as exc:
                self.hub.message("warning", f"estimation failed: {exc}")
                log.exception("estimation failed")
            else:
                self.hub.set_analysis(a)
            finally:
                self.busy = False
            self.busy_s += time.perf_counter() - t0

    def close(self, timeout: float = 5.0) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout)


class RigMonitor:
    """Polls the joint angles, and captures live frames while no survey runs."""

    def __init__(self, rig, hub: Hub, analysis: AnalysisThread, poll_s: float = 0.05,
                 live_period_s: float = 0.1, motor_period_s: float = 1.0):
        self.rig = rig
        self.motor_period_s = motor_period_s  # motor state (on/off, reference, alarms): one controller read
        self._last_motor = -1e9
        self.motor_now = threading.Event()  # set after a command: read the motor state at once
        self.hub = hub
        self.analysis = analysis
        self.poll_s = poll_s
        self.live_period_s = live_period_s
        self.live = threading.Event()  # capture live frames
        self.live.set()
        self.sensor_lock = threading.Lock()  # held during a live capture; a survey takes it to start
        self._stop = threading.Event()
        self._last_capture = 0.0
        self._errors: dict[str, float] = {}
        self.captures = 0
        self._thread = threading.Thread(target=self._loop, name="gui-rig-monitor", daemon=True)
        self._thread.start()

    def _report(self, what: str, exc: BaseException) -> None:
        now = time.monotonic()
        if now - self._errors.get(what, -1e9) > 5.0:  # at most one message per 5 s per source
            self._errors[what] = now
            self.hub.message("fault", f"{what}: {plain(str(exc))}")
            log.warning("%s: %r", what, exc)

    def _truth(self, frame, joints):
        world = getattr(self.rig, "world", None)
        if world is None:
            return None
        t = self.rig.truth(frame)
        return None if t is None else t.get("sun_vector")

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.hub.joints_deg = np.asarray(self.rig.stage.actual_deg(), dtype=float)
                self.hub.joints_time = time.time()
                busy = getattr(self.rig.stage, "busy", None)
                self.hub.moving = bool(busy()) if callable(busy) else False
            except Exception as exc:
                self._report("stage", exc)
            now = time.monotonic()
            read_motors = getattr(self.rig.stage, "motor_state", None)
            if callable(read_motors) and (self.motor_now.is_set() or now - self._last_motor >= self.motor_period_s):
                self.motor_now.clear()
                self._last_motor = now
                try:
                    self.hub.motor_states = tuple(read_motors())
                    self.hub.motor_time = time.time()
                except Exception as exc:
                    self._report("motor state", exc)
            if self.live.is_set() and now - self._last_capture >= self.live_period_s:
                if self.sensor_lock.acquire(blocking=False):
                    try:
                        if self.live.is_set():
                            self._last_capture = now
                            frame = self.rig.sensor.capture()
                            self.captures += 1
                            joints = self.hub.joints_deg
                            self.analysis.submit(frame.image, joints, self._truth(frame, joints),
                                                 exposure=getattr(frame, "exposure", float("nan")))
                    except Exception as exc:
                        self._report("sensor", exc)
                        self._last_capture = now + 1.0  # back off
                    finally:
                        self.sensor_lock.release()
            wait = self.poll_s
            if self.live.is_set():  # next capture as soon as it is due: the sensor sets the rate
                wait = max(0.0, min(wait, self._last_capture + self.live_period_s - time.monotonic()))
            self._stop.wait(wait)

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)


# ------------------------------------------------------------------------- survey
class SurveySetupError(UserError):
    pass


class StartRefused(UserError):
    """A survey or resume that did not start (nothing moved): why, in the window's words, and the
    pre-flight checks behind it (``sail_rig.preflight.Check``), if any."""

    def __init__(self, text: str, checks=()):
        super().__init__(text)
        self.checks = list(checks)


class NeedsDecision(Exception):
    """A resume that can go on only once the operator has chosen: ``kind`` "reopen" (the run was
    recorded on another simulated rig) or "reference" (positions may be lost; ``frame`` what the
    run's positions count from, ``why`` what was found)."""

    def __init__(self, kind: str, text: str, *, why: str = "", frame: str = "", n_recorded: int = 0):
        super().__init__(text)
        self.kind = kind
        self.why = why
        self.frame = frame
        self.n_recorded = n_recorded


@dataclass
class Prepared:
    """A survey ready to run: what the window shows before the first move."""

    plan: object
    engine: object
    writer: object
    path: str
    n_recorded: int = 0
    recorded: tuple = ()
    estimate: object = None  # sequences.estimate.Estimate of the points to do, from where the table stands
    rig: object = None  # the rig it runs on (another than the window's when the resume reopened one)
    options: object = None
    resumed: bool = False
    checks: tuple = ()
    start_deg: object = None  # where the table stood when the estimate was made
    prior_run: object = None  # a resumed run's samples, read before its writer reopened the file


def _limit_refusal(rig, plan, where: str) -> None:
    names = [a.name for a in rig.config.stage.axes]
    bad = plan.preflight(rig.stage.limits(), names)
    if bad:
        more = f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""
        raise StartRefused(f"{len(bad)} survey target(s) are outside the software limits: "
                           + "; ".join(map(str, bad[:3])) + more + f"; nothing moved, {where}")


def _checks_or_refuse(rig, hub: Hub, referencing: bool, where: str) -> list:
    """``sail_rig.preflight.check_rig`` (the checks of ``sail-rig check`` and ``survey``): warnings told,
    failures refuse the start (nothing moved)."""
    from sail_rig.preflight import check_rig

    from .wording import check_text

    checks = check_rig(rig, referencing=referencing)
    failed = [c for c in checks if c.failed]
    for c in checks:
        if c.status == "warn":
            hub.message("warning", f"pre-flight: {check_text(c)}")
    if failed:
        for c in failed:
            hub.message("fault", f"pre-flight failed: {check_text(c)}")
        raise StartRefused(f"{len(failed)} pre-flight check{'s' if len(failed) > 1 else ''} failed "
                           f"({'; '.join(f'{c.device} {c.name}' for c in failed)}): nothing moved, {where}", checks)
    n_ok = sum(c.status == "ok" for c in checks)
    n_warn = sum(c.status == "warn" for c in checks)
    hub.message("info", f"pre-flight: {n_ok} checks passed" + (f", {n_warn} warning{'s' if n_warn > 1 else ''}"
                                                              if n_warn else ""))
    return checks


WINDOW_WORDS = {"home": "Home and resume", "assume": "Assume referenced, the operator's word"}


def prepare_survey(rig, path, values: dict, *, hub: Hub, planner, observers=(), note: str = "", options=None,
                   home_first: bool = False):
    """What Start does before the first move, off the GUI thread (returns ``prepare(runner)`` for a
    ``SurveyRunner``): the pre-flight checks of ``sail-rig survey`` (``preflight.check_rig``), a home
    if asked, the plan from where the table stands within its limits (``session.ring_plan``, the
    survey command's, in the planner's process), the limit check, the run file and the engine.
    """
    from sail_rig.reference import rereference
    from sail_rig.session import create_run, make_engine, options_of, plan_estimate, plan_inputs

    if options is None:
        options = options_of(rig)  # stored for a resume: the same world again

    def prepare(runner: "SurveyRunner") -> Prepared:
        where = "no run file written"
        runner.phase = "checking"
        checks = _checks_or_refuse(rig, hub, home_first, where)
        runner.check_abort(where)
        if home_first:
            runner.phase = "homing"
            rereference(rig, "home", say=lambda t: hub.message("info", t), words={"home": "home first"})
            runner.check_abort(where)
        runner.phase = "planning"
        start, limits = plan_inputs(rig)
        try:
            plan = planner.plan(rig.config, start, limits, values)
        except ValueError as exc:
            raise StartRefused(f"this survey cannot be planned: {exc}") from None
        runner.check_abort(where)
        _limit_refusal(rig, plan, where)
        writer = create_run(path, rig, plan, options, note=note)
        try:
            engine = make_engine(rig, plan, writer, observers=list(observers))
            est = plan_estimate(plan, rig.config, options, start_deg=start)
        except BaseException:
            writer.close()
            raise
        return Prepared(plan, engine, writer, str(path), estimate=est, rig=rig, options=options, checks=tuple(checks),
                        start_deg=start)
    return prepare


def rig_switch(info, rig) -> str:
    """Why the window cannot reopen the rig a run file names ("" when it can: both simulated).

    ``sail-rig survey --resume`` opens the rig the file names.  The window does so only in place of
    a simulated rig and for a simulated one: it never opens real devices on its own (a table would
    move under a window started for a simulation), and never closes the real rig it was started
    with (its motors, reference and stage memory belong to the devices it drives).
    """
    recorded_sim = info.config.sensor.driver == "sim"
    st = info.config.stage
    where = f"{st.driver} stage on {st.port}" if st.port else f"{st.driver} stage"
    if recorded_sim and rig.simulated:
        return ""
    if not recorded_sim and rig.simulated:
        return (f"it was recorded on the real rig ({where}); this window runs a simulated rig and does not "
                "open real devices by itself (the table would move under a window started for a simulation): "
                "start the window with that rig's configuration file to continue it")
    if recorded_sim:
        return ("it was recorded on a simulated rig, and this window drives the real rig: it does not put a "
                "simulation in place of the devices it was started with; continue it in a window on the "
                "simulated rig, or from the command line")
    return ("this window does not reopen a real rig: the devices it drives (their motors, reference and the "
            "stage's memory) are the ones it was started with; start a window with the rig file the run was "
            "recorded with to continue it")


def prepare_resume(rig, path, *, hub: Hub, observers=(), reference: str | None = None, reopen: bool = False):
    """What Resume does before the first move (``prepare(runner)`` for a ``SurveyRunner``), as
    ``sail-rig survey --resume`` does it: the writer lock first (a run another process writes is
    refused), the plan and rig from the file, ``reference.plan_resume`` (never a move on positions
    that may be lost: ``NeedsDecision`` asks the operator to home or to assume referenced), the
    pre-flight checks, the home or the operator's word, ``RunWriter.reopen``, the engine.

    A run recorded on another simulated rig or unit is continued on that rig, reopened as the file
    says (``reopen``, after the operator agreed: ``NeedsDecision("reopen")`` first); a real rig is
    never swapped (``rig_switch`` says why).
    """
    from pathlib import Path

    from sail_rig.reference import ReferenceRefused, plan_resume, rereference
    from sail_rig.runfile import RunWriter
    from sail_rig.runlock import WriterLock
    from sail_rig.session import (continue_clock_after, make_engine, open_session_rig, plan_estimate,
                                  read_resume_info, resume_mismatch)

    from .runs import describe_run

    path = Path(path)

    def prepare(runner: "SurveyRunner") -> Prepared:
        runner.phase = "checking"
        where = f"{path.name} unchanged"
        # The writer lock first, as the survey command does: a run another process writes is refused
        # (RunFileLocked, naming it) before anything is read or moved.
        lock = WriterLock.acquire(path, "resume in the window")
        writer = None
        target = rig
        try:
            info = read_resume_info(path)
            if info.n_recorded >= info.plan.n:
                raise StartRefused(f"{path.name}: all {info.plan.n} points are recorded already; nothing to resume")
            try:
                sensor_id = rig.sensor.identify()
            except Exception:
                sensor_id = None
            why = resume_mismatch(info, rig, sensor_id, describe_run(path).sensor_id)
            options = runner.options
            if why:
                cannot = rig_switch(info, rig)
                if cannot:
                    raise StartRefused(f"{path.name} cannot be continued here: {why}; {cannot}")
                if not reopen:
                    raise NeedsDecision("reopen", f"{path.name} {why}.", n_recorded=info.n_recorded)
                hub.message("info", f"opening the simulated rig {path.name} was recorded on ({why})")
                target = open_session_rig(info.config, info.options, info.truth, not_before=info.last_time)
                options = info.options
            try:
                rp = plan_resume(target.stage, info.attrs, info.n_recorded, home=reference == "home",
                                 assume=reference == "assume", path=path.name)
            except ReferenceRefused as exc:
                raise NeedsDecision("reference", str(exc), why=exc.why, frame=exc.frame,
                                    n_recorded=info.n_recorded) from None
            runner.check_abort(where)
            checks = _checks_or_refuse(target, hub, rp.action != "continue", where)
            _limit_refusal(target, info.plan, where)
            runner.check_abort(where)
            writer = RunWriter.reopen(path, lock=lock)
            if rp.action == "home":
                runner.phase = "homing"
            rereference(target, rp.action, rp.why, writer, say=lambda t: hub.message("info", t), words=WINDOW_WORDS)
            runner.check_abort(where)
            if info.last_time is not None:
                continue_clock_after(target, info.last_time)  # a modelled clock never runs behind the file's times
            recorded = tuple(int(p) for p in writer.recorded_points())
            engine = make_engine(target, info.plan, writer, observers=list(observers))
            try:
                here = [float(x) for x in target.stage.actual_deg()]
            except Exception:  # the estimate is advice
                here = None
            est = plan_estimate(info.plan, target.config, options, recorded=recorded, start_deg=here)
        except BaseException:
            if writer is not None:
                writer.close()
            else:
                lock.release()
            if target is not rig:
                target.close()
            raise
        return Prepared(info.plan, engine, writer, str(path), n_recorded=writer.n_samples, recorded=recorded,
                        estimate=est, rig=target, options=options, resumed=True, checks=tuple(checks),
                        start_deg=here, prior_run=info.run)
    return prepare


class SurveyRunner:
    """Prepares a survey (checks, plan, run file: ``prepare(runner)`` returns a ``Prepared``), waits
    for the window to show it (``go``), runs its Engine, and closes its run file when the run ends;
    all on one worker thread.  ``refused`` / ``decision`` say why it did not start."""

    def __init__(self, hub: Hub, monitor: RigMonitor | None = None, *, prepare=None, engine=None, writer=None,
                 options=None, stage=None):
        self.prepare_fn = prepare
        self.engine = engine
        self.writer = writer
        self.hub = hub
        self.monitor = monitor
        self.options = options
        self.stage = stage  # what abort/stop act on before the engine exists (a home in progress)
        self.prepared: Prepared | None = None
        self.phase = "checking" if prepare is not None else "running"
        self.refused: StartRefused | None = None
        self.decision: NeedsDecision | None = None
        self.summary = None
        self.error: BaseException | None = None
        self.started = time.monotonic()
        self.finished = threading.Event()
        self.go = threading.Event() if prepare is not None else None  # the window has shown the plan
        self._abort = threading.Event()
        self._pause = False
        self._thread = threading.Thread(target=self._run, name="gui-survey-start" if prepare else "gui-survey",
                                        daemon=True)

    def start(self) -> "SurveyRunner":
        if self.monitor is not None:
            self.monitor.live.clear()  # live capture stops; the sensor is the survey's
        self._thread.start()
        return self

    def check_abort(self, where: str) -> None:
        if self._abort.is_set():
            raise StartRefused(f"aborted before the first move: nothing moved, {where}")

    def _prepare(self) -> bool:
        try:
            self.prepared = self.prepare_fn(self)
        except StartRefused as exc:
            self.refused = exc
        except NeedsDecision as exc:
            self.decision = exc
        except BaseException as exc:  # a device or file error: one plain line, nothing moved
            self.refused = StartRefused(describe_error(exc))
            log.info("survey not started", exc_info=True)
        if self.prepared is None:
            return False
        self.engine, self.writer = self.prepared.engine, self.prepared.writer
        if self.prepared.rig is not None:
            self.stage = self.prepared.rig.stage
        if self._pause:
            self.engine.pause()
        self.phase = "ready"
        while not self.go.wait(0.02):  # the window puts the plan on the sky map first
            if self._abort.is_set():
                self.refused = StartRefused("aborted before the first move: nothing moved")
                return False
        return not self._abort.is_set()

    def _run(self) -> None:
        try:
            if self.monitor is not None:
                with self.monitor.sensor_lock:  # wait for a live capture in flight
                    pass
            if self.prepare_fn is not None and not self._prepare():
                return
            if self.engine.abort_requested:
                return
            threading.current_thread().name = "gui-survey"
            self.phase = "running"
            self.summary = self.engine.run()
            from sail_rig.session import note_lost_positions

            note_lost_positions(self.summary, self.writer, self.engine)  # a resume reads it
        except BaseException as exc:  # the engine reports faults as events; this is the last resort
            self.error = exc
            self.hub.message("fault", f"survey stopped: {describe_error(exc)}")
            log.exception("survey runner")
        finally:
            self.phase = "ended"
            try:
                if self.writer is not None:
                    self.writer.close()
            except Exception as exc:
                self.hub.message("fault", f"closing the run file failed: {exc}")
            if self.monitor is not None:
                self.monitor.live.set()
            self.finished.set()

    @property
    def running(self) -> bool:
        return not self.finished.is_set()

    def pause(self) -> None:
        self._pause = True
        if self.engine is not None:
            self.engine.pause()

    def resume(self) -> None:
        self._pause = False
        if self.engine is not None:
            self.engine.resume()

    def hold(self) -> None:
        """Stop the table; a survey holds (before the first move: a home in progress is stopped)."""
        if self.engine is not None:
            self.engine.hold()
        elif self.stage is not None:
            self.stage.stop()

    def request_abort(self) -> None:
        """Mark the run aborted at once (the engine stops at its next step even if a stage call hangs)."""
        self._abort.set()
        if self.engine is not None:
            self.engine._abort.set()

    def abort(self) -> None:
        self._abort.set()
        if self.engine is not None:
            self.engine.abort()
        elif self.stage is not None:
            self.stage.abort()

    def join(self, timeout: float | None = None) -> bool:
        if self._thread.is_alive():
            self._thread.join(timeout)
        return self.finished.is_set() or not self._thread.is_alive()


def run_in_thread(fn, *args, name: str = "gui-command") -> threading.Thread:
    t = threading.Thread(target=fn, args=args, name=name, daemon=True)
    t.start()
    return t
