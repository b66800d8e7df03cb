"""Plans: what the sequencer runs, as a list of points, each a short sequence of steps.

A plan is data: its parameters (stored in the run file, so that ``--resume``
rebuilds the same plan) and its points, each with the joint targets that
present one sun direction to the sensor.  ``Point.steps()`` gives the small
steps of one point (move, settle, capture, record); the engine runs them and
checkpoints after each record.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterable, Sequence

import numpy as np

from sail_rig.kinematics import LabParams, joint_candidates, joints_for_sun
from sail_rig.survey import ring_grid

from .ordering import ORDERS, order_points, path_motion_s, solve_tour


# ----------------------------------------------------------------------------- steps
@dataclass(frozen=True)
class Move:
    target_deg: tuple[float, float, float]


@dataclass(frozen=True)
class Settle:
    seconds: float


@dataclass(frozen=True)
class Capture:
    lamp_required: bool = True  # a dark frame with the lamp on is a fault to suspend on


@dataclass(frozen=True)
class Record:
    pass


Step = Move | Settle | Capture | Record


@dataclass(frozen=True)
class Point:
    """One plan point: index in the plan (the run file's ``point``), ring, targets."""

    index: int
    ring: int
    target_deg: tuple[float, float, float]
    zeta_deg: float = float("nan")
    az_deg: float = float("nan")
    settle_s: float = 0.0
    lamp_required: bool = True

    def steps(self) -> list[Step]:
        steps: list[Step] = [Move(self.target_deg)]
        if self.settle_s > 0:
            steps.append(Settle(self.settle_s))
        steps += [Capture(self.lamp_required), Record()]
        return steps


@dataclass(frozen=True)
class LimitViolation:
    point: int
    axis: str
    target_deg: float
    limit_deg: float

    def __str__(self) -> str:
        side = "above" if self.target_deg > self.limit_deg else "below"
        return (f"point {self.point}: axis {self.axis} target {self.target_deg:.3f} deg "
                f"{side} limit {self.limit_deg:.3f} deg")


@dataclass
class Plan:
    """A plan's name, parameters (JSON-able), rings (for the run file) and ordered points."""

    name: str
    parameters: dict
    points: list[Point]
    rings: dict = field(default_factory=dict)  # zeta_lo_deg, zeta_hi_deg, count
    order_info: dict = field(default_factory=dict)  # how the order was made (solver, planned motion)

    @property
    def n(self) -> int:
        return len(self.points)

    def remaining(self, recorded: Iterable[int] = ()) -> list[Point]:
        """The points not yet recorded, in plan order."""
        done = set(int(i) for i in recorded)
        return [p for p in self.points if p.index not in done]

    def preflight(self, limits, names: Sequence[str] = ("X", "Y", "Z")) -> list[LimitViolation]:
        """Every target outside the software limits (``limits``: per axis ``lo_deg``/``hi_deg``)."""
        bad = []
        for p in self.points:
            for axis, v, lim in zip(names, p.target_deg, limits):
                if not np.isfinite(v) or v > lim.hi_deg:
                    bad.append(LimitViolation(p.index, axis, v, lim.hi_deg))
                elif v < lim.lo_deg:
                    bad.append(LimitViolation(p.index, axis, v, lim.lo_deg))
        return bad

    def targets_deg(self) -> np.ndarray:
        """(n, 3) targets indexed by point index."""
        out = np.full((self.n, 3), np.nan)
        for p in self.points:
            out[p.index] = p.target_deg
        return out

    def plan_points(self) -> dict:
        """Per-point arrays for the run file's /plan group, indexed by point index."""
        pts = sorted(self.points, key=lambda p: p.index)
        return {"targets_deg": np.array([p.target_deg for p in pts]),
                "ring": np.array([p.ring for p in pts], dtype=np.int32),
                "zeta_deg": np.array([p.zeta_deg for p in pts]),
                "az_deg": np.array([p.az_deg for p in pts]),
                "order": np.array([p.index for p in self.points], dtype=np.int32)}


# ----------------------------------------------------------------------------- plans
def _check_plan(*, n, zeta_max_deg, n_rings, az_offset, settle_s, theta1_deg, velocity_deg_s,
                acceleration_deg_s2) -> None:
    """ValueError naming the first parameter a ring survey cannot be planned with."""
    def finite(name, v):
        if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")

    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not isinstance(n_rings, (int, np.integer)) or n_rings < 2:
        raise ValueError(f"a ring survey needs an integer number of rings of at least 2, got {n_rings!r}")
    if n_rings > n:
        raise ValueError(f"{n_rings} rings need at least {n_rings} points, got {n}")
    for name, v in (("zeta_max_deg", zeta_max_deg), ("az_offset", az_offset), ("settle_s", settle_s),
                    ("theta1_deg", theta1_deg)):
        finite(name, v)
    if not 0 < zeta_max_deg < 90:
        raise ValueError(f"zeta_max_deg must be above 0 and below 90, got {zeta_max_deg}")
    if settle_s < 0:
        raise ValueError(f"settle_s must not be negative, got {settle_s}")
    for name, v in (("velocity_deg_s", velocity_deg_s), ("acceleration_deg_s2", acceleration_deg_s2)):
        a = np.asarray(v, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a) & (a > 0)):
            raise ValueError(f"{name} must be three positive finite numbers (one per axis), got {np.ravel(a).tolist()}")


