"""Shared motion model of a three-axis rotary table, on an injectable clock.

Used by the in-process simulated stage and by the wire-level emulators
(ESP301, AZ Modbus), so that all of them move alike.  Per axis: trapezoidal
profile from velocity and acceleration, settle time, command resolution,
repeatability noise (from an explicit ``numpy.random.Generator``), hard
limits, and fault flags (stall, limit switch, drive alarm).

Two positions per axis.  ``actual_deg(t)`` is what the axis's encoder reads:
what a controller reports and a survey logs.  ``true_deg(t)`` is where the
table really is: the encoder reading plus the axis's ``EncoderError`` (a
cyclic error per turn, backlash on reversal, and a repeatability the encoder
does not see).  With no ``EncoderError`` (the default) the two are equal.
The sensor simulator renders the sun at the true angles.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from drivers.stage import trapezoid_time  # noqa: F401  (one profile-time formula for all)
from sim_backends.clock import Clock, RealClock, SimClock  # noqa: F401  (re-exported)

AXES = ("X", "Y", "Z")


@dataclass
class AxisParams:
    """One simulated axis. The default motion is a direct-drive rotary stage's (the emulators'
    defaults): fast enough that a 400-point survey on the wire takes under two minutes.  A
    survey's small Z steps are acceleration-limited, so the acceleration sets its duration."""

    velocity_deg_s: float = 120.0
    acceleration_deg_s2: float = 1800.0
    settle_s: float = 0.03
    resolution_deg: float = 0.001
    repeatability_deg: float = 0.002  # 1 sigma scatter of where a move ends (the encoder sees it)
    hard_lo_deg: float = -190.0
    hard_hi_deg: float = 190.0


@dataclass(frozen=True)
class EncoderError:
    """What one axis's encoder does not see (all zero: a perfect encoder).

    true = encoder + cyclic_deg sin(encoder + cyclic_phase) + cyclic2_deg sin(2 encoder + cyclic2_phase)
           - sign(last move) backlash_deg / 2 + e,   e ~ N(0, repeatability_deg) drawn per move.
    """

    cyclic_deg: float = 0.0  # amplitude of the once-per-turn error
    cyclic_phase: float = 0.0  # rad
    cyclic2_deg: float = 0.0  # amplitude of the twice-per-turn error
    cyclic2_phase: float = 0.0
    backlash_deg: float = 0.0  # lost motion: the load lags the encoder by half of it
    repeatability_deg: float = 0.0  # 1 sigma per move, unseen by the encoder

    @property
    def perfect(self) -> bool:
        return not (self.cyclic_deg or self.cyclic2_deg or self.backlash_deg or self.repeatability_deg)

    def offset_deg(self, encoder_deg, direction: float, random_deg: float) -> np.ndarray:
        """true - encoder (deg) at encoder readings ``encoder_deg``."""
        a = np.radians(np.asarray(encoder_deg, dtype=float))
        return (self.cyclic_deg * np.sin(a + self.cyclic_phase) + self.cyclic2_deg * np.sin(2 * a + self.cyclic2_phase)
                - 0.5 * self.backlash_deg * direction + random_deg)


class FaultKind:
    STALL = "stall"  # the axis accepts moves but never gets there
    LIMIT = "limit"  # the limit switch trips half way
    ALARM = "alarm"  # the drive alarms at the start of a move


@dataclass
class _Phase:
    t0: float
    p0: float
    v0: float
    a: float
    dur: float


@dataclass
class AxisState:
    params: AxisParams
    phases: list[_Phase] = field(default_factory=list)
    pos_deg: float = 0.0  # position at rest (end of last profile)
    commanded_deg: float = 0.0
    t_end: float = 0.0  # end of the profile (before settling)
    enabled: bool = True
    stalled: bool = False  # a stalled move in progress (never done)
    limit_tripped: str | None = None  # "+" / "-" once a limit switch tripped
    alarm: int = 0  # drive alarm code, 0 none
    homed: bool = False
    faults: set = field(default_factory=set)  # armed FaultKind values
    encoder: EncoderError = field(default_factory=EncoderError)
    direction: float = 1.0  # sign of the last move (backlash)
    random_deg: float = 0.0  # this move's unseen repeatability error


def _trapezoid(t0: float, p0: float, p1: float, v: float, a: float) -> list[_Phase]:
    d = p1 - p0
    s = 1.0 if d >= 0 else -1.0
    d = abs(d)
    if d == 0:
        return []
    if d >= v * v / a:
        ta = v / a
        tc = (d - v * v / a) / v
        vp = v
    else:
        ta = math.sqrt(d / a)
        tc = 0.0
        vp = a * ta
    da = 0.5 * a * ta * ta
    return [
        _Phase(t0, p0, 0.0, s * a, ta),
        _Phase(t0 + ta, p0 + s * da, s * vp, 0.0, tc),
        _Phase(t0 + ta + tc, p0 + s * (da + vp * tc), s * vp, -s * a, ta),
    ]


