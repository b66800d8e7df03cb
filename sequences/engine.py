"""The sequencer: runs a plan's points step by step, with a durable record at every point.

Per point: move, settle, capture, record (written and flushed), checkpoint.
Where the sensor holds its measured frame (``drivers.sensor.HoldsFrame``) the
capture is split: the move to the next point starts as soon as the measurement
has ended, and the frame is read while the table moves (``overlap_readout``); a
point is still recorded only once its image is in, with the joints and time of
its measurement, so a crash during the readout loses only that point, which
``--resume`` measures again (the table goes back to it).
At a checkpoint a requested pause takes effect (the stage is stopped and the
engine holds until resume or abort).  ``abort()`` stops the stage at once,
from any thread.  Suspenders hold the plan while a condition is bad (a dark
image with the lamp required; a sensor that stopped answering) and let it go
on when the condition clears, re-taking the point.  Observers get events
through a dispatcher thread, so an observer that is slow or raises never
stops or slows the acquisition.

The engine knows devices only through the interfaces of ``drivers``: a
``Stage`` (move -> status with ``wait``; stop; abort; actual/commanded
positions; motor state) and a ``SunSensor`` (capture -> Frame).

Power: with ``enable_motors`` the run starts by turning on every motor that
is off (and says so, a "notice" event).  A controller that loses power
mid-run is noticed by the stage (a motor it turned on is off: ``PositionLost``)
or here, when an axis reads far from where it was commanded at the moment a
sample would be recorded: the run fails, resumably, without recording that
sample (never a sample on unknown positions).
"""

from __future__ import annotations

import enum
import logging
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Protocol

import numpy as np
from scipy.ndimage import median_filter

from drivers.errors import DeviceError, MoveCancelled, PositionLost
from drivers.sensor import can_overlap

from .plans import Capture, Move, Plan, Point, Record, Settle

log = logging.getLogger("sail_rig.sequencer")


class State(str, enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    PAUSED = "paused"
    SUSPENDED = "suspended"
    FINISHED = "finished"
    ABORTED = "aborted"
    FAILED = "failed"


@dataclass(frozen=True)
class Event:
    kind: str
    point: int | None = None
    n_done: int = 0
    n_total: int = 0
    data: dict = field(default_factory=dict)
    time: float = 0.0  # wall-clock time.time() when emitted
    retries: int = 0  # this run's retries so far (the summary's count), stage and sensor
    suspensions: int = 0  # this run's suspensions so far (the summary's count)


Observer = Callable[[Event], Any]


class Dispatcher:
    """Delivers events to observers on a thread of its own; never blocks the caller."""

    def __init__(self, observers: Iterable[Observer] = (), maxsize: int = 10000):
        self.observers = list(observers)
        self._q: queue.Queue = queue.Queue(maxsize=maxsize)
        self.dropped = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name="sequencer-events", daemon=True)
        self._thread.start()

    def emit(self, event: Event) -> None:
        try:
            self._q.put_nowait(event)
        except queue.Full:
            self.dropped += 1

    def _loop(self) -> None:
        while True:
            ev = self._q.get()
            if ev is None:
                return
            for obs in list(self.observers):
                try:
                    obs(ev)
                except Exception:  # an observer's failure is its own
                    self.errors += 1
                    log.exception("observer %r failed on %s", obs, ev.kind)

    def close(self, timeout: float = 5.0) -> None:
        try:
            self._q.put(None, timeout=timeout)
        except queue.Full:
            return
        self._thread.join(timeout)


class Suspender(Protocol):
    def check(self, frame, point: Point) -> str | None:
        """A reason to hold the plan for this frame, or None."""


