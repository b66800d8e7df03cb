"""Test-platform kinematics: frame rotations, K^-1, Eq. 51 and its inverse.

Three rotary joints, outer to inner X, Y, Z (theta1..theta3, radians).
``K^-1 = R_3(theta3) R_2(theta2) R_1(theta1)`` takes a lab vector into the
mount (inner-stage) frame; Eq. 51 gives the sun direction in the sensor frame
from the joint angles and the six lab parameters (eta1, eta2, r1_x, r1_y,
r2_x, r2_y, r2_z: seven numbers, of which the calibration's 12 use all).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LAB_FIELDS = ("eta1", "eta2", "r1_x", "r1_y", "r2_x", "r2_y", "r2_z")


def _rot(axis: int, a) -> np.ndarray:
    """Principal-axis frame rotation R_axis(a) (aerospace convention), batched: (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == 1:
        rows = [[o, z, z], [z, c, s], [z, -s, c]]
    elif axis == 2:
        rows = [[c, z, -s], [z, o, z], [s, z, c]]
    elif axis == 3:
        rows = [[c, s, z], [-s, c, z], [z, z, o]]
    else:
        raise ValueError(f"axis must be 1, 2 or 3, got {axis}")
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def r1(a) -> np.ndarray:
    return _rot(1, a)


def r2(a) -> np.ndarray:
    return _rot(2, a)


def r3(a) -> np.ndarray:
    return _rot(3, a)


def k_inverse(theta) -> np.ndarray:
    """K^-1 = R_3(theta3) R_2(theta2) R_1(theta1): lab -> mount frame, (..., 3, 3)."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape[-1:] != (3,):
        raise ValueError(f"joint angles must have shape (..., 3), got {theta.shape}")
    return r3(theta[..., 2]) @ r2(theta[..., 1]) @ r1(theta[..., 0])


@dataclass(frozen=True)
class LabParams:
    """Mounting and lamp geometry of Eq. 51 (radians; lengths in units of the lamp distance)."""

    eta1: float = 0.0
    eta2: float = 0.0
    r1_x: float = 0.0
    r1_y: float = 0.0
    r2_x: float = 0.0
    r2_y: float = 0.0
    r2_z: float = 0.0

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in LAB_FIELDS])

    @classmethod
    def from_vector(cls, v) -> "LabParams":
        return cls(**{f: float(x) for f, x in zip(LAB_FIELDS, v)})


def sun_vector_from_joints(theta, lab: LabParams = LabParams()) -> np.ndarray:
    """Eq. 51: s0 in the sensor frame for joint angles theta (..., 3) in radians."""
    return sun_vector_from_joints_v(theta, lab.vector())


def sun_vector_from_joints_v(theta, lab_vector) -> np.ndarray:
    """Eq. 51 with the lab parameters as a vector (eta1, eta2, r1_x, r1_y, r2_x, r2_y, r2_z)."""
    eta1, eta2, r1x, r1y, r2x, r2y, r2z = np.asarray(lab_vector, dtype=float)
    lamp = np.array([r1x, r1y, 1.0])
    r_mount = k_inverse(theta) @ lamp + np.array([r2x, r2y, r2z])
    r_sensor = (r1(eta1) @ r2(eta2)) @ r_mount[..., None]
    r_sensor = r_sensor[..., 0]
    return -r_sensor / np.linalg.norm(r_sensor, axis=-1, keepdims=True)


def nominal_joints(s0, theta1: float = 0.0) -> np.ndarray:
    """Joint angles (..., 3) presenting sun direction s0 to a nominally mounted sensor.

    Closed form for the nominal mounting with theta1 given: theta2 = -acos(u_z / cos theta1),
    theta3 from the azimuth.  (With theta1 = 0: theta = (0, -zeta, -az).)
    """
    u = -np.asarray(s0, dtype=float)
    c1, s1 = np.cos(theta1), np.sin(theta1)
    ratio = u[..., 2] / c1
    if np.any(np.abs(ratio) > 1 + 1e-12):
        raise ValueError("sun direction not reachable with this theta1")
    t2 = -np.arccos(np.clip(ratio, -1.0, 1.0))
    wx, wy = -np.sin(t2) * c1, np.broadcast_to(s1, t2.shape)
    t3 = np.arctan2(wy, wx) - np.arctan2(u[..., 1], u[..., 0])
    # A direction on the boresight leaves theta3 free: keep it at zero.
    on_axis = np.hypot(u[..., 0], u[..., 1]) < 1e-12
    t3 = np.where(on_axis & (abs(s1) < 1e-12), 0.0, t3)
    t3 = (t3 + np.pi) % (2 * np.pi) - np.pi
    return np.stack([np.broadcast_to(theta1, t2.shape), t2, t3], axis=-1)


def joints_for_sun(s0, lab: LabParams = LabParams(), theta1: float = 0.0, limits_rad=None,
                   iterations: int = 8) -> np.ndarray:
    """Inverse kinematics of Eq. 51: joints (..., 3) with theta1 held, giving s0 exactly.

    Starts from the nominal closed form and refines theta2, theta3 by Gauss-Newton
    steps for the given lab parameters.  ``limits_rad`` ((3, 2) lower/upper) selects
    among the equivalent solutions (theta3 +/- 2 pi, the mirrored theta2 with theta3
    + pi) the one within the limits nearest zero; a direction with none raises
    ValueError naming it.
    """
    s0 = np.asarray(s0, dtype=float)
    shape = s0.shape[:-1]
    target = s0.reshape(-1, 3)
    theta = nominal_joints(target, theta1)
    if limits_rad is not None:
        theta = _within_limits(theta, np.asarray(limits_rad, dtype=float))
    theta = refine_joints(theta, target, lab, free=(1, 2), iterations=iterations)
    if limits_rad is not None:
        lim = np.asarray(limits_rad, dtype=float)
        bad = np.any((theta < lim[:, 0] - 1e-9) | (theta > lim[:, 1] + 1e-9), axis=-1)
        if np.any(bad):
            raise ValueError(f"no joint solution within the limits for {int(bad.sum())} direction(s), "
                             f"first at joints {np.round(np.degrees(theta[bad][0]), 4)} deg")
    return theta.reshape(shape + (3,))


def _within_limits(theta, limits) -> np.ndarray:
    """Among the equivalent nominal solutions of each row, the one within limits nearest zero."""
    lo, hi = limits[:, 0], limits[:, 1]
    out = theta.copy()
    for row in out:
        mirrored = np.array([row[0], -row[1], row[2] + np.pi]) if abs(row[0]) < 1e-15 else None
        cands = []
        for base in (row, mirrored):
            if base is None:
                continue
            for k3 in (0.0, -2 * np.pi, 2 * np.pi):
                c = base.copy()
                c[2] = (c[2] + np.pi) % (2 * np.pi) - np.pi + k3
                cands.append(c)
        ok = [c for c in cands if np.all(c >= lo - 1e-12) and np.all(c <= hi + 1e-12)]
        if ok:
            row[:] = min(ok, key=lambda c: float(np.sum(c**2)))
    return out


def refine_joints(theta, s0, lab: LabParams = LabParams(), free=(1, 2), iterations: int = 8) -> np.ndarray:
    """Gauss-Newton steps on the two joints ``free`` (the third held) until Eq. 51 gives ``s0``.

    ``theta`` (..., 3) radians is the starting point (a nominal closed form); returns the
    refined joints.  Rows that do not converge keep their last iterate (check the residual).
    """
    theta = np.array(theta, dtype=float, copy=True)
    target = np.asarray(s0, dtype=float)
    free = list(free)
    eps = 1e-7
    for _ in range(iterations):
        f = sun_vector_from_joints(theta, lab)
        r = f - target
        if np.max(np.abs(r)) < 1e-14:
            break
        jac = np.empty(r.shape + (2,))
        for col, k in enumerate(free):
            d = np.zeros(3)
            d[k] = eps
            jac[..., col] = (sun_vector_from_joints(theta + d, lab) - f) / eps
        jt = np.swapaxes(jac, -1, -2)
        delta = np.linalg.solve(jt @ jac + 1e-18 * np.eye(2), jt @ (-r[..., None]))[..., 0]
        theta[..., free] += delta
    return theta


def _wrap(a):
    return (np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi


def joint_candidates(s0, lab: LabParams = LabParams(), theta1=0.0, limits_rad=None,
                     theta3_step: float = np.radians(30.0), tol: float = 1e-10) -> list[np.ndarray]:
    """Every joint solution presenting each sun direction, within the limits: a list of (k_i, 3).

    ``theta1`` held (a number, radians): the two tilt branches theta2 = -/+ acos(u_z / cos theta1)
    with their theta3, each also at theta3 +/- 2 pi where the limits allow more than one turn.
    ``theta1=None`` (free): besides those at theta1 = 0, the tip/tilt solutions with theta3 held
    on a grid of ``theta3_step`` (theta1 = asin(w_y), theta2 = atan2(-w_x, w_z) for
    w = R_3(-theta3) u).  Each candidate is refined for ``lab`` (Eq. 51) and kept only if it gives
    s0 to ``tol`` and lies within ``limits_rad`` ((3, 2), default: no limits).  Candidate 0 of a
    direction is ``joints_for_sun``'s solution (held theta1, first branch; theta3 wrapped to
    [-pi, pi)) where it is within the limits.  A direction with none within the limits gets an empty (0, 3) array.
    """
    s0 = np.asarray(s0, dtype=float).reshape(-1, 3)
    u = -s0
    lim = None if limits_rad is None else np.asarray(limits_rad, dtype=float)
    held = 0.0 if theta1 is None else float(theta1)
    c1, s1 = np.cos(held), np.sin(held)
    ratio = np.clip(u[:, 2] / c1, -1.0, 1.0)
    az = np.arctan2(u[:, 1], u[:, 0])
    on_axis = np.hypot(u[:, 0], u[:, 1]) < 1e-12
    groups = []  # (n, 3) arrays of raw candidates, and which joints refine them
    for sign in (-1.0, 1.0):
        t2 = sign * np.arccos(ratio)
        t3 = np.arctan2(np.broadcast_to(s1, t2.shape), -np.sin(t2) * c1) - az
        t3 = np.where(on_axis & (abs(s1) < 1e-12), 0.0, _wrap(t3))
        groups.append((np.stack([np.full_like(t2, held), t2, t3], axis=-1), (1, 2)))
    if theta1 is None:
        for t3h in np.arange(-np.pi, np.pi - 1e-12, theta3_step):
            w = r3(-t3h) @ u[..., None]
            w = w[..., 0]
            t1 = np.arcsin(np.clip(w[:, 1], -1.0, 1.0))
            t2 = np.arctan2(-w[:, 0], w[:, 2])
            groups.append((np.stack([t1, t2, np.full_like(t1, t3h)], axis=-1), (0, 1)))
    refined = []
    for raw, free in groups:
        th = refine_joints(raw, s0, lab, free)
        if free == (1, 2):
            th[:, 2] = _wrap(th[:, 2])
        ok = np.max(np.abs(sun_vector_from_joints(th, lab) - s0), axis=-1) < tol
        refined.append((th, ok))
    turns = (0.0, -2 * np.pi, 2 * np.pi)
    out = []
    for i in range(s0.shape[0]):
        cands: list[np.ndarray] = []
        for th, ok in refined:
            if not ok[i]:
                continue
            for k in turns:
                c = th[i].copy()
                c[2] += k
                if lim is not None and (np.any(c < lim[:, 0] - 1e-9) or np.any(c > lim[:, 1] + 1e-9)):
                    continue
                if lim is None and k != 0.0:
                    continue
                if not any(np.max(np.abs(c - d)) < 1e-7 for d in cands):
                    cands.append(c)
        out.append(np.array(cands).reshape(-1, 3))
    return out


def slit_positions_lab_mm(params, lab: LabParams, joints_deg) -> np.ndarray:
    """Where the four slits (x1, x2, y1, y2) are in the lab frame, mm about the sensor origin, for
    joint angles (..., 3) in degrees: (..., 4, 3).  The slits sit at -+D_y on the sensor's x axis
    (the x pair) and -+D_x on its y axis (Eqs. 2-3) in the mask plane z = h; the sensor frame is
    R_x(eta1) R_y(eta2) K^-1 of the lab's (Eq. 51), so its transpose carries them to the lab."""
    h = params.h
    pos = 1e3 * np.array([[-params.d_y, 0.0, h], [params.d_y, 0.0, h], [0.0, -params.d_x, h], [0.0, params.d_x, h]])
    rot = r1(lab.eta1) @ r2(lab.eta2) @ k_inverse(np.radians(np.asarray(joints_deg, dtype=float)))
    return pos @ rot  # rows: rot^T p


def lamp_slit_gains(params, lab: LabParams, joints_deg, gradient_x_per_mm: float, gradient_y_per_mm: float):
    """Irradiance (..., 4) at each slit of a lamp whose field is 1 + g . (x, y) across the beam (lab
    x/y, per mm), for joint angles (..., 3) in degrees."""
    p = slit_positions_lab_mm(params, lab, joints_deg)
    return 1.0 + gradient_x_per_mm * p[..., 0] + gradient_y_per_mm * p[..., 1]