TOUR_MAX_POINTS = 2000  # above it a "tour" is planned in the serpentine order (ring_survey)


def ring_survey(n: int = 400, zeta_max_deg: float = 70.0, n_rings: int = 13, az_offset: float = 0.0,
                settle_s: float = 0.2, theta1_deg: float | None = 0.0, lab: LabParams | None = None,
                order: str = "tour", velocity_deg_s=(10.0, 10.0, 20.0), acceleration_deg_s2=(20.0, 20.0, 40.0),
                name: str = "ring_survey", start_deg=(0.0, 0.0, 0.0), limits_deg=None, effort: int = 1,
                overlap_readout: bool = True, stored: dict | None = None) -> Plan:
    """The ring survey of docs/conventions.md section 6, visiting order chosen to minimise motion time.

    Targets come from the inverse kinematics of Eq. 51 with ``lab`` (the nominal
    mounting unless a calibration is given).  ``order``: "tour" (default: the
    shortest open path from ``start_deg`` at the given speeds, choosing among every
    joint solution within ``limits_deg`` ((3, 2) lo/hi per axis)), "serpentine"
    (theta1 held, theta2 tilting to the ring, theta3 sweeping each ring, reversing
    from ring to ring) or "grid".  ``theta1_deg=None`` frees theta1 for the tour
    (tip/tilt solutions join the candidates).  ``stored`` (a run file's /plan: "order",
    "targets_deg") rebuilds the same plan without solving again (``--resume``).
    ``overlap_readout`` False: the engine reads each frame before the next move.
    """
    if order not in ORDERS:
        raise ValueError(f"unknown order {order!r} (use one of {', '.join(ORDERS)})")
    _check_plan(n=n, zeta_max_deg=zeta_max_deg, n_rings=n_rings, az_offset=az_offset, settle_s=settle_s,
                theta1_deg=held_or_zero(theta1_deg), velocity_deg_s=velocity_deg_s,
                acceleration_deg_s2=acceleration_deg_s2)
    grid = ring_grid(n, zeta_max_deg, n_rings, az_offset)
    lab_ = lab or LabParams()
    held = 0.0 if theta1_deg is None else float(theta1_deg)
    closed = np.degrees(joints_for_sun(grid.sun_vectors, lab_, theta1=np.radians(held)))
    v = [float(x) for x in velocity_deg_s]
    acc = [float(x) for x in acceleration_deg_s2]
    start = tuple(float(x) for x in start_deg)
    info: dict = {"order": order}
    if stored is not None and _stored_fits(stored, grid.n):
        targets = np.asarray(stored["targets_deg"], dtype=float)
        visit = [int(i) for i in np.asarray(stored["order"])]
        info.update(solver="stored in the run file")
    elif order == "tour" and grid.n > TOUR_MAX_POINTS:
        # The tour's move-time matrix grows as n^2 (100 000 points: 224 GiB, a MemoryError) and LKH-3's
        # time faster (2000 points: a minute): above the cap the serpentine order, said in the plan.
        targets = closed
        visit = [p.index for p in order_points(
            [Point(index=i, ring=int(grid.ring[i]), target_deg=tuple(float(x) for x in closed[i]))
             for i in range(grid.n)], "serpentine", v, acc, start)]
        info.update(solver=f"serpentine: {grid.n} points are more than the tour solver takes "
                           f"({TOUR_MAX_POINTS})")
    elif order == "tour":
        lim = None if limits_deg is None else np.radians(np.asarray(limits_deg, dtype=float))
        cands = [np.degrees(c) for c in joint_candidates(
            grid.sun_vectors, lab_, theta1=None if theta1_deg is None else np.radians(held), limits_rad=lim)]
        # a direction with no solution within the limits keeps its closed form: the pre-flight names it
        cands = [c if len(c) else closed[i:i + 1] for i, c in enumerate(cands)]
        tour = solve_tour(cands, v, acc, start, effort=effort)
        targets = tour.targets(cands)
        visit = list(tour.order)
        info.update(solver=tour.solver, solve_s=tour.solve_s, candidates=int(sum(len(c) for c in cands)))
    else:
        targets = closed
        visit = None
    pts = [Point(index=i, ring=int(grid.ring[i]), target_deg=tuple(float(x) for x in targets[i]),
                 zeta_deg=float(np.degrees(grid.zeta[i])), az_deg=float(np.degrees(grid.az[i])), settle_s=settle_s)
           for i in range(grid.n)]
    ordered = [pts[i] for i in visit] if visit is not None else order_points(pts, order, v, acc, start)
    params = {"plan": name, "n": n, "zeta_max_deg": zeta_max_deg, "n_rings": n_rings, "az_offset": az_offset,
              "settle_s": settle_s, "theta1_deg": theta1_deg, "order": order,
              "lab": asdict(lab) if lab is not None else None,
              "velocity_deg_s": v, "acceleration_deg_s2": acc, "start_deg": list(start),
              "limits_deg": None if limits_deg is None else np.asarray(limits_deg, dtype=float).tolist(),
              "overlap_readout": bool(overlap_readout)}
    rings = {"zeta_lo_deg": np.degrees(grid.zeta_lo), "zeta_hi_deg": np.degrees(grid.zeta_hi), "count": grid.count}
    info["motion_s"] = path_motion_s([p.target_deg for p in ordered], v, acc, start)
    return Plan(name=name, parameters=params, points=ordered, rings=rings, order_info=info)