@dataclass
class DarkImageSuspender:
    """Holds the plan while the image is dark (lamp off) at a point that needs the lamp.

    Contrast is the brightest pixel above a running median of 31 pixels, so the
    smooth ramp of dark current in a long exposure does not count as light.
    """

    min_contrast_counts: float = 150.0

    def check(self, frame, point: Point) -> str | None:
        if not point.lamp_required:
            return None
        img = np.asarray(frame.image, dtype=float)
        if not np.all(np.isfinite(img)):
            return None
        contrast = float(np.max(img - median_filter(img, size=31, mode="nearest")))
        if contrast < self.min_contrast_counts:
            return f"dark image (contrast {contrast:.0f} counts): lamp off?"
        return None


class SensorNotAnswering(Exception):
    pass


@dataclass
class EngineSettings:
    capture_retries: int = 3  # further tries of a capture that failed with a device error
    suspend_poll_s: float = 2.0  # how often a suspended plan re-checks its condition
    suspend_timeout_s: float = 900.0  # give up (fail, resumable) after this long suspended
    move_timeout_s: float | None = None  # last-resort wait on a move; None: from the move's own estimate
    overlap_readout: bool = True  # read a held frame while the table moves to the next point
    enable_motors: bool = True  # turn on every motor that is off when the run starts (and say so)
    lost_tolerance_deg: float = 0.5  # an axis this far from its target when recording: positions lost


@dataclass
class RunSummary:
    state: State
    n_recorded: int
    n_total: int
    n_this_run: int
    elapsed_s: float
    modelled_s: float
    retries: int
    suspensions: int
    message: str = ""
    timing: dict = field(default_factory=dict)  # seconds spent per kind of step (engine clock)
    overlapped: bool = False  # readout ran during the next move
    error: BaseException | None = field(default=None, repr=False)  # what failed the run, if anything


