"""Synthetic surveys of a unit whose truth is known (shared by the calibration tests)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sail_rig.kinematics import LabParams, joints_for_sun, sun_vector_from_joints
from sail_rig.optics import SensorParams, forward_peaks, render
from sail_rig.runfile import write_minimal_run
from sail_rig.survey import RingGrid, ring_grid

# A unit and a mounting differing from Table 1 and from the nominal lab.
TRUE_SENSOR = SensorParams(h=4.32e-3, rho_x=35e-6, rho_y=-20e-6, psi=-0.785, phi=0.004)
TRUE_LAB = LabParams(eta1=np.radians(0.3), eta2=np.radians(-0.4), r1_x=0.003, r1_y=-0.002,
                     r2_x=0.002, r2_y=-0.0015, r2_z=0.002)
JOINT_NOISE_DEG = 0.002


@dataclass
class Survey:
    grid: RingGrid
    joints_deg: np.ndarray  # logged (the nominal plan's joints)
    sun_vector: np.ndarray  # the true s0 at capture
    rng: np.random.Generator

    def peaks(self, noise_px: float) -> np.ndarray:
        m = forward_peaks(TRUE_SENSOR, self.sun_vector)
        return m + noise_px * self.rng.standard_normal(m.shape)

    def images(self) -> np.ndarray:
        return render(TRUE_SENSOR, self.sun_vector, rng=self.rng)


def survey(az_offset: float = 0.0, seed: int = 1, n: int = 400) -> Survey:
    """Joints of the nominal plan for ``ring_grid``; the true direction is Eq. 51 with the
    true lab for those joints plus the stage's 0.002 deg (1 sigma) repeatability."""
    grid = ring_grid(n, az_offset=az_offset)
    rng = np.random.default_rng(seed)
    theta = joints_for_sun(grid.sun_vectors)
    actual = theta + np.radians(JOINT_NOISE_DEG) * rng.standard_normal(theta.shape)
    return Survey(grid=grid, joints_deg=np.degrees(theta), sun_vector=sun_vector_from_joints(actual, TRUE_LAB),
                  rng=rng)


def write_run(path, s: Survey, images=None, image_dtype=None) -> None:
    """The minimum run-file layout (docs/conventions.md section 8), as another tool would write it."""
    img = s.images() if images is None else images
    if image_dtype is not None and np.issubdtype(np.dtype(image_dtype), np.integer):
        img = np.clip(np.round(img * 3000 + 200), 0, 65535).astype(image_dtype)  # raw counts with dark level
    g = s.grid
    write_minimal_run(path, s.joints_deg, img, g.ring, 1.7e9 + np.arange(g.n), np.degrees(g.zeta_lo),
                      np.degrees(g.zeta_hi), g.count)
