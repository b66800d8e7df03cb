"""Oriental AZ drives emulator: pymodbus server (TCP, or RTU over a pty at 8N1), stations 1, 2, 3.

Register map of docs/protocols.md section 3 (constants from ``drivers.azmodbus``);
a direct-data write with trigger 1 starts a move in the shared motion
model; status, alarm and feedback position are refreshed from the model on
every read.  Faults: dropped, garbled or late replies (by reply number), a
stalled axis, a tripped limit switch (alarm 0x66), a drive alarm (0x10), a
power cycle (``power_cycle()``, or mid-way through the N-th move with
``power_cycle_at_move``).

Power-up and excitation, the stricter reading of docs/protocols.md section 3: a drive
powers up not excited (READY off) with its feedback position 0 wherever the
table stands.  FREE is a level: set, the drive is not excited; a falling edge
of FREE (a write with FREE set, then one without) stands in for the drive's
own excitation input and excites it.  READY = excited, no alarm, not moving;
a START (direct-data trigger) or ZHOME to a drive that is not ready does
nothing.  ZHOME finds the table's true zero.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import select
import threading
import time
import tty
from functools import partial

import numpy as np

from drivers import azmodbus as az
from sim_backends.link import wrong_baud_junk
from sim_backends.motion import MotionError, MotionModel, RealClock

N_REGS = 0x0200


from sim_backends.esp301_emulator import WireFaults  # noqa: E402  (the same fault model on both links)


class PtyBridge:
    """Two pseudo-terminals joined back to back: the server opens ``server_path``, the driver ``url``."""

    def __init__(self, baudrate: int | None = None):
        import termios

        self._speed = getattr(termios, f"B{baudrate}", None) if baudrate else None
        self._pairs = []
        for _ in range(2):
            m, s = os.openpty()
            tty.setraw(m)
            tty.setraw(s)
            self._pairs.append((m, s))
        self.server_path = os.ttyname(self._pairs[0][1])
        self.url = os.ttyname(self._pairs[1][1])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pty-bridge", daemon=True)
        self._thread.start()

    def baud_mismatch(self) -> bool:
        """The driver opened its end at another speed than the drives' (junk both ways)."""
        if self._speed is None:
            return False
        import termios

        try:
            return termios.tcgetattr(self._pairs[1][0])[5] != self._speed
        except termios.error:
            return False

    def _run(self) -> None:
        a, b = self._pairs[0][0], self._pairs[1][0]
        peer = {a: b, b: a}
        while not self._stop.is_set():
            r, _, _ = select.select([a, b], [], [], 0.05)
            for fd in r:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if data and self.baud_mismatch():
                    data = wrong_baud_junk(data)
                if data:
                    try:
                        os.write(peer[fd], data)
                    except OSError:
                        pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        for m, s in self._pairs:
            for fd in (m, s):
                try:
                    os.close(fd)
                except OSError:
                    pass


