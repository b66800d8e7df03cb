"""The ``Stage`` interface for a three-axis rotary table, its move status, limits, and factory.

Units: degrees at this edge (``_deg``, ``_deg_s``, ``_deg_s2``); joint angles
are length-3 sequences ``(theta1, theta2, theta3)`` for axes X, Y, Z.

``PolledStage`` holds the logic every backend shares (limit checks before
any byte goes to the wire, the move watcher with a stall timeout computed
from distance and speed, stopping every axis on any failure, interruptible
waits); a backend supplies a few ``_hw_*`` primitives.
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


# --------------------------------------------------------------------------- protocol
@runtime_checkable
class Stage(Protocol):
    """Three rotary axes (X, Y, Z outer to inner)."""

    names: tuple[str, ...]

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


class PolledStage:
    """Move watcher and safety logic on top of ``_hw_*`` primitives (called under ``self._io``)."""

    def __init__(self, names: Sequence[str], limits: Sequence[AxisLimits],
                 velocity_deg_s: Sequence[float], acceleration_deg_s2: Sequence[float],
                 settle_s: Sequence[float] | float = 0.0, settings: MotionSettings | None = None):
        self.names = tuple(names)
        self._limits = tuple(limits)
        self._v = np.asarray(velocity_deg_s, dtype=float).copy()
        self._a = np.asarray(acceleration_deg_s2, dtype=float).copy()
        self._settle = np.broadcast_to(np.asarray(settle_s, dtype=float), (len(self.names),)).copy()
        self.settings = settings or MotionSettings()
        self._io = threading.RLock()
        self._state = threading.Lock()
        self._status: MoveStatus | None = None
        self._cancel = threading.Event()
        self._aborted = False
        self._thread: threading.Thread | None = None

    # ---- primitives a backend provides
    def _hw_move(self, target_deg: np.ndarray) -> None: raise NotImplementedError
    def _hw_home(self) -> None: raise NotImplementedError
    def _hw_poll(self) -> np.ndarray: raise NotImplementedError  # bool done per axis; raises AxisError
    def _hw_actual(self) -> np.ndarray: raise NotImplementedError
    def _hw_commanded(self) -> np.ndarray: raise NotImplementedError
    def _hw_stop(self) -> None: raise NotImplementedError
    def _hw_abort(self) -> None: raise NotImplementedError
    def _hw_enable(self, on: bool) -> None: raise NotImplementedError
    def _hw_set_velocity(self, v: np.ndarray) -> None: pass
    def _hw_set_acceleration(self, a: np.ndarray) -> None: pass

    def _now(self) -> float:
        return time.monotonic()

    def _sleep(self, dt: float) -> None:
        """Interruptible pause of the watcher (returns early on stop/abort)."""
        self._cancel.wait(dt)

    # ---- public API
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
        with self._io:
            self._hw_enable(True)

    def disable(self) -> None:
        self._end_move(MoveCancelled("motors disabled"))
        with self._io:
            self._hw_enable(False)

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

    def _start(self, target: np.ndarray, home: bool) -> MoveStatus:
        with self._state:
            if self.busy():
                raise DeviceError("a move is in progress: stop it or wait for it first")
            self._cancel.clear()
            self._aborted = False
            with self._io:
                start = self._hw_actual()
            expected = self.expected_time_s(start, target)
            status = MoveStatus(target, expected)
            self._status = status
            t0 = self._now()
            try:
                with self._io:
                    self._hw_home() if home else self._hw_move(target)
            except DeviceError as exc:
                self._safe_stop()
                status._finish(exc)
                return status
            if self._cancel.is_set():  # stop()/abort() raced with the start: repeat it now
                self._hw_abort() if self._aborted else self._safe_stop()
                return status
            timeout = self.settings.timeout_factor * expected + self.settings.timeout_margin_s
            if home:
                timeout = max(timeout, self.settings.home_timeout_s)
            self._thread = threading.Thread(target=self._watch, args=(status, t0, timeout),
                                            name="stage-move", daemon=True)
            self._thread.start()
            return status

    def _watch(self, status: MoveStatus, t0: float, timeout_s: float) -> None:
        s = self.settings
        try:
            while not self._cancel.is_set():
                with self._io:
                    if self._cancel.is_set():
                        break
                    done = np.asarray(self._hw_poll(), dtype=bool)
                elapsed = self._now() - t0
                if done.all():
                    with self._io:
                        actual = self._hw_actual()
                    status.actual_deg = actual
                    err = np.abs(actual - status.target_deg)
                    bad = np.flatnonzero(err > s.position_tolerance_deg)
                    if bad.size:
                        i = int(bad[0])
                        raise AxisError(self.names[i], 0,
                                        f"stopped at {actual[i]:.4f} deg, target {status.target_deg[i]:.4f} deg")
                    status._finish(None)
                    return
                if elapsed > timeout_s:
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
            status._finish(exc)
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
        st = self._status
        if st is not None:
            st._finish(exc)

    def stop(self) -> None:
        """Decelerate every axis to rest; a running move fails with ``MoveCancelled``."""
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


# --------------------------------------------------------------------------- factory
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
        return SimStage.from_config(config, clock=clock, rng=rng, sim=sim)
    if driver == "mock":
        from sim_backends.sim_stage import MockStage
        return MockStage.from_config(config)
    raise ValueError(f"unknown stage driver {driver!r}")
