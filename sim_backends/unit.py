"""The simulated unit: what it really is, and how a population of such units is drawn.

A real SS-330 is not Table 1's.  Its cover glass, slit widths, slit separations
and pixel pitch are off by manufacturing tolerances that the calibration of
Eq. 51 does not fit; its slits differ from one another; the table's encoders
read where the axes are only to within a cyclic error, backlash and
repeatability; the lamp is a collimated xenon arc behind an iris, not the sun.

``TrueUnit`` holds one such unit (every value the simulator uses, so that a run
file's /truth rebuilds it exactly); ``TrueUnit()`` is the reference unit (the
optics of issue 13's example: slit half-width +2 %, slit separations off by
1 um, glass index +2e-4), ``draw_unit(rng, Tolerances())`` draws another, and
``unit.as_paper_model()`` is the same unit seen through the paper's model
(Table 1 optics, the paper's image and noise, perfect encoders, the sun).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from sail_rig.budget import OPTICS_TOLERANCES
from sail_rig.kinematics import LabParams, lamp_slit_gains
from sail_rig.optics import SensorParams

from .motion import EncoderError
from .sensor_physics import Realism

N_AXES = 3
# The lamp of the simulated lab: an iris sets the apparent diameter to "that of the sun"
# (0.52 deg, the paper's Section V.A) by hand; ours is set about 10 % wide.
LAMP_RADIUS_DEG = 0.285


@dataclass(frozen=True)
class Tolerances:
    """Manufacturing and lab tolerances of a simulated unit: each value is drawn uniformly
    within +-tolerance of its nominal (relative where the name says ``_rel``; SI otherwise)."""

    # optics the calibration of Eq. 51 holds fixed (the stated tolerances the error budget uses)
    n_glass: float = OPTICS_TOLERANCES["n_glass"]  # 2e-4
    w_rel: float = OPTICS_TOLERANCES["w"] / SensorParams().w  # 2 %, the slit half-width (the unit's mean)
    d_x: float = OPTICS_TOLERANCES["d_x"]  # 1 um
    d_y: float = OPTICS_TOLERANCES["d_y"]
    pixel_pitch_rel: float = OPTICS_TOLERANCES["pixel_pitch"] / SensorParams().pixel_pitch  # 0.02 %
    slit_width_rel: float = OPTICS_TOLERANCES["slit_widths"]  # 1 %, each slit's width about the unit's mean
    slit_amplitude_rel: float = 0.05  # each slit's transmission
    # construction and mounting (the calibration's 12 parameters; drawn so that units differ)
    h: float = 0.08e-3
    rho: float = 60e-6
    psi: float = 0.01  # rad
    phi: float = 0.01
    eta: float = math.radians(0.5)
    r1: float = 0.005  # units of the lamp distance
    r2: float = 0.004
    # the table (per axis): amplitude bounds of the cyclic errors, backlash, unseen repeatability (1 sigma);
    # together about the paper's "absolute repeatability 0.002 deg (1 sigma)" per axis
    cyclic_deg: float = 0.002
    cyclic2_deg: float = 0.001
    backlash_deg: float = 0.002
    repeatability_deg: float = 0.001
    # the lamp: apparent radius (not drawn: the lab's iris setting) and field non-uniformity
    lamp_radius_deg: float = LAMP_RADIUS_DEG
    lamp_gradient_per_mm: float = OPTICS_TOLERANCES["lamp_gradient"]  # largest gradient across the beam, per mm

    def __post_init__(self):
        for f in fields(self):
            why = tolerance_problem(f.name, getattr(self, f.name))
            if why:
                raise ValueError(f"Tolerances.{f.name} {why}")

    @classmethod
    def none(cls, lamp_radius_deg: float = math.degrees(SensorParams().xi_max)) -> "Tolerances":
        """Every tolerance zero (a Table 1 unit under the sun, nominal mounting)."""
        zero = {f.name: 0.0 for f in fields(cls) if f.name != "lamp_radius_deg"}
        return cls(lamp_radius_deg=lamp_radius_deg, **zero)


_NOM = SensorParams()
# Largest tolerance that still draws a physical unit (exclusive), with what it would break.
TOLERANCE_LIMITS = {
    "n_glass": (_NOM.n_glass - 1.0, "the glass index would reach 1"),
    "w_rel": (1.0, "the slit half-width would reach 0"),
    "d_x": (_NOM.d_x, "the y slits would meet"),
    "d_y": (_NOM.d_y, "the x slits would meet"),
    "pixel_pitch_rel": (1.0, "the pixel pitch would reach 0"),
    "slit_width_rel": (0.5, "a slit would be half or twice the unit's width (the simulator models 0.5..2)"),
    "slit_amplitude_rel": (1.0, "a slit's transmission would reach 0"),
    "h": (_NOM.h, "the mask would reach the detector"),
    "rho": (_NOM.pixel_pitch * _NOM.n_pixels / 2, "the detector would be offset by half its length"),
    "psi": (math.pi / 4, "the slit axes would be drawn beyond 45 deg of their nominal clock"),
    "phi": (math.pi / 4, "the clock angle would be drawn beyond 45 deg"),
    "eta": (math.radians(10.0), "the mount would tilt by 10 deg or more"),
    "r1": (0.1, "the lamp would be offset by a tenth of its distance or more"),
    "r2": (0.1, "the sensor would sit a tenth of the lamp distance or more off the centre of rotation"),
    "cyclic_deg": (1.0, "an encoder error of 1 deg or more"),
    "cyclic2_deg": (1.0, "an encoder error of 1 deg or more"),
    "backlash_deg": (1.0, "backlash of 1 deg or more"),
    "repeatability_deg": (1.0, "repeatability of 1 deg or worse"),
    "lamp_gradient_per_mm": (0.5, "the lamp would be dark within 2 mm of the beam's centre"),
}
LAMP_RADIUS_RANGE_DEG = (0.0, 5.0)  # apparent radius of the lamp, exclusive


def tolerance_problem(name: str, value) -> str:
    """Why ``value`` cannot be tolerance ``name`` of ``Tolerances`` ("" if it can)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return f"must be a finite number, got {value!r}"
    if name == "lamp_radius_deg":
        lo, hi = LAMP_RADIUS_RANGE_DEG
        return "" if lo < value < hi else f"must be in ({lo:g}, {hi:g}) deg, got {value!r}"
    if value < 0:
        return f"must be >= 0 (a tolerance is drawn within +-value), got {value!r}"
    top, why = TOLERANCE_LIMITS.get(name, (math.inf, ""))
    return "" if value < top else f"must be below {top:.6g} ({why}), got {value!r}"


