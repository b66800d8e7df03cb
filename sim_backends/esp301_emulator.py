"""Newport ESP301 emulator: the ASCII protocol of docs/protocols.md section 2 on the shared motion model.

Serves on a pty or TCP through ``sim_backends.link``.  Satisfies clients in
the wild: ``TB?`` after every command, ``TP`` without ``?``, empty ``;``
commands, blanks, either case.  Fault injection: dropped, garbled or late
replies (by reply number), a stalled axis, a tripped limit switch, an
amplifier fault, a power cycle (``power_cycle()``, or mid-way through the
N-th move with ``power_cycle_at_move``).

Power-up, as the controller does it: every motor off (``nMO?`` 0), positions
read 0 wherever the table stands (the emulator keeps the offset between the
table's true angle and its reading), software limits and speeds back to the
controller's own; a move, home or ``nST`` to an axis whose motor is off is
error ``100 * axis + 13``.  A home search (``nOR``) finds the table's true
zero and reads 0 there.
"""

from __future__ import annotations

import argparse
import collections
import math
import queue
import re
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from drivers import esp301 as codec
from sim_backends.link import PtyServer, Reply, TcpServer
from sim_backends.motion import AxisParams, FaultKind, MotionError, MotionModel, RealClock

_CMD = re.compile(r"^(\d*)([A-Z]{2})(\?)?(.*)$")
# A parameter as the controller reads one: a decimal number, optionally with an exponent (not
# Python's "nan", "inf", "1_0" or "0x10"; blanks are gone before this).
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([E][+-]?\d+)?$")
ERR_PARAM_RANGE = 7  # PARAMETER OUT OF RANGE (general)
HOME_MODES = range(0, 7)  # nOR0..nOR6

# The controller's own maximum speed and acceleration (also the rig TOML's max_velocity_deg_s and
# max_acceleration_deg_s2 defaults): an emulated table faster than the device is no test of a driver.
MAX_VELOCITY_DEG_S = 360.0
MAX_ACCELERATION_DEG_S2 = 3600.0


@dataclass
class WireFaults:
    """Reply numbers (1-based, counting every reply line sent) to drop, garble or delay,
    and random faults: each reply line dropped with probability ``drop_p`` or garbled
    with ``garble_p`` (one seeded generator)."""

    drop: set[int] = field(default_factory=set)
    garble: set[int] = field(default_factory=set)
    delay: set[int] = field(default_factory=set)
    delay_s: float = 1.0
    drop_p: float = 0.0
    garble_p: float = 0.0
    seed: int | None = None
    injected: int = 0  # random faults injected so far

    def __post_init__(self):
        self._rng = np.random.default_rng(self.seed)

    def draw(self, k: int) -> str | None:
        """The fault for reply number k: "drop", "garble" or None."""
        if k in self.drop:
            return "drop"
        if k in self.garble:
            return "garble"
        if self.drop_p or self.garble_p:
            u = self._rng.random()
            if u < self.drop_p:
                self.injected += 1
                return "drop"
            if u < self.drop_p + self.garble_p:
                self.injected += 1
                return "garble"
        return None


