"""The ``Stage`` interface for a three-axis rotary table, its move status, limits, and factory.

Units: degrees at this edge (``_deg``, ``_deg_s``, ``_deg_s2``); joint angles
are length-3 sequences ``(theta1, theta2, theta3)`` for axes X, Y, Z.

``PolledStage`` holds the logic every backend shares (limit and motor-state
checks before any byte goes to the wire, the move watcher with a stall timeout
computed from distance and speed, stopping every axis on any failure,
interruptible waits, what this client knows about the axes' reference); a
backend supplies a few ``_hw_*`` primitives.

Power states (docs/protocols.md section 2 and 3): a controller powers up with its
motors off and its positions counting from wherever the table stood.  A move
or home to an axis that is not ready (motor off, drive not excited or in
alarm) is refused with ``NotReadyError`` before anything is sent; a motor that
this client turned on and finds off again, or an axis at rest far from where
it stopped, means the controller lost its positions (``PositionLost``: a power
cycle, most likely), and every axis counts as not referenced until homed.
Stop and abort with the motors off are not errors.

The switch between real, simulated and mock stages is the application's
(``sail_rig.rig.make_stage``): ``drivers`` imports nothing from ``sim_backends``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence, runtime_checkable

import numpy as np

from drivers.errors import (
    AxisError,
    DeviceError,
    LimitError,
    MotionTimeout,
    MoveCancelled,
    NotReadyError,
    PositionLost,
    WaitTimeout,
)

AXIS_NAMES = ("X", "Y", "Z")


# --------------------------------------------------------------------------- status
class MoveStatus:
    """The outcome of a move: wait on it, watch its progress, read success or failure."""

    def __init__(self, target_deg: Sequence[float], expected_s: float = 0.0):
        self.target_deg = np.asarray(target_deg, dtype=float)
        self.expected_s = float(expected_s)
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._exc: BaseException | None = None
        self._fraction = 0.0
        self._callbacks: list[Callable[[MoveStatus], None]] = []
        self._watchers: list[Callable[[float], None]] = []
        self.actual_deg: np.ndarray | None = None  # final actual position, when known

    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def success(self) -> bool:
        return self._event.is_set() and self._exc is None

    @property
    def exception(self) -> BaseException | None:
        return self._exc

    @property
    def fraction(self) -> float:
        """Progress 0..1 (1 once done)."""
        return self._fraction

    def wait(self, timeout: float | None = None) -> None:
        """Block until done; raise the move's error on failure, ``WaitTimeout`` if not done in time."""
        if not self._event.wait(timeout):
            raise WaitTimeout(f"move not done after waiting {timeout} s")
        if self._exc is not None:
            raise self._exc

    def add_callback(self, fn: Callable[["MoveStatus"], None]) -> None:
        """Call fn(status) once done (at once if already done)."""
        with self._lock:
            if not self._event.is_set():
                self._callbacks.append(fn)
                return
        fn(self)

    def watch(self, fn: Callable[[float], None]) -> None:
        """Call fn(fraction) on every progress update."""
        with self._lock:
            self._watchers.append(fn)

    # ---- backend side
    def _progress(self, fraction: float) -> None:
        self._fraction = min(max(float(fraction), 0.0), 1.0)
        for fn in list(self._watchers):
            fn(self._fraction)

    def _finish(self, exc: BaseException | None = None) -> bool:
        with self._lock:
            if self._event.is_set():
                return False
            self._exc = exc
            if exc is None:
                self._fraction = 1.0
            self._event.set()
            cbs, self._callbacks = self._callbacks, []
        if exc is None:
            for fn in list(self._watchers):
                fn(1.0)
        for fn in cbs:
            fn(self)
        return True

    def __repr__(self) -> str:
        state = "running" if not self.done else ("ok" if self.success else f"failed: {self._exc}")
        return f"MoveStatus(target_deg={self.target_deg.tolist()}, {state})"


# --------------------------------------------------------------------------- limits
@dataclass(frozen=True)
class AxisLimits:
    lo_deg: float
    hi_deg: float