@dataclass(frozen=True)
class Lamp:
    """The sun simulator's field non-uniformity: irradiance 1 + g . (x, y) across the beam
    (lab x/y, per mm), which lights the four slits (up to 1.5 mm apart) differently as the
    table turns the sensor.  The apparent radius is the unit's ``SensorParams.xi_max``."""

    gradient_x_per_mm: float = 0.0
    gradient_y_per_mm: float = 0.0

    @property
    def uniform(self) -> bool:
        return self.gradient_x_per_mm == 0.0 and self.gradient_y_per_mm == 0.0

    def slit_gains(self, params: SensorParams, lab: LabParams, joints_deg) -> np.ndarray:
        """Relative irradiance (4,) of slits x1, x2, y1, y2 at the (true) joint angles."""
        if self.uniform:
            return np.ones(4)
        return lamp_slit_gains(params, lab, joints_deg, self.gradient_x_per_mm, self.gradient_y_per_mm)


def _reference_params() -> SensorParams:
    nominal = SensorParams()
    return SensorParams(h=4.32e-3, rho_x=35e-6, rho_y=-20e-6, psi=-0.785, phi=0.004,
                        n_glass=nominal.n_glass + 2e-4, w=nominal.w * 1.02, d_x=nominal.d_x + 1e-6,
                        d_y=nominal.d_y - 1e-6, pixel_pitch=nominal.pixel_pitch * (1 + 1e-4),
                        xi_max=math.radians(LAMP_RADIUS_DEG))