class Engine:
    """Runs ``plan`` on ``stage`` and ``sensor``, recording to ``writer`` (a RunWriter)."""

    def __init__(self, plan: Plan, stage, sensor, writer, *, clock=None, observers: Iterable[Observer] = (),
                 suspenders: Iterable[Suspender] | None = None, settings: EngineSettings | None = None,
                 truth: Callable[[Any], dict | None] | None = None):
        self.plan = plan
        self.stage = stage
        self.sensor = sensor
        self.writer = writer
        self.clock = clock
        self.settings = settings or EngineSettings()
        self.suspenders = list(suspenders) if suspenders is not None else [DarkImageSuspender()]
        self.truth = truth or _truth_from_frame
        self.events = Dispatcher(observers)
        self.state = State.IDLE
        self._pause = threading.Event()
        self._held = threading.Event()  # hold(): the point in progress is taken afresh on resume
        self._abort = threading.Event()
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self.retries = 0
        self.suspensions = 0
        self.current_point: Point | None = None
        self.overlap = bool(self.settings.overlap_readout) and can_overlap(sensor)
        # Where the time goes (engine clock): waiting for moves, settles, measurements, readouts
        # (sequential, or during the next move: "read_overlapped_s"), recording.
        self.timing = {k: 0.0 for k in ("move_s", "settle_s", "measure_s", "read_s", "read_overlapped_s",
                                        "record_s")}

    # ------------------------------------------------------------- control (any thread)
    def pause(self) -> None:
        """Finish the current point, then hold with the stage stopped."""
        self._pause.set()

    def hold(self) -> None:
        """Stop the table now (decelerating) and hold the plan: the point in progress is not
        recorded and is taken afresh on ``resume()``.  Unlike ``abort()`` the run does not end."""
        self._held.set()
        self._pause.set()
        self._wake.set()
        self._stop_stage()

    def resume(self) -> None:
        self._held.clear()
        self._pause.clear()
        self._wake.set()

    def abort(self) -> None:
        """Stop the stage now; the current point is not recorded; the file stays consistent."""
        self._abort.set()
        self._wake.set()
        try:
            self.stage.abort()
        except Exception:
            log.exception("stage abort failed; trying stop")
            try:
                self.stage.stop()
            except Exception:
                log.exception("stage stop failed too")

    @property
    def abort_requested(self) -> bool:
        return self._abort.is_set()

    # ------------------------------------------------------------- helpers
    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else time.monotonic()

    def _sleep(self, dt: float) -> None:
        """Wait dt (modelled time with a clock, real time without); wakes early on abort or resume."""
        if dt <= 0:
            return
        if self.clock is not None:
            self.clock.sleep(dt)
        else:
            self._wake.wait(dt)
            self._wake.clear()

    def _emit(self, kind: str, point: Point | None = None, **data) -> None:
        self.events.emit(Event(kind, None if point is None else point.index, self.writer.n_samples,
                               self.plan.n, data, time.time(), self.retries, self.suspensions))

    def _set_state(self, state: State, point: Point | None = None, **data) -> None:
        self.state = state
        self._emit("state", point, state=state.value, **data)

    # ------------------------------------------------------------- the run
    def run(self) -> RunSummary:
        """Run every point not yet recorded. Blocks; call from a worker thread for a GUI."""
        t_wall = time.monotonic()
        t_model = self._now()
        n_before = self.writer.n_samples
        todo = self.plan.remaining(self.writer.recorded_points())
        self._set_state(State.RUNNING)
        self._emit("run_started", todo=len(todo))
        message = ""
        pending: tuple[Point, Any] | None = None  # the next point's move, started during a readout
        self._error: BaseException | None = None
        try:
            if self.settings.enable_motors and todo:
                self._enable_motors()
            for k, point in enumerate(todo):
                if self._abort.is_set():
                    break
                self.current_point = point
                nxt = todo[k + 1] if self.overlap and k + 1 < len(todo) else None
                pending = self._run_point(point, pending, nxt)
                if self._abort.is_set():
                    break
                if self._checkpoint(point, pending):
                    pending = None  # made again after the pause (a move of nothing, unless it was stopped)
            state = State.ABORTED if self._abort.is_set() else State.FINISHED
            if state is State.ABORTED:
                message = "aborted by the operator"
        except _Aborted:
            state, message = State.ABORTED, "aborted by the operator"
        except KeyboardInterrupt:
            self.abort()
            state, message = State.ABORTED, "interrupted (Ctrl-C)"
        except (DeviceError, SensorNotAnswering, OSError) as exc:
            self._stop_stage()
            state = State.FAILED
            self._error = exc
            where = f"at point {self.current_point.index}" if self.current_point else "before the first point"
            message = f"{type(exc).__name__} {where}: {exc}"
            self._emit("fault", self.current_point, message=message, fatal=True)
        except BaseException as exc:
            self._stop_stage()
            state = State.FAILED
            message = f"internal error: {exc!r}"
            self._emit("fault", self.current_point, message=message, fatal=True)
            self._finish(state, message, t_wall, t_model, n_before)
            raise
        return self._finish(state, message, t_wall, t_model, n_before)

    def _finish(self, state, message, t_wall, t_model, n_before) -> RunSummary:
        self._set_state(state, message=message)
        summary = RunSummary(state=state, n_recorded=self.writer.n_samples, n_total=self.plan.n,
                             n_this_run=self.writer.n_samples - n_before, elapsed_s=time.monotonic() - t_wall,
                             modelled_s=self._now() - t_model, retries=self.retries,
                             suspensions=self.suspensions, message=message, timing=dict(self.timing),
                             overlapped=self.overlap, error=getattr(self, "_error", None))
        self._emit("run_finished", summary=summary)
        self.events.close()
        return summary

    def _enable_motors(self) -> None:
        states = getattr(self.stage, "motor_state", None)
        off = [s.axis for s in states() if not s.enabled or s.alarm_code] if states else []
        if off:
            self.stage.enable()
            self._emit("notice", None, message=f"motors on: axis {', '.join(off)} (the survey turns them on: "
                                                 "[stage] enable_on_connect)")

    def _check_position(self, point: Point, actual: np.ndarray) -> None:
        """Never record a sample on unknown positions: an axis far from its target now (after the move
        was reported done within tolerance) means the controller restarted (a power cycle)."""
        target = np.asarray(point.target_deg, dtype=float)
        far = np.flatnonzero(np.abs(actual - target) > self.settings.lost_tolerance_deg)
        if far.size:
            names = list(getattr(self.stage, "names", ("X", "Y", "Z")))
            i = int(far[0])
            if hasattr(self.stage, "mark_lost"):
                self.stage.mark_lost()
            raise PositionLost([names[k] for k in far],
                               f"axis {names[i]} reads {actual[i]:.4f} deg, commanded {target[i]:.4f} deg, after the "
                               "move had arrived (the controller restarted?); the sample was not recorded")

    def _stop_stage(self) -> None:
        try:
            self.stage.stop()
        except Exception:
            log.exception("stage stop failed; aborting")
            try:
                self.stage.abort()
            except Exception:
                log.exception("stage abort failed")

    def _check_abort(self) -> None:
        if self._abort.is_set():
            raise _Aborted()
        if self._held.is_set():
            raise _Held()

    def _stage_retries(self) -> int:
        return int(getattr(self.stage, "retry_count", 0) or 0)

    def _run_point(self, point: Point, pending=None, nxt: Point | None = None):
        """One point; after a hold() it is taken afresh from its move (any move started during
        its readout was stopped by the hold)."""
        while True:
            try:
                return self._run_point_once(point, pending, nxt)
            except _Held:
                pending = None
                self._wait_while_paused(point, stop=True)
                if self._abort.is_set():
                    raise _Aborted() from None

    def _run_point_once(self, point: Point, pending=None, nxt: Point | None = None):
        """Move, settle, capture, record one point.  With ``nxt`` (readout overlap) the move to
        ``nxt`` starts as soon as the measurement has ended and the image is read meanwhile;
        returns that move, ``(nxt, status)``, for the next call to wait on (``pending``)."""
        self._emit("point_started", point, target_deg=point.target_deg, ring=point.ring)
        frame = None
        point_retries = 0
        started = None
        stage_retries0 = self._stage_retries()
        stage_retries = None
        joints = commanded = None
        for step in point.steps():
            self._check_abort()
            if isinstance(step, Move):
                if pending is not None and pending[0] is point and self._wait_pending(point, pending[1]):
                    pending = None
                else:
                    self._check_abort()  # a hold() that cancelled the pending move: no move now
                    self._move(point, step)
            elif isinstance(step, Settle):
                t0 = self._now()
                self._sleep(step.seconds)
                self.timing["settle_s"] += self._now() - t0
            elif isinstance(step, Capture):
                if nxt is not None:
                    frame, point_retries, joints, commanded, started, stage_retries = \
                        self._capture_overlapped(point, nxt, stage_retries0)
                else:
                    frame, point_retries = self._capture(point)
            elif isinstance(step, Record):
                self._check_abort()
                if stage_retries is None:
                    stage_retries = self._stage_retries() - stage_retries0
                self.retries += stage_retries
                self._record(point, frame, point_retries + stage_retries, joints, commanded)
        return started

    def _start_move(self, point: Point, target_deg):
        status = self.stage.move(target_deg)
        self._emit("moving", point, target_deg=target_deg, expected_s=getattr(status, "expected_s", 0.0))
        return status

    def _wait_move(self, status) -> None:
        timeout = self.settings.move_timeout_s
        if timeout is None:
            timeout = 3.0 * getattr(status, "expected_s", 10.0) + 30.0
        t0 = self._now()
        try:
            status.wait(timeout)
        except MoveCancelled:
            if self._abort.is_set():
                raise _Aborted() from None
            if self._held.is_set():
                raise _Held() from None
            raise
        finally:
            self.timing["move_s"] += self._now() - t0

    def _move(self, point: Point, step: Move) -> None:
        self._wait_move(self._start_move(point, step.target_deg))

    def _wait_pending(self, point: Point, status) -> bool:
        """Wait for the move to ``point`` started during the last readout; False if it was
        cancelled (a pause stopped the table) and must be made again."""
        try:
            self._wait_move(status)
        except MoveCancelled:
            return False
        return True

    def _capture_overlapped(self, point: Point, nxt: Point, stage_retries0: int):
        """Measure here, start the move to ``nxt``, read the held frame while it runs.

        Anything unusual (a device error, a suspender objecting to the frame) takes the
        sequential path at this point: the move to ``nxt`` is let finish, the table comes
        back, and ``_capture`` retries or holds as always.  Nothing is recorded here.
        """
        self._check_abort()
        t0 = self._now()
        try:
            m = self.sensor.measure()
        except DeviceError as exc:
            self.retries += 1
            self._emit("retry", point, reason=f"{type(exc).__name__}: {exc}", attempt=1)
            frame, retries = self._capture(point)
            return frame, retries + 1, None, None, None, None
        finally:
            self.timing["measure_s"] += self._now() - t0
        # The table is still at the point: its joints are the measurement's.
        joints = np.asarray(self.stage.actual_deg(), dtype=float)
        commanded = np.asarray(self.stage.commanded_deg(), dtype=float)
        stage_retries = self._stage_retries() - stage_retries0
        self._check_abort()
        status = self._start_move(nxt, nxt.target_deg)
        t0 = self._now()
        reason = None
        try:
            frame = self.sensor.read(m)
        except DeviceError as exc:
            frame = None
            reason = f"{type(exc).__name__}: {exc}"
            self.retries += 1
            self._emit("retry", point, reason=reason, attempt=1)
        finally:
            self.timing["read_overlapped_s"] += self._now() - t0
        if frame is not None:
            for s in self.suspenders:
                reason = s.check(frame, point)
                if reason:
                    break
        if reason is None:
            retries = int(getattr(frame, "retries", 0) or 0)
            self.retries += retries
            return frame, retries, joints, commanded, (nxt, status), stage_retries
        # Back to this point, and capture it the sequential way (retries, suspension).
        failed_read = frame is None
        log.info("point %d: %s; capturing it again after the table returns", point.index, reason)
        try:
            self._wait_move(status)
        except MoveCancelled:
            pass
        self._move(point, Move(point.target_deg))
        if point.settle_s > 0:
            self._sleep(point.settle_s)
        frame, retries = self._capture(point)
        return frame, retries + int(failed_read), None, None, None, None

    def _capture(self, point: Point):
        """Capture a frame, retrying device errors and holding while a suspender objects."""
        retries = 0
        suspended_since = None
        reason = None
        while True:
            self._check_abort()
            try:
                frame = self._capture_once()
            except DeviceError as exc:
                frame = None
                gone = "Gone" in type(exc).__name__ or isinstance(exc, TimeoutError)
                retries += 1
                self.retries += 1
                self._emit("retry", point, reason=f"{type(exc).__name__}: {exc}", attempt=retries)
                if not gone and retries <= self.settings.capture_retries:
                    continue
                if not gone:
                    raise
                reason = f"sensor not answering ({exc})"
            else:
                driver_retries = int(getattr(frame, "retries", 0) or 0)
                retries += driver_retries
                self.retries += driver_retries
                reason = None
                for s in self.suspenders:
                    reason = s.check(frame, point)
                    if reason:
                        break
                if reason is None:
                    if suspended_since is not None:
                        self._set_state(State.RUNNING, point)
                        self._emit("unsuspended", point, after_s=self._now() - suspended_since)
                        suspended_since = None  # else every later frame "unsuspends" again, forever
                        continue  # the condition cleared: take the point afresh
                    return frame, retries
            # Suspend: hold with the stage at rest, re-check periodically.
            if suspended_since is None:
                suspended_since = self._now()
                self.suspensions += 1
                self._set_state(State.SUSPENDED, point, reason=reason)
                self._emit("suspended", point, reason=reason)
            if self._now() - suspended_since > self.settings.suspend_timeout_s:
                raise SensorNotAnswering(f"suspended for {self.settings.suspend_timeout_s:.0f} s: {reason}")
            self._hold(self.settings.suspend_poll_s)

    def _capture_once(self):
        """One sequential capture (measure and read, timed apart where the sensor allows)."""
        if not can_overlap(self.sensor):
            t0 = self._now()
            try:
                return self.sensor.capture()
            finally:
                self.timing["measure_s"] += self._now() - t0
        t0 = self._now()
        try:
            m = self.sensor.measure()
        finally:
            t1 = self._now()
            self.timing["measure_s"] += t1 - t0
        try:
            return self.sensor.read(m)
        finally:
            self.timing["read_s"] += self._now() - t1

    def _hold(self, dt: float) -> None:
        """Wait while suspended: modelled time advances, and real time passes too, so that
        a condition cleared from outside (an operator, a test) is seen."""
        self._sleep(dt)
        if self.clock is not None:
            self._wake.wait(min(dt, 0.02))
            self._wake.clear()

    def _record(self, point: Point, frame, retries: int, joints=None, commanded=None) -> None:
        """Write the point (flushed) once its image is in; ``joints``/``commanded``: the table's
        at the measurement (read before the next move started), else read now (at rest)."""
        t0 = self._now()
        actual = np.asarray(self.stage.actual_deg() if joints is None else joints, dtype=float)
        self._check_position(point, actual)
        commanded = np.asarray(self.stage.commanded_deg() if commanded is None else commanded, dtype=float)
        sv = getattr(frame, "sun_vector", None)
        sample = {
            "point": point.index, "ring": point.ring, "image": np.asarray(frame.image),
            "joints_deg": actual, "commanded_deg": commanded,
            "time": float(frame.timestamp) if getattr(frame, "timestamp", 0) else time.time(),
            "exposure": float(getattr(frame, "exposure", np.nan)),
            "brightness": [getattr(frame, "min_brightness", np.nan), getattr(frame, "max_brightness", np.nan),
                           getattr(frame, "integrated_brightness", np.nan),
                           getattr(frame, "extras", {}).get("target_brightness", np.nan)],
            "temperature_c": float(getattr(frame, "temperature_c", np.nan)),
            "sensor_sun_vector": sv if sv is not None else [np.nan] * 3,
            "has_sensor_sun_vector": sv is not None,
            "retries": retries,
        }
        truth = self.truth(frame)  # the simulator's truth of the last measurement: this point's
        self.writer.append(sample, truth=truth)
        self.timing["record_s"] += self._now() - t0
        self._emit("recorded", point, joints_deg=actual.tolist(), image=np.asarray(frame.image).copy(),
                   retries=retries, ring=point.ring, exposure=sample["exposure"],
                   # a simulated rig's true sun vector (the logged joints are the encoders', not the truth)
                   truth_sun_vector=None if not truth else np.asarray(truth["sun_vector"], dtype=float).tolist())

    def _checkpoint(self, point: Point, pending=None) -> bool:
        """Hold here if a pause was asked for (True: it held).  A move to the next point started
        during the readout is let finish first, so the table holds at rest at a point (unless a
        hold() stopped it)."""
        if not self._pause.is_set():
            return False
        if pending is not None:
            try:
                self._wait_move(pending[1])
            except (MoveCancelled, _Held):
                pass
        self._wait_while_paused(point, stop=True)
        return True

    def _wait_while_paused(self, point: Point, stop: bool) -> None:
        if stop:
            self._stop_stage()
        self._set_state(State.PAUSED, point, held=self._held.is_set())
        while self._pause.is_set() and not self._abort.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
        self._held.clear()
        if not self._abort.is_set():
            self._set_state(State.RUNNING, point)


class _Aborted(Exception):
    pass


class _Held(Exception):
    """hold() was called: leave the point in progress, hold, then take it afresh."""


def _truth_from_frame(frame) -> dict | None:
    extras = getattr(frame, "extras", None) or {}
    if "truth_sun_vector" not in extras:
        return None
    return {"sun_vector": extras["truth_sun_vector"], "joints_deg": extras.get("truth_joints_deg", [np.nan] * 3)}
