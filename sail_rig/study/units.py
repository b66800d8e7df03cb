"""Simulated units for a study: the nominal unit, or units drawn with the simulator's tolerances.

``draw_unit`` is the one place a study gets an imperfect unit from.  It uses the
simulator's own draw where ``sim_backends`` offers one, and otherwise draws the
optics parameters (``SensorParams`` fields), the mounting and the slit amplitudes
from ``TOLERANCES`` (1-sigma, SI) about Table 1 and the nominal mount.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ..kinematics import LabParams
from ..optics import CONSTRUCTION_FIELDS, SensorParams

# 1-sigma tolerances about Table 1 (SI): construction parameters the calibration fits,
# optics it does not, the mounting (Eq. 51) and the four slits' relative amplitudes.
TOLERANCES = {
    "h": 30e-6, "rho_x": 30e-6, "rho_y": 30e-6, "psi": 5e-3, "phi": 5e-3,
    "w": 0.3e-6, "d_x": 3e-6, "d_y": 3e-6,
    "eta1": math.radians(0.3), "eta2": math.radians(0.3), "r1_x": 2e-3, "r1_y": 2e-3,
    "r2_x": 1.5e-3, "r2_y": 1.5e-3, "r2_z": 1.5e-3,
    "slit_amplitude": 0.03,
}


@dataclass(frozen=True)
class StudyUnit:
    """One simulated unit: its optics, its mounting, its slit amplitudes (x1, x2, y1, y2)."""

    params: SensorParams = field(default_factory=SensorParams)
    lab: LabParams = field(default_factory=LabParams)
    amplitudes: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    source: str = "Table 1"
    simulator_unit: dict | None = None  # the simulator's own description of a drawn unit (TrueUnit.as_dict)

    def true_unit(self):
        """The unit as the simulated rig's ``TrueUnit`` (its realism effects with these slit amplitudes)."""
        from sim_backends.sensor_physics import Realism
        try:
            from sim_backends.unit import TrueUnit
        except ImportError:
            from sim_backends.world import TrueUnit

        if self.simulator_unit is not None:
            return TrueUnit.from_dict(self.simulator_unit)
        return TrueUnit(params=self.params, lab=self.lab, realism=Realism(slit_amplitudes=tuple(self.amplitudes)))

    def estimator_params(self, knows: str = "construction") -> SensorParams:
        """What the estimator is given: the unit's construction parameters (as a calibration
        finds them) on Table 1's optics ("construction"), every true optic ("all"), or
        Table 1 alone ("none")."""
        if knows == "all":
            return self.params
        if knows == "none":
            return SensorParams()
        if knows != "construction":
            raise ValueError(f"knows must be 'construction', 'all' or 'none', got {knows!r}")
        return SensorParams().with_construction(self.params.construction_vector())

    def describe(self) -> dict:
        return {**{f"unit_{k}": v for k, v in dataclasses.asdict(self.params).items()
                   if isinstance(v, float)},
                **{f"unit_{k}": v for k, v in dataclasses.asdict(self.lab).items()},
                **{f"unit_amplitude_{s}": a for s, a in zip(("x1", "x2", "y1", "y2"), self.amplitudes)}}


def _simulator_draw():
    """The simulator's public unit draw, if it has one (``draw_unit(rng)`` in sim_backends)."""
    import importlib

    for name in ("sim_backends.unit", "sim_backends.world"):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        fn = getattr(mod, "draw_unit", None)
        if fn is not None:
            return fn
    return None


def _from_true_unit(u, source: str) -> StudyUnit:
    """A simulator unit for the fast renderer: its optics, mounting, and each slit's relative
    peak (transmission times the width gain, where the simulator models slit widths)."""
    realism = getattr(u, "realism", None)
    amps = np.asarray(getattr(realism, "slit_amplitudes", (1.0, 1.0, 1.0, 1.0)), dtype=float)
    try:
        from sim_backends.unit import width_gains
        amps = amps * np.asarray(width_gains(u.params, realism), dtype=float)
    except (ImportError, AttributeError, TypeError):
        pass
    d = u.as_dict() if hasattr(u, "as_dict") else None
    return StudyUnit(params=u.params, lab=u.lab, amplitudes=tuple(float(a) for a in amps), source=source,
                     simulator_unit=d)


def draw_unit(rng: np.random.Generator, tolerances: dict | None = None) -> StudyUnit:
    """One unit drawn about the nominal one with ``tolerances`` (default ``TOLERANCES``)."""
    sim = _simulator_draw()
    if sim is not None and tolerances is None:
        return _from_true_unit(sim(rng), f"{sim.__module__}.draw_unit")
    tol = dict(TOLERANCES if tolerances is None else tolerances)
    unknown = set(tol) - set(TOLERANCES)
    if unknown:
        raise ValueError(f"unknown tolerance(s) {', '.join(sorted(unknown))}; known: {', '.join(TOLERANCES)}")
    nominal = SensorParams()
    # A fixed order of draws, so that a unit depends only on its own stream.
    draws = {k: rng.standard_normal() for k in TOLERANCES if k != "slit_amplitude"}
    amp_draw = rng.standard_normal(4)
    optics = {k: getattr(nominal, k) + tol.get(k, 0.0) * draws[k]
              for k in CONSTRUCTION_FIELDS + ("w", "d_x", "d_y")}
    lab = LabParams(**{k: tol.get(k, 0.0) * draws[k] for k in ("eta1", "eta2", "r1_x", "r1_y",
                                                                "r2_x", "r2_y", "r2_z")})
    amps = tuple(float(a) for a in 1.0 + tol.get("slit_amplitude", 0.0) * amp_draw)
    return StudyUnit(params=nominal.replace(**optics), lab=lab, amplitudes=amps, source="study tolerances")


def study_units(seed: int, k: int, tolerances: dict | None = None) -> list[StudyUnit]:
    """``k`` drawn units (unit u from stream (0, u) of ``seed``), or the nominal unit when k == 0."""
    from .directions import STREAM_UNITS, stream

    if k <= 0:
        return [StudyUnit()]
    return [draw_unit(stream(seed, STREAM_UNITS, u), tolerances) for u in range(k)]
