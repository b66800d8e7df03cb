"""Exception hierarchy shared by every device driver (stage and sensor).

The sequencer catches ``DeviceError``; everything a driver raises is one.
"""

from __future__ import annotations


class DeviceError(Exception):
    """Any failure talking to, or reported by, a device."""


class DeviceTimeout(DeviceError, TimeoutError):
    """No (complete) reply within the read timeout, after the allowed retries."""


class ProtocolError(DeviceError):
    """A reply that cannot be parsed (garbled, wrong form)."""


class LimitError(DeviceError, ValueError):
    """A target past a software limit: refused before anything reaches the wire."""

    def __init__(self, axis: str, target_deg: float, limit_deg: float):
        self.axis, self.target_deg, self.limit_deg = axis, float(target_deg), float(limit_deg)
        side = "above upper" if target_deg > limit_deg else "below lower"
        super().__init__(
            f"axis {axis}: target {target_deg:.4f} deg is {side} software limit {limit_deg:.4f} deg"
        )


class AxisError(DeviceError):
    """An error the controller reported for one axis (or a general one, axis None)."""

    def __init__(self, axis: str | None, code: int, message: str):
        self.axis, self.code, self.message = axis, int(code), message
        where = f"axis {axis}" if axis is not None else "controller"
        super().__init__(f"{where}: error {code}: {message}")


class MotionTimeout(DeviceError, TimeoutError):
    """A move not done within the time its distance and speed allow (a stalled axis)."""

    def __init__(self, axes: list[str], timeout_s: float):
        self.axes, self.timeout_s = list(axes), float(timeout_s)
        super().__init__(f"axes {', '.join(axes)} not done within {timeout_s:.2f} s (stalled?)")


class MoveCancelled(DeviceError):
    """The move was ended by stop() or abort()."""


class WaitTimeout(DeviceError, TimeoutError):
    """MoveStatus.wait(timeout) returned before the move finished (the move goes on)."""
