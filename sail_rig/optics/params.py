"""Sensor construction parameters (Table 1) and their checks."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

# The construction parameters that the calibration of Eq. 51 adjusts, in the
# order of docs/conventions.md section 7 (the first five of the 12).
CONSTRUCTION_FIELDS = ("h", "rho_x", "rho_y", "psi", "phi")
# The optics an image-model calibration may fit (docs/conventions.md section 9: extra keys of the calibration's
# "params" object, under these names); the rest of SensorParams stays at Table 1 or as given.
IMAGE_MODEL_FIELDS = ("w", "d_x", "d_y", "xi_max", "amp_x1", "amp_x2", "amp_y1", "amp_y2", "background")
# The relative slit amplitudes, in the logical order x1, x2, y1, y2.
AMPLITUDE_FIELDS = ("amp_x1", "amp_x2", "amp_y1", "amp_y2")


@dataclass(frozen=True)
class SensorParams:
    """Geometry and optics of one SS-330-class unit, SI units (Table 1 defaults).

    ``d_x``/``d_y`` are the paper's ``D_x``/``D_y``: ``D_y`` is the half-separation
    of the x-slit pair, ``D_x`` of the y-slit pair (Eqs. 2-3).
    """

    h: float = 4.37e-3  # effective optical thickness, m
    rho_x: float = 0.0  # location of pixel 0 in the image plane, m
    rho_y: float = 0.0
    psi: float = -0.790  # array angle to the x axis, rad
    phi: float = 0.0  # boresight clock angle, rad (Eq. 1)
    n_glass: float = 1.51
    w: float = 8.8e-6  # slit half-width, m
    lambda0: float = 700e-9  # free-space wavelength, m
    pixel_pitch: float = 63.5e-6  # dT, m
    n_pixels: int = 256
    d_x: float = 0.75e-3
    d_y: float = 0.25e-3
    xi_max: float = math.radians(0.26)  # sun's angular radius, rad
    p_max: int = 20  # half the number of sun-disk bands (Eq. 17)
    supersample: int = 16  # M of Eqs. 21-22
    sigma_g: float = 0.01  # Eq. 23 noise, in units of the peak
    # Beyond the paper (defaults give its model exactly): the relative amplitude of each
    # slit's pattern (mask transmission; the image-model calibration fits them) and the
    # background pedestal, in units of the peak, that preparing raw counts (minimum
    # subtracted, maximum scaled to 1) leaves under the peaks; float images are taken as
    # the model's own units and get no pedestal.
    amp_x1: float = 1.0
    amp_x2: float = 1.0
    amp_y1: float = 1.0
    amp_y2: float = 1.0
    background: float = 0.0

    def __post_init__(self):
        for name in ("h", "rho_x", "rho_y", "psi", "phi", "n_glass", "w", "lambda0",
                     "pixel_pitch", "d_x", "d_y", "xi_max", "sigma_g", "amp_x1", "amp_x2", "amp_y1",
                     "amp_y2", "background"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"SensorParams.{name} must be a finite number, got {v!r}")
        positive = ("h", "w", "lambda0", "pixel_pitch", "d_x", "d_y", "xi_max")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"SensorParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.n_glass < 1:
            raise ValueError(f"SensorParams.n_glass must be >= 1, got {self.n_glass!r}")
        for name in AMPLITUDE_FIELDS:
            if not 0.2 <= getattr(self, name) <= 5.0:
                raise ValueError(f"SensorParams.{name} (relative slit amplitude) must be in [0.2, 5], "
                                 f"got {getattr(self, name)!r}")
        if abs(self.background) > 0.5:
            raise ValueError(f"SensorParams.background must be within +-0.5 of the peak, got {self.background!r}")
        if self.sigma_g < 0:
            raise ValueError(f"SensorParams.sigma_g must be >= 0, got {self.sigma_g!r}")
        if abs(math.cos(self.psi)) < 1e-3 or abs(math.sin(self.psi)) < 1e-3:
            raise ValueError(f"SensorParams.psi = {self.psi!r} rad puts the array along a slit axis")
        for name, lo in (("n_pixels", 8), ("p_max", 1), ("supersample", 2)):
            v = getattr(self, name)
            if not isinstance(v, int) or v < lo:
                raise ValueError(f"SensorParams.{name} must be an integer >= {lo}, got {v!r}")
        if self.n_pixels % 2 or self.supersample % 2:
            raise ValueError("SensorParams.n_pixels and supersample must be even")

    def replace(self, **changes) -> "SensorParams":
        return dataclasses.replace(self, **changes)

    # Derived quantities ---------------------------------------------------
    @property
    def slit_amplitudes(self) -> tuple[float, float, float, float]:
        """Relative amplitudes of slits x1, x2, y1, y2 (all 1 in the paper's model)."""
        return (self.amp_x1, self.amp_x2, self.amp_y1, self.amp_y2)

    @property
    def equal_slits(self) -> bool:
        """True when the slits are the paper's (equal amplitudes)."""
        return self.slit_amplitudes == (1.0, 1.0, 1.0, 1.0)

    @property
    def lambda_r(self) -> float:
        """Refracted wavelength lambda0 / n_glass."""
        return self.lambda0 / self.n_glass

    @property
    def fresnel_number(self) -> float:
        """N_F = w^2 n_glass / (lambda0 h) (Eq. 10)."""
        return self.w**2 * self.n_glass / (self.lambda0 * self.h)

    @property
    def u_scale(self) -> float:
        """sqrt(lambda_R h): tau = U * u_scale (Eq. 11)."""
        return math.sqrt(self.lambda_r * self.h)

    @property
    def half_spacing(self) -> tuple[float, float]:
        """(L_x, L_y) of Eq. 26, metres along the array (signed)."""
        return self.d_y / math.cos(self.psi), self.d_x / math.sin(self.psi)

    @property
    def pair_spacing_px(self) -> tuple[float, float]:
        """Signed pair spacings in pixels: m_x2 - m_x1 and m_y2 - m_y1 (Eq. 26)."""
        lx, ly = self.half_spacing
        return 2 * lx / self.pixel_pitch, 2 * ly / self.pixel_pitch

    @property
    def pixel_range(self) -> tuple[int, int]:
        """Pixel indices n run over [lo, hi): -N/2 <= n < N/2."""
        return -self.n_pixels // 2, self.n_pixels // 2

    def construction_vector(self) -> tuple[float, ...]:
        return tuple(getattr(self, f) for f in CONSTRUCTION_FIELDS)

    def with_construction(self, values) -> "SensorParams":
        return self.replace(**{f: float(v) for f, v in zip(CONSTRUCTION_FIELDS, values)})
