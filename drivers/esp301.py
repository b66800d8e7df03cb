"""Newport ESP300/ESP301 driver (ASCII over RS-232, pyserial device path or URL).

Every command the driver (and the emulator) speaks is one line of
``COMMANDS``; error codes are ``ERRORS``.  A vendor document that differs is
matched by editing these two tables.

Wire rules (docs/protocols.md section 2): the host ends a line with CR, the
controller answers each query with one line ending CR LF; several commands
share a line separated by ``;``.  The driver appends ``TB?`` to every line
holding a command that can fail and raises ``AxisError`` for a non-zero
code; every read has a timeout; queries are retried (bounded, per reply line), moves never.

Retries (docs/protocols.md section 4).  A line of k queries is answered by k lines.
A line that arrives garbled, or a short answer (a line lost), costs only the
replies that cannot be placed: every reply that arrived and fits where it
stands is kept (a short answer is placed by the replies' forms: ``TB?``'s
``code, time, text`` fits nowhere else), and only the queries left unanswered
are asked again, each with its own budget of ``retries``.  ``TB?`` and ``TE?``
are never asked again: each read removes an entry from the controller's error
FIFO, so their lost answer is ``LOST``, and what it would have said is read
from the state instead (the move watcher's ``MD?``/``TP?``, a setting read
back).  After any fault the link is resynchronised (``VE?``) before anything
else is asked.

Power-up (docs/protocols.md section 2): motors off, positions 0, software limits and
speeds lost.  The driver reads ``nMO?`` with the start positions of every move
and refuses one to a motor that is off before sending it; ``enable`` sends the
limits and speeds again, then ``nMO`` and checks that every motor came on;
``stop`` sends ``nST`` only to axes whose motor is on (``nST`` to a motor that
is off is an error on the controller).  A port that cannot be used raises
``PortError`` naming the device, the port and the likely cause.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from drivers.errors import (AxisError, DeviceError, DeviceTimeout, NotReadyError, PortError, ProtocolError,
                            os_error_cause)
from drivers.serialio import write_all
from drivers.stage import AXIS_NAMES, AxisLimits, HwAxis, MotionSettings, PolledStage, axis_kwargs

DEVICE = "stage (ESP301)"


@dataclass(frozen=True)
class Command:
    fmt: str                 # "{n}" axis number, "{v}" parameter
    query: bool = False      # the controller answers one line
    can_fail: bool = False   # check the error FIFO after it
    parse: Callable[[str], object] | None = None
    axis: bool = True        # takes an axis number
    pops: bool = False       # a query that removes what it reads (the error FIFO): never asked twice
    verify: str | None = None  # the query reading back what this command sets (its TB? answer lost)
    expect: object = None    # what ``verify`` reads once the command took effect (None: its parameter)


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
    "motor_on":      Command("{n}MO", can_fail=True, verify="motor_state", expect=1),
    "motor_off":     Command("{n}MF", can_fail=True, verify="motor_state", expect=0),
    "motor_state":   Command("{n}MO?", query=True, parse=int),
    "home":          Command("{n}OR{v:d}", can_fail=True),
    "stop":          Command("{n}ST", can_fail=True),
    "abort":         Command("AB", axis=False),
    "set_velocity":  Command("{n}VA{v:.4f}", can_fail=True, verify="velocity"),
    "velocity":      Command("{n}VA?", query=True, parse=float),
    "set_accel":     Command("{n}AC{v:.4f}", can_fail=True, verify="accel"),
    "accel":         Command("{n}AC?", query=True, parse=float),
    "set_left":      Command("{n}SL{v:.4f}", can_fail=True, verify="left_limit"),
    "left_limit":    Command("{n}SL?", query=True, parse=float),
    "set_right":     Command("{n}SR{v:.4f}", can_fail=True, verify="right_limit"),
    "right_limit":   Command("{n}SR?", query=True, parse=float),
    "units":         Command("{n}SN?", query=True, parse=int),
    "error_code":    Command("TE?", query=True, parse=int, axis=False, pops=True),
    "error":         Command("TB?", query=True, parse=_tb, axis=False, pops=True),
    "version":       Command("VE?", query=True, parse=str, axis=False),
    "ident":         Command("{n}ID?", query=True, parse=str),
}

UNIT_DEGREE = 7
MAX_LINE = 80
NO_ERROR = "NO ERROR DETECTED"
VERSION_MARK = b"SP30"  # in every VE? answer ("ESP301 ..."), even with its first byte garbled
RESYNC_MIN_S = 0.5  # a resync waits at least this long for its VE? answer (a loaded host is slow)


class _Lost:
    def __repr__(self) -> str:
        return "LOST"


LOST = _Lost()  # the answer to a TB?/TE? that did not arrive: the entry it removed is gone
_BAD = object()  # a reply slot not answered usably in this attempt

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
        self.retry_count = 0  # query lines re-sent so far (the sequencer records them per point)
        self.lost_error_reports = 0  # TB? answers lost on the line (the state was checked instead)
        self._in_sync = True  # False after a fault until a resync's VE? answer came back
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
            try:  # no flush(): tcdrain would wait without a timeout on a line held off (and abort with it)
                write_all(self.port, data, self.timeout_s)  # a late wake-up after the last byte is no timeout
            except Exception as exc:  # serial.SerialException, OSError, a line that does not take the bytes
                raise PortError(DEVICE, self.port_name, "write failed", os_error_cause(exc) or str(exc)) from None

    def _read_raw(self) -> bytes:
        """One line as it came (DeviceTimeout if it did not end within the timeout)."""
        try:
            raw = self.port.read_until(b"\n")
        except Exception as exc:
            raise PortError(DEVICE, self.port_name, "read failed", os_error_cause(exc) or str(exc)) from None
        if not raw.endswith(b"\n"):
            raise DeviceTimeout(f"no reply within {self.timeout_s} s (got {raw!r})")
        return raw

    @property
    def resync_window_s(self) -> float:
        return max(2 * self.timeout_s, RESYNC_MIN_S)

    def _resync(self) -> bool:
        """After a fault: flush, then ask ``VE?`` and discard every line up to its answer; True once
        the link is in step again.

        Replies come back in order, so a late answer to the failed line is read and dropped here
        instead of being taken for the answer to the next one.  Not answered within
        ``resync_window_s``, the link stays out of step and the next exchange resynchronises
        first; a late ``VE?`` answer is recognised and skipped wherever it turns up."""
        try:
            self.port.reset_input_buffer()
            self._write(render("version"))
            deadline = time.monotonic() + self.resync_window_s
            while time.monotonic() < deadline:
                if VERSION_MARK in self.port.read_until(b"\n"):
                    self._in_sync = True
                    return True
        except Exception:
            pass
        self._in_sync = False
        return False

    def _exchange(self, line: str, names: list[str]) -> tuple[list, list, int]:
        """Send ``line`` and read one reply per query ``names``: per query its parsed value, or
        ``_BAD`` with the error (garbled, or not to be placed in a short answer), and how many
        lines were lost or garbled."""
        cmds = [COMMANDS[name] for name in names]
        self._write(line)
        lines: list = []  # text as received, or the ProtocolError of a garbled line
        short: DeviceError | None = None
        while len(lines) < len(cmds):
            try:
                raw = self._read_raw()
            except DeviceTimeout as exc:
                short = exc
                break
            if VERSION_MARK in raw and names[len(lines)] != "version":
                continue  # a late answer to an earlier resync's VE?, not a reply to this line
            try:
                lines.append(raw.decode("ascii").strip())
            except UnicodeDecodeError:
                lines.append(ProtocolError(f"garbled reply {raw!r}"))
        values, errors = [_BAD] * len(cmds), [None] * len(cmds)

        def parsed(text, k):
            try:
                return cmds[k].parse(text)
            except (ValueError, TypeError):
                return _BAD

        if short is None:  # every reply where it stands
            for k, text in enumerate(lines):
                if isinstance(text, ProtocolError):
                    errors[k] = text
                    continue
                v = parsed(text, k)
                if v is _BAD:  # a reply of the wrong form: the lines are not where they seem
                    exc = ProtocolError(f"cannot parse reply {text!r} to {line!r}")
                    return [_BAD] * len(cmds), [exc] * len(cmds), len(cmds)
                values[k] = v
            return values, errors, sum(e is not None for e in errors)
        # A short answer: a line was lost (or is late).  Keep the replies that stand at the same
        # query in every placement that fits their forms.
        fits = [[isinstance(t, ProtocolError) or parsed(t, k) is not _BAD for k in range(len(cmds))]
                for t in lines]
        placements = [c for c in itertools.combinations(range(len(cmds)), len(lines))
                      if all(fits[j][k] for j, k in enumerate(c))]
        for k in range(len(cmds)):
            errors[k] = short
            at = {c.index(k) if k in c else None for c in placements}
            if len(at) == 1 and None not in at:
                j = at.pop()
                if not isinstance(lines[j], ProtocolError):
                    values[k], errors[k] = parsed(lines[j], k), None
        return values, errors, len(cmds) - len(lines) + sum(isinstance(t, ProtocolError) for t in lines)

    def query(self, cmds: list[tuple[str, int | None]], retries: int | None = None) -> list:
        """Queries only: ``[("actual", 1), ("error", None)]`` -> parsed replies, one line on the wire.

        A reply lost or garbled is asked again (after a resync) on one line with the other
        unanswered ones; every reply that arrived is kept.  Each reply has ``retries`` (default the
        driver's) of its own, and each line lost or garbled is charged to the replies it may have
        been: a line lost among three ``MD?`` answers that cannot be told apart costs each a third
        (so a line of k queries is sent at most ``k * (retries + 1)`` times).  A ``TB?``/``TE?``
        answer that did not arrive is ``LOST`` (never asked again).  When a reply's retries run out,
        or ``retries + 1`` resyncs in a row go unanswered, the error is raised with the replies that
        did arrive as ``exc.replies`` (``None`` where not answered)."""
        names = [name for name, _ in cmds]
        for name in names:
            assert COMMANDS[name].query, name
        parts = [render(name, n) for name, n in cmds]
        self._line(parts)  # refused before anything is sent
        budget = self.retries if retries is None else retries
        out: list = [_BAD] * len(parts)
        fails = [0.0] * len(parts)  # retries spent per reply (shares of the lines lost)
        last: list[DeviceError | None] = [None] * len(parts)
        unsynced = 0  # resyncs in a row that went unanswered
        sent = 0

        def fail(exc: DeviceError | None) -> DeviceError:
            exc = exc or DeviceTimeout(f"no answer to VE? within {self.resync_window_s:g} s "
                                       "(resynchronising after a fault)")
            exc.replies = [None if v is _BAD else v for v in out]
            return exc

        with self._io:
            while True:
                todo = [k for k, v in enumerate(out) if v is _BAD]
                if not todo:
                    return out
                if not (self._in_sync or self._resync()):  # not in step: nothing sent
                    unsynced += 1
                    if unsynced > budget:
                        raise fail(next((last[k] for k in todo if last[k] is not None), None))
                    continue
                unsynced = 0
                if sent:
                    self.retry_count += 1
                sent += 1
                values, errors, bad = self._exchange(self._line([parts[k] for k in todo]), [names[k] for k in todo])
                owed = []
                for k, v, e in zip(todo, values, errors):
                    if v is not _BAD:
                        out[k] = v
                        continue
                    self._in_sync = False
                    last[k] = e or last[k]
                    if COMMANDS[names[k]].pops:
                        out[k] = LOST  # it removed an entry we did not get: asking again reads the next
                    else:
                        owed.append(k)
                for k in owed:
                    fails[k] += min(1.0, max(bad, 1) / len(owed))
                spent = [k for k in owed if fails[k] > budget + 1e-9]
                if spent:
                    raise fail(last[spent[0]])

    @staticmethod
    def _line(parts: list[str]) -> str:
        line = ";".join(parts)
        if len(line) > MAX_LINE:
            raise ValueError(f"command line longer than {MAX_LINE} characters: {line!r}")
        return line

    def command(self, cmds: list[tuple[str, int | None, object]]) -> None:
        """Non-query commands, sent once (never retried); the error FIFO is read after them.

        If the answer to that ``TB?`` is lost, ``TB?`` is not asked again (it would remove the
        next entry, and a 0 there says nothing about these commands).  A resync follows: its
        ``VE?`` answered, the controller has read the line (it works in order), and the state the
        commands set is read back (``verify`` in ``COMMANDS``; a move's or a home's outcome is the
        move watcher's to check: motion done, position at target).  ``VE?`` unanswered
        ``retries + 1`` times too, the link is down: ``DeviceTimeout`` (a failed stop is then
        followed by an abort)."""
        parts = [render(name, n, v) for name, n, v in cmds]
        check = any(COMMANDS[name].can_fail for name, _, _ in cmds)
        with self._io:
            if not check:
                self._write(self._line(parts))
                return
            line = self._line(parts + ["TB?"])
            if not self._in_sync:
                self._resync()  # best effort: the command goes out either way (it may be a stop)
            (err,), _, _ = self._exchange(line, ["error"])
            if err is _BAD:
                self.retry_count += 1
                self.lost_error_reports += 1
                tries = self.retries + 1  # a VE? answer lost too is no proof the link is down
                if not any(self._resync() for _ in range(tries)):
                    raise DeviceTimeout(f"no answer to {line!r}, nor to {tries} VE? after it "
                                        f"({self.resync_window_s:g} s each; the link is down?)")
                self._verify(cmds)
                return
        self._raise_error(err)

    def _verify(self, cmds: list[tuple[str, int | None, object]]) -> None:
        """Read back what ``cmds`` set (their error report was lost); AxisError if not in effect."""
        checks = [(name, n, v) for name, n, v in cmds if COMMANDS[name].verify]
        if not checks:
            return
        for k in range(0, len(checks), 4):  # lines under 80 characters
            part = checks[k:k + 4]
            got = self.query([(COMMANDS[name].verify, n) for name, n, _ in part])
            for (name, n, v), g in zip(part, got):
                want = COMMANDS[name].expect if COMMANDS[name].expect is not None else v
                if abs(float(g) - float(want)) > 1e-3 * max(1.0, abs(float(want))):
                    axis = self.names[self.axis_numbers.index(n)] if n in self.axis_numbers else str(n)
                    raise AxisError(axis, 0, f"{render(name, n, v)} not in effect: "
                                             f"{render(COMMANDS[name].verify, n)} reads {g} (the controller's "
                                             "error report for that line was lost on the line)")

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
            if err is LOST:  # that entry is gone; the rest are still there
                self.lost_error_reports += 1
                continue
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
        try:
            res = self.query([("motion_done", n) for n in self.axis_numbers] + [("error", None)])
        except (DeviceTimeout, ProtocolError) as exc:
            err = (getattr(exc, "replies", None) or [None])[-1]
            if isinstance(err, tuple) and err[0] != 0:
                self._raise_error(err)  # the controller's report arrived: that is the news
            raise
        if res[-1] is LOST:  # an axis fault it may have held shows in MD?/TP?, which the watcher checks
            self.lost_error_reports += 1
        else:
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
