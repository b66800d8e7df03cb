"""Newport ESP300/ESP301 driver (ASCII over RS-232, pyserial device path or URL).

Every command the driver (and the emulator) speaks is one line of
``COMMANDS``; error codes are ``ERRORS``.  A vendor document that differs is
matched by editing these two tables.

Wire rules (docs/protocols.md section 2): the host ends a line with CR, the
controller answers each query with one line ending CR LF; several commands
share a line separated by ``;``.  The driver appends ``TB?`` to every line
holding a command that can fail and raises ``AxisError`` for a non-zero
code; every read has a timeout; queries are retried (bounded), moves never.

Power-up (docs/protocols.md section 2): motors off, positions 0, software limits and
speeds lost.  The driver reads ``nMO?`` with the start positions of every move
and refuses one to a motor that is off before sending it; ``enable`` sends the
limits and speeds again, then ``nMO`` and checks that every motor came on;
``stop`` sends ``nST`` only to axes whose motor is on (``nST`` to a motor that
is off is an error on the controller).  A port that cannot be used raises
``PortError`` naming the device, the port and the likely cause.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from drivers.errors import (AxisError, DeviceError, DeviceTimeout, NotReadyError, PortError, ProtocolError,
                            os_error_cause)
from drivers.stage import AXIS_NAMES, AxisLimits, HwAxis, MotionSettings, PolledStage, axis_kwargs

DEVICE = "stage (ESP301)"


@dataclass(frozen=True)
class Command:
    fmt: str                 # "{n}" axis number, "{v}" parameter
    query: bool = False      # the controller answers one line
    can_fail: bool = False   # check the error FIFO after it
    parse: Callable[[str], object] | None = None
    axis: bool = True        # takes an axis number


def _tb(text: str) -> tuple[int, int, str]:
    code, ts, msg = (p.strip() for p in text.split(",", 2))
    return int(code), int(ts), msg


# name -> command.  Mnemonics and formats: docs/protocols.md section 2.
COMMANDS: dict[str, Command] = {
    "move_abs":      Command("{n}PA{v:.4f}", can_fail=True),
    "move_rel":      Command("{n}PR{v:.4f}", can_fail=True),
    "actual":        Command("{n}TP?", query=True, parse=float),
    "desired":       Command("{n}DP?", query=True, parse=float),
    "motion_done":   Command("{n}MD?", query=True, parse=int),
    "motor_on":      Command("{n}MO", can_fail=True),
    "motor_off":     Command("{n}MF", can_fail=True),
    "motor_state":   Command("{n}MO?", query=True, parse=int),
    "home":          Command("{n}OR{v:d}", can_fail=True),
    "stop":          Command("{n}ST", can_fail=True),
    "abort":         Command("AB", axis=False),
    "set_velocity":  Command("{n}VA{v:.4f}", can_fail=True),
    "velocity":      Command("{n}VA?", query=True, parse=float),
    "set_accel":     Command("{n}AC{v:.4f}", can_fail=True),
    "accel":         Command("{n}AC?", query=True, parse=float),
    "set_left":      Command("{n}SL{v:.4f}", can_fail=True),
    "left_limit":    Command("{n}SL?", query=True, parse=float),
    "set_right":     Command("{n}SR{v:.4f}", can_fail=True),
    "right_limit":   Command("{n}SR?", query=True, parse=float),
    "units":         Command("{n}SN?", query=True, parse=int),
    "error_code":    Command("TE?", query=True, parse=int, axis=False),
    "error":         Command("TB?", query=True, parse=_tb, axis=False),
    "version":       Command("VE?", query=True, parse=str, axis=False),
    "ident":         Command("{n}ID?", query=True, parse=str),
}

UNIT_DEGREE = 7
MAX_LINE = 80
NO_ERROR = "NO ERROR DETECTED"

# General codes 1..99; axis codes are 100 * axis + code.
ERRORS: dict[int, str] = {
    0: NO_ERROR,
    6: "COMMAND DOES NOT EXIST",
    7: "PARAMETER OUT OF RANGE",
    9: "AXIS NUMBER OUT OF RANGE",
    37: "AXIS NUMBER MISSING",
    38: "COMMAND PARAMETER MISSING",
}
AXIS_ERRORS: dict[int, str] = {
    2: "AMPLIFIER FAULT DETECTED",
    3: "FOLLOWING ERROR THRESHOLD EXCEEDED",
    4: "POSITIVE HARDWARE LIMIT DETECTED",
    5: "NEGATIVE HARDWARE LIMIT DETECTED",
    6: "POSITIVE SOFTWARE LIMIT DETECTED",
    7: "NEGATIVE SOFTWARE LIMIT DETECTED",
    13: "MOTOR NOT ENABLED",
}
ERR_AMPLIFIER, ERR_HW_POS, ERR_HW_NEG, ERR_SW_POS, ERR_SW_NEG, ERR_MOTOR_OFF = 2, 4, 5, 6, 7, 13
ALARM_CODES = (2, 3, 4, 5)  # axis faults the driver remembers as the axis's alarm until the next enable
ERR_NO_COMMAND, ERR_AXIS_RANGE, ERR_AXIS_MISSING, ERR_PARAM_MISSING = 6, 9, 37, 38


def render(name: str, n: int | None = None, v=None) -> str:
    """One command as text, e.g. ``render("move_abs", 1, 10.0) == "1PA10.0000"``."""
    c = COMMANDS[name]
    return c.fmt.format(n=n if n is not None else "", v=v)


class Esp301Stage(PolledStage):
    """Three axes of an ESP301.  ``port``: device path or pyserial URL, or an open serial-like object."""

    def __init__(self, port, *, baudrate: int = 19200, timeout_s: float = 0.5, retries: int = 2,
                 rtscts: bool = True, axis_numbers: Sequence[int] = (1, 2, 3),
                 names: Sequence[str] = AXIS_NAMES,
                 limits: Sequence[AxisLimits] | None = None,
                 velocity_deg_s: Sequence[float] = (20.0,) * 3,
                 acceleration_deg_s2: Sequence[float] = (40.0,) * 3,
                 settle_s: Sequence[float] | float = 0.0,
                 settings: MotionSettings | None = None, home_mode: int = 0,
                 configure: bool = True):
        super().__init__(names, limits or [AxisLimits(-180.0, 180.0)] * len(names),
                         velocity_deg_s, acceleration_deg_s2, settle_s, settings)
        self.axis_numbers = tuple(int(n) for n in axis_numbers)
        self.timeout_s, self.retries, self.home_mode = float(timeout_s), int(retries), int(home_mode)
        self.retry_count = 0  # queries re-sent so far (the sequencer records them per point)
        self.version = ""
        self.baudrate = int(baudrate)
        self.port_name = port if isinstance(port, str) else str(getattr(port, "port", None) or "<injected port>")
        self._alarm: list[tuple[int, str]] = [(0, "")] * len(self.names)  # last axis fault since enable
        self._wlock = threading.Lock()  # writes only: abort() never waits for a read
        if isinstance(port, str):
            import serial

            try:
                self.port = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s,
                                                  write_timeout=timeout_s, rtscts=rtscts,
                                                  exclusive=not port.startswith(("socket://", "rfc2217://")))
            except (serial.SerialException, ValueError, OSError) as exc:
                raise PortError(DEVICE, port, "cannot open", os_error_cause(exc) or str(exc)) from None
        else:
            self.port = port
        self._owns_port = isinstance(port, str)
        if configure:
            try:
                self.configure()
            except BaseException:
                self.close()
                raise

    @classmethod
    def from_config(cls, config) -> "Esp301Stage":
        return cls(config.port, baudrate=config.baudrate, timeout_s=config.timeout_s,
                   retries=config.retries, rtscts=config.rtscts,
                   axis_numbers=[a.number for a in config.axes], home_mode=config.home_mode,
                   **axis_kwargs(config))

    # ------------------------------------------------------------------ wire
    def _write(self, line: str) -> None:
        data = (line + "\r").encode("ascii")
        with self._wlock:
            try:
                self.port.write(data)
                self.port.flush()
            except Exception as exc:  # serial.SerialException, OSError, write timeout
                raise PortError(DEVICE, self.port_name, "write failed", os_error_cause(exc) or str(exc)) from None

    def _readline(self) -> str:
        try:
            raw = self.port.read_until(b"\n")
        except Exception as exc:
            raise PortError(DEVICE, self.port_name, "read failed", os_error_cause(exc) or str(exc)) from None
        if not raw.endswith(b"\n"):
            raise DeviceTimeout(f"no reply within {self.timeout_s} s (got {raw!r})")
        try:
            return raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise ProtocolError(f"garbled reply {raw!r}") from None

    def _resync(self) -> None:
        """After a failed read: flush, then ask ``VE?`` and discard every line up to its answer.

        Replies come back in order, so a late answer to the failed query is read
        and dropped here instead of being taken for the answer to the retry.
        """
        try:
            self.port.reset_input_buffer()
            self._write(render("version"))
            deadline = time.monotonic() + 2 * self.timeout_s
            while time.monotonic() < deadline:
                if b"ESP30" in self.port.read_until(b"\n"):
                    return
        except Exception:
            pass

    def _transact(self, line: str, parsers: list) -> list:
        self._write(line)
        out = []
        for p in parsers:
            text = self._readline()
            try:
                out.append(p(text))
            except (ValueError, TypeError):
                raise ProtocolError(f"cannot parse reply {text!r} to {line!r}") from None
        return out

    def query(self, cmds: list[tuple[str, int | None]], retries: int | None = None) -> list:
        """Queries only (retried ``retries`` times, default the driver's):
        ``[("actual", 1), ("error", None)]`` -> parsed replies."""
        parts, parsers = [], []
        for name, n in cmds:
            c = COMMANDS[name]
            assert c.query, name
            parts.append(render(name, n))
            parsers.append(c.parse)
        line = self._line(parts)
        last: DeviceError | None = None
        with self._io:
            for _ in range((self.retries if retries is None else retries) + 1):
                try:
                    return self._transact(line, parsers)
                except (DeviceTimeout, ProtocolError) as exc:
                    last = exc
                    self.retry_count += 1
                    self._resync()
        assert last is not None
        raise last

    @staticmethod
    def _line(parts: list[str]) -> str:
        line = ";".join(parts)
        if len(line) > MAX_LINE:
            raise ValueError(f"command line longer than {MAX_LINE} characters: {line!r}")
        return line

    def command(self, cmds: list[tuple[str, int | None, object]]) -> None:
        """Non-query commands, sent once (never retried); the error FIFO is read after them."""
        parts = [render(name, n, v) for name, n, v in cmds]
        check = any(COMMANDS[name].can_fail for name, _, _ in cmds)
        with self._io:
            if not check:
                self._write(self._line(parts))
                return
            line = self._line(parts + ["TB?"])
            try:
                (err,) = self._transact(line, [_tb])
            except (DeviceTimeout, ProtocolError):
                self._resync()
                (err,) = self.query([("error", None)])  # a query: retried
        self._raise_error(err)

    def _raise_error(self, err: tuple[int, int, str]) -> None:
        code, _, msg = err
        if code == 0:
            return
        axis = None
        if code >= 100:
            n = code // 100
            axis = self.names[self.axis_numbers.index(n)] if n in self.axis_numbers else str(n)
            if code % 100 == ERR_MOTOR_OFF:
                raise NotReadyError({axis: f"motor off (the controller answered error {code}, {msg})"})
            if code % 100 in ALARM_CODES and n in self.axis_numbers:
                self._alarm[self.axis_numbers.index(n)] = (code, msg)
        raise AxisError(axis, code, msg)

    def read_errors(self) -> list[tuple[int, int, str]]:
        """Empty the controller's error FIFO (at most 10 entries)."""
        out = []
        for _ in range(10):
            (err,) = self.query([("error", None)])
            if err[0] == 0:
                break
            out.append(err)
        return out

    # ------------------------------------------------------------------ setup
    def configure(self) -> None:
        """Check the controller, clear old errors, set speeds and the controller's own limits."""
        with self._io:
            try:
                self.port.reset_input_buffer()
            except Exception:
                pass
            tries = f"{self.retries + 1} tr{'y' if self.retries == 0 else 'ies'}"
            try:
                (ver,) = self.query([("version", None)])
            except DeviceTimeout:
                raise PortError(DEVICE, self.port_name, f"no reply to VE? within {self.timeout_s:g} s ({tries})",
                                "controller off, cable unplugged, wrong port or wrong baud rate "
                                f"({self.baudrate})?") from None
            except ProtocolError as exc:
                raise PortError(DEVICE, self.port_name, "garbled replies to VE?",
                                f"wrong baud rate ({self.baudrate}), or another kind of device? {exc}") from None
            if "ESP30" not in ver:
                raise PortError(DEVICE, self.port_name, f"VE? answered {ver!r}, not an ESP300/301",
                                "another device on this port?")
            self.version = ver
            self.read_errors()
            units = self.units()
            for n, u in zip(self.axis_numbers, units):
                if u != UNIT_DEGREE:
                    raise DeviceError(f"{DEVICE} on {self.port_name}: axis {n}: units {u}, expected "
                                      f"{UNIT_DEGREE} (degree): set the controller's units (nSN7)")
            self._send_settings()

    def _send_settings(self) -> None:
        """Speeds and software limits to the controller (it forgets them at power-up)."""
        cmds = []
        for n, v, a, lim in zip(self.axis_numbers, self._v, self._a, self._limits):
            cmds += [("set_velocity", n, v), ("set_accel", n, a),
                     ("set_left", n, lim.lo_deg), ("set_right", n, lim.hi_deg)]
        for k in range(0, len(cmds), 4):  # keep lines under 80 characters
            self.command(cmds[k:k + 4])

    def identify(self) -> str:
        return self.version or "ESP301 (not asked)"

    def units(self) -> list[int]:
        """``nSN?`` of every axis (7 = degree)."""
        return self.query([("units", n) for n in self.axis_numbers])

    def controller_limits(self) -> list[AxisLimits]:
        """The controller's own software limits (``nSL?``, ``nSR?``), which it forgets at power-up."""
        out = []
        for n in self.axis_numbers:
            lo, hi = self.query([("left_limit", n), ("right_limit", n)])
            out.append(AxisLimits(lo, hi))
        return out

    def set_limits(self, limits) -> None:
        super().set_limits(limits)
        with self._io:
            for n, lim in zip(self.axis_numbers, self._limits):
                self.command([("set_left", n, lim.lo_deg), ("set_right", n, lim.hi_deg)])

    def close(self) -> None:
        super().close()
        if self._owns_port:
            try:
                sock = getattr(self.port, "_socket", None)
                if sock is not None:  # socket:// : skip pyserial's fixed 0.3 s sleep in close()
                    import socket

                    try:
                        sock.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                    sock.close()
                    self.port._socket = None
                    self.port.is_open = False
                    return
                self.port.close()
            except Exception:
                pass

    # ------------------------------------------------------------------ primitives
    def _hw_move(self, target: np.ndarray) -> None:
        self.command([("move_abs", n, float(t)) for n, t in zip(self.axis_numbers, target)])

    def _hw_home(self) -> None:
        self.command([("home", n, self.home_mode) for n in self.axis_numbers])

    def _hw_poll(self) -> np.ndarray:
        res = self.query([("motion_done", n) for n in self.axis_numbers] + [("error", None)])
        self._raise_error(res[-1])
        return np.array([r == 1 for r in res[:-1]])

    def _hw_actual(self) -> np.ndarray:
        return np.array(self.query([("actual", n) for n in self.axis_numbers]), dtype=float)

    def _hw_commanded(self) -> np.ndarray:
        return np.array(self.query([("desired", n) for n in self.axis_numbers]), dtype=float)

    def _hw_motors(self, with_moving: bool = True) -> list[HwAxis]:
        cmds = [("motor_state", n) for n in self.axis_numbers]
        if with_moving:
            cmds += [("motion_done", n) for n in self.axis_numbers]
        res = self.query(cmds)
        k = len(self.axis_numbers)
        on = [r == 1 for r in res[:k]]
        moving = [r == 0 for r in res[k:]] if with_moving else [False] * k
        return [HwAxis(on[i], moving[i], *self._alarm[i]) for i in range(k)]

    def _hw_start_state(self) -> tuple[np.ndarray, list[HwAxis]]:
        # one line: positions and motor states (no extra round trip per move)
        k = len(self.axis_numbers)
        res = self.query([("actual", n) for n in self.axis_numbers] + [("motor_state", n) for n in self.axis_numbers])
        return (np.array(res[:k], dtype=float),
                [HwAxis(res[k + i] == 1, False, *self._alarm[i]) for i in range(k)])

    def _hw_stop(self) -> None:
        k = len(self.axis_numbers)
        if self._enabled_by_us.all():
            on = [True] * k  # turned on by us: stop at once (a 13 from a power cycle is drained below)
        else:
            try:  # one quick question, so that no nST goes to a motor that is off
                on = [r == 1 for r in self.query([("motor_state", n) for n in self.axis_numbers], retries=0)]
            except DeviceError:
                on = [True] * k  # no answer: stop everything, best effort
        cmds = [("stop", n, None) for n, o in zip(self.axis_numbers, on) if o]
        if not cmds:
            return  # every motor off: nothing moves, and nST would be an error
        try:
            self.command(cmds)
        except NotReadyError:  # a motor went off between the question and the stop: not an error
            self.read_errors()

    def _hw_abort(self) -> None:
        self._write(render("abort"))  # no lock on reads: an abort never waits for a reply

    def _hw_enable(self, on: bool) -> None:
        self.command([("motor_on" if on else "motor_off", n, None) for n in self.axis_numbers])
        if on:
            self._alarm = [(0, "")] * len(self.names)
            self._send_settings()  # lost at power-up (docs/protocols.md section 2)
            state = self.query([("motor_state", n) for n in self.axis_numbers])
            off = [name for name, s in zip(self.names, state) if s != 1]
            if off:
                errors = "; ".join(f"{c} {m}" for c, _, m in self.read_errors())
                raise DeviceError(f"{DEVICE} on {self.port_name}: axis {', '.join(off)}: motor did not turn on"
                                  + (f" ({errors})" if errors else " (amplifier fault, or the stage unplugged?)"))

    def _hw_set_velocity(self, v: np.ndarray) -> None:
        self.command([("set_velocity", n, float(x)) for n, x in zip(self.axis_numbers, v)])

    def _hw_set_acceleration(self, a: np.ndarray) -> None:
        self.command([("set_accel", n, float(x)) for n, x in zip(self.axis_numbers, a)])
