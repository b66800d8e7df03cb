"""Oriental Motor AZ-series drives over Modbus (RTU on a serial port, or TCP through a gateway).

One drive per axis (station ids from configuration).  Register map and bits:
docs/protocols.md section 3, all in the constants below (one place to edit).
Uses pymodbus's synchronous clients with ``device_id=``; the client's own
retries are off: reads are retried here (bounded), writes never.
"""

from __future__ import annotations

import threading
import time
from typing import Sequence

import numpy as np

from drivers.errors import AxisError, DeviceError, DeviceTimeout
from drivers.stage import AXIS_NAMES, AxisLimits, MotionSettings, PolledStage, axis_kwargs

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
        if isinstance(port, str):
            from pymodbus.client import ModbusSerialClient, ModbusTcpClient
            from pymodbus.framer import FramerType

            tcp = _is_tcp(port)
            if tcp:
                self.client = ModbusTcpClient(tcp[0], port=tcp[1], timeout=timeout_s, retries=0)
            else:
                self.client = ModbusSerialClient(port, framer=FramerType.RTU, baudrate=baudrate,
                                                 bytesize=8, parity=parity, stopbits=1,
                                                 timeout=timeout_s, retries=0)
        else:
            self.client = port  # a pymodbus-like client (tests)
        if not self.client.connect():
            raise DeviceError(f"cannot connect to Modbus drives at {port}")
        try:
            with self._io:
                self._commanded = self._hw_actual()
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
        self.client.connect()

    def write(self, i: int, address: int, values: Sequence[int]) -> None:
        """Write registers once (never retried)."""
        from pymodbus.exceptions import ModbusException

        with self._io:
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
        self.write(i, REG_INPUT_CMD, [bit])
        self.write(i, REG_INPUT_CMD, [0])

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

    def _hw_move(self, target: np.ndarray) -> None:
        self._arm_done_check()
        for i, t in enumerate(target):
            spd = self.steps_per_deg[i]
            regs = direct_data(round(t * spd), max(1, round(self._v[i] * spd)),
                               max(1, round(self._a[i] * spd)), max(1, round(self._a[i] * spd)))
            self.write(i, REG_DIRECT, regs)
            self._commanded[i] = round(t * spd) / spd

    def _hw_home(self) -> None:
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

    def _hw_enable(self, on: bool) -> None:
        for i in range(len(self.names)):
            self.write(i, REG_INPUT_CMD, [0 if on else IN_FREE])
