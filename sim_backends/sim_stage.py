"""In-process stages: ``SimStage`` (the motion model on an injectable clock) and ``MockStage`` (instant).

``SimStage`` runs the same watcher and safety logic as the real drivers
(``drivers.stage.PolledStage``); with a ``SimClock`` a survey takes
milliseconds of wall time while the modelled time is realistic.  The
sensor simulator reads ``stage.model.actual_deg()`` (the table's true angles)
at capture time.

Both power up as the controllers do (docs/protocols.md section 2): motors off, and
positions read 0 wherever the table stands (``SimStage`` keeps the offset
between the true angles and its readings; a home finds the true zero).
``power_cycle()`` is the fault of a controller that loses power mid-run.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from drivers.errors import AxisError, NotReadyError, PositionLost
from drivers.stage import (AXIS_NAMES, AxisLimits, HwAxis, MotionSettings, MotorState, MoveStatus, PolledStage,
                           check_targets)
from sim_backends.motion import AxisParams, Clock, MotionError, MotionModel, SimClock


def _axis_cfgs(config):
    return list(config.axes)


class SimStage(PolledStage):
    """A simulated table on ``MotionModel``; fault flags through ``model.arm_fault``.

    ``power_up``: start as a controller that just powered up (motors off, reading 0 where the
    table stands).  ``zero``: the true angle of each axis where it reads 0."""

    def __init__(self, model: MotionModel, limits: Sequence[AxisLimits] | None = None,
                 names: Sequence[str] = AXIS_NAMES, settings: MotionSettings | None = None,
                 power_up: bool = True):
        self.model = model
        n = model.n_axes
        limits = limits or [AxisLimits(-180.0, 180.0)] * n
        ps = [ax.params for ax in model.axes]
        super().__init__(names[:n], limits, [p.velocity_deg_s for p in ps],
                         [p.acceleration_deg_s2 for p in ps], [p.settle_s for p in ps],
                         settings or MotionSettings(poll_interval_s=0.01))
        self._simulated = isinstance(model.clock, SimClock)
        self.zero = np.zeros(n)
        self.power_cycles = 0
        if power_up:
            self._power_up()

    @classmethod
    def from_config(cls, config, clock: Clock | None = None, rng=None, sim=None) -> "SimStage":
        """From a ``StageConfig``; ``sim`` (a ``SimConfig``) gives the seed and may replace the speeds."""
        axes = _axis_cfgs(config)
        seed = getattr(sim, "seed", 1)

        def pick(name, a):
            v = getattr(sim, name, None)
            return getattr(a, name) if v is None else v

        params = [AxisParams(velocity_deg_s=pick("velocity_deg_s", a),
                             acceleration_deg_s2=pick("acceleration_deg_s2", a),
                             settle_s=pick("settle_s", a)) for a in axes]
        model = MotionModel(params, clock=clock if clock is not None else SimClock(),
                            rng=rng if rng is not None else np.random.default_rng(seed))
        settings = MotionSettings(poll_interval_s=0.01, timeout_factor=config.timeout_factor,
                                  timeout_margin_s=config.timeout_margin_s,
                                  position_tolerance_deg=config.position_tolerance_deg)
        return cls(model, [AxisLimits(a.lo_deg, a.hi_deg) for a in axes], [a.name for a in axes], settings)

    # ---- power
    def _power_up(self) -> None:
        m = self.model
        with m.lock:
            self.zero = m.power_off(reset_alarms=False)

    def power_cycle(self) -> None:
        """The simulated controller loses power and comes back (the in-process fault)."""
        with self._io:
            self._power_up()
            self.power_cycles += 1

    def identify(self) -> str:
        return "simulated table (in-process motion model)"

    # ---- time
    def _now(self) -> float:
        return self.model.clock.now()

    def _sleep(self, dt: float) -> None:
        if self._simulated:
            # jump straight to the next axis's done time when it is near; instant in wall time
            t = self.model.clock.now()
            ahead = [d for d in (self.model.done_time(i) for i in range(self.model.n_axes)) if d > t]
            nxt = min(ahead, default=t + dt)
            # to an instant, not by an interval: a sensor readout meanwhile on the same clock overlaps
            self.model.clock.advance_to(t + max(min(nxt - t, dt), 1e-6))
        else:
            self._cancel.wait(dt)

    # ---- primitives
    def _wrap(self, fn, *args):
        try:
            return fn(*args)
        except MotionError as exc:
            name = self.names[exc.axis]
            if exc.reason == "motor off":
                raise NotReadyError({name: "motor off"}) from None
            raise AxisError(name, 1, exc.reason) from None

    def _hw_move(self, target: np.ndarray) -> None:
        for i, t in enumerate(target):
            self._wrap(self.model.move_to, i, float(t) + self.zero[i])

    def _hw_home(self) -> None:
        for i in range(self.model.n_axes):
            self._wrap(self.model.home, i)
            self.zero[i] = 0.0  # the home switch sits at the true zero

    def _hw_poll(self) -> np.ndarray:
        done = np.zeros(self.model.n_axes, dtype=bool)
        for i, ax in enumerate(self.model.axes):
            done[i] = self.model.is_done(i)
            if ax.limit_tripped:
                raise AxisError(self.names[i], 4 if ax.limit_tripped == "+" else 5,
                                f"{'positive' if ax.limit_tripped == '+' else 'negative'} hardware limit detected")
            if ax.alarm:
                raise AxisError(self.names[i], ax.alarm, "drive alarm")
        return done

    def _hw_motors(self, with_moving: bool = True) -> list[HwAxis]:
        out = []
        for i, ax in enumerate(self.model.axes):
            code, text = 0, ""
            if ax.alarm:
                code, text = ax.alarm, "drive alarm"
            elif ax.limit_tripped:
                code, text = (4, "positive hardware limit") if ax.limit_tripped == "+" else (5, "negative hardware limit")
            out.append(HwAxis(ax.enabled, self.model.is_moving(i) if with_moving else False, code, text))
        return out

    def _hw_actual(self) -> np.ndarray:
        return self.model.actual_deg() - self.zero

    def _hw_commanded(self) -> np.ndarray:
        return self.model.commanded_deg() - self.zero

    def _hw_stop(self) -> None:
        for i in range(self.model.n_axes):
            self.model.stop(i)

    def _hw_abort(self) -> None:
        self.model.abort()

    def _hw_enable(self, on: bool) -> None:
        for i in range(self.model.n_axes):
            if on:
                self.model.reset_alarm(i)  # motor on clears a drive fault, as on the ESP301
            self.model.set_enabled(i, on)

    def _hw_set_velocity(self, v: np.ndarray) -> None:
        for i, x in enumerate(v):
            self.model.set_velocity(i, float(x))

    def _hw_set_acceleration(self, a: np.ndarray) -> None:
        for i, x in enumerate(a):
            self.model.set_acceleration(i, float(x))


class MockStage:
    """Instant stage for unit tests: a move lands exactly on target at once.

    Records every accepted command in ``log`` (``("move", targets)``, ...); limits and motor
    state are checked exactly as the real drivers do (it powers up with the motors off).
    """

    def __init__(self, limits: Sequence[AxisLimits] | None = None, names: Sequence[str] = AXIS_NAMES):
        self.names = tuple(names)
        self._limits = tuple(limits or [AxisLimits(-180.0, 180.0)] * len(self.names))
        n = len(self.names)
        self._pos = np.zeros(n)
        self._v = np.full(n, 20.0)
        self._a = np.full(n, 40.0)
        self._on = np.zeros(n, dtype=bool)
        self._referenced = np.zeros(n, dtype=bool)
        self._lost = np.zeros(n, dtype=bool)
        self._ours = np.zeros(n, dtype=bool)  # turned on by this client
        self.log: list[tuple] = []

    @property
    def enabled(self) -> bool:
        return bool(self._on.all())

    @classmethod
    def from_config(cls, config) -> "MockStage":
        m = cls([AxisLimits(a.lo_deg, a.hi_deg) for a in config.axes], [a.name for a in config.axes])
        m._v = np.array([a.velocity_deg_s for a in config.axes])
        m._a = np.array([a.acceleration_deg_s2 for a in config.axes])
        return m

    def identify(self) -> str:
        return "mock table (instant)"

    def _done(self, target) -> MoveStatus:
        st = MoveStatus(target)
        st.actual_deg = self._pos.copy()
        st._finish(None)
        return st

    def _check_ready(self, home: bool = False) -> None:
        gone = [n for n, on, ours in zip(self.names, self._on, self._ours) if ours and not on]
        if gone:
            self.mark_lost()
            self._ours[:] = False
            raise PositionLost(gone, "the motor this session turned on is off again (power cycle?); nothing sent")
        if not home and self._lost.any():
            raise PositionLost([n for n, lost in zip(self.names, self._lost) if lost],
                               "lost earlier and not homed since; nothing sent")
        off = {name: "motor off" for name, on in zip(self.names, self._on) if not on}
        if off:
            raise NotReadyError(off)

    def move(self, target_deg) -> MoveStatus:
        t = check_targets(target_deg, self._limits, self.names)
        self._check_ready()
        self.log.append(("move", t.copy()))
        self._pos = t.copy()
        return self._done(t)

    def home(self) -> MoveStatus:
        self._check_ready(home=True)
        self.log.append(("home",))
        self._pos = np.zeros(len(self.names))
        self.mark_referenced()
        return self._done(self._pos)

    def motor_state(self) -> tuple[MotorState, ...]:
        return tuple(MotorState(n, bool(on), bool(r and not lost), False, 0, "", bool(lost))
                     for n, on, r, lost in zip(self.names, self._on, self._referenced, self._lost))

    def mark_referenced(self, axes=None) -> None:
        for i, n in enumerate(self.names):
            if axes is None or n in axes:
                self._referenced[i], self._lost[i] = True, False

    def mark_lost(self, axes=None) -> None:
        for i, n in enumerate(self.names):
            if axes is None or n in axes:
                self._lost[i], self._referenced[i] = True, False

    def power_cycle(self) -> None:
        """Motors off, positions 0 (instant); the next move finds out."""
        self._on[:] = False
        self._pos[:] = 0.0

    def actual_deg(self) -> np.ndarray:
        return self._pos.copy()

    def commanded_deg(self) -> np.ndarray:
        return self._pos.copy()

    def stop(self) -> None:
        self.log.append(("stop",))

    def abort(self) -> None:
        self.log.append(("abort",))

    def enable(self) -> None:
        self._on[:] = True
        self._ours[:] = True
        self.log.append(("enable",))

    def disable(self) -> None:
        self._on[:] = False
        self._ours[:] = False
        self._referenced[:] = False  # the reference lapses, as in PolledStage.disable
        self.log.append(("disable",))

    def velocity_deg_s(self) -> np.ndarray:
        return self._v.copy()

    def set_velocity(self, v_deg_s) -> None:
        self._v = np.asarray(v_deg_s, dtype=float).copy()

    def acceleration_deg_s2(self) -> np.ndarray:
        return self._a.copy()

    def set_acceleration(self, a_deg_s2) -> None:
        self._a = np.asarray(a_deg_s2, dtype=float).copy()

    def limits(self) -> tuple[AxisLimits, ...]:
        return self._limits

    def set_limits(self, limits) -> None:
        self._limits = tuple(limits)

    def close(self) -> None:
        pass
