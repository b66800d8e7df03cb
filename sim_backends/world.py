"""The simulated rig ("world"): lamp, true mounting, true unit, and the devices that share them.

One ``World`` holds the truth (a ``TrueUnit``, see ``sim_backends.unit``): the
unit's own construction parameters and optics (which differ from Table 1: the
calibration has to find the first and cannot see the second directly), its
mounting on the table (Eq. 51's lab parameters), the lamp, the table's encoder
errors, and one ``MotionModel`` for the table.  Every simulated device is made
from it, so that what the stage does and what the sensor sees agree, in
process (``stage()``, ``sensor()``) and on the wire (``esp301()``,
``az_modbus()``, ``nsp()``): the sensor renders the sun direction that the
table's *true* joint angles give through Eq. 51, while the devices report the
encoders' readings.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from sail_rig.kinematics import sun_vector_from_joints

from .image_source import SimMeasurement
from .motion import AxisParams, MotionModel, RealClock, SimClock
from .sensor_physics import SensorPhysics
from .unit import Lamp, Tolerances, TrueUnit, draw_unit  # noqa: F401  (re-exported)


class World:
    """The simulated rig. ``clock``: a ``SimClock`` (default: modelled time, instant) or ``RealClock``."""

    def __init__(self, unit: TrueUnit | None = None, *, seed: int = 1, clock=None,
                 axis_params: list[AxisParams] | None = None, lamp_on: bool = True, unit_origin: dict | None = None):
        self.unit = unit or TrueUnit()
        self.unit_origin = dict(unit_origin) if unit_origin else None  # how the unit was made (sim_unit)
        self.clock = clock if clock is not None else SimClock(start=time.time())
        self.seed = seed
        self.motion = MotionModel(axis_params, clock=self.clock, rng=np.random.default_rng(seed),
                                  encoders=self.unit.encoders)
        self.physics = SensorPhysics(self.unit.params, self.unit.realism)
        self._rng = np.random.default_rng(seed + 1000)
        self._lock = threading.Lock()
        self.lamp_on = lamp_on
        self.lamp_intensity = 1.0
        self.lamp_outages: list[tuple[float, float]] = []  # (start, end) in clock time
        self.last_truth: dict | None = None
        self.measurements = 0

    @property
    def realtime(self) -> bool:
        return isinstance(self.clock, RealClock)

    # ------------------------------------------------------------------ truth
    def true_sun_vector(self, joints_deg=None) -> np.ndarray:
        """Eq. 51 with the true mounting at the table's true (or given) joint angles."""
        if joints_deg is None:
            joints_deg = self.motion.true_deg()
        return sun_vector_from_joints(np.radians(np.asarray(joints_deg, dtype=float)), self.unit.lab)

    def schedule_lamp_outage(self, start_in_s: float, duration_s: float) -> None:
        """The lamp goes out ``start_in_s`` from now for ``duration_s`` (clock time)."""
        t = self.clock.now() + start_in_s
        self.lamp_outages.append((t, t + duration_s))

    def lamp_lit(self) -> bool:
        t = self.clock.now()
        return self.lamp_on and not any(a <= t < b for a, b in self.lamp_outages)

    def temperature_c(self) -> float:
        return 21.5 + 0.4 * math.sin(2 * math.pi * self.clock.now() / 1800.0)

    # ------------------------------------------------------------------ ImageSource
    def measure(self) -> SimMeasurement:
        """One measurement of the simulated SS-330 at the table's actual position now."""
        with self._lock:
            joints = np.asarray(self.motion.true_deg(), dtype=float)
            s0 = self.true_sun_vector(joints)
            visible = bool(s0[2] < -1e-6)
            lamp = self.lamp_lit() and visible
            s_render = s0 if visible else np.array([0.0, 0.0, -1.0])
            gains = self.unit.lamp.slit_gains(self.unit.params, self.unit.lab, joints)
            exp = self.physics.expose(s_render, self._rng, lamp_on=lamp, lamp_intensity=self.lamp_intensity,
                                      slit_gains=gains)
            self.last_truth = {"sun_vector": s0, "joints_deg": joints, "lamp_on": lamp,
                               "peaks_px": exp.peaks_px, "peaks_on_array": exp.peaks_on_array}
            self.measurements += 1
            return SimMeasurement(image=exp.image, exposure=int(round(exp.exposure_us)),
                                  temperature_c=self.temperature_c(), sun_vector=None,
                                  min_brightness=exp.min_brightness, max_brightness=exp.max_brightness,
                                  integrated_brightness=exp.integrated_brightness, fit_quality=-1)

    def truth_for_frame(self, frame) -> dict | None:
        """The truth of the measurement just taken (captures are sequential): the sun vector
        and the table's true joint angles (the logged ones are the encoders')."""
        t = self.last_truth
        if t is None:
            return None
        return {"sun_vector": t["sun_vector"], "joints_deg": t["joints_deg"]}

    # ------------------------------------------------------------------ devices
    def stage(self, limits=None, names=("X", "Y", "Z"), settings=None):
        """The in-process simulated stage on this world's motion model."""
        from .sim_stage import SimStage

        return SimStage(self.motion, limits, names, settings)

    def sensor(self, measurement_s: float = 0.02, transfer_s: float = 0.06):
        """The in-process simulated SS-330 seeing this world."""
        from .sim_sensor import SimSensor

        return SimSensor(self, measurement_s=measurement_s, transfer_s=transfer_s, clock=self.clock,
                         ident=f"SS-330 sim (in-process world, seed {self.seed})")

    def esp301(self, faults=None):
        from .esp301_emulator import Esp301Emulator

        return Esp301Emulator(self.motion, faults)

    def az_modbus(self, faults=None, **kw):
        from .modbus_emulator import AzEmulator

        return AzEmulator(self.motion, faults, **kw)

    def nsp(self, faults=None, **kw):
        from .nsp_emulator import NspEmulator

        return NspEmulator(self, faults=faults, ident=f"SS-330 sim (NSP emulator, world seed {self.seed})", **kw)

    def describe(self) -> dict:
        """The run file's /truth parameters: the noise seed, the unit (every value the simulator uses:
        optics, construction, mounting, detector and noise, encoders, lamp radius and gradient) and,
        when known, how the unit was made ("unit_origin": reference or drawn, its seed and tolerances,
        the [sim] settings applied over it)."""
        d = {"seed": self.seed, **self.unit.as_dict()}
        if self.unit_origin:
            d["unit_origin"] = self.unit_origin
        return d