class AzEmulator:
    """The drives' behaviour; ``serve_tcp`` / ``serve_pty`` run it in a pymodbus server thread."""

    def __init__(self, model: MotionModel | None = None, faults: WireFaults | None = None,
                 steps_per_deg: float = 100.0, stations=(1, 2, 3), keep_log: bool = True,
                 power_up: bool = True, baudrate: int = 19200):
        self.model = model or MotionModel(clock=RealClock(), rng=np.random.default_rng(1))
        n = self.model.n_axes
        self.baudrate = baudrate
        self.zero = np.zeros(n)  # the table's true angle where a drive reads 0 steps
        self.free = [False] * n  # the FREE level last written
        self._clear_input = [False] * n  # a power cycle zeroes the input-command register
        self.power_cycles = 0
        self.power_cycle_at_move: int | None = None
        self.moves_received = 0
        self._plock = threading.RLock()
        self.faults = faults or WireFaults()
        self.steps_per_deg = float(steps_per_deg)
        self.stations = tuple(stations)
        self.unanswered = 0  # requests to a station not on the line (left unanswered)
        self.replies_sent = 0
        self.requests: list[tuple[int, int, int, list | None]] = []  # (station, fc, address, values)
        self.keep_log = keep_log
        self.url: str | None = None
        self._transport = "tcp"
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server = None
        self._thread: threading.Thread | None = None
        self._bridge: PtyBridge | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        if power_up:
            self._power_up()

    # ---- power
    def _power_up(self) -> None:
        m = self.model
        with m.lock:
            self.zero = m.power_off()  # not excited
            for i in range(m.n_axes):
                self.free[i] = False
                self._clear_input[i] = True

    def power_cycle(self) -> None:
        """Every drive loses power and comes back: not excited, feedback 0 where the table stands."""
        with self._plock:
            self._power_up()
            self.power_cycles += 1

    def reading_deg(self) -> np.ndarray:
        return np.asarray(self.model.actual_deg(), dtype=float) - self.zero

    # ---- device behaviour
    def _refresh(self, i: int, regs: list[int], base: int) -> None:
        m, ax = self.model, self.model.axes[i]
        m.poll_faults(i)
        if ax.limit_tripped and not ax.alarm:
            ax.alarm = 0x66
        moving = m.is_moving(i)
        w = 0
        if ax.alarm:
            w |= az.OUT_ALM_A
        if moving:
            w |= az.OUT_MOVE
        if m.is_done(i) and not ax.alarm:
            w |= az.OUT_IN_POS
        if ax.enabled and not ax.alarm and not moving:
            w |= az.OUT_READY
        regs[az.REG_OUTPUT_STATUS - base:az.REG_OUTPUT_STATUS - base + 2] = [0, w]
        regs[az.REG_ALARM - base:az.REG_ALARM - base + 2] = az.to_words(ax.alarm)
        pos = round((m.actual_deg()[i] - self.zero[i]) * self.steps_per_deg)
        regs[az.REG_FEEDBACK_POS - base:az.REG_FEEDBACK_POS - base + 2] = az.to_words(pos)

    def _write(self, i: int, address: int, values: list[int], regs: list[int], base: int) -> None:
        m, ax = self.model, self.model.axes[i]
        end = address + len(values)
        ready = ax.enabled and not ax.alarm and not m.is_moving(i)
        if address <= az.REG_DIRECT and end >= az.REG_DIRECT + az.DIRECT_COUNT:
            d = values[az.REG_DIRECT - address:az.REG_DIRECT - address + az.DIRECT_COUNT]
            words = [az.from_words(d[k:k + 2]) for k in range(0, 16, 2)]
            _, op, pos, speed, rate, _decel, _cur, trig = words
            if trig == az.TRIGGER_ALL and op == az.OP_ABSOLUTE and ready:  # not READY: START does nothing
                try:
                    m.set_velocity(i, max(speed, 1) / self.steps_per_deg)
                    m.set_acceleration(i, max(rate, 1) / self.steps_per_deg)
                    m.move_to(i, pos / self.steps_per_deg + self.zero[i])
                    self._count_move(i)
                except MotionError:
                    if not ax.alarm:
                        ax.alarm = 0x10
        if address <= az.REG_INPUT_CMD < end:
            bits = values[az.REG_INPUT_CMD - address]
            free = bool(bits & az.IN_FREE)
            if free:
                m.set_enabled(i, False)  # de-energised
            elif self.free[i]:
                m.set_enabled(i, True)  # falling edge of FREE: excited
            self.free[i] = free
            if bits & az.IN_STOP:
                m.stop(i)
            if bits & az.IN_ZHOME and ready:
                try:
                    m.home(i)
                    self.zero[i] = 0.0
                except MotionError:
                    ax.alarm = ax.alarm or 0x10
            if bits & az.IN_ALM_RST:
                m.reset_alarm(i)
        if address <= az.REG_ALARM_RESET < end and values[az.REG_ALARM_RESET - address] == 1:
            m.reset_alarm(i)

    def _count_move(self, i: int) -> None:
        if i != 0:  # one move is one direct-data write per drive: count the first drive's
            return
        self.moves_received += 1
        if self.power_cycle_at_move is not None and self.moves_received == self.power_cycle_at_move:
            t = self.model.axes[i].t_end - self.model.clock.now()
            threading.Timer(max(0.0, 0.5 * t), self.power_cycle).start()

    async def _action(self, station, func_code, start_address, address, count, regs, set_values):
        i = self.stations.index(station)
        if self.keep_log:
            self.requests.append((station, func_code, address, list(set_values) if set_values else None))
        with self._plock:
            if self._clear_input[i]:  # powered up since: the input command reads 0 (before this write lands)
                regs[az.REG_INPUT_CMD - start_address] = 0
                self._clear_input[i] = False
            if set_values is not None:
                vals = [int(v) for v in (set_values if isinstance(set_values, list) else [set_values])]
                self._write(i, address, vals, regs, start_address)
            self._refresh(i, regs, start_address)
        return None

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending or not data:
            return data
        # A station that is not on the line does not answer (pymodbus would send exception 4,
        # SERVER DEVICE FAILURE, from a drive that does not exist): the client times out.
        station = data[0] if self._transport == "rtu" else (data[6] if len(data) > 6 else None)
        if station not in self.stations:
            self.unanswered += 1
            return b""
        self.replies_sent += 1
        k = self.replies_sent
        if k in self.faults.delay:
            time.sleep(self.faults.delay_s)  # blocks the server: the reply is late
        fault = self.faults.draw(k)
        if fault == "drop":
            return b""
        if fault == "garble":
            j = len(data) - 1 if self._transport == "rtu" else 0  # RTU: CRC byte; TCP: transaction id
            data = data[:j] + bytes([data[j] ^ 0x5A]) + data[j + 1:]
        return data

    # ---- serving
    def _devices(self):
        from pymodbus.simulator import DataType, SimData, SimDevice

        return [SimDevice(s, simdata=[SimData(0, count=N_REGS, values=0, datatype=DataType.REGISTERS)],
                          action=partial(self._action, s)) for s in self.stations]

    def start(self, transport: str = "tcp", host: str = "127.0.0.1", port: int = 0) -> "AzEmulator":
        self._transport = "rtu" if transport == "pty" else "tcp"
        if transport == "pty":
            self._bridge = PtyBridge(self.baudrate)
        self._thread = threading.Thread(target=self._run, args=(host, port), name="az-emulator", daemon=True)
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("Modbus emulator did not start")
        if self._error:
            raise self._error
        return self

    def _run(self, host: str, port: int) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._start(host, port))
        except BaseException as exc:  # report start failures to start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        loop.run_forever()
        loop.run_until_complete(self._server.shutdown())
        loop.close()

    async def _start(self, host: str, port: int) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer, ModbusTcpServer

        if self._bridge is not None:
            self._server = ModbusSerialServer(self._devices(), framer=FramerType.RTU,
                                              port=self._bridge.server_path, baudrate=19200,
                                              bytesize=8, parity="N", stopbits=1,
                                              trace_packet=self._trace_packet, broadcast_enable=True)
            await self._server.serve_forever(background=True)
            self.url = self._bridge.url
        else:
            self._server = ModbusTcpServer(self._devices(), address=(host, port),
                                           trace_packet=self._trace_packet, broadcast_enable=True)
            await self._server.serve_forever(background=True)
            h, p = self._server.transport.sockets[0].getsockname()[:2]
            self.url = f"tcp://{h}:{p}"

    def stop(self) -> None:
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._bridge is not None:
            self._bridge.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


# ----------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sim_backends.esp301_emulator import add_arguments as esp_args

    from sail_rig.commands._common import number

    esp_args(parser, axes="station (1..3)")  # the same fault and motion options (axis = station 1..3)
    # Positions are 32-bit signed steps: the emulator's +-190 deg must fit (2**31 / 190 is 1.1e7).
    parser.add_argument("--steps-per-deg", type=number(0, 1e6, lo_open=True, unit="steps/deg"), default=100.0,
                        metavar="STEPS", help="motor steps per degree")


def serve(args, transport: str, host: str, port: int, announce) -> None:
    from sim_backends.esp301_emulator import check_args, model_from_args

    check_args(args)
    faults = WireFaults(set(args.drop_reply), set(args.garble_reply), set(args.delay_reply), args.delay_s,
                        drop_p=args.drop_p, garble_p=args.garble_p, seed=args.seed)
    emu = AzEmulator(model_from_args(args), faults, steps_per_deg=args.steps_per_deg, keep_log=False,
                     baudrate=getattr(args, "baudrate", None) or 19200)
    emu.power_cycle_at_move = getattr(args, "power_cycle_at_move", None)
    with emu.start(transport, host, port):
        announce(emu.url)
        threading.Event().wait()