class Esp301Emulator:
    """A StreamDevice; ``model`` is the shared ``MotionModel`` (axes 1..n are model axes 0..n-1)."""

    version = "ESP301 Version 3.0.1 (sail-rig emulator)"

    power_up_limit_deg = 190.0  # the controller's own software limits (a client's are lost at power-up)

    def __init__(self, model: MotionModel | None = None, faults: WireFaults | None = None,
                 keep_log: bool = True, power_up: bool = True):
        self.model = model or MotionModel(clock=RealClock(), rng=np.random.default_rng(1))
        n = self.model.n_axes
        self.faults = faults or WireFaults()
        self.left = [-self.power_up_limit_deg] * n
        self.right = [self.power_up_limit_deg] * n
        self.zero = np.zeros(n)  # the table's true angle where the controller reads 0
        self._power_up_speeds = [(ax.params.velocity_deg_s, ax.params.acceleration_deg_s2) for ax in self.model.axes]
        self.power_cycles = 0
        self.power_cycle_at_move: int | None = None  # power-cycle half way through the N-th move (1-based)
        self.moves_received = 0  # move lines (each a line of nPA commands)
        self._line_moved = False
        self.errors: collections.deque = collections.deque(maxlen=10)
        self.error_log: list[int] = []
        self._tripped_reported = [None] * n
        self._alarm_reported = [False] * n
        self._buf = b""
        self._lock = threading.Lock()
        self.replies_sent = 0
        self.received: list[str] = []  # every command line (tests; off when serving from the CLI)
        self.keep_log = keep_log
        self._t0 = time.monotonic()
        self._hold_until = 0.0
        self._late: queue.Queue = queue.Queue()
        self._sender: threading.Thread | None = None
        if power_up:
            self._power_up()

    # ---- power
    def _power_up(self) -> None:
        m = self.model
        with m.lock:
            self.zero = m.power_off()
            for i, (v, a) in enumerate(self._power_up_speeds):
                m.set_velocity(i, v)
                m.set_acceleration(i, a)
        n = m.n_axes
        self.left = [-self.power_up_limit_deg] * n
        self.right = [self.power_up_limit_deg] * n
        self.errors.clear()
        self._tripped_reported = [None] * n
        self._t0 = time.monotonic()

    def power_cycle(self) -> None:
        """The controller loses power and comes back: motors off, positions 0 where the table
        stands, the client's limits and speeds gone, the error FIFO empty."""
        with self._lock:
            self._power_up()
            self.power_cycles += 1

    def reading_deg(self) -> np.ndarray:
        """What ``nTP?`` answers for every axis."""
        return np.asarray(self.model.actual_deg(), dtype=float) - self.zero

    def _count_move(self, i: int) -> None:
        if self._line_moved:  # one move is one line of nPA commands
            return
        self._line_moved = True
        self.moves_received += 1
        if self.power_cycle_at_move is not None and self.moves_received == self.power_cycle_at_move:
            t = self.model.axes[i].t_end - self.model.clock.now()
            threading.Timer(max(0.0, 0.5 * t), self.power_cycle).start()

    # ---- stream device
    def on_disconnect(self) -> None:
        with self._lock:
            self._buf = b""

    def on_bytes(self, data: bytes, reply: Reply) -> None:
        with self._lock:
            self._buf += data
            lines = re.split(rb"[\r\n]", self._buf)
            self._buf = lines.pop()
            for raw in lines:
                if not raw.strip():
                    continue
                out = self.handle_line(raw.decode("ascii", "replace"))
                self._send(out, reply)

    def _send(self, out: list[str], reply: Reply) -> None:
        buf = b""
        delayed = False
        for text in out:
            self.replies_sent += 1
            k = self.replies_sent
            fault = self.faults.draw(k)
            if fault == "drop":
                continue
            data = (text + "\r\n").encode("ascii")
            if fault == "garble":
                data = bytes([data[0] | 0x80]) + data[1:]
            if k in self.faults.delay:
                delayed = True
            buf += data
        if not buf:
            return
        now = time.monotonic()
        t_send = max(now + (self.faults.delay_s if delayed else 0.0), self._hold_until)
        if t_send <= now:
            reply(buf)
            return
        # a late reply holds back everything after it, as on a real serial line
        self._hold_until = t_send
        if self._sender is None:
            self._sender = threading.Thread(target=self._send_late, name="esp301-late", daemon=True)
            self._sender.start()
        self._late.put((t_send, buf, reply))

    def _send_late(self) -> None:
        while True:
            t_send, buf, reply = self._late.get()
            dt = t_send - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            reply(buf)

    # ---- protocol
    def _error(self, code: int) -> None:
        msg = codec.ERRORS.get(code) or codec.AXIS_ERRORS.get(code % 100, "UNKNOWN ERROR")
        self.errors.append((code, msg))
        self.error_log.append(code)  # every error ever raised (tests: "never a 113")

    def _axis_error(self, n: int, code: int) -> None:
        self._error(100 * n + code)

    def _scan(self) -> None:
        """Turn model events (tripped limit switch) into errors, once each."""
        for i, ax in enumerate(self.model.axes):
            self.model.poll_faults(i)
            if ax.limit_tripped and self._tripped_reported[i] != ax.limit_tripped:
                self._tripped_reported[i] = ax.limit_tripped
                self._axis_error(i + 1, codec.ERR_HW_POS if ax.limit_tripped == "+" else codec.ERR_HW_NEG)
            if not ax.limit_tripped:
                self._tripped_reported[i] = None

    def handle_line(self, line: str) -> list[str]:
        if self.keep_log:
            self.received.append(line)
        out: list[str] = []
        self._line_moved = False
        for cmd in line.replace(" ", "").replace("\t", "").upper().split(";"):
            if not cmd:
                continue
            self._scan()
            r = self.handle(cmd)
            if r is not None:
                out.append(r)
        return out

    def handle(self, cmd: str) -> str | None:
        m = _CMD.match(cmd)
        if not m:
            self._error(codec.ERR_NO_COMMAND)
            return None
        num, mn, q, arg = m.groups()
        query = bool(q) or mn == "TP"
        if mn in ("TE", "TB", "VE", "AB"):
            return self._general(mn, query)
        if mn not in ("PA", "PR", "TP", "DP", "MD", "MO", "MF", "OR", "ST", "VA", "AC", "SL", "SR", "SN", "ID"):
            self._error(codec.ERR_NO_COMMAND)
            return None
        if not num:
            self._error(codec.ERR_AXIS_MISSING)
            return None
        n = int(num)
        if not 1 <= n <= self.model.n_axes:
            self._error(codec.ERR_AXIS_RANGE)
            return None
        i = n - 1
        model, ax = self.model, self.model.axes[i]
        if query:
            if mn == "TP":
                return f"{model.actual_deg()[i] - self.zero[i]:.4f}"
            if mn == "DP":
                return f"{ax.commanded_deg - self.zero[i]:.4f}"
            if mn == "MD":
                return "1" if model.is_done(i) else "0"
            if mn == "MO":
                return "1" if ax.enabled else "0"
            if mn == "VA":
                return f"{ax.params.velocity_deg_s:.4f}"
            if mn == "AC":
                return f"{ax.params.acceleration_deg_s2:.4f}"
            if mn == "SL":
                return f"{self.left[i]:.4f}"
            if mn == "SR":
                return f"{self.right[i]:.4f}"
            if mn == "SN":
                return str(codec.UNIT_DEGREE)
            if mn == "ID":
                return f"URS100BPP emulated axis {n}"
            self._error(codec.ERR_NO_COMMAND)
            return None
        needs_arg = mn in ("PA", "PR", "VA", "AC", "SL", "SR")
        val = None
        if needs_arg or (mn == "OR" and arg):
            if not _NUMBER.match(arg):
                self._error(codec.ERR_PARAM_MISSING)
                return None
            val = float(arg)
            if not math.isfinite(val):  # 1E400: a number no axis can take
                self._error(ERR_PARAM_RANGE)
                return None
        # Out of the controller's range: the command is refused, nothing changes (docs/protocols.md).
        # (Limits are not checked against each other: a client setting SL then SR may pass through
        # an inverted pair, and what the controller does then is not documented.)
        if ((mn == "VA" and not 0 < val <= MAX_VELOCITY_DEG_S)
                or (mn == "AC" and not 0 < val <= MAX_ACCELERATION_DEG_S2)
                or (mn == "OR" and val is not None and not (val == int(val) and int(val) in HOME_MODES))):
            self._error(ERR_PARAM_RANGE)
            return None
        try:
            if mn in ("PA", "PR"):
                target = val if mn == "PA" else ax.commanded_deg - self.zero[i] + val
                if not ax.enabled:
                    self._axis_error(n, codec.ERR_MOTOR_OFF)
                elif target > self.right[i]:
                    self._axis_error(n, codec.ERR_SW_POS)
                elif target < self.left[i]:
                    self._axis_error(n, codec.ERR_SW_NEG)
                else:
                    model.move_to(i, target + self.zero[i])
                    self._count_move(i)
            elif mn == "OR":
                if not ax.enabled:
                    self._axis_error(n, codec.ERR_MOTOR_OFF)
                else:
                    model.home(i)  # the home switch: the table's true zero, read as 0 from now on
                    self.zero[i] = 0.0
            elif mn == "ST":
                if not ax.enabled:
                    self._axis_error(n, codec.ERR_MOTOR_OFF)
                else:
                    model.stop(i)
            elif mn == "MO":
                model.reset_alarm(i)  # motor on clears an amplifier fault
                model.set_enabled(i, True)
            elif mn == "MF":
                model.set_enabled(i, False)
            elif mn == "VA":
                model.set_velocity(i, val)
            elif mn == "AC":
                model.set_acceleration(i, val)
            elif mn == "SL":
                self.left[i] = val
            elif mn == "SR":
                self.right[i] = val
        except MotionError:
            self._axis_error(n, codec.ERR_AMPLIFIER)
        except ValueError:
            self._error(7)
        return None

    def _general(self, mn: str, query: bool) -> str | None:
        if mn == "AB":
            self.model.abort()
            return None
        if mn == "VE":
            return self.version
        code, msg = self.errors.popleft() if self.errors else (0, codec.NO_ERROR)
        if mn == "TE":
            return str(code)
        ts = int((time.monotonic() - self._t0) * 1000) % 10**7
        return f"{code}, {ts}, {msg}"


