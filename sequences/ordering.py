"""Visiting order of a survey's points, and the motion time it costs.

The axes move together, so a move takes as long as its slowest axis: a
trapezoidal profile (accelerate, cruise, decelerate) per axis
(``drivers.stage.trapezoid_time``, the controller's own metric).  Orders:

- "grid": as generated;
- "serpentine": Z sweeps each ring, reversing direction from ring to ring;
- "tour" (default): the shortest open path under that metric from the table's
  present position, by LKH-3 (``elkai``); where a direction has several joint
  solutions within the limits (the two tilt branches, theta3 +/- 360 deg, a free
  theta1) the tour also chooses among them: LKH-3 on the current choice, then an
  exact dynamic programme of the choice along that order, repeated while it helps.

A tour is deterministic for given candidates, speeds and start (fixed seed) and
cached in process and on disk (``$SAIL_RIG_CACHE_DIR``, default
``~/.cache/sail-rig/tours``), keyed by all of them.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from drivers.stage import trapezoid_time

log = logging.getLogger("sail_rig.ordering")

ORDERS = ("tour", "serpentine", "grid")
SOLVER = "LKH-3 (elkai)"
_SOLVER_VERSION = 1  # bump when the solve changes: invalidates cached tours
_START_ROUND_DEG = 0.1  # the start position enters the solve (and the cache key) rounded to this


def move_time(a_deg, b_deg, v_deg_s: Sequence[float], acc_deg_s2: Sequence[float]) -> float:
    return max(trapezoid_time(y - x, v, a) for x, y, v, a in zip(a_deg, b_deg, v_deg_s, acc_deg_s2))


def trapezoid_times(distance_deg, v_deg_s, acc_deg_s2) -> np.ndarray:
    """``trapezoid_time`` vectorised: distances (..., n_axes), speeds (n_axes,)."""
    d = np.abs(np.asarray(distance_deg, dtype=float))
    v = np.asarray(v_deg_s, dtype=float)
    a = np.asarray(acc_deg_s2, dtype=float)
    cruise = d >= v * v / a
    return np.where(d == 0, 0.0, np.where(cruise, d / v + v / a, 2.0 * np.sqrt(d / a)))


def move_time_matrix(a_deg, b_deg, v_deg_s, acc_deg_s2) -> np.ndarray:
    """Move time from every row of ``a_deg`` (n, 3) to every row of ``b_deg`` (m, 3): (n, m)."""
    a_deg = np.asarray(a_deg, dtype=float)
    b_deg = np.asarray(b_deg, dtype=float)
    return np.max(trapezoid_times(b_deg[None, :, :] - a_deg[:, None, :], v_deg_s, acc_deg_s2), axis=-1)


def path_motion_s(targets_deg, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0)) -> float:
    """Move time (no settles) visiting the rows of ``targets_deg`` in order from ``start_deg``."""
    t = np.vstack([np.asarray(start_deg, dtype=float)[None, :], np.asarray(targets_deg, dtype=float)])
    if t.shape[0] < 2:
        return 0.0
    return float(np.sum(np.max(trapezoid_times(np.diff(t, axis=0), v_deg_s, acc_deg_s2), axis=-1)))


def motion_time(points, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0)) -> float:
    """Total move time visiting ``points`` (objects with ``target_deg``) in order, plus settles."""
    total = 0.0
    here = tuple(start_deg)
    for p in points:
        total += move_time(here, p.target_deg, v_deg_s, acc_deg_s2) + getattr(p, "settle_s", 0.0)
        here = p.target_deg
    return total


# ----------------------------------------------------------------------------- serpentine
def serpentine(points, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0)) -> list:
    rings: dict[int, list] = {}
    for p in points:
        rings.setdefault(p.ring, []).append(p)
    out: list = []
    here = tuple(start_deg)
    for r in sorted(rings):
        ring = sorted(rings[r], key=lambda p: p.target_deg[2])
        # Sweep Z from whichever end of the ring is nearer in time.
        fwd = move_time(here, ring[0].target_deg, v_deg_s, acc_deg_s2)
        rev = move_time(here, ring[-1].target_deg, v_deg_s, acc_deg_s2)
        if rev < fwd:
            ring.reverse()
        out.extend(ring)
        here = ring[-1].target_deg
    return out


def order_points(points, order: str, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0)):
    """Points in visiting order: "grid" (as generated) or "serpentine" (targets as given).

    The "tour" needs the joint candidates: see :func:`solve_tour` (``plans.ring_survey``)."""
    if order == "grid":
        return list(points)
    if order == "serpentine":
        return serpentine(points, v_deg_s, acc_deg_s2, start_deg)
    raise ValueError(f"unknown order {order!r} (use one of {', '.join(ORDERS)})")


def compare_orders(points_grid, points_chosen, v_deg_s, acc_deg_s2) -> dict:
    g = motion_time(points_grid, v_deg_s, acc_deg_s2)
    c = motion_time(points_chosen, v_deg_s, acc_deg_s2)
    return {"grid_order_s": g, "chosen_order_s": c, "saving": 1 - c / g if g else 0.0}


# ----------------------------------------------------------------------------- the tour
@dataclass(frozen=True)
class Tour:
    """A visiting order (indices into the candidates' list) and the candidate chosen at each."""

    order: tuple[int, ...]
    choice: tuple[int, ...]  # per point index: which of its candidates
    motion_s: float  # planned moves from the start, no settles
    solver: str = SOLVER
    solve_s: float = 0.0  # wall time of the solve (0 when it came from the cache)
    iterations: int = 0

    def targets(self, candidates) -> np.ndarray:
        """(n, 3) chosen targets, by point index."""
        return np.array([candidates[i][c] for i, c in enumerate(self.choice)]).reshape(-1, 3)


_memory: dict[str, Tour] = {}


def cache_dir() -> Path:
    env = os.environ.get("SAIL_RIG_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "sail-rig" / "tours"


def _key(candidates, v, a, start, effort, seed) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"version": _SOLVER_VERSION, "v": [float(x) for x in v], "a": [float(x) for x in a],
                         "start": [float(x) for x in start], "effort": effort, "seed": seed,
                         "sizes": [len(c) for c in candidates]}).encode())
    for c in candidates:
        h.update(np.round(np.asarray(c, dtype=float), 9).tobytes())
    return h.hexdigest()[:32]