def _reference_lab() -> LabParams:
    return LabParams(eta1=math.radians(0.35), eta2=math.radians(-0.25), r1_x=0.003, r1_y=-0.002,
                     r2_x=0.002, r2_y=-0.0015, r2_z=0.001)


def _reference_realism() -> Realism:
    return Realism(slit_widths=(1.008, 0.995, 0.992, 1.005))


def _reference_encoders() -> tuple[EncoderError, ...]:
    return (EncoderError(0.0017, 0.7, 0.0006, 2.1, 0.0014, 0.001),
            EncoderError(0.0014, 4.0, 0.0009, 0.3, 0.0018, 0.001),
            EncoderError(0.0019, 1.9, 0.0005, 5.2, 0.0011, 0.001))


def _reference_lamp() -> Lamp:
    return Lamp(gradient_x_per_mm=0.0021, gradient_y_per_mm=-0.0012)


@dataclass(frozen=True)
class TrueUnit:
    """What the simulated rig really is (the calibration's unknowns and what it holds fixed).

    ``params``: the unit's optics and construction (``xi_max`` is the lamp's apparent radius
    as the sensor sees it); ``lab``: its mounting (Eq. 51); ``realism``: detector and per-slit
    effects; ``encoders``: one ``EncoderError`` per axis; ``lamp``: field non-uniformity.
    """

    params: SensorParams = field(default_factory=_reference_params)
    lab: LabParams = field(default_factory=_reference_lab)
    realism: Realism = field(default_factory=_reference_realism)
    encoders: tuple = field(default_factory=_reference_encoders)
    lamp: Lamp = field(default_factory=_reference_lamp)

    def __post_init__(self):
        if len(self.encoders) != N_AXES or not all(isinstance(e, EncoderError) for e in self.encoders):
            raise ValueError(f"TrueUnit.encoders must be {N_AXES} EncoderError values")

    @classmethod
    def paper_model(cls) -> "TrueUnit":
        """The reference unit seen through the paper's model (see ``as_paper_model``)."""
        return cls().as_paper_model()

    @classmethod
    def issue_example(cls, sigma_g: float = 0.01) -> "TrueUnit":
        """Issue 13's example as the issue measured it: the reference unit's construction,
        mounting and optics off Table 1 by manufacturing tolerances (slit half-width +2 %,
        slit separations 1 um off, glass index +2e-4) and otherwise the paper's model (Table 1
        pixel pitch, the sun's 0.26 deg, equal slits, white Gaussian noise ``sigma_g`` of the
        peak and nothing else, perfect encoders, a uniform lamp)."""
        ref, nominal = cls(), SensorParams()
        optics = {f: getattr(ref.params, f) for f in ("n_glass", "w", "d_x", "d_y")}
        return cls(params=ref.as_paper_model().params.replace(**optics), lab=ref.lab,
                   realism=Realism.paper(sigma_g), encoders=(EncoderError(),) * N_AXES, lamp=Lamp())

    def as_paper_model(self) -> "TrueUnit":
        """This unit's construction and mounting with the paper's model of everything else:
        Table 1 optics, the sun's 0.26 deg, equal slits, the paper's noise, perfect encoders,
        a uniform lamp."""
        nominal = SensorParams()
        keep = {f: getattr(self.params, f) for f in ("h", "rho_x", "rho_y", "psi", "phi")}
        return TrueUnit(params=nominal.replace(**keep), lab=self.lab, realism=Realism.paper(),
                        encoders=(EncoderError(),) * N_AXES, lamp=Lamp())

    @property
    def is_paper_model(self) -> bool:
        nominal = SensorParams()
        optics = ("n_glass", "w", "d_x", "d_y", "pixel_pitch", "xi_max", "lambda0")
        return (all(getattr(self.params, f) == getattr(nominal, f) for f in optics)
                and self.realism == Realism.paper(self.realism.paper_noise_sigma or 0.01)
                and all(e.perfect for e in self.encoders) and self.lamp.uniform)

    def true_optics(self) -> SensorParams:
        """The optics an estimator would need to model this unit's images: its own geometry and
        mean slit width, and its slits' relative amplitudes (mean 1; no background)."""
        amps = np.asarray(self.realism.slit_amplitudes) * np.asarray(width_gains(self.params, self.realism))
        amps = amps / amps.mean()
        return self.params.replace(**dict(zip(("amp_x1", "amp_x2", "amp_y1", "amp_y2"), map(float, amps))))

    def as_dict(self) -> dict:
        return {"sensor_params": asdict(self.params), "lab": asdict(self.lab), "realism": asdict(self.realism),
                "encoders": [asdict(e) for e in self.encoders], "lamp": asdict(self.lamp)}

    @classmethod
    def from_dict(cls, d: dict) -> "TrueUnit":
        """The inverse of ``as_dict`` (a run file's /truth parameters).  Run files written before
        encoder errors and the lamp were simulated rebuild with perfect encoders and a uniform lamp."""
        realism = dict(d["realism"])
        for k in ("slit_amplitudes", "slit_widths"):
            if k in realism:
                realism[k] = tuple(realism[k])
        enc = d.get("encoders")
        encoders = tuple(EncoderError(**e) for e in enc) if enc else (EncoderError(),) * N_AXES
        return cls(params=SensorParams(**d["sensor_params"]), lab=LabParams(**d["lab"]), realism=Realism(**realism),
                   encoders=encoders, lamp=Lamp(**(d.get("lamp") or {})))