def check_targets(target_deg: Sequence[float], limits: Sequence[AxisLimits],
                  names: Sequence[str] = AXIS_NAMES) -> np.ndarray:
    """Return targets as an array, or raise ``LimitError`` naming the axis, target and limit."""
    t = np.asarray(target_deg, dtype=float)
    if t.shape != (len(limits),):
        raise ValueError(f"expected {len(limits)} joint angles, got shape {t.shape}")
    for i, (v, lim) in enumerate(zip(t, limits)):
        if not math.isfinite(v):
            raise LimitError(names[i], v, lim.hi_deg)
        if v > lim.hi_deg:
            raise LimitError(names[i], v, lim.hi_deg)
        if v < lim.lo_deg:
            raise LimitError(names[i], v, lim.lo_deg)
    return t


def trapezoid_time(distance_deg: float, v_deg_s: float, a_deg_s2: float) -> float:
    d = abs(distance_deg)
    if d == 0:
        return 0.0
    if d >= v_deg_s * v_deg_s / a_deg_s2:
        return d / v_deg_s + v_deg_s / a_deg_s2
    return 2.0 * math.sqrt(d / a_deg_s2)


# --------------------------------------------------------------------------- motor state
@dataclass(frozen=True)
class MotorState:
    """One axis as the controller reports it now, and what this client knows about its reference.

    ``enabled``: motor on (ESP301 ``nMO?``) or drive excited and working (AZ READY or MOVE).
    ``referenced``: homed since the controller powered up, as far as this client knows (a home
    it ran, or the operator's word through ``mark_referenced``); otherwise positions count from
    wherever the table stood at power-up.  ``position_lost``: this client saw evidence that the
    controller lost its positions (a motor it turned on went off, a position jumped) since the
    axis was last referenced.  ``alarm_code``/``alarm_text``: a drive alarm (AZ present alarm) or
    the last axis fault the controller reported since the motors were turned on (ESP301); 0 none.
    """

    axis: str
    enabled: bool
    referenced: bool = False
    moving: bool = False
    alarm_code: int = 0
    alarm_text: str = ""
    position_lost: bool = False

    @property
    def ready(self) -> bool:
        """A move to this axis would be sent (motor on, no alarm)."""
        return self.enabled and not self.alarm_code

    def describe(self) -> str:
        """Short text for an operator, e.g. ``"on, referenced"`` or ``"OFF, not referenced"``."""
        parts = ["on" if self.enabled else "OFF"]
        if self.moving:
            parts.append("moving")
        if self.alarm_code:
            parts.append(f"alarm {self.alarm_code:#x}" + (f" {self.alarm_text}" if self.alarm_text else ""))
        if self.position_lost:
            parts.append("POSITION LOST (power cycle?)")
        else:
            parts.append("referenced" if self.referenced else "not referenced")
        return ", ".join(parts)


@dataclass(frozen=True)
class HwAxis:
    """What a backend's ``_hw_motors`` reads for one axis (``PolledStage`` adds the reference)."""

    enabled: bool
    moving: bool = False
    alarm_code: int = 0
    alarm_text: str = ""


# --------------------------------------------------------------------------- protocol
@runtime_checkable
class Stage(Protocol):
    """Three rotary axes (X, Y, Z outer to inner).

    ``move`` and ``home`` raise ``LimitError`` (past a software limit) or ``NotReadyError``
    (motor off, drive not ready) before anything is sent, and ``PositionLost`` when the
    controller lost its positions; ``stop`` and ``abort`` always work, also with the motors off.
    ``enable`` turns the motors on and sends the software limits and speeds again (a controller
    forgets them at power-up); ``disable`` turns them off, and the axes' reference lapses.
    """

    names: tuple[str, ...]

    def identify(self) -> str: ...
    def motor_state(self) -> tuple[MotorState, ...]: ...
    def mark_referenced(self, axes: Sequence[str] | None = None) -> None: ...
    def move(self, target_deg: Sequence[float]) -> MoveStatus: ...
    def home(self) -> MoveStatus: ...
    def actual_deg(self) -> np.ndarray: ...
    def commanded_deg(self) -> np.ndarray: ...
    def stop(self) -> None: ...
    def abort(self) -> None: ...
    def enable(self) -> None: ...
    def disable(self) -> None: ...
    def velocity_deg_s(self) -> np.ndarray: ...
    def set_velocity(self, v_deg_s: Sequence[float]) -> None: ...
    def acceleration_deg_s2(self) -> np.ndarray: ...
    def set_acceleration(self, a_deg_s2: Sequence[float]) -> None: ...
    def limits(self) -> tuple[AxisLimits, ...]: ...
    def set_limits(self, limits: Sequence[AxisLimits]) -> None: ...
    def close(self) -> None: ...


