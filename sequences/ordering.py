"""Visiting order of a survey's points, and the motion time it costs.

The axes move together, so a move takes as long as its slowest axis: a
trapezoidal profile (accelerate, cruise, decelerate) per axis.  Sweeping each
ring with the Z axis and reversing direction from ring to ring (serpentine)
avoids the full turn of Z that visiting every ring in azimuth order costs.
"""

from __future__ import annotations

from typing import Sequence

from drivers.stage import trapezoid_time




def move_time(a_deg, b_deg, v_deg_s: Sequence[float], acc_deg_s2: Sequence[float]) -> float:
    return max(trapezoid_time(y - x, v, a) for x, y, v, a in zip(a_deg, b_deg, v_deg_s, acc_deg_s2))


def motion_time(points, v_deg_s, acc_deg_s2, start_deg=(0.0, 0.0, 0.0)) -> float:
    """Total move time visiting ``points`` (objects with ``target_deg``) in order, plus settles."""
    total = 0.0
    here = tuple(start_deg)
    for p in points:
        total += move_time(here, p.target_deg, v_deg_s, acc_deg_s2) + getattr(p, "settle_s", 0.0)
        here = p.target_deg
    return total


def order_points(points, order: str, v_deg_s, acc_deg_s2):
    """Points in visiting order: "grid" (as generated) or "serpentine"."""
    if order == "grid":
        return list(points)
    if order != "serpentine":
        raise ValueError(f"unknown order {order!r} (use 'serpentine' or 'grid')")
    rings: dict[int, list] = {}
    for p in points:
        rings.setdefault(p.ring, []).append(p)
    out: list = []
    here = (0.0, 0.0, 0.0)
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


def compare_orders(points_grid, points_chosen, v_deg_s, acc_deg_s2) -> dict:
    g = motion_time(points_grid, v_deg_s, acc_deg_s2)
    c = motion_time(points_chosen, v_deg_s, acc_deg_s2)
    return {"grid_order_s": g, "chosen_order_s": c, "saving": 1 - c / g if g else 0.0}


