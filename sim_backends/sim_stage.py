"""In-process stages: ``SimStage`` (the motion model on an injectable clock) and ``MockStage`` (instant).

``SimStage`` runs the same watcher and safety logic as the real drivers
(``drivers.stage.PolledStage``); with a ``SimClock`` a survey takes
milliseconds of wall time while the modelled time is realistic.  The
sensor simulator reads ``stage.model.actual_deg()`` at capture time.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from drivers.errors import AxisError
from drivers.stage import AXIS_NAMES, AxisLimits, MotionSettings, MoveStatus, PolledStage, check_targets
from sim_backends.motion import AxisParams, Clock, MotionError, MotionModel, SimClock


def _axis_cfgs(config):
    return list(config.axes)


class SimStage(PolledStage):
    """A simulated table on ``MotionModel``; fault flags through ``model.arm_fault``."""

    def __init__(self, model: MotionModel, limits: Sequence[AxisLimits] | None = None,
                 names: Sequence[str] = AXIS_NAMES, settings: MotionSettings | None = None):
        self.model = model
        n = model.n_axes
        limits = limits or [AxisLimits(-180.0, 180.0)] * n
        ps = [ax.params for ax in model.axes]
        super().__init__(names[:n], limits, [p.velocity_deg_s for p in ps],
                         [p.acceleration_deg_s2 for p in ps], [p.settle_s for p in ps],
                         settings or MotionSettings(poll_interval_s=0.01))
        self._simulated = isinstance(model.clock, SimClock)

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
            raise AxisError(self.names[exc.axis], 1, exc.reason) from None

    def _hw_move(self, target: np.ndarray) -> None:
        for i, t in enumerate(target):
            self._wrap(self.model.move_to, i, float(t))

    def _hw_home(self) -> None:
        for i in range(self.model.n_axes):
            self._wrap(self.model.home, i)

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

    def _hw_actual(self) -> np.ndarray:
        return self.model.actual_deg()

    def _hw_commanded(self) -> np.ndarray:
        return self.model.commanded_deg()

    def _hw_stop(self) -> None:
        for i in range(self.model.n_axes):
            self.model.stop(i)

    def _hw_abort(self) -> None:
        self.model.abort()

    def _hw_enable(self, on: bool) -> None:
        for i in range(self.model.n_axes):
            self.model.set_enabled(i, on)

    def _hw_set_velocity(self, v: np.ndarray) -> None:
        for i, x in enumerate(v):
            self.model.set_velocity(i, float(x))

    def _hw_set_acceleration(self, a: np.ndarray) -> None:
        for i, x in enumerate(a):
            self.model.set_acceleration(i, float(x))


class MockStage:
    """Instant stage for unit tests: a move lands exactly on target at once.

    Records every accepted command in ``log`` (``("move", targets)``, ...);
    limits are checked exactly as the real drivers do.
    """

    def __init__(self, limits: Sequence[AxisLimits] | None = None, names: Sequence[str] = AXIS_NAMES):
        self.names = tuple(names)
        self._limits = tuple(limits or [AxisLimits(-180.0, 180.0)] * len(self.names))
        n = len(self.names)
        self._pos = np.zeros(n)
        self._v = np.full(n, 20.0)
        self._a = np.full(n, 40.0)
        self.enabled = False
        self.log: list[tuple] = []

    @classmethod
    def from_config(cls, config) -> "MockStage":
        m = cls([AxisLimits(a.lo_deg, a.hi_deg) for a in config.axes], [a.name for a in config.axes])
        m._v = np.array([a.velocity_deg_s for a in config.axes])
        m._a = np.array([a.acceleration_deg_s2 for a in config.axes])
        return m

    def _done(self, target) -> MoveStatus:
        st = MoveStatus(target)
        st.actual_deg = self._pos.copy()
        st._finish(None)
        return st

    def move(self, target_deg) -> MoveStatus:
        t = check_targets(target_deg, self._limits, self.names)
        self.log.append(("move", t.copy()))
        self._pos = t.copy()
        return self._done(t)

    def home(self) -> MoveStatus:
        self.log.append(("home",))
        self._pos = np.zeros(len(self.names))
        return self._done(self._pos)

    def actual_deg(self) -> np.ndarray:
        return self._pos.copy()

    def commanded_deg(self) -> np.ndarray:
        return self._pos.copy()

    def stop(self) -> None:
        self.log.append(("stop",))

    def abort(self) -> None:
        self.log.append(("abort",))

    def enable(self) -> None:
        self.enabled = True

    def disable(self) -> None:
        self.enabled = False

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