def _eval(phases: list[_Phase], rest: float, t: float) -> tuple[float, float]:
    """Position and velocity at time t."""
    for ph in phases:
        if t < ph.t0:
            return ph.p0, 0.0
        if t <= ph.t0 + ph.dur:
            dt = t - ph.t0
            return ph.p0 + ph.v0 * dt + 0.5 * ph.a * dt * dt, ph.v0 + ph.a * dt
    return rest, 0.0


class MotionError(Exception):
    """A command the model refuses (motor off, alarm active)."""

    def __init__(self, axis: int, reason: str):
        self.axis, self.reason = axis, reason
        super().__init__(f"axis {axis}: {reason}")


class MotionModel:
    """Three rotary axes; ``axis`` arguments are 0-based indices."""

    def __init__(
        self,
        params: Sequence[AxisParams] | None = None,
        clock: Clock | None = None,
        rng: np.random.Generator | None = None,
        n_axes: int = 3,
        encoders: Sequence[EncoderError] | None = None,
    ):
        params = list(params) if params is not None else [AxisParams() for _ in range(n_axes)]
        self.clock: Clock = clock if clock is not None else RealClock()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.axes = [AxisState(p) for p in params]
        if encoders is not None:
            encoders = list(encoders)
            if len(encoders) != len(self.axes):
                raise ValueError(f"{len(encoders)} encoder errors for {len(self.axes)} axes")
            for ax, e in zip(self.axes, encoders):
                ax.encoder = e
        self.lock = threading.RLock()

    @property
    def n_axes(self) -> int:
        return len(self.axes)

    # ---- state ----------------------------------------------------------
    def _pos(self, i: int, t: float) -> tuple[float, float]:
        ax = self.axes[i]
        return _eval(ax.phases, ax.pos_deg, t)

    def actual_deg(self, t: float | None = None) -> np.ndarray:
        """Joint angles (deg) as the encoders read them at time t (default now), shape (n_axes,):
        what the controllers report and a survey logs."""
        with self.lock:
            t = self.clock.now() if t is None else t
            return np.array([self._pos(i, t)[0] for i in range(self.n_axes)])

    def true_deg(self, t: float | None = None) -> np.ndarray:
        """Where the table really is (deg): the encoder reading plus each axis's EncoderError."""
        with self.lock:
            t = self.clock.now() if t is None else t
            out = np.empty(self.n_axes)
            for i, ax in enumerate(self.axes):
                e = self._pos(i, t)[0]
                out[i] = e if ax.encoder.perfect else e + float(ax.encoder.offset_deg(e, ax.direction, ax.random_deg))
            return out

    def commanded_deg(self) -> np.ndarray:
        with self.lock:
            return np.array([ax.commanded_deg for ax in self.axes])

    def is_moving(self, i: int, t: float | None = None) -> bool:
        """True while the profile runs (not counting settle)."""
        with self.lock:
            t = self.clock.now() if t is None else t
            ax = self.axes[i]
            return ax.stalled or t < ax.t_end

    def is_done(self, i: int, t: float | None = None) -> bool:
        """Motion done: profile finished and settled (a stalled axis is never done)."""
        with self.lock:
            t = self.clock.now() if t is None else t
            ax = self.axes[i]
            self._check_trip(i, t)
            return not ax.stalled and t >= ax.t_end + ax.params.settle_s

    def _check_trip(self, i: int, t: float) -> None:
        ax = self.axes[i]
        if getattr(ax, "_pending_trip", None) and t >= ax.t_end:
            ax.limit_tripped = ax._pending_trip
            ax._pending_trip = None

    def done_time(self, i: int) -> float:
        with self.lock:
            ax = self.axes[i]
            return math.inf if ax.stalled else ax.t_end + ax.params.settle_s

    def poll_faults(self, i: int) -> None:
        with self.lock:
            self._check_trip(i, self.clock.now())

    # ---- commands -------------------------------------------------------
    def arm_fault(self, i: int, kind: str) -> None:
        with self.lock:
            self.axes[i].faults.add(kind)

    def clear_fault(self, i: int, kind: str | None = None) -> None:
        with self.lock:
            ax = self.axes[i]
            if kind is None:
                ax.faults.clear()
            else:
                ax.faults.discard(kind)

    def set_enabled(self, i: int, on: bool) -> None:
        with self.lock:
            if not on:
                self._halt(i, self.clock.now())
            self.axes[i].enabled = bool(on)

    def set_velocity(self, i: int, v_deg_s: float) -> None:
        with self.lock:
            if not v_deg_s > 0:
                raise ValueError("velocity must be > 0")
            self.axes[i].params.velocity_deg_s = float(v_deg_s)

    def set_acceleration(self, i: int, a_deg_s2: float) -> None:
        with self.lock:
            if not a_deg_s2 > 0:
                raise ValueError("acceleration must be > 0")
            self.axes[i].params.acceleration_deg_s2 = float(a_deg_s2)

    def move_to(self, i: int, target_deg: float) -> None:
        """Start an absolute move of axis i (starts from wherever it is now)."""
        with self.lock:
            ax = self.axes[i]
            p = ax.params
            t = self.clock.now()
            if not ax.enabled:
                raise MotionError(i, "motor off")
            if ax.alarm:
                raise MotionError(i, f"alarm {ax.alarm:#x} active")
            if FaultKind.ALARM in ax.faults:
                ax.alarm = 0x10  # excessive position deviation
                raise MotionError(i, "drive alarm")
            cmd = round(float(target_deg) / p.resolution_deg) * p.resolution_deg
            ax.commanded_deg = cmd
            ax.limit_tripped = None
            ax._pending_trip = None
            p0, v0 = self._pos(i, t)
            if v0 != 0.0:  # retarget while moving: finish at rest first (simple model)
                self._halt(i, t)
                p0 = ax.pos_deg
            if FaultKind.STALL in ax.faults:
                ax.phases, ax.pos_deg, ax.stalled, ax.t_end = [], p0, True, t
                return
            final = cmd + float(self.rng.normal(0.0, p.repeatability_deg))
            if not ax.encoder.perfect:
                if final != p0:
                    ax.direction = 1.0 if final > p0 else -1.0
                ax.random_deg = float(self.rng.normal(0.0, ax.encoder.repeatability_deg))
            trip = None
            if final > p.hard_hi_deg:
                final, trip = p.hard_hi_deg, "+"
            elif final < p.hard_lo_deg:
                final, trip = p.hard_lo_deg, "-"
            if FaultKind.LIMIT in ax.faults:
                final = p0 + 0.5 * (final - p0)
                trip = "+" if cmd >= p0 else "-"
            ax.phases = _trapezoid(t, p0, final, p.velocity_deg_s, p.acceleration_deg_s2)
            ax.pos_deg = final
            ax.t_end = t + sum(ph.dur for ph in ax.phases)
            ax.stalled = False
            ax._pending_trip = trip

    def move_by(self, i: int, delta_deg: float) -> None:
        with self.lock:
            self.move_to(i, self.axes[i].commanded_deg + float(delta_deg))

    def home(self, i: int) -> None:
        with self.lock:
            self.move_to(i, 0.0)
            self.axes[i].homed = True

    def _halt(self, i: int, t: float) -> None:
        ax = self.axes[i]
        p, _ = self._pos(i, t)
        ax.phases, ax.pos_deg, ax.t_end, ax.stalled = [], p, t, False
        ax._pending_trip = None

    def stop(self, i: int) -> None:
        """Decelerate to rest at the axis acceleration."""
        with self.lock:
            ax = self.axes[i]
            t = self.clock.now()
            p0, v0 = self._pos(i, t)
            ax.stalled = False
            ax._pending_trip = None
            if v0 == 0.0:
                self._halt(i, t)
                return
            a = ax.params.acceleration_deg_s2
            dur = abs(v0) / a
            ph = _Phase(t, p0, v0, -math.copysign(a, v0), dur)
            ax.phases = [ph]
            ax.pos_deg = p0 + v0 * dur + 0.5 * ph.a * dur * dur
            ax.t_end = t + dur

    def abort(self, i: int | None = None) -> None:
        """Emergency: halt at once (all axes when i is None)."""
        with self.lock:
            t = self.clock.now()
            for k in range(self.n_axes) if i is None else [i]:
                self._halt(k, t)

    def power_off(self, reset_alarms: bool = True) -> np.ndarray:
        """The drive loses power: every axis halts at once, its motor off (and its alarm cleared,
        ``reset_alarms``).  Returns the encoder readings where the table stands, the zero a
        controller's position counter restarts from (docs/protocols.md section 2)."""
        with self.lock:
            self.abort()
            zero = np.asarray(self.actual_deg(), dtype=float).copy()
            for i in range(self.n_axes):
                self.set_enabled(i, False)
                if reset_alarms:
                    self.reset_alarm(i)
            return zero

    def reset_alarm(self, i: int) -> None:
        with self.lock:
            ax = self.axes[i]
            ax.alarm = 0
            ax.faults.discard(FaultKind.ALARM)
            ax.limit_tripped = None

    def trapezoid_time(self, i: int, distance_deg: float) -> float:
        p = self.axes[i].params
        return trapezoid_time(distance_deg, p.velocity_deg_s, p.acceleration_deg_s2)