# ----------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser, axes: str = "axis number (1..3)") -> None:
    """The fault and motion options (shared with the Modbus emulator, whose axes are stations);
    every value range-checked by its argparse type: one line and exit status 2."""
    from sail_rig.commands._common import fraction, integer, number, seed

    reply_n = integer(1, why="replies count from 1")
    axis = integer(1, 3, why="the table's three axes")
    f = parser.add_argument_group("fault injection")
    f.add_argument("--drop-reply", type=reply_n, action="append", default=[], metavar="N",
                   help="drop the N-th reply (ESP301: line, Modbus: frame; repeatable)")
    f.add_argument("--garble-reply", type=reply_n, action="append", default=[], metavar="N",
                   help="garble one byte of the N-th reply")
    f.add_argument("--delay-reply", type=reply_n, action="append", default=[], metavar="N",
                   help="send the N-th reply late (see --delay-s)")
    f.add_argument("--delay-s", type=number(0, 600, lo_open=True, unit="s"), default=1.0, metavar="S",
                   help="lateness of a delayed reply, s")
    f.add_argument("--drop-p", type=fraction, default=0.0, metavar="P", help="drop each reply with probability P")
    f.add_argument("--garble-p", type=fraction, default=0.0, metavar="P",
                   help="garble each reply with probability P (with --drop-p: at most 1 together)")
    f.add_argument("--stall-axis", type=axis, action="append", default=[], metavar="AXIS",
                   help=f"{axes} that stalls on every move")
    f.add_argument("--limit-axis", type=axis, action="append", default=[], metavar="AXIS",
                   help="axis whose limit switch trips half way through a move")
    f.add_argument("--alarm-axis", type=axis, action="append", default=[], metavar="AXIS",
                   help="axis whose drive alarms at the start of a move")
    f.add_argument("--power-cycle-at-move", type=integer(1, why="moves count from 1"), default=None, metavar="N",
                   help="power-cycle the controller half way through the N-th move (motors off, positions 0)")
    m = parser.add_argument_group("motion model")
    m.add_argument("--velocity", type=number(0, MAX_VELOCITY_DEG_S, lo_open=True, unit="deg/s",
                                             why="the controller's maximum"),
                   default=AxisParams.velocity_deg_s, metavar="DEG_S", help="speed of every axis, deg/s")
    m.add_argument("--acceleration", type=number(0, MAX_ACCELERATION_DEG_S2, lo_open=True, unit="deg/s^2",
                                                 why="the controller's maximum"),
                   default=AxisParams.acceleration_deg_s2, metavar="DEG_S2", help="acceleration of every axis, deg/s^2")
    m.add_argument("--settle", type=number(0, 60, unit="s"), default=0.05, metavar="S",
                   help="settle time after each move, s")
    m.add_argument("--seed", type=seed, default=1, help="seed of the positioning noise and of random faults")