def _load(key: str, n: int, sizes: list[int]) -> Tour | None:
    path = cache_dir() / f"{key}.json"
    try:
        d = json.loads(path.read_text())
        t = Tour(order=tuple(int(i) for i in d["order"]), choice=tuple(int(c) for c in d["choice"]),
                 motion_s=float(d["motion_s"]), solver=str(d["solver"]), solve_s=0.0,
                 iterations=int(d.get("iterations", 0)))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if sorted(t.order) != list(range(n)) or len(t.choice) != n or any(
            not 0 <= c < k for c, k in zip(t.choice, sizes)):
        return None  # a damaged or foreign file: solve again
    return t


def _store(key: str, tour: Tour) -> None:
    d = cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = d / f".{key}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(asdict(tour)))
        os.replace(tmp, d / f"{key}.json")
    except OSError as exc:  # a cache is a convenience: never fail a plan over it
        log.info("tour cache not written (%s)", exc)


def solve_tour(candidates, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0), *, effort: int = 1, seed: int = 1,
               cache: bool = True) -> Tour:
    """The shortest open path from ``start_deg`` visiting one candidate of every point.

    ``candidates``: per point a (k_i >= 1, 3) array of joint targets in degrees.  ``effort``
    multiplies the solver's work (runs of LKH-3); 1 takes well under a second for 400 points.
    """
    cands = [np.asarray(c, dtype=float).reshape(-1, 3) for c in candidates]
    if any(len(c) == 0 for c in cands):
        raise ValueError("every point needs at least one joint candidate")
    start = np.round(np.asarray(start_deg, dtype=float) / _START_ROUND_DEG) * _START_ROUND_DEG
    v = [float(x) for x in v_deg_s]
    a = [float(x) for x in acc_deg_s2]
    if not all(x > 0 for x in v + a):
        raise ValueError("speeds and accelerations must be > 0")
    key = _key(cands, v, a, start, effort, seed)
    if cache:
        hit = _memory.get(key) or _load(key, len(cands), [len(c) for c in cands])
        if hit is not None:
            _memory[key] = hit
            return Tour(hit.order, hit.choice, hit.motion_s, hit.solver, 0.0, hit.iterations)
    t0 = time.perf_counter()
    tour = _solve(cands, v, a, start, effort, seed)
    tour = Tour(tour.order, tour.choice, tour.motion_s, tour.solver, time.perf_counter() - t0, tour.iterations)
    if cache:
        _memory[key] = tour
        _store(key, tour)
    return tour