def width_gains(params: SensorParams, realism: Realism) -> tuple[float, ...]:
    """Peak intensity of each slit's pattern relative to a slit of the mean width: a wider
    slit passes more light (``sail_rig.optics.slit_width_gains``)."""
    from sail_rig.optics import slit_width_gains

    return tuple(float(g) for g in slit_width_gains(params, realism.slit_widths))


def draw_unit(rng: np.random.Generator, tolerances: Tolerances = Tolerances(),
              realism: Realism | None = None) -> TrueUnit:
    """One simulated unit drawn within ``tolerances`` (uniformly, every value independent).

    The optics about Table 1, the construction parameters and the mounting about the
    nominal ones, each axis's encoder errors and the lamp's non-uniformity; the detector
    effects of ``realism`` (default ``Realism()``) with this unit's slit widths and amplitudes.
    The same generator state gives the same unit.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    t = tolerances
    nom = SensorParams()

    def u(scale, size=None):
        return rng.uniform(-scale, scale, size) if scale > 0 else (0.0 if size is None else np.zeros(size))

    params = nom.replace(
        h=nom.h + float(u(t.h)), rho_x=float(u(t.rho)), rho_y=float(u(t.rho)), psi=nom.psi + float(u(t.psi)),
        phi=float(u(t.phi)), n_glass=nom.n_glass + float(u(t.n_glass)), w=nom.w * (1 + float(u(t.w_rel))),
        d_x=nom.d_x + float(u(t.d_x)), d_y=nom.d_y + float(u(t.d_y)),
        pixel_pitch=nom.pixel_pitch * (1 + float(u(t.pixel_pitch_rel))), xi_max=math.radians(t.lamp_radius_deg))
    lab = LabParams(eta1=float(u(t.eta)), eta2=float(u(t.eta)), r1_x=float(u(t.r1)), r1_y=float(u(t.r1)),
                    r2_x=float(u(t.r2)), r2_y=float(u(t.r2)), r2_z=float(u(t.r2)))
    base = realism or Realism()
    widths = tuple(float(1 + v) for v in u(t.slit_width_rel, 4))
    amps = tuple(float(1 + v) for v in u(t.slit_amplitude_rel, 4))
    real = replace(base, slit_widths=widths, slit_amplitudes=amps)
    encoders = tuple(EncoderError(cyclic_deg=float(rng.uniform(0, t.cyclic_deg)) if t.cyclic_deg else 0.0,
                                  cyclic_phase=float(rng.uniform(0, 2 * np.pi)),
                                  cyclic2_deg=float(rng.uniform(0, t.cyclic2_deg)) if t.cyclic2_deg else 0.0,
                                  cyclic2_phase=float(rng.uniform(0, 2 * np.pi)),
                                  backlash_deg=float(rng.uniform(0, t.backlash_deg)) if t.backlash_deg else 0.0,
                                  repeatability_deg=float(t.repeatability_deg))
                     for _ in range(N_AXES))
    g = float(rng.uniform(0, t.lamp_gradient_per_mm)) if t.lamp_gradient_per_mm else 0.0
    ang = float(rng.uniform(0, 2 * np.pi))
    lamp = Lamp(gradient_x_per_mm=g * math.cos(ang), gradient_y_per_mm=g * math.sin(ang))
    return TrueUnit(params=params, lab=lab, realism=real, encoders=encoders, lamp=lamp)


def sim_unit(sim=None, unit_seed: int | None = None, paper_model: bool = False) -> tuple[TrueUnit, dict]:
    """The unit a simulated rig runs, from its ``[sim]`` settings (a ``sail_rig.config.SimConfig``;
    None: the defaults), and a record of how it was made (for the run file's /truth).

    ``unit_seed`` (default ``sim.unit_seed``) draws the unit within ``sim.tolerances`` (over
    ``Tolerances()``); without one it is the reference unit ``TrueUnit()``.  ``paper_model`` (or
    ``sim.paper_model``) keeps its construction and mounting and takes the paper's model for the
    rest.  Then ``sim.lamp_radius_deg`` sets the lamp's apparent radius (``xi_max``), and the noise:
    ``sim.sigma_g`` white Gaussian noise of that fraction of the auto-exposure target alone (the
    paper's sigma_G), or ``sim.read_noise_counts`` / ``sim.electrons_per_count`` the read and shot
    noise (inf electrons per count: none).
    """
    def get(name, default=None):
        return getattr(sim, name, default) if sim is not None else default

    seed = get("unit_seed") if unit_seed is None else unit_seed
    paper = bool(paper_model or get("paper_model", False))
    tol_over = dict(get("tolerances") or {})
    lamp = get("lamp_radius_deg")
    if seed is None:
        unit = TrueUnit()
        kind = "reference"
    else:
        tol = Tolerances(**{**tol_over, **({"lamp_radius_deg": lamp} if lamp is not None else {})})
        unit = draw_unit(np.random.default_rng(int(seed)), tol)
        kind = "drawn"
    if paper:
        unit = unit.as_paper_model()
    if lamp is not None:
        unit = replace(unit, params=unit.params.replace(xi_max=math.radians(float(lamp))))
    sigma_g, read, epc = get("sigma_g"), get("read_noise_counts"), get("electrons_per_count")
    r = unit.realism
    if sigma_g is not None:
        if r.paper_noise_sigma is not None:
            r = replace(r, paper_noise_sigma=float(sigma_g))
        else:  # the detector effects stay; the noise is white, sigma_g of the target, no shot noise
            r = replace(r, read_noise=float(sigma_g) * r.target_brightness, electrons_per_count=math.inf)
    elif read is not None or epc is not None:
        d = Realism()
        r = replace(r, paper_noise_sigma=None, read_noise=float(d.read_noise if read is None else read),
                    electrons_per_count=float(d.electrons_per_count if epc is None else epc))
    unit = replace(unit, realism=r)
    origin = {"kind": kind, "paper_model": paper}
    if seed is not None:
        origin["unit_seed"] = int(seed)
        origin["tolerances"] = asdict(Tolerances(**{**tol_over, **({"lamp_radius_deg": lamp} if lamp is not None
                                                                    else {})}))
    for k, v in (("lamp_radius_deg", lamp), ("sigma_g", sigma_g), ("read_noise_counts", read),
                 ("electrons_per_count", epc)):
        if v is not None:
            origin[k] = float(v)
    return unit, origin