def check_args(args) -> None:
    """What one option's type cannot see: options that contradict each other (UserError)."""
    from sail_rig.errors import UserError

    if args.drop_p + args.garble_p > 1:
        raise UserError(f"--drop-p {args.drop_p:g} and --garble-p {args.garble_p:g} add up to more than 1 "
                        "(each reply is dropped, garbled or sent)")


def model_from_args(args) -> MotionModel:
    params = [AxisParams(velocity_deg_s=args.velocity, acceleration_deg_s2=args.acceleration,
                         settle_s=args.settle) for _ in range(3)]
    model = MotionModel(params, clock=RealClock(), rng=np.random.default_rng(args.seed))
    for kind, axes in ((FaultKind.STALL, args.stall_axis), (FaultKind.LIMIT, args.limit_axis),
                       (FaultKind.ALARM, args.alarm_axis)):
        for n in axes:
            model.arm_fault(n - 1, kind)
    return model


def serve(args, transport: str, host: str, port: int, announce) -> None:
    check_args(args)
    faults = WireFaults(set(args.drop_reply), set(args.garble_reply), set(args.delay_reply), args.delay_s,
                        drop_p=getattr(args, "drop_p", 0.0), garble_p=getattr(args, "garble_p", 0.0),
                        seed=args.seed)
    dev = Esp301Emulator(model_from_args(args), faults, keep_log=False)
    dev.power_cycle_at_move = getattr(args, "power_cycle_at_move", None)
    baud = getattr(args, "baudrate", None) or 19200
    server = PtyServer(dev, baudrate=baud) if transport == "pty" else TcpServer(dev, host, port)
    with server:
        announce(server.url)
        threading.Event().wait()
