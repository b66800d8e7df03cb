"""The plan's own time estimate: moves, settles, measurements, transfers (shared by
``sail-rig plan``, the survey's printed estimate and the ETA of the progress bar and window).

Per point in visiting order: the move from the previous target (the slowest axis's
trapezoid, ``sequences.ordering``) and the stage's own settle, the plan's settle, the
measurement, the image transfer.  With readout overlap the transfer of one point runs
during the next move, so only what outlasts that move (and the last point's) counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .ordering import trapezoid_times


@dataclass(frozen=True)
class RigTiming:
    """What a point costs besides its move (seconds) and the speeds of the moves."""

    velocity_deg_s: tuple[float, ...]
    acceleration_deg_s2: tuple[float, ...]
    stage_settle_s: float = 0.0  # the stage's own settle before it reports a move done
    measurement_s: float = 0.02  # go to "done" (the go code reads 0)
    transfer_s: float = 0.06  # reading the held frame back (telemetry and image)
    overlap: bool = True  # the transfer runs during the next move


@dataclass(frozen=True)
class Estimate:
    n: int
    motion_s: float  # the moves alone ("planned motion")
    settle_s: float  # the stage's and the plan's settles
    measurement_s: float
    transfer_s: float  # transfer time not hidden behind a move
    per_point_s: np.ndarray  # (n,) seconds each point adds, in visiting order

    @property
    def total_s(self) -> float:
        return float(np.sum(self.per_point_s))

    def remaining_s(self, n_done: int) -> float:
        """Estimated seconds for the points after the first ``n_done`` (in visiting order)."""
        return float(np.sum(self.per_point_s[max(0, int(n_done)):]))

    def as_dict(self) -> dict:
        return {"n": self.n, "motion_s": self.motion_s, "settle_s": self.settle_s,
                "measurement_s": self.measurement_s, "transfer_s": self.transfer_s,
                "estimated_s": self.total_s}


def estimate_points(points, timing: RigTiming, start_deg: Sequence[float] = (0.0, 0.0, 0.0)) -> Estimate:
    """The estimate of visiting ``points`` (with ``target_deg``, ``settle_s``) in order from ``start_deg``."""
    pts = list(points)
    n = len(pts)
    if n == 0:
        return Estimate(0, 0.0, 0.0, 0.0, 0.0, np.zeros(0))
    t = np.vstack([np.asarray(start_deg, dtype=float)[None, :], np.array([p.target_deg for p in pts], dtype=float)])
    moves = np.max(trapezoid_times(np.diff(t, axis=0), timing.velocity_deg_s, timing.acceleration_deg_s2), axis=-1)
    plan_settle = np.array([float(getattr(p, "settle_s", 0.0)) for p in pts])
    stage_settle = np.full(n, float(timing.stage_settle_s))
    meas = np.full(n, float(timing.measurement_s))
    transfer = np.full(n, float(timing.transfer_s))
    if timing.overlap and n > 1:
        # point k's transfer runs during the move to k+1 (and the stage's settle): count the excess
        hidden = np.minimum(transfer[:-1], moves[1:] + stage_settle[1:])
        transfer = transfer.copy()
        transfer[:-1] -= hidden
    per_point = moves + stage_settle + plan_settle + meas + transfer
    return Estimate(n=n, motion_s=float(moves.sum()), settle_s=float((stage_settle + plan_settle).sum()),
                    measurement_s=float(meas.sum()), transfer_s=float(transfer.sum()), per_point_s=per_point)


class PlanEta:
    """ETA from the plan: the estimate of what remains, corrected by the measured ratio of
    actual to planned time over the points done so far (one function for every progress view);
    the ratio is (elapsed + prior) / (planned + prior), a prior of ``prior_points`` average points.

    ``estimate`` covers the points of this run in visiting order (``estimate_points`` of
    ``plan.remaining(...)``).  Call :meth:`eta_s` with the points done this run and the
    seconds elapsed since the run started.
    """

    def __init__(self, estimate: Estimate, prior_points: float = 5.0):
        self.estimate = estimate
        self._cum = np.concatenate([[0.0], np.cumsum(estimate.per_point_s)])
        # The ratio starts from 1 with the weight of a few average points, so that the first
        # point (start-up, a first move of nothing) does not swing the ETA by its own ratio.
        mean = estimate.total_s / estimate.n if estimate.n else 0.0
        self.prior_s = float(prior_points) * mean

    def planned_s(self, n_done: int) -> float:
        """Planned seconds of the first ``n_done`` points of this run."""
        return float(self._cum[min(max(0, int(n_done)), len(self._cum) - 1)])

    def ratio(self, n_done: int, elapsed_s: float) -> float:
        """Actual over planned time so far (1 before any point is done)."""
        planned = self.planned_s(n_done)
        if n_done <= 0 or not np.isfinite(elapsed_s) or elapsed_s <= 0 or planned + self.prior_s <= 0:
            return 1.0
        return float((elapsed_s + self.prior_s) / (planned + self.prior_s))

    def eta_s(self, n_done: int, elapsed_s: float) -> float:
        remaining = self.estimate.remaining_s(n_done)
        return remaining * self.ratio(n_done, elapsed_s)