def _solve(cands, v, a, start, effort, seed) -> Tour:
    n = len(cands)
    if n == 0:
        return Tour((), (), 0.0)
    choice = np.zeros(n, dtype=int)
    multi = any(len(c) > 1 for c in cands)
    if n <= 7:
        return _brute_force(cands, v, a, start)
    order = _lkh_order(np.array([c[0] for c in cands]), v, a, start, effort, seed)
    best_order, best_choice, best = order, choice, _cost(cands, order, choice, v, a, start)
    iterations = 1
    while multi and iterations < 8:
        choice, cost = _best_choice(cands, best_order, v, a, start)
        if cost >= best - 1e-6:
            break  # the choice is already the best for this order: solving again gives the same
        best_choice, best = choice, cost
        order = _lkh_order(np.array([c[k] for c, k in zip(cands, best_choice)]), v, a, start, effort, seed)
        iterations += 1
        cost = _cost(cands, order, best_choice, v, a, start)
        if cost < best - 1e-6:
            best_order, best = order, cost
        else:
            break
    if multi:  # the exact choice for the final order
        choice, cost = _best_choice(cands, best_order, v, a, start)
        if cost < best - 1e-12:
            best_choice, best = choice, cost
    return Tour(tuple(int(i) for i in best_order), tuple(int(c) for c in best_choice), float(best),
                iterations=iterations)


def _cost(cands, order, choice, v, a, start) -> float:
    return path_motion_s(np.array([cands[i][choice[i]] for i in order]), v, a, start)


def _best_choice(cands, order, v, a, start) -> tuple[np.ndarray, float]:
    """Exact best candidate at every point for a fixed order (dynamic programme, O(n k^2))."""
    prev = np.asarray(start, dtype=float)[None, :]
    cost = np.zeros(1)
    back = []
    for i in order:
        k = cands[i]
        c = move_time_matrix(prev, k, v, a) + cost[:, None]
        b = np.argmin(c, axis=0)  # ties go to the lower candidate (the closed form first)
        back.append(b)
        cost = c[b, np.arange(len(k))]
        prev = k
    j = int(np.argmin(cost))
    total = float(cost[j])
    picks = [j]
    for b in back[:0:-1]:
        j = int(b[j])
        picks.append(j)
    choice = np.zeros(len(cands), dtype=int)
    for i, c in zip(order, picks[::-1]):
        choice[i] = c
    return choice, total


def _brute_force(cands, v, a, start) -> Tour:
    best = None
    for perm in itertools.permutations(range(len(cands))):
        choice, cost = _best_choice(cands, perm, v, a, start)
        if best is None or cost < best[2] - 1e-12:
            best = (perm, choice, cost)
    perm, choice, cost = best
    return Tour(tuple(perm), tuple(int(c) for c in choice), float(cost), solver="exhaustive")


def _lkh_order(targets, v, a, start, effort: int, seed: int) -> list[int]:
    """LKH-3 on the open path from ``start`` through ``targets`` (symmetric encoding).

    Nodes: 0 the start, 1..n the targets, n+1 a dummy joined to every target at no cost.
    Every edge at the start but the one to the dummy costs a large constant extra, so an
    optimal tour enters the start from the dummy: start -> path -> dummy -> start.
    """
    from elkai import _elkai  # the solver's own entry: the public one sets no seed or trials

    n = len(targets)
    nodes = np.vstack([np.asarray(start, dtype=float)[None, :], targets])
    c = move_time_matrix(nodes, nodes, v, a)
    scale = 100_000.0 / max(float(c.max()), 1e-9)  # LKH-3 wants integers well below 2^31 / PRECISION
    w = np.zeros((n + 2, n + 2), dtype=np.int64)
    w[: n + 1, : n + 1] = np.round(c * scale)
    big = int(w.max()) * 4 + 1
    w[0, 1: n + 1] += big
    w[1: n + 1, 0] += big
    problem = ("TYPE : TSP\nDIMENSION : %d\nEDGE_WEIGHT_TYPE : EXPLICIT\nEDGE_WEIGHT_FORMAT : FULL_MATRIX\n"
               "EDGE_WEIGHT_SECTION\n" % (n + 2)) + "\n".join(" ".join(map(str, row)) for row in w.tolist()) + "\n"
    params = (f"PROBLEM_FILE = :stdin:\nRUNS = {max(1, int(effort))}\nMAX_TRIALS = {max(100, n // 4)}\n"
              f"SEED = {int(seed)}\n")
    tour = [i - 1 for i in _elkai.solve_problem(params, problem)]
    i0 = tour.index(0)
    tour = tour[i0:] + tour[:i0]
    if tour[1] == n + 1:  # walked start -> dummy: read it the other way round
        tour = [0] + tour[1:][::-1]
    if tour[-1] != n + 1:
        raise RuntimeError("LKH-3 returned a tour that does not end at the dummy node")
    return [i - 1 for i in tour[1:-1]]