# --------------------------------------------------------------------------- shared logic
@dataclass
class MotionSettings:
    poll_interval_s: float = 0.005  # near the expected end of a move
    timeout_factor: float = 1.5  # stall timeout = factor * expected + margin
    timeout_margin_s: float = 1.0
    position_tolerance_deg: float = 0.05  # final |actual - target| above this is a failure
    slow_poll_s: float = 0.1  # poll interval before the expected end (progress, fault detection)
    near_end_s: float = 0.05  # poll at poll_interval_s from this long before the expected end
    home_timeout_s: float = 60.0  # a home search may take longer than the distance suggests
    lost_tolerance_deg: float | None = 0.5  # an axis at rest this far from where it stopped: positions lost


class PolledStage:
    """Move watcher and safety logic on top of ``_hw_*`` primitives (called under ``self._io``)."""

    def __init__(self, names: Sequence[str], limits: Sequence[AxisLimits],
                 velocity_deg_s: Sequence[float], acceleration_deg_s2: Sequence[float],
                 settle_s: Sequence[float] | float = 0.0, settings: MotionSettings | None = None):
        self.names = tuple(names)
        n = len(self.names)
        self._limits = tuple(limits)
        self._v = np.asarray(velocity_deg_s, dtype=float).copy()
        self._a = np.asarray(acceleration_deg_s2, dtype=float).copy()
        self._settle = np.broadcast_to(np.asarray(settle_s, dtype=float), (n,)).copy()
        self.settings = settings or MotionSettings()
        self._io = threading.RLock()
        self._state = threading.Lock()
        self._status: MoveStatus | None = None
        self._cancel = threading.Event()
        self._aborted = False
        self._thread: threading.Thread | None = None
        # what this client knows about the axes (docs/protocols.md section 2: power-up and power cycle)
        self._referenced = np.zeros(n, dtype=bool)
        self._lost = np.zeros(n, dtype=bool)
        self._enabled_by_us = np.zeros(n, dtype=bool)  # turned on by this client, not turned off since
        self._power_losses, self._losses_at_start, self._last_gone = 0, 0, []
        self._rest_deg: np.ndarray | None = None  # where the axes stopped after the last complete move

    # ---- primitives a backend provides
    def _hw_move(self, target_deg: np.ndarray) -> None: raise NotImplementedError
    def _hw_home(self) -> None: raise NotImplementedError
    def _hw_poll(self) -> np.ndarray: raise NotImplementedError  # bool done per axis; raises AxisError
    def _hw_actual(self) -> np.ndarray: raise NotImplementedError
    def _hw_commanded(self) -> np.ndarray: raise NotImplementedError
    def _hw_stop(self) -> None: raise NotImplementedError  # must skip axes whose motor is off
    def _hw_abort(self) -> None: raise NotImplementedError
    def _hw_enable(self, on: bool) -> None: raise NotImplementedError  # on: also re-send limits, speeds
    def _hw_motors(self, with_moving: bool = True) -> list[HwAxis]: raise NotImplementedError
    def _hw_set_velocity(self, v: np.ndarray) -> None: pass
    def _hw_set_acceleration(self, a: np.ndarray) -> None: pass

    def _hw_start_state(self) -> tuple[np.ndarray, list[HwAxis]]:
        """Actual positions and motor states before a move (a backend may read both at once)."""
        return self._hw_actual(), self._hw_motors(with_moving=False)

    def _now(self) -> float:
        return time.monotonic()

    def _sleep(self, dt: float) -> None:
        """Interruptible pause of the watcher (returns early on stop/abort)."""
        self._cancel.wait(dt)

    # ---- public API
    def identify(self) -> str:
        return type(self).__name__

    def limits(self) -> tuple[AxisLimits, ...]:
        return self._limits

    def set_limits(self, limits: Sequence[AxisLimits]) -> None:
        limits = tuple(limits)
        if len(limits) != len(self.names) or any(not l.lo_deg < l.hi_deg for l in limits):
            raise ValueError("need one AxisLimits(lo_deg < hi_deg) per axis")
        self._limits = limits

    def velocity_deg_s(self) -> np.ndarray:
        return self._v.copy()

    def acceleration_deg_s2(self) -> np.ndarray:
        return self._a.copy()

    def set_velocity(self, v_deg_s: Sequence[float]) -> None:
        v = np.asarray(v_deg_s, dtype=float)
        if v.shape != self._v.shape or not np.all(v > 0):
            raise ValueError("velocity: one positive value per axis")
        with self._io:
            self._hw_set_velocity(v)
        self._v = v.copy()

    def set_acceleration(self, a_deg_s2: Sequence[float]) -> None:
        a = np.asarray(a_deg_s2, dtype=float)
        if a.shape != self._a.shape or not np.all(a > 0):
            raise ValueError("acceleration: one positive value per axis")
        with self._io:
            self._hw_set_acceleration(a)
        self._a = a.copy()

    def actual_deg(self) -> np.ndarray:
        with self._io:
            return self._hw_actual()

    def commanded_deg(self) -> np.ndarray:
        with self._io:
            return self._hw_commanded()

    def enable(self) -> None:
        """Motors on; the controller gets the software limits and speeds again (lost at power-up)."""
        with self._io:
            self._hw_enable(True)
            self._enabled_by_us[:] = True

    def disable(self) -> None:
        """Motors off: the axes are free and their reference lapses (a power cycle, or an axis turned
        by hand, while the motors are off cannot be told from the wire; as ``sail_rig.reference``
        treats a motor found off in the next process).  Positions then count as from power-up until
        homed; a move in progress fails first."""
        self._end_move(MoveCancelled("motors disabled"))
        with self._io:
            self._enabled_by_us[:] = False
            self._rest_deg = None
            self._referenced[:] = False  # before the wire: a failed command must not keep the claim
            self._hw_enable(False)

    def motor_state(self) -> tuple[MotorState, ...]:
        """Every axis's motor state now (one read of the controller)."""
        with self._io:
            hw = self._hw_motors(with_moving=True)
            self._note_power(hw)
        return self._states(hw)

    def mark_referenced(self, axes: Sequence[str] | None = None) -> None:
        """Take the named axes (all by default) as referenced: the operator's word, or a memory of a
        home that an earlier session ran (``sail_rig.reference``).  Clears ``position_lost``."""
        for i, name in enumerate(self.names):
            if axes is None or name in axes:
                self._referenced[i] = True
                self._lost[i] = False

    def mark_lost(self, axes: Sequence[str] | None = None) -> None:
        """Take the named axes (all by default) as having lost their positions (evidence from
        outside this session, e.g. ``sail_rig.reference``); a home clears it."""
        self._lose([i for i, name in enumerate(self.names) if axes is None or name in axes])

    def _states(self, hw: list[HwAxis]) -> tuple[MotorState, ...]:
        return tuple(MotorState(name, h.enabled, bool(self._referenced[i]) and not self._lost[i], h.moving,
                                h.alarm_code, h.alarm_text, bool(self._lost[i]))
                     for i, (name, h) in enumerate(zip(self.names, hw)))

    def _note_power(self, hw: list[HwAxis]) -> list[str]:
        """Axes whose motor this client turned on and finds off without an alarm: a power cycle (or a
        reset, or another program).  They lose their reference; returns their names."""
        gone = [i for i, h in enumerate(hw) if self._enabled_by_us[i] and not h.enabled and not h.alarm_code]
        if gone:
            self._lose(range(len(self.names)))  # one controller: every axis restarted
            self._enabled_by_us[:] = False
            self._power_losses += 1  # a move's watcher learns of it even when motor_state() saw it first
            self._last_gone = [self.names[i] for i in gone]
        return [self.names[i] for i in gone]

    def _lose(self, axes) -> None:
        for i in axes:
            self._lost[i] = True
            self._referenced[i] = False
        self._rest_deg = None

    def busy(self) -> bool:
        st = self._status
        return st is not None and not st.done

    def expected_time_s(self, start_deg: np.ndarray, target_deg: np.ndarray) -> float:
        times = [trapezoid_time(t - s, v, a) + st for s, t, v, a, st in
                 zip(start_deg, target_deg, self._v, self._a, self._settle)]
        return max(times) if times else 0.0

    def move(self, target_deg: Sequence[float]) -> MoveStatus:
        target = check_targets(target_deg, self._limits, self.names)  # before any byte
        return self._start(target, home=False)

    def home(self) -> MoveStatus:
        return self._start(np.zeros(len(self.names)), home=True)

    def _check_ready(self, actual: np.ndarray, hw: list[HwAxis], home: bool = False) -> None:
        """Refuse a move or home before anything is sent: positions lost, or an axis not ready.
        With positions lost only a home is sent (the software limits mean nothing until then)."""
        gone = self._note_power(hw)
        if gone:
            raise PositionLost(gone, "the motor this session turned on is off again (the controller lost "
                                     "power or was reset?); nothing sent")
        if not home and self._lost.any():
            raise PositionLost([n for n, lost in zip(self.names, self._lost) if lost],
                               "lost earlier and not homed since; nothing sent")
        tol = self.settings.lost_tolerance_deg
        if tol is not None and self._rest_deg is not None:
            rest = self._rest_deg
            far = np.flatnonzero(np.abs(actual - rest) > tol)
            if far.size:
                i = int(far[0])
                self._lose(range(len(self.names)))
                raise PositionLost([self.names[k] for k in far],
                                   f"axis {self.names[i]} reads {actual[i]:.4f} deg at rest, where it stopped at "
                                   f"{rest[i]:.4f} deg (the controller restarted?); nothing sent")
        reasons = {}
        for name, h in zip(self.names, hw):
            if h.alarm_code:
                reasons[name] = f"alarm {h.alarm_code:#x}" + (f" ({h.alarm_text})" if h.alarm_text else "")
            elif not h.enabled:
                reasons[name] = "motor off"
        if reasons:
            raise NotReadyError(reasons)

    def _classify(self, exc: DeviceError) -> DeviceError:
        """A NotReadyError from the controller itself (it refused the command: the motor went off
        between our check and the command) is a lost position when this client had turned it on."""
        if isinstance(exc, NotReadyError):
            gone = [a for a in exc.reasons if a in self.names and self._enabled_by_us[self.names.index(a)]]
            if gone:
                self._lose(range(len(self.names)))
                self._enabled_by_us[:] = False
                return PositionLost(gone, f"the controller refused the command ({'; '.join(exc.reasons.values())})"
                                          " although this session had turned the motor on (power cycle?)")
        return exc

    def _start(self, target: np.ndarray, home: bool) -> MoveStatus:
        with self._state:
            if self.busy():
                raise DeviceError("a move is in progress: stop it or wait for it first")
            self._cancel.clear()
            self._aborted = False
            with self._io:
                start, hw = self._hw_start_state()
                self._check_ready(start, hw, home)
            expected = self.expected_time_s(start, target)
            status = MoveStatus(target, expected)
            self._losses_at_start = self._power_losses
            self._status = status
            self._rest_deg = None
            t0 = self._now()
            try:
                with self._io:
                    self._hw_home() if home else self._hw_move(target)
            except DeviceError as exc:
                exc = self._classify(exc)
                self._safe_stop()
                status._finish(exc)
                return status
            if self._cancel.is_set():  # stop()/abort() raced with the start: repeat it now
                self._hw_abort() if self._aborted else self._safe_stop()
                return status
            timeout = self.settings.timeout_factor * expected + self.settings.timeout_margin_s
            if home:
                timeout = max(timeout, self.settings.home_timeout_s)
            self._thread = threading.Thread(target=self._watch, args=(status, t0, timeout, home),
                                            name="stage-move", daemon=True)
            self._thread.start()
            return status

    def _missed(self, status: MoveStatus, actual: np.ndarray, bad: np.ndarray) -> DeviceError:
        """Why a move ended off target: a motor that went off (positions lost) or a plain miss."""
        try:
            with self._io:
                gone = self._note_power(self._hw_motors(with_moving=False))
        except DeviceError:
            gone = []
        if not gone and self._power_losses != self._losses_at_start:  # another thread's motor_state() saw it
            gone = list(self._last_gone)
        if gone:
            return PositionLost(gone, "the motor went off during the move (the controller lost power or was "
                                      f"reset?): axis {self.names[int(bad[0])]} reads {actual[int(bad[0])]:.4f} deg")
        i = int(bad[0])
        return AxisError(self.names[i], 0, f"stopped at {actual[i]:.4f} deg, target {status.target_deg[i]:.4f} deg")

    def _watch(self, status: MoveStatus, t0: float, timeout_s: float, home: bool = False) -> None:
        s = self.settings
        try:
            while not self._cancel.is_set():
                with self._io:
                    if self._cancel.is_set():
                        break
                    asked = self._now() - t0  # "not done" is news from when the poll was sent: one
                    done = np.asarray(self._hw_poll(), dtype=bool)  # slowed by retries is not late news
                elapsed = self._now() - t0
                if done.all():
                    with self._io:
                        actual = self._hw_actual()
                    status.actual_deg = actual
                    err = np.abs(actual - status.target_deg)
                    bad = np.flatnonzero(err > s.position_tolerance_deg)
                    if bad.size:
                        raise self._missed(status, actual, bad)
                    if home:
                        self.mark_referenced()
                    self._rest_deg = actual.copy()
                    status._finish(None)
                    return
                if asked > timeout_s:
                    raise MotionTimeout([self.names[i] for i in np.flatnonzero(~done)], timeout_s)
                if status.expected_s > 0:
                    status._progress(min(elapsed / status.expected_s, 0.99))
                # poll slowly while far from the expected end, fast near it: low CPU, low latency
                remaining = status.expected_s - elapsed
                dt = s.poll_interval_s
                if remaining > s.near_end_s:
                    dt = max(dt, min(s.slow_poll_s, remaining - s.near_end_s))
                self._sleep(dt)
        except DeviceError as exc:
            self._safe_stop()
            status._finish(self._classify(exc))
        except Exception as exc:  # pragma: no cover - a bug: still stop the table
            self._safe_stop()
            status._finish(DeviceError(f"move watcher failed: {exc!r}"))

    def _safe_stop(self) -> None:
        """Stop every axis, best effort (used on any failure)."""
        try:
            with self._io:
                self._hw_stop()
        except DeviceError:
            try:
                self._hw_abort()
            except DeviceError:
                pass

    def _end_move(self, exc: BaseException) -> None:
        self._cancel.set()
        self._rest_deg = None
        st = self._status
        if st is not None:
            st._finish(exc)

    def stop(self) -> None:
        """Decelerate every axis to rest; a running move fails with ``MoveCancelled``.
        Axes whose motor is off are left alone (not an error)."""
        self._end_move(MoveCancelled("stopped"))
        with self._io:
            self._hw_stop()

    def abort(self) -> None:
        """Emergency stop of all axes (does not wait for the I/O lock where the backend allows)."""
        self._aborted = True
        self._end_move(MoveCancelled("aborted"))
        self._hw_abort()

    def close(self) -> None:
        """End the session; a move still running is stopped first (and fails)."""
        if self.busy():
            try:
                self.stop()
            except DeviceError:
                self._end_move(MoveCancelled("closed"))
        self._cancel.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=5.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def axis_kwargs(config) -> dict:
    """Constructor arguments every PolledStage driver reads from a ``StageConfig``."""
    axes = config.axes
    return dict(names=[a.name for a in axes], limits=[AxisLimits(a.lo_deg, a.hi_deg) for a in axes],
                velocity_deg_s=[a.velocity_deg_s for a in axes],
                acceleration_deg_s2=[a.acceleration_deg_s2 for a in axes],
                settle_s=[a.settle_s for a in axes],
                settings=MotionSettings(config.poll_interval_s, config.timeout_factor,
                                        config.timeout_margin_s, config.position_tolerance_deg))
