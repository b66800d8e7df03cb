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


def build_survey(rig, plan, out_path, observers=(), note: str = "", overwrite: bool = False, options=None):
    """Run file + Engine for ``plan`` on ``rig``, through the lead's ``sail_rig.session`` (the same
    wiring as ``sail-rig survey``, so ``sail-rig survey --resume`` continues a run the window started).

    ``options``: the ``RigOptions`` the rig was opened with (stored for ``--resume``).  Raises
    ``SurveySetupError`` for targets outside the software limits (nothing written, nothing moved).
    """
    from sail_rig.session import RigOptions, create_run, make_engine

    _preflight(rig, plan)
    if options is None:
        world = getattr(rig, "world", None)
        options = RigOptions(realtime=bool(world is not None and world.realtime))
    writer = create_run(out_path, rig, plan, options, note=note, overwrite=overwrite)
    try:
        engine = make_engine(rig, plan, writer, observers=list(observers))
    except BaseException:
        writer.close()
        raise
    return engine, writer


def _preflight(rig, plan) -> None:
    names = [a.name for a in rig.config.stage.axes]
    bad = plan.preflight(rig.stage.limits(), names)
    if bad:
        more = f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""
        raise SurveySetupError(f"{len(bad)} survey target(s) are outside the software limits, nothing "
                               "moved: " + "; ".join(map(str, bad[:3])) + more)


def build_resume(rig, path, observers=()):
    """Continue an interrupted run on the window's rig, as ``sail-rig survey --resume`` does
    (``sail_rig.session``: the plan rebuilt from the file, ``RunWriter.reopen``, the same engine).

    Returns (Resumed, engine, writer).  Raises ``SurveySetupError`` (in plain words) when the run is
    complete, or was recorded on another rig or simulated unit than this window's.
    """
    from pathlib import Path

    from sail_rig.runfile import RunWriter
    from sail_rig.runlock import WriterLock
    from sail_rig.session import continue_clock_after, make_engine, read_resume_info, resume_mismatch

    from .runs import describe_run

    path = Path(path)
    # The writer lock first, as the survey command does: a run another process writes is refused
    # (RunFileLocked, naming it) before anything is read or moved.
    lock = WriterLock.acquire(path, "resume in the window")
    try:
        info = read_resume_info(path)
        if info.n_recorded >= info.plan.n:
            raise SurveySetupError(f"{path.name}: all {info.plan.n} points are recorded already; nothing to resume")
        try:
            sensor_id = rig.sensor.identify()
        except Exception:
            sensor_id = None
        why = resume_mismatch(info, rig, sensor_id, describe_run(path).sensor_id)
        if why:
            raise SurveySetupError(f"{path.name} cannot be continued on this rig: {why}")
        _preflight(rig, info.plan)
        if info.last_time is not None:
            continue_clock_after(rig, info.last_time)  # a modelled clock never runs behind the file's times
        writer = RunWriter.reopen(path, lock=lock)
    except BaseException:
        lock.release()
        raise
    try:
        engine = make_engine(rig, info.plan, writer, observers=list(observers))
    except BaseException:
        writer.close()
        raise
    return info, engine, writer


class SurveyRunner:
    """Runs an Engine on a worker thread; closes its run file when the run ends."""

    def __init__(self, engine, writer, hub: Hub, monitor: RigMonitor | None = None):
        self.engine = engine
        self.writer = writer
        self.hub = hub
        self.monitor = monitor
        self.summary = None
        self.error: BaseException | None = None
        self.started = time.monotonic()
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gui-survey", daemon=True)

    def start(self) -> "SurveyRunner":
        if self.monitor is not None:
            self.monitor.live.clear()  # live capture stops; the sensor is the survey's
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            if self.monitor is not None:
                with self.monitor.sensor_lock:  # wait for a live capture in flight
                    pass
            if self.engine.abort_requested:
                return
            self.summary = self.engine.run()
        except BaseException as exc:  # the engine reports faults as events; this is the last resort
            self.error = exc
            self.hub.message("fault", f"survey stopped: {describe_error(exc)}")
            log.exception("survey runner")
        finally:
            try:
                self.writer.close()
            except Exception as exc:
                self.hub.message("fault", f"closing the run file failed: {exc}")
            if self.monitor is not None:
                self.monitor.live.set()
            self.finished.set()

    @property
    def running(self) -> bool:
        return not self.finished.is_set()

    def abort(self) -> None:
        self.engine.abort()

    def join(self, timeout: float | None = None) -> bool:
        if self._thread.is_alive():
            self._thread.join(timeout)
        return self.finished.is_set() or not self._thread.is_alive()


def run_in_thread(fn, *args, name: str = "gui-command") -> threading.Thread:
    t = threading.Thread(target=fn, args=args, name=name, daemon=True)
    t.start()
    return t
