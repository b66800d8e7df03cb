"""Where a simulated sensor's images come from: the :class:`ImageSource` protocol.

Both the wire-level NSP emulator and the in-process ``SimSensor`` ask an
image source for one measurement at a time.  The physics (rendering from the
simulated stage's joint angles through Eq. 51 with ``sail_rig.optics``, plus
per-slit amplitudes, dark current, the gain step between the 128-pixel
halves, scattered light, exposure and 12-bit quantisation) plugs in as an
``ImageSource``; this module only defines the protocol and a STAND-IN.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

N_PIXELS = 256
ADC_MAX = 4095  # 12-bit


@dataclass
class SimMeasurement:
    """One simulated measurement, as the sensor would hold it after a go command.

    ``image``: np.uint16 (256,) raw counts.  ``exposure``: exposure length in
    sensor units (the emulator treats them as microseconds).  Brightness
    telemetry is computed from the image unless given.  ``sun_vector``: the
    sensor's own estimate (unit s0) or None when it would report none.
    ``offline_image``: telemetry channel 5 (defaults to ``image``).
    """

    image: np.ndarray
    exposure: int = 1000
    temperature_c: float = 20.0
    sun_vector: np.ndarray | None = None
    min_brightness: int | None = None
    max_brightness: int | None = None
    integrated_brightness: int | None = None
    offline_image: np.ndarray | None = None
    fit_quality: int = 0
    geometry_quality: int = 0

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.shape != (N_PIXELS,):
            raise ValueError(f"image must have shape ({N_PIXELS},), got {img.shape}")
        self.image = np.clip(np.rint(img), 0, 0xFFFF).astype(np.uint16)
        if self.min_brightness is None:
            self.min_brightness = int(self.image.min())
        if self.max_brightness is None:
            self.max_brightness = int(self.image.max())
        if self.integrated_brightness is None:
            self.integrated_brightness = int(self.image.astype(np.uint64).sum())
        if self.offline_image is None:
            self.offline_image = self.image
        if self.sun_vector is not None:
            self.sun_vector = np.asarray(self.sun_vector, dtype=float).reshape(3)


@runtime_checkable
class ImageSource(Protocol):
    """Produces the sensor's next measurement (called once per go command)."""

    def measure(self) -> SimMeasurement:
        ...


class StandInPeaksSource:
    """STAND-IN image source, not physics: four Gaussian peaks at fixed pixel
    positions on a dark level, Gaussian read noise, 12-bit quantisation.

    Positions are pixels ``n`` relative to pixel 0 (array element ``n + 128``).
    Replace with the optics-based source once ``sail_rig.optics`` lands.
    """

    def __init__(self, positions=(-70.3, -30.8, 22.4, 81.6), sigma: float = 2.5,
                 amplitude: float = 3000.0, dark: float = 60.0, noise: float = 4.0,
                 exposure: int = 1000, temperature_c: float = 21.5,
                 sun_vector=(0.0, 0.0, -1.0), seed: int | None = 0):
        self.positions = tuple(float(p) for p in positions)
        self.sigma = float(sigma)
        self.amplitude = float(amplitude)
        self.dark = float(dark)
        self.noise = float(noise)
        self.exposure = int(exposure)
        self.temperature_c = float(temperature_c)
        self.sun_vector = None if sun_vector is None else np.asarray(sun_vector, float)
        self._rng = np.random.default_rng(seed)
        self._lock = threading.Lock()
        self.count = 0

    def clean_image(self) -> np.ndarray:
        n = np.arange(N_PIXELS) - N_PIXELS // 2
        img = np.full(N_PIXELS, self.dark)
        for m in self.positions:
            img += self.amplitude * np.exp(-((n - m) ** 2) / (2 * self.sigma ** 2))
        return img

    def measure(self) -> SimMeasurement:
        with self._lock:
            self.count += 1
            img = self.clean_image()
            if self.noise:
                img = img + self._rng.normal(0.0, self.noise, N_PIXELS)
            img = np.clip(np.rint(img), 0, ADC_MAX)
            return SimMeasurement(image=img, exposure=self.exposure,
                                  temperature_c=self.temperature_c,
                                  sun_vector=self.sun_vector, fit_quality=1, geometry_quality=1)
