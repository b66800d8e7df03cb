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


class NotReadyError(DeviceError):
    """A move or home refused before anything reached the wire: an axis's motor is off, or its
    drive is not READY (not excited, in alarm).  ``reasons`` maps axis name to what is wrong."""

    HINT = ("turn the motors on first: `sail-rig stage --config RIG.toml enable`, or "
            "`[stage] enable_on_connect = true` for surveys and the window")

    def __init__(self, reasons: dict[str, str], hint: str | None = None):
        self.reasons = dict(reasons)
        self.hint = self.HINT if hint is None else hint
        what = "; ".join(f"axis {a}: {r}" for a, r in self.reasons.items())
        super().__init__(f"{what}: nothing sent; {self.hint}")


class PositionLost(DeviceError):
    """The controller lost its positions (a power cycle or a reset, most likely): a motor that
    this client turned on is off, or an axis at rest reads far from where it was commanded.
    Every axis counts as not referenced until homed (or the operator says it is)."""

    HINT = ("home the axes (`sail-rig stage --config RIG.toml home --enable`, or `sail-rig survey --resume RUN "
            "--home`), or, if they stand where they were, say so with `--assume-referenced`")

    def __init__(self, axes, detail: str, hint: str | None = None):
        self.axes = list(axes)
        self.detail = detail
        self.hint = self.HINT if hint is None else hint
        super().__init__(f"positions lost on axis {', '.join(self.axes)}: {detail}; {self.hint}")


class PortError(DeviceError):
    """A device that cannot be used at its port: one line naming the device, the port and the
    likely cause (a missing path, no permission, busy, refused, no reply, garbage...)."""

    def __init__(self, device: str, port: str, problem: str, cause: str = ""):
        self.device, self.port, self.problem, self.cause = device, str(port), problem, cause
        # the port opened but the device did not answer as expected: worth asking who is there
        self.opened = not problem.startswith("cannot")
        super().__init__(f"{device} on {port}: {problem}" + (f" ({cause})" if cause else ""))

    def with_cause(self, cause: str) -> "PortError":
        """The same failure with a better-founded cause (from ``drivers.probe``)."""
        new = type(self).__new__(type(self))
        PortError.__init__(new, self.device, self.port, self.problem, cause)
        return new


# --------------------------------------------------------------------------- errno -> cause
# The one table of what an operating-system error at a port most likely means.
_ERRNO_CAUSES: dict[str, str] = {
    "ENOENT": "no such device: is it plugged in, and is the path right?",
    "ENODEV": "no such device: is it plugged in?",
    "ENXIO": "no such device: is it plugged in?",
    "EACCES": "permission denied: add the user to the port's group (often `dialout`: "
              "sudo usermod -aG dialout $USER, then log in again)",
    "EPERM": "permission denied: add the user to the port's group (often `dialout`)",
    "EBUSY": "busy: another program has the port open (another sail-rig, a terminal program, ModemManager?)",
    "EAGAIN": "busy: another program holds the port locked (another sail-rig, a terminal program?)",
    "ECONNREFUSED": "connection refused: nothing listens at that address (emulator or gateway not running, "
                    "wrong port number?)",
    "ECONNRESET": "the other end closed the connection",
    "EPIPE": "the other end closed the connection",
    "ECONNABORTED": "the other end closed the connection",
    "ETIMEDOUT": "no answer from that host (wrong address, or a firewall?)",
    "EHOSTUNREACH": "host unreachable (wrong address, or the network is down?)",
    "ENETUNREACH": "network unreachable",
    "EIO": "input/output error: the device went away (unplugged?)",
    "ENOTTY": "not a serial port",
    "EISDIR": "a directory, not a serial port",
}


def os_error_cause(exc: BaseException) -> str | None:
    """The likely cause of an OS-level error (from its errno, or one in its ``__cause__`` /
    ``__context__`` chain, as pyserial wraps them), or None if none is known."""
    import errno as _errno
    import socket

    seen = 0
    e: BaseException | None = exc
    while e is not None and seen < 6:
        if isinstance(e, socket.gaierror):
            return "unknown host name"
        code = getattr(e, "errno", None)
        if not isinstance(code, int) and e.args and isinstance(e.args[0], int):
            code = e.args[0]  # termios.error and friends: (errno, text)
        if isinstance(code, int):
            name = _errno.errorcode.get(code, "")
            if name == "EWOULDBLOCK":
                name = "EAGAIN"
            if name in _ERRNO_CAUSES:
                return _ERRNO_CAUSES[name]
        text = str(e)
        for token, name in (("Inappropriate ioctl", "ENOTTY"), ("Connection refused", "ECONNREFUSED"),
                            ("No such file", "ENOENT"), ("Permission denied", "EACCES"),
                            ("Resource temporarily unavailable", "EAGAIN"), ("Device or resource busy", "EBUSY"),
                            ("socket disconnected", "ECONNRESET"), ("Connection reset", "ECONNRESET"),
                            ("Broken pipe", "EPIPE")):
            if token in text:
                return _ERRNO_CAUSES[name]
        e = e.__cause__ or e.__context__
        seen += 1
    return None
