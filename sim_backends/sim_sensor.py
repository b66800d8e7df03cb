"""In-process simulated sun sensors implementing ``drivers.sensor.SunSensor``.

- :class:`SimSensor`: a sensor over an :class:`ImageSource` that takes a
  realistic time per capture (measurement plus line transfer) on an
  injectable clock (``now()`` POSIX seconds, ``sleep(dt)``); with a
  :class:`ManualClock` the time is virtual and tests run instantly.
- :class:`MockSensor`: answers at once, no clock at all.
"""

from __future__ import annotations


from drivers.sensor import Frame, Measurement, SensorSettings, updated_settings
from sim_backends.clock import Clock, RealClock, SimClock
from sim_backends.image_source import ImageSource, SimMeasurement, StandInPeaksSource


class ManualClock(SimClock):
    """Modelled time starting at a fixed POSIX-like instant (``sleep`` advances it at once)."""

    def __init__(self, start: float = 1_800_000_000.0):
        super().__init__(start)


SystemClock = RealClock


def frame_from_measurement(m: SimMeasurement, timestamp: float, **extras) -> Frame:
    return Frame(image=m.image.copy(), exposure=int(m.exposure), min_brightness=int(m.min_brightness),
                 max_brightness=int(m.max_brightness),
                 integrated_brightness=int(m.integrated_brightness),
                 temperature_c=float(m.temperature_c), timestamp=float(timestamp),
                 sun_vector=None if m.sun_vector is None else m.sun_vector.copy(), retries=0,
                 extras={"fit_quality": m.fit_quality, "geometry_quality": m.geometry_quality, **extras})


class SimSensor:
    """Simulated SS-330 in process: ``capture()`` takes ``measurement_s +
    transfer_s`` of clock time (defaults: 20 ms measurement, the 115200-baud
    line time of one capture, about 60 ms)."""

    def __init__(self, source: ImageSource | None = None, *, measurement_s: float = 0.02,
                 transfer_s: float = 0.06, clock: Clock | None = None,
                 settings: SensorSettings | None = None, ident: str = "SS-330 sim (in-process)"):
        self.source = source if source is not None else StandInPeaksSource()
        self.measurement_s = float(measurement_s)
        self.transfer_s = float(transfer_s)
        self.clock = clock if clock is not None else SystemClock()
        self._settings = settings or SensorSettings()
        self._ident = ident
        self.captures = 0
        self.closed = False

    def identify(self) -> str:
        return self._ident

    holds_frame = True  # as the SS-330: the measured frame stays until it is read

    def measure(self) -> Measurement:
        """The measurement (``measurement_s``) at the scene as it is now; its data held."""
        t0 = self.clock.now()
        stamp = self.clock.wall() if hasattr(self.clock, "wall") else t0
        self.clock.sleep(self.measurement_s)
        m = self.source.measure()
        self.captures += 1
        t_end = self.clock.now()
        return Measurement(timestamp=stamp, extras={"measure_s": t_end - t0}, data=(m, t_end))

    def read(self, measurement: Measurement) -> Frame:
        """The line transfer (``transfer_s``) of the held frame.  On modelled time the transfer
        starts when the measurement ended and the clock is advanced *to* its end: a move started
        meanwhile on the same clock (by another thread, which may run ahead) overlaps it."""
        data, t_end = measurement.data
        t0 = self.clock.now()
        if self.transfer_s > 0:
            advance_to = getattr(self.clock, "advance_to", None)
            if advance_to is not None:
                advance_to(t_end + self.transfer_s)
            else:
                self.clock.sleep(self.transfer_s)
        read_s = self.clock.now() - t0
        return frame_from_measurement(data, measurement.timestamp, **measurement.extras,
                                      read_s=read_s, capture_s=measurement.extras.get("measure_s", 0.0) + read_s)

    def capture(self) -> Frame:
        return self.read(self.measure())

    def read_settings(self) -> SensorSettings:
        return self._settings

    def configure(self, **changes: int) -> SensorSettings:
        self._settings = updated_settings(self._settings, changes)
        return self._settings

    def close(self) -> None:
        self.closed = True


class MockSensor(SimSensor):
    """Instant sensor: no measurement time, timestamps from the system clock
    (or ``clock``); frames from ``source`` (the stand-in by default)."""

    def __init__(self, source: ImageSource | None = None, *, clock: Clock | None = None,
                 settings: SensorSettings | None = None):
        super().__init__(source, measurement_s=0.0, transfer_s=0.0, clock=clock,
                         settings=settings, ident="SS-330 mock")
