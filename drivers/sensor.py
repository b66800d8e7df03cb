"""The sun-sensor interface: what sequences and the GUI may call on any sensor.

Implemented by the SS-330 driver (``drivers.ss330.SS330``), the in-process
simulated sensor (``sim_backends.sim_sensor.SimSensor``) and the instant
``MockSensor``.  Sequences know sensors only through :class:`SunSensor`, and,
where a sensor holds its measured frame, :class:`HoldsFrame` (measure, then read:
the readout can run while the table moves to the next point).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np

from drivers.errors import DeviceError, PortError

N_PIXELS = 256


class SensorError(DeviceError):
    """Base of every sun-sensor error; a ``DeviceError`` like every driver's."""


class SensorTimeout(SensorError, TimeoutError):
    """A reply or a measurement did not come in time."""


class SensorGone(SensorTimeout):
    """The sensor stopped answering: every retry of a request timed out."""


class SensorPortError(SensorError, PortError):
    """The sensor's port cannot be used (one line: device, port, likely cause)."""


@dataclass(frozen=True)
class SensorSettings:
    """The sensor's exposure control (NSP telemetry channel 1)."""

    min_exposure: int = 1
    max_exposure: int = 100_000
    target_brightness: int = 3000


@dataclass
class Frame:
    """One capture: the image as read plus the telemetry taken with it.

    ``image`` is the raw operating image, ``np.uint16`` shape (256,), array
    element ``i`` = pixel ``n = i - 128``.  ``timestamp`` is POSIX seconds at
    the start of the measurement (go command accepted).  ``sun_vector`` is the
    sensor's own estimate (unit vector, s0 convention of docs/conventions.md section 2) or None
    when it reports none.  ``retries`` counts every re-sent request of this
    capture.  ``extras`` holds anything else (qualities, raw channels, timing).
    """

    image: np.ndarray
    exposure: int = 0
    min_brightness: int = 0
    max_brightness: int = 0
    integrated_brightness: int = 0
    temperature_c: float = float("nan")
    timestamp: float = 0.0
    sun_vector: np.ndarray | None = None
    retries: int = 0
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        img = np.asarray(self.image)
        if img.shape != (N_PIXELS,):
            raise ValueError(f"image must have shape ({N_PIXELS},), got {img.shape}")
        if img.dtype != np.uint16:
            if img.size and (img.min() < 0 or img.max() > 0xFFFF):
                raise ValueError("image values outside uint16")
            img = img.astype(np.uint16)
        self.image = img
        if self.sun_vector is not None:
            self.sun_vector = np.asarray(self.sun_vector, dtype=float).reshape(3)


@dataclass
class Measurement:
    """A measurement taken and held by the sensor, its data not yet read (see :class:`HoldsFrame`).

    ``timestamp`` is POSIX seconds at the start of the measurement (the run file's time);
    ``retries`` the re-sent requests so far; ``extras`` what the measurement step learned
    (polls, timing); ``data`` whatever the sensor needs to read it back.
    """

    timestamp: float
    retries: int = 0
    extras: dict[str, Any] = field(default_factory=dict)
    data: Any = None


@runtime_checkable
class SunSensor(Protocol):
    """A two-axis digital sun sensor delivering 256-pixel frames."""

    def identify(self) -> str:
        """The device's identification string."""
        ...

    def capture(self) -> Frame:
        """Take one measurement and read it back (blocks for the measurement time)."""
        ...

    def read_settings(self) -> SensorSettings:
        ...

    def configure(self, **changes: int) -> SensorSettings:
        """Change some settings (names of :class:`SensorSettings`); returns the new ones."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class HoldsFrame(Protocol):
    """A sensor that holds a measured frame until it is read (the SS-330 does: the go code reads 0
    when the measurement is done, and the image is read after).  ``capture()`` is
    ``read(measure())``; a sequencer may move the table between the two (readout during the
    next move).  ``holds_frame`` False (or a sensor without these methods) means: capture only."""

    holds_frame: bool

    def measure(self) -> Measurement:
        """Start a measurement and return once it has ended (the data still in the sensor)."""
        ...

    def read(self, measurement: Measurement) -> Frame:
        """Read back the data of ``measurement`` (the last one taken)."""
        ...


def can_overlap(sensor) -> bool:
    """True if ``sensor`` holds a measured frame, so its readout may run during the next move."""
    return bool(getattr(sensor, "holds_frame", False)) and callable(getattr(sensor, "measure", None)) \
        and callable(getattr(sensor, "read", None))


def check_setting_names(changes) -> None:
    known = set(SensorSettings.__dataclass_fields__)
    bad = set(changes) - known
    if bad:
        raise ValueError(f"unknown sensor settings {sorted(bad)}; known: {sorted(known)}")


def updated_settings(current: SensorSettings, changes: dict[str, int]) -> SensorSettings:
    """``current`` with ``changes`` applied; unknown names are a ``ValueError``."""
    check_setting_names(changes)
    new = replace(current, **{k: int(v) for k, v in changes.items()})
    if not 0 < new.min_exposure <= new.max_exposure:
        raise ValueError(f"need 0 < min_exposure <= max_exposure, got {new}")
    return new
