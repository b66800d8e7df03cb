"""Oriental Motor AZ-series drives over Modbus (RTU on a serial port, or TCP through a gateway).

One drive per axis (station ids from configuration).  Register map and bits:
docs/protocols.md section 3, all in the constants below (one place to edit).
Uses pymodbus's synchronous clients with ``device_id=``; the client's own
retries are off: reads are retried here (bounded), writes never.

Excitation (docs/protocols.md section 3): a drive is READY only while excited and
not in alarm.  FREE (bit 6 of the input command) is a level: the driver keeps
it in every write to the input command, so a STOP pulse never excites a drive
that was freed.  ``enable`` resets a present alarm, excites each drive that is
not excited with a falling edge of FREE (set, then clear; a drive already
excited is left alone, so its shaft is never let go) and checks READY; a move
reads READY first and is refused, before anything is sent, to a drive that is
not ready.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Sequence

import numpy as np

from drivers.errors import AxisError, DeviceError, DeviceTimeout, PortError, os_error_cause
from drivers.stage import AXIS_NAMES, AxisLimits, HwAxis, MotionSettings, PolledStage, axis_kwargs

DEVICE = "stage (AZ Modbus)"
# pymodbus logs connection failures itself; without a handler Python would print them to stderr
# next to our one-line message.  An application that configures logging still sees them.
logging.getLogger("pymodbus").addHandler(logging.NullHandler())

# ---- register map (docs/protocols.md section 3)
REG_DIRECT = 0x0058          # 16 registers: 8 x 32-bit
DIRECT_COUNT = 16
REG_INPUT_CMD = 0x007D       # lower word of the driver input command
REG_OUTPUT_STATUS = 0x007E   # 32-bit pair, lower word at 0x007F
REG_ALARM = 0x0080           # present alarm, 32-bit pair
REG_FEEDBACK_POS = 0x00CC    # feedback position, 32-bit signed steps
REG_ALARM_RESET = 0x0180     # write 1 to reset
OP_ABSOLUTE = 1
CURRENT_FULL = 1000          # 100.0 %
TRIGGER_ALL = 1
# input command bits
IN_START, IN_ZHOME, IN_STOP, IN_FREE, IN_ALM_RST = 1 << 3, 1 << 4, 1 << 5, 1 << 6, 1 << 7
# output status bits
OUT_READY, OUT_ALM_A, OUT_MOVE, OUT_IN_POS = 1 << 5, 1 << 7, 1 << 13, 1 << 14
ALARMS = {
    0x10: "excessive position deviation",
    0x66: "hardware overtravel",
    0x67: "software overtravel",
}


def to_words(value: int) -> list[int]:
    """32-bit signed value -> [upper, lower] 16-bit words."""
    v = int(value) & 0xFFFFFFFF
    return [v >> 16, v & 0xFFFF]


def from_words(words: Sequence[int]) -> int:
    v = (int(words[0]) << 16) | int(words[1])
    return v - (1 << 32) if v & 0x80000000 else v


def direct_data(position_steps: int, speed_hz: int, rate_hz_s: int, decel_hz_s: int) -> list[int]:
    """The 16 registers of one direct-data absolute move, from 0x0058."""
    out: list[int] = []
    for v in (0, OP_ABSOLUTE, position_steps, speed_hz, rate_hz_s, decel_hz_s, CURRENT_FULL, TRIGGER_ALL):
        out += to_words(v)
    return out


def _is_tcp(port: str) -> tuple[str, int] | None:
    for prefix in ("tcp://", "socket://"):
        if port.startswith(prefix):
            host, _, p = port[len(prefix):].rpartition(":")
            return host or "127.0.0.1", int(p or 502)
    return None


def probe_open(port: str, timeout_s: float) -> None:
    """Open and close the port once, so that a failure says why (pymodbus only says it failed)."""
    tcp = _is_tcp(port)
    try:
        if tcp:
            import socket

            socket.create_connection(tcp, timeout=timeout_s).close()
        else:
            import serial

            serial.Serial(port, exclusive=True).close()
    except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
        raise PortError(DEVICE, port, "cannot open" if not tcp else "cannot connect",
                        os_error_cause(exc) or str(exc)) from None


def _serial_client_class():
    """pymodbus's RTU client, writing through ``drivers.serialio.write_all``: pyserial's own write
    reports a timeout when the thread wakes late after the last byte went out, which pymodbus turns
    into ``ConnectionException`` ("[Connection]") for a request the drive did get (a flake under
    load: a write after a read retry failing the survey)."""
    import serial
    from pymodbus.client import ModbusSerialClient
    from pymodbus.exceptions import ConnectionException

    from drivers.serialio import write_all

    class SerialClient(ModbusSerialClient):
        def send(self, request: bytes, addr: tuple | None = None) -> int:
            if not self.socket:
                raise ConnectionException(str(self))
            if not request:
                return 0
            try:
                if waiting := self.socket.in_waiting:  # as pymodbus: drop what a late reply left
                    self.socket.read(waiting)
                return write_all(self.socket, request, self.comm_params.timeout_connect)
            except serial.SerialTimeoutException:  # the line did not take the bytes in time
                raise ConnectionException(str(self)) from None
            except OSError:
                self.close()
                raise ConnectionException(str(self)) from None

    return SerialClient


class AzModbusStage(PolledStage):
    def __init__(self, port, *, baudrate: int = 19200, parity: str = "N", timeout_s: float = 0.5,
                 retries: int = 2, stations: Sequence[int] = (1, 2, 3),
                 steps_per_deg: Sequence[float] = (100.0,) * 3, names: Sequence[str] = AXIS_NAMES,
                 limits: Sequence[AxisLimits] | None = None,
                 velocity_deg_s: Sequence[float] = (20.0,) * 3,
                 acceleration_deg_s2: Sequence[float] = (40.0,) * 3,
                 settle_s: Sequence[float] | float = 0.0, settings: MotionSettings | None = None):
        super().__init__(names, limits or [AxisLimits(-180.0, 180.0)] * len(names),
                         velocity_deg_s, acceleration_deg_s2, settle_s, settings)
        self.stations = tuple(int(s) for s in stations)
        self.steps_per_deg = np.asarray(steps_per_deg, dtype=float)
        self.timeout_s, self.retries = float(timeout_s), int(retries)
        self.retry_count = 0  # reads re-sent so far (the sequencer records them per point)
        self._commanded = np.zeros(len(self.names))
        self._drain = threading.Event()
        # a drive may raise MOVE a little after the trigger: until MOVE was seen (or this grace
        # time passed) an old IN-POS does not count as done
        self.start_grace_s = 0.1
        self._move_t0 = 0.0
        self._seen_move = np.ones(len(self.names), dtype=bool)
        self._free = np.zeros(len(self.names), dtype=bool)  # the FREE level this driver holds per drive
        self._moving_at_start = False
        self.port_name = port if isinstance(port, str) else "<injected client>"
        if isinstance(port, str):
            probe_open(port, timeout_s)
            from pymodbus.client import ModbusTcpClient
            from pymodbus.framer import FramerType

            tcp = _is_tcp(port)
            if tcp:
                self.client = ModbusTcpClient(tcp[0], port=tcp[1], timeout=timeout_s, retries=0)
            else:
                self.client = _serial_client_class()(port, framer=FramerType.RTU, baudrate=baudrate,
                                                 bytesize=8, parity=parity, stopbits=1,
                                                 timeout=timeout_s, retries=0)
        else:
            self.client = port  # a pymodbus-like client (tests)
        if not self.client.connect():
            raise PortError(DEVICE, self.port_name, "cannot connect", "pymodbus could not open it")
        try:
            with self._io:
                try:
                    self._commanded = self._hw_actual()
                except DeviceTimeout:
                    raise PortError(DEVICE, self.port_name,
                                    f"station {self.stations[0]} does not answer ({self.retries + 1} tries, "
                                    f"{self.timeout_s:g} s each)",
                                    f"drives off, wrong port, station numbers or baud rate ({baudrate})?") from None
                for i in range(len(self.names)):  # learn the FREE level the drives hold now
                    self._free[i] = bool(self.read(i, REG_INPUT_CMD, 1)[0] & IN_FREE)
        except BaseException:
            self.client.close()
            raise

    @classmethod
    def from_config(cls, config) -> "AzModbusStage":
        return cls(config.port, baudrate=config.baudrate, parity=config.parity,
                   timeout_s=config.timeout_s, retries=config.retries,
                   stations=[a.number for a in config.axes],
                   steps_per_deg=[a.steps_per_deg for a in config.axes], **axis_kwargs(config))

    # ------------------------------------------------------------------ wire
    def _check(self, rr, what: str, i: int):
        if rr is None:
            raise DeviceTimeout(f"{what}: no reply")
        if rr.isError():
            raise AxisError(self.names[i], getattr(rr, "exception_code", 0) or 0,
                            f"{what}: Modbus exception {rr}")
        return rr

    def read(self, i: int, address: int, count: int) -> list[int]:
        """Read holding registers of axis i's drive; retried (bounded) on timeouts/garbled frames."""
        from pymodbus.exceptions import ModbusException

        last: Exception | None = None
        with self._io:
            for _ in range(self.retries + 1):
                try:
                    rr = self.client.read_holding_registers(address, count=count,
                                                            device_id=self.stations[i])
                    return list(self._check(rr, f"read {address:#06x}", i).registers)
                except (ModbusException, DeviceTimeout, OSError) as exc:
                    last = exc
                    self.retry_count += 1
                    self._recover()
        raise DeviceTimeout(f"axis {self.names[i]}: read {address:#06x} failed after "
                            f"{self.retries + 1} tries: {last}")

    def _recover(self) -> None:
        """Drop a desynchronised link: close, let late replies die, reconnect (flushes input)."""
        try:
            self.client.close()
        except Exception:
            pass
        self._drain.wait(2 * self.timeout_s)  # late replies (RTU has no transaction id) die meanwhile
        self._reconnect()

    def _reconnect(self, tries: int = 5) -> bool:
        """Open the link again; a serial port just closed may stay locked for a moment: try a few times."""
        for k in range(tries):
            try:
                if self.client.connect():
                    return True
            except Exception:
                pass
            self._drain.wait(0.05 * (k + 1))
        return False

    def write(self, i: int, address: int, values: Sequence[int]) -> None:
        """Write registers once (never retried)."""
        from pymodbus.exceptions import ModbusException

        with self._io:
            if not getattr(self.client, "connected", True) and not self._reconnect():
                raise DeviceTimeout(f"axis {self.names[i]}: write {address:#06x}: the link to the drives "
                                    f"at {self.port_name} is down and does not reopen")
            try:
                if len(values) == 1:
                    rr = self.client.write_register(address, int(values[0]), device_id=self.stations[i])
                else:
                    rr = self.client.write_registers(address, [int(v) for v in values],
                                                     device_id=self.stations[i])
            except (ModbusException, OSError) as exc:
                self._recover()
                raise DeviceTimeout(f"axis {self.names[i]}: write {address:#06x} failed: {exc}") from None
        self._check(rr, f"write {address:#06x}", i)

    def status_word(self, i: int) -> int:
        return self.read(i, REG_OUTPUT_STATUS, 2)[1]

    def alarm(self, i: int) -> int:
        return from_words(self.read(i, REG_ALARM, 2))

    def read_alarms(self) -> list[int]:
        with self._io:
            return [self.alarm(i) for i in range(len(self.names))]

    def reset_alarms(self) -> None:
        with self._io:
            for i in range(len(self.names)):
                self.write(i, REG_ALARM_RESET, [1])
                self.write(i, REG_ALARM_RESET, [0])

    def _pulse(self, i: int, bit: int) -> None:
        level = IN_FREE if self._free[i] else 0  # FREE is a level: keep it through the pulse
        self.write(i, REG_INPUT_CMD, [bit | level])
        self.write(i, REG_INPUT_CMD, [level])

    def identify(self) -> str:
        return (f"Oriental AZ drives at stations {', '.join(map(str, self.stations))} "
                f"({', '.join(f'{s:g}' for s in self.steps_per_deg)} steps/deg)")

    def _axis_state(self, i: int) -> HwAxis:
        regs = self.read(i, REG_OUTPUT_STATUS, 4)  # status pair, then the present alarm pair
        w, alarm = regs[1], from_words(regs[2:4])
        code = (alarm or 0xFF) if w & OUT_ALM_A else 0
        return HwAxis(bool(w & (OUT_READY | OUT_MOVE)) and not code, bool(w & OUT_MOVE), code,
                      ALARMS.get(code, "drive alarm") if code else "")

    def close(self) -> None:
        super().close()
        try:
            self.client.close()
        except Exception:
            pass

    # ------------------------------------------------------------------ primitives
    def _arm_done_check(self) -> None:
        self._move_t0 = time.monotonic()
        self._seen_move[:] = False

    def _wait_at_rest(self, limit_s: float = 3.0) -> None:
        """A START while a drive still moves (decelerating after a stop) does nothing: wait for rest."""
        deadline = time.monotonic() + limit_s
        for i in range(len(self.names)):
            while self.status_word(i) & OUT_MOVE:
                if time.monotonic() > deadline:
                    raise DeviceError(f"{DEVICE} on {self.port_name}: axis {self.names[i]} still moving "
                                      f"{limit_s:g} s after a stop")
                self._drain.wait(0.02)

    def _hw_move(self, target: np.ndarray) -> None:
        if self._moving_at_start:
            self._wait_at_rest()
        self._arm_done_check()
        for i, t in enumerate(target):
            spd = self.steps_per_deg[i]
            regs = direct_data(round(t * spd), max(1, round(self._v[i] * spd)),
                               max(1, round(self._a[i] * spd)), max(1, round(self._a[i] * spd)))
            self.write(i, REG_DIRECT, regs)
            self._commanded[i] = round(t * spd) / spd

    def _hw_home(self) -> None:
        if self._moving_at_start:
            self._wait_at_rest()
        self._arm_done_check()
        for i in range(len(self.names)):
            self._pulse(i, IN_ZHOME)
            self._commanded[i] = 0.0

    def _hw_poll(self) -> np.ndarray:
        done = np.zeros(len(self.names), dtype=bool)
        for i in range(len(self.names)):
            w = self.status_word(i)
            if w & OUT_ALM_A:
                code = self.alarm(i)
                raise AxisError(self.names[i], code, ALARMS.get(code, "drive alarm"))
            if w & OUT_MOVE:
                self._seen_move[i] = True
            started = self._seen_move[i] or time.monotonic() - self._move_t0 > self.start_grace_s
            done[i] = bool(w & OUT_IN_POS) and not (w & OUT_MOVE) and started
        return done

    def _hw_actual(self) -> np.ndarray:
        return np.array([from_words(self.read(i, REG_FEEDBACK_POS, 2)) / self.steps_per_deg[i]
                         for i in range(len(self.names))])

    def _hw_commanded(self) -> np.ndarray:
        return self._commanded.copy()

    def _hw_stop(self) -> None:
        errors = []
        for i in range(len(self.names)):  # try every axis even if one fails
            try:
                self._pulse(i, IN_STOP)
            except DeviceError as exc:
                errors.append(exc)
        if errors:
            raise errors[0]

    def _hw_abort(self) -> None:
        self._hw_stop()

    def _hw_motors(self, with_moving: bool = True) -> list[HwAxis]:
        return [self._axis_state(i) for i in range(len(self.names))]

    def _hw_start_state(self) -> tuple[np.ndarray, list[HwAxis]]:
        hw = self._hw_motors(with_moving=True)
        self._moving_at_start = any(h.moving for h in hw)
        return self._hw_actual(), hw

    def _hw_enable(self, on: bool) -> None:
        if not on:
            for i in range(len(self.names)):
                self.write(i, REG_INPUT_CMD, [IN_FREE])
                self._free[i] = True
            return
        for i in range(len(self.names)):
            h = self._axis_state(i)
            if h.alarm_code:
                self.write(i, REG_ALARM_RESET, [1])
                self.write(i, REG_ALARM_RESET, [0])
            if not h.enabled or self._free[i]:
                self.write(i, REG_INPUT_CMD, [IN_FREE])  # a falling edge of FREE excites the drive
                self.write(i, REG_INPUT_CMD, [0])
            self._free[i] = False
        bad = {}
        for i, name in enumerate(self.names):
            h = self._axis_state(i)
            if not h.enabled:
                bad[name] = (f"alarm {h.alarm_code:#x} ({h.alarm_text}) still present" if h.alarm_code
                             else "not READY after excitation (the drive's own excitation input off?)")
        if bad:
            raise DeviceError(f"{DEVICE} on {self.port_name}: "
                              + "; ".join(f"axis {a}: {r}" for a, r in bad.items()))
