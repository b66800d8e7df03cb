"""Sensor geometry: sun vector <-> peak positions (Eqs. 1-8, 26).

All functions broadcast over leading batch dimensions.  ``s0`` is the unit
vector along the light's propagation in the sensor frame (``s0_z < 0`` for a
visible sun); peak positions ``m`` are in pixels relative to pixel 0, in the
order ``(m_x1, m_x2, m_y1, m_y2)``.
"""

from __future__ import annotations

import numpy as np

from .params import SensorParams

UNIT_TOL = 1e-6


class InvalidPeaks(ValueError):
    """Peak positions that no sun direction produces (beyond the critical angle)."""


def check_sun_vector(s0) -> np.ndarray:
    """Validate an array of sun vectors: shape (..., 3), finite, unit length, zeta < 90 deg."""
    s0 = np.asarray(s0, dtype=float)
    if s0.ndim == 0 or s0.shape[-1] != 3:
        raise ValueError(f"sun vector must have shape (..., 3), got {s0.shape}")
    if not np.all(np.isfinite(s0)):
        raise ValueError("sun vector has NaN or infinite components")
    norm = np.linalg.norm(s0, axis=-1)
    bad = np.abs(norm - 1.0) > UNIT_TOL
    if np.any(bad):
        worst = norm.flat[np.argmax(np.abs(norm - 1.0).ravel())]
        raise ValueError(f"sun vector is not unit length (|s0| = {worst:.9g}; {int(bad.sum())} of {norm.size} bad)")
    if np.any(s0[..., 2] >= 0):
        n = int(np.count_nonzero(s0[..., 2] >= 0))
        raise ValueError(f"sun vector at or beyond 90 deg from the boresight (s0_z >= 0 for {n} of {norm.size})")
    return s0


def refract(p: SensorParams, s0: np.ndarray) -> np.ndarray:
    """Eq. 1: the refracted unit vector in the slit frame."""
    c, s = np.cos(p.phi), np.sin(p.phi)
    sx = (s0[..., 0] * c + s0[..., 1] * s) / p.n_glass
    sy = (-s0[..., 0] * s + s0[..., 1] * c) / p.n_glass
    sz = -np.sqrt(1.0 - sx**2 - sy**2)
    return np.stack([sx, sy, sz], axis=-1)


def forward_peaks(p: SensorParams, s0) -> np.ndarray:
    """Eqs. 1-3: sun vectors (..., 3) -> peak positions (..., 4) in pixels."""
    s = refract(p, check_sun_vector(s0))
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    kx = p.pixel_pitch * np.cos(p.psi)
    ky = p.pixel_pitch * np.sin(p.psi)
    ax = -(sx * p.h) / sz - p.rho_y
    ay = -(sy * p.h) / sz - p.rho_x
    return np.stack([(ax - p.d_y) / kx, (ax + p.d_y) / kx, (ay - p.d_x) / ky, (ay + p.d_x) / ky], axis=-1)


def peaks_on_array(p: SensorParams, m, margin_px: float = 0.0) -> np.ndarray:
    """True where all four peaks fall on the array (at least ``margin_px`` inside its ends)."""
    m = np.asarray(m, dtype=float)
    lo, hi = p.pixel_range
    return np.all((m >= lo - 0.5 + margin_px) & (m <= hi - 0.5 - margin_px), axis=-1)


def forward_peaks_checked(p: SensorParams, s0, margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 1-3 with a flag: (peaks (..., 4), valid (...)), valid where all four fall on the array."""
    m = forward_peaks(p, s0)
    return m, peaks_on_array(p, m, margin_px)


def solve_sun_vector(p: SensorParams, m) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 4-8 with Eq. 1 undone: peaks (..., 4) -> (s0 (..., 3), valid (...)).

    Rows whose peaks no sun direction produces (``n_glass^2 (s_x^2 + s_y^2) > 1``)
    or that are not finite come back with ``valid`` False and s0 = NaN; the
    caller must look at ``valid``.
    """
    m = np.asarray(m, dtype=float)
    if m.ndim == 0 or m.shape[-1] != 4:
        raise ValueError(f"peak positions must have shape (..., 4), got {m.shape}")
    a_m = p.pixel_pitch * np.cos(p.psi) * 0.5 * (m[..., 0] + m[..., 1]) + p.rho_y  # Eq. 4
    b_m = p.pixel_pitch * np.sin(p.psi) * 0.5 * (m[..., 2] + m[..., 3]) + p.rho_x  # Eq. 5
    sz = -np.sqrt(p.h**2 / (a_m**2 + b_m**2 + p.h**2))  # Eq. 6
    sx = -a_m / p.h * sz  # Eq. 7
    sy = -b_m / p.h * sz  # Eq. 8
    c, s = np.cos(p.phi), np.sin(p.phi)
    s0x = p.n_glass * (c * sx - s * sy)
    s0y = p.n_glass * (s * sx + c * sy)
    r2 = s0x**2 + s0y**2
    valid = np.isfinite(r2) & (r2 < 1.0)
    with np.errstate(invalid="ignore"):
        s0z = -np.sqrt(np.where(valid, 1.0 - r2, np.nan))
    s0 = np.stack([np.where(valid, s0x, np.nan), np.where(valid, s0y, np.nan), s0z], axis=-1)
    return s0, valid


def inverse_sun_vector(p: SensorParams, m) -> np.ndarray:
    """Eqs. 4-8: peaks (..., 4) -> sun vectors (..., 3).

    Raises ``InvalidPeaks`` if any row is not the image of a sun direction;
    use ``solve_sun_vector`` to get a validity mask instead.
    """
    s0, valid = solve_sun_vector(p, m)
    if not np.all(valid):
        n_bad = int(np.size(valid) - np.count_nonzero(valid))
        raise InvalidPeaks(f"{n_bad} of {np.size(valid)} peak sets correspond to no sun direction "
                           "(beyond the critical angle or not finite)")
    return s0


def boresight_azimuth(s0) -> tuple[np.ndarray, np.ndarray]:
    """(zeta, az) in radians: zeta = arccos(-s0_z), az = atan2(u_y, u_x) with u = -s0."""
    s0 = np.asarray(s0, dtype=float)
    zeta = np.arccos(np.clip(-s0[..., 2], -1.0, 1.0))
    az = np.arctan2(-s0[..., 1], -s0[..., 0])
    return zeta, az


def sun_from_angles(zeta, az) -> np.ndarray:
    """Sun vectors s0 from boresight angle and azimuth (radians)."""
    zeta = np.asarray(zeta, dtype=float)
    az = np.asarray(az, dtype=float)
    u = np.stack([np.sin(zeta) * np.cos(az), np.sin(zeta) * np.sin(az), np.cos(zeta)], axis=-1)
    return -u


def angle_between(a, b) -> np.ndarray:
    """Angle (rad) between unit vectors, accurate for small angles."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)