def held_or_zero(theta1_deg):
    """theta1 as the checks see it: a free theta1 (None) starts from 0."""
    return 0.0 if theta1_deg is None else theta1_deg


def _stored_fits(stored: dict, n: int) -> bool:
    try:
        order = np.asarray(stored["order"]).astype(int)
        targets = np.asarray(stored["targets_deg"], dtype=float)
    except (KeyError, TypeError, ValueError):
        return False
    return targets.shape == (n, 3) and sorted(order.tolist()) == list(range(n)) and bool(np.all(np.isfinite(targets)))


def evaluation_survey(n: int = 400, zeta_max_deg: float = 70.0, n_rings: int = 13, **kw) -> Plan:
    """A survey of the same rings at half-step azimuth offsets: points the calibration never saw."""
    return ring_survey(n, zeta_max_deg, n_rings, az_offset=0.5, name="evaluation_survey", **kw)


def dark_frames(n: int = 10, target_deg=(0.0, 0.0, 0.0), settle_s: float = 0.0) -> Plan:
    """``n`` frames with the lamp off, at one position (dark-current characterisation)."""
    pts = [Point(index=i, ring=0, target_deg=tuple(float(x) for x in target_deg), settle_s=settle_s,
                 lamp_required=False) for i in range(n)]
    return Plan(name="dark_frames", parameters={"plan": "dark_frames", "n": n, "target_deg": list(target_deg),
                                                "settle_s": settle_s},
                points=pts, rings={"zeta_lo_deg": [0.0], "zeta_hi_deg": [0.0], "count": [n]})


def single_capture(target_deg=(0.0, 0.0, 0.0), settle_s: float = 0.2) -> Plan:
    """One frame at one position."""
    pts = [Point(index=0, ring=0, target_deg=tuple(float(x) for x in target_deg), settle_s=settle_s)]
    return Plan(name="single_capture", parameters={"plan": "single_capture", "target_deg": list(target_deg),
                                                   "settle_s": settle_s},
                points=pts, rings={"zeta_lo_deg": [0.0], "zeta_hi_deg": [0.0], "count": [1]})


def plan_from_parameters(params: dict, stored: dict | None = None) -> Plan:
    """Rebuild a plan from the parameters stored in a run file (for ``--resume``); ``stored``
    (the file's /plan datasets) gives the visiting order and targets, so a tour is not solved again."""
    kind = params.get("plan")
    kw = {k: v for k, v in params.items() if k != "plan"}
    if kind in ("ring_survey", "evaluation_survey"):
        lab = kw.pop("lab", None)
        kw["lab"] = LabParams(**lab) if lab else None
        kw["velocity_deg_s"] = tuple(kw.get("velocity_deg_s", (10.0, 10.0, 20.0)))
        kw["acceleration_deg_s2"] = tuple(kw.get("acceleration_deg_s2", (20.0, 20.0, 40.0)))
        kw.setdefault("order", "serpentine")  # files from before the tour was the default
        return ring_survey(name=kind, stored=stored, **kw)
    if kind == "dark_frames":
        return dark_frames(**kw)
    if kind == "single_capture":
        return single_capture(**kw)
    raise ValueError(f"run file names an unknown plan {kind!r}")
