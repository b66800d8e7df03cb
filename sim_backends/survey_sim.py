"""A survey of a simulated unit without the engine: the plan's points, in its visiting order,
through the same motion model (encoder errors) and sensor physics as the simulated rig.

For tests and benchmarks that need many surveys of many units (the population
benchmark, the error-budget checks): a 400-point survey takes about a second.
The run-file path (``sail-rig survey --sim``) gives the same kind of data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sail_rig.kinematics import sun_vector_from_joints
from sail_rig.survey import RingGrid, ring_grid

from .clock import SimClock
from .motion import AxisParams, MotionModel
from .sensor_physics import SensorPhysics
from .unit import TrueUnit


@dataclass
class SimulatedSurvey:
    grid: RingGrid  # the survey's directions (nominal) and Eq. 48 weights, in grid order
    joints_deg: np.ndarray  # (n, 3) logged: the encoders' readings
    true_joints_deg: np.ndarray  # (n, 3) where the table really was
    sun_vector: np.ndarray  # (n, 3) true s0 in the sensor frame
    images: np.ndarray  # (n, 256) uint16 counts
    true_peaks: np.ndarray  # (n, 4) pixels

    @property
    def weights(self) -> np.ndarray:
        return self.grid.weights


def simulate_survey(unit: TrueUnit, n: int = 400, az_offset: float = 0.0, seed: int = 1,
                    zeta_max_deg: float = 70.0, n_rings: int = 13, order: str = "serpentine") -> SimulatedSurvey:
    """The ring survey (docs/conventions.md section 6) of ``unit``: targets by the nominal inverse
    kinematics, visited in the plan's ``order`` (so backlash acts as on the rig; "serpentine" by
    default: deterministic and no tour to solve), imaged at the true angles."""
    from sequences.plans import ring_survey

    plan = ring_survey(n=n, zeta_max_deg=zeta_max_deg, n_rings=n_rings, az_offset=az_offset, settle_s=0.0,
                       order=order)
    grid = ring_grid(n, zeta_max_deg, n_rings, az_offset)
    clock = SimClock(start=0.0)
    model = MotionModel([AxisParams() for _ in range(3)], clock=clock, rng=np.random.default_rng(seed),
                        encoders=unit.encoders)
    rng = np.random.default_rng(seed + 1000)
    physics = SensorPhysics(unit.params, unit.realism)
    logged = np.empty((n, 3))
    true = np.empty((n, 3))
    images = np.empty((n, unit.params.n_pixels), dtype=np.uint16)
    peaks = np.empty((n, 4))
    s_true = np.empty((n, 3))
    for pt in plan.points:
        for i, t in enumerate(pt.target_deg):
            model.move_to(i, t)
        clock.sleep(max(model.done_time(i) for i in range(3)) - clock.now() + 1e-6)
        k = pt.index
        logged[k] = model.actual_deg()
        true[k] = model.true_deg()
        s0 = sun_vector_from_joints(np.radians(true[k]), unit.lab)
        s_true[k] = s0
        gains = unit.lamp.slit_gains(unit.params, unit.lab, true[k])
        exp = physics.expose(s0, rng, slit_gains=gains)
        images[k] = exp.image
        peaks[k] = exp.peaks_px
    return SimulatedSurvey(grid=grid, joints_deg=logged, true_joints_deg=true, sun_vector=s_true,
                           images=images, true_peaks=peaks)
