"""Sinclair SS-330 sun sensor over NSP on RS-485 (pyserial), implementing ``SunSensor``.

One capture: APP_COMMAND go (channel 0 = 0x4F), poll the go code (first
after ``poll_first_s``, then every ``poll_interval_s``, give up after
``go_timeout_s``): that is ``measure()``; then (``read()``) telemetry channels 2 (brightness, exposure), 14
(temperature), 6 (sun vector) and the image, channel 4, in pieces of
100 + 100 + 56 pixels.  Each request waits ``timeout_s`` for its reply and is
re-sent up to ``retries`` times on a timeout or a corrupted reply; every
re-send is counted in ``Frame.retries``.  A NACK raises :class:`NspNack` at
once; a request no attempt of which was answered raises :class:`SensorGone`
naming the port and the request.

The port is a device path or any pyserial URL (``socket://127.0.0.1:PORT``),
opened lazily with ``serial.serial_for_url``.  Reads block in the port's own
``select`` (no busy-waiting).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from drivers import nsp
from drivers.nsp import CHANNELS, Cmd, NspCrcError, NspError, NspFrameError, NspNack, Packet
from drivers.errors import os_error_cause
from drivers.serialio import write_all
from drivers.sensor import (Frame, Measurement, SensorError, SensorGone, SensorPortError, SensorSettings, SensorTimeout,
                            check_setting_names, updated_settings)

DEVICE = "sensor (SS-330)"

log = logging.getLogger(__name__)

try:  # a pty/tty whose other end went away fails tcflush with termios.error (not an OSError)
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error)
except ImportError:  # pragma: no cover - not POSIX
    _PORT_ERRORS = (OSError,)


@dataclass(frozen=True)
class PollPolicy:
    first_s: float = 0.1
    interval_s: float = 0.01
    give_up_s: float = 5.0


class SS330:
    """SS-330 driver.  ``port`` (or ``url``) is a device path or pyserial URL;
    ``serial_port`` injects an already open port-like object (tests)."""

    def __init__(self, port: str | None = None, *, url: str | None = None, baudrate: int = 115200,
                 address: int = nsp.DEFAULT_SENSOR_ADDRESS,
                 host_address: int = nsp.DEFAULT_HOST_ADDRESS, timeout_s: float = 3.0,
                 retries: int = 3, poll_first_s: float = 0.1, poll_interval_s: float = 0.01,
                 go_timeout_s: float = 5.0, extra_channels: tuple[int, ...] = (),
                 serial_port: Any = None, sleep: Callable[[float], None] = time.sleep):
        if port and url and port != url:
            raise ValueError("give port or url, not both")
        self.port = port or url or getattr(serial_port, "port", None) or "<injected port>"
        self.baudrate = int(baudrate)
        self.address = int(address)
        self.host_address = int(host_address)
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.poll = PollPolicy(float(poll_first_s), float(poll_interval_s), float(go_timeout_s))
        if self.poll.interval_s < 0.01:
            raise ValueError("poll_interval_s must be at least 10 ms (the sensor's limit)")
        for ch in extra_channels:
            if ch not in CHANNELS or ch in nsp.IMAGE_CHANNELS:
                raise ValueError(f"extra channel {ch} is not a scalar telemetry channel")
        self.extra_channels = tuple(extra_channels)
        self._ser = serial_port
        self._own_port = serial_port is None
        self._sleep = sleep
        self._decoder = nsp.NspDecoder()
        self._lock = threading.RLock()
        self._chunk_s = min(0.05, self.timeout_s)
        self._ser_timeout: float | None = None
        # an error frame ends the wait for a reply after this grace (the reply
        # itself may follow the noise): two longest frames at the baud rate
        self._error_grace_s = max(0.02, 2 * 2 * nsp.MAX_PACKET * 10 / self.baudrate)
        self.retry_count = 0  # total, over the driver's life
        self.stats = {"crc_errors": 0, "frame_errors": 0, "timeouts": 0, "stale": 0}

    @classmethod
    def from_config(cls, cfg: Any, **overrides) -> "SS330":
        """From a ``SensorConfig``-like object (attributes port, baudrate,
        address, host_address, timeout_s, retries; poll_* optional)."""
        kw: dict[str, Any] = {}
        for name in ("port", "baudrate", "address", "host_address", "timeout_s", "retries",
                     "poll_first_s", "poll_interval_s", "go_timeout_s", "extra_channels"):
            if getattr(cfg, name, None) is not None:
                kw[name] = getattr(cfg, name)
        if "extra_channels" in kw:
            kw["extra_channels"] = tuple(kw["extra_channels"])
        kw.update(overrides)
        return cls(**kw)

    # ------------------------------------------------------------ port
    def connect(self) -> "SS330":
        if self._ser is None:
            import serial

            try:
                self._ser = serial.serial_for_url(self.port, baudrate=self.baudrate,
                                                  timeout=self._chunk_s, write_timeout=self.timeout_s,
                                                  exclusive=not str(self.port).startswith(("socket://", "rfc2217://")))
            except (OSError, ValueError) as exc:
                raise SensorPortError(DEVICE, self.port, "cannot open", os_error_cause(exc) or str(exc)) from None
            self._ser_timeout = self._chunk_s
        return self

    def close(self) -> None:
        if self._ser is not None and self._own_port:
            try:
                self._ser.close()
            finally:
                self._ser = None

    def __enter__(self) -> "SS330":
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------ transactions
    def _read_some(self, deadline: float) -> bytes:
        ser = self._ser
        t = min(self._chunk_s, max(0.001, deadline - time.monotonic()))
        if t != self._ser_timeout:
            ser.timeout = t
            self._ser_timeout = t
        data = ser.read(1)  # blocks in select until a byte or the timeout
        if data:
            n = ser.in_waiting
            while n:
                data += ser.read(n)
                n = ser.in_waiting
        return data

    def transact(self, code: int, data: bytes = b"", what: str | None = None,
                 accept: Callable[[Packet], bool] | None = None) -> tuple[Packet, int]:
        """Send one request, return ``(reply, retries used)``; see the module doc."""
        what = what or nsp.command_name(code)
        req = Packet.request(self.address, self.host_address, code, data)
        wire = req.encode()
        attempts = 1 + max(0, self.retries)
        last: Exception | None = None
        with self._lock:
            self.connect()
            for attempt in range(attempts):
                if attempt:
                    self.retry_count += 1
                    log.info("%s: retrying %s (attempt %d/%d) after %s", self.port, what,
                             attempt + 1, attempts, last)
                try:
                    self._ser.reset_input_buffer()
                    self._decoder.reset()
                    write_all(self._ser, wire, self.timeout_s)  # a late wake-up after the last byte is no timeout
                    ans = self._await(req, accept)
                except (NspCrcError, NspFrameError, SensorTimeout) as exc:
                    last = exc
                    continue
                except _PORT_ERRORS as exc:  # serial.SerialException included: the port went away
                    cause = os_error_cause(exc)
                    raise SensorGone(f"SS-330 at {self.port}: port failed during {what}: "
                                     f"{cause or exc}") from exc
                if not ans.ack:
                    raise NspNack(f"SS-330 at {self.port} refused {what} (NACK)", ans)
                return ans, attempt
        if isinstance(last, SensorTimeout):
            raise SensorGone(f"SS-330 at {self.port} did not answer {what}: no reply to "
                             f"{attempts} attempts, {self.timeout_s:g} s each")
        assert last is not None
        raise type(last)(f"SS-330 at {self.port}: {what}: {attempts} attempts, every reply "
                         f"corrupted (last: {last})", getattr(last, "raw", b""))

    def _await(self, req: Packet, accept: Callable[[Packet], bool] | None) -> Packet:
        deadline = time.monotonic() + self.timeout_s
        error: NspError | None = None
        while True:
            if time.monotonic() >= deadline:
                if error is not None:
                    raise error
                self.stats["timeouts"] += 1
                raise SensorTimeout(f"SS-330 at {self.port}: no reply within {self.timeout_s:g} s")
            chunk = self._read_some(deadline)
            if not chunk:
                continue
            for item in self._decoder.feed(chunk):
                if isinstance(item, NspError):
                    key = "crc_errors" if isinstance(item, NspCrcError) else "frame_errors"
                    self.stats[key] += 1
                    if error is None or isinstance(item, NspCrcError):
                        error = item
                    deadline = min(deadline, time.monotonic() + self._error_grace_s)
                    continue
                if (item.dst == self.host_address and item.src == self.address
                        and item.code == req.code and (not item.ack or accept is None or accept(item))):
                    return item
                self.stats["stale"] += 1
                log.debug("%s: ignoring %s", self.port, item.describe())

    # ------------------------------------------------------------ commands
    def ping(self) -> str:
        ans, _ = self.transact(Cmd.PING, what="PING")
        return ans.data.decode("ascii", "replace")

    identify = ping

    def init(self, address: int = nsp.APP_START_ADDRESS) -> None:
        self.transact(Cmd.INIT, nsp.init_data(address), what=f"INIT 0x{address:08X}")

    def go(self, code: int = nsp.GO_DEFAULT) -> int:
        _, r = self.transact(Cmd.APP_COMMAND, nsp.go_command(code), what=f"go 0x{code:02X}")
        return r

    def telemetry(self, channel: int) -> tuple[dict, int]:
        """Decoded fields of a scalar channel and the retries it took."""
        ch = CHANNELS[channel]
        ans, r = self.transact(Cmd.APP_TELEMETRY, nsp.telemetry_request(channel),
                               what=f"telemetry channel {channel} ({ch.name})",
                               accept=lambda p: p.data[:1] == bytes([channel]))
        return ch.unpack(ans.data[1:]), r

    def read_image(self, channel: int = nsp.CH_IMAGE) -> tuple[np.ndarray, int]:
        img = np.zeros(nsp.N_PIXELS, dtype=np.uint16)
        retries = 0
        for first, count in nsp.image_pieces():
            head = bytes([channel, first, count])
            ans, r = self.transact(
                Cmd.APP_TELEMETRY, head,
                what=f"image channel {channel} pixels {first}..{first + count - 1}",
                accept=lambda p, head=head: p.data[:3] == head)
            img[first:first + count] = nsp.unpack_image_piece(ans.data, channel, first, count)
            retries += r
        return img, retries

    def wait_done(self, t_go: float) -> tuple[int, int]:
        """Poll the go code until 0; returns (polls, retries)."""
        polls = retries = 0
        self._sleep(max(0.0, t_go + self.poll.first_s - time.monotonic()))
        while True:
            v, r = self.telemetry(nsp.GO_CHANNEL)
            polls += 1
            retries += r
            if v["go_code"] == nsp.GO_DONE:
                return polls, retries
            if time.monotonic() - t_go > self.poll.give_up_s:
                raise SensorTimeout(f"SS-330 at {self.port}: measurement not done after "
                                    f"{self.poll.give_up_s:g} s (go code 0x{v['go_code']:02X})")
            self._sleep(self.poll.interval_s)

    holds_frame = True  # the measurement ends (go code 0) before its data is read, and stays until the next go

    def measure(self) -> Measurement:
        """Go, then poll the go code until 0: the measurement has ended, its data held in the sensor."""
        with self._lock:
            t0 = time.monotonic()
            retries = self.go()
            t_go = time.monotonic()
            timestamp = time.time()
            polls, r = self.wait_done(t_go)
            return Measurement(timestamp=timestamp, retries=retries + r,
                               extras={"polls": polls, "measure_s": time.monotonic() - t0})

    def read(self, measurement: Measurement) -> Frame:
        """Telemetry channels 2, 14, 6 (and the extra ones) and the image, channel 4, of the
        measurement held in the sensor (the last go's)."""
        with self._lock:
            t0 = time.monotonic()
            retries = measurement.retries
            b, r = self.telemetry(nsp.CH_BRIGHTNESS)
            retries += r
            t, r = self.telemetry(nsp.CH_TEMPERATURE)
            retries += r
            sv, r = self.telemetry(nsp.CH_SUN_VECTOR)
            retries += r
            extras: dict[str, Any] = {**measurement.extras, "fit_quality": sv["fit_quality"],
                                      "geometry_quality": sv["geometry_quality"]}
            for ch in self.extra_channels:
                v, r = self.telemetry(ch)
                retries += r
                extras.update(v)
            image, r = self.read_image()
            retries += r
            extras["read_s"] = time.monotonic() - t0
            extras["capture_s"] = extras.get("measure_s", 0.0) + extras["read_s"]
            return Frame(image=image, exposure=b["exposure"], min_brightness=b["min_brightness"],
                         max_brightness=b["max_brightness"],
                         integrated_brightness=b["integrated_brightness"],
                         temperature_c=float(t["temperature_c"]), timestamp=measurement.timestamp,
                         sun_vector=_sun_vector(sv), retries=retries, extras=extras)

    def capture(self) -> Frame:
        with self._lock:
            return self.read(self.measure())

    def read_settings(self) -> SensorSettings:
        v, _ = self.telemetry(nsp.CH_SETTINGS)
        return SensorSettings(**v)

    def configure(self, **changes: int) -> SensorSettings:
        check_setting_names(changes)
        new = updated_settings(self.read_settings(), changes)
        ch = CHANNELS[nsp.CH_SETTINGS]
        payload = bytes([ch.number]) + ch.pack(min_exposure=new.min_exposure,
                                               max_exposure=new.max_exposure,
                                               target_brightness=new.target_brightness)
        self.transact(Cmd.APP_COMMAND, payload, what=f"set channel {ch.number} ({ch.name})")
        return self.read_settings()

    # ------------------------------------------------------------ timing
    def transfer_budget(self, polls: int = 1) -> nsp.TransferBudget:
        """Bytes on the line for one capture with ``polls`` go-code polls."""
        b = nsp.TransferBudget()

        def add(what, code, data, reply_data):
            req = Packet.request(self.address, self.host_address, code, data)
            b.add(what, req, req.reply(reply_data))

        add("go", Cmd.APP_COMMAND, nsp.go_command(), b"")
        for _ in range(polls):
            add("poll", Cmd.APP_TELEMETRY, b"\x00", bytes(1 + CHANNELS[0].size))
        for ch in (nsp.CH_BRIGHTNESS, nsp.CH_TEMPERATURE, nsp.CH_SUN_VECTOR) + self.extra_channels:
            add(f"ch{ch}", Cmd.APP_TELEMETRY, bytes([ch]), bytes(1 + CHANNELS[ch].size))
        for first, count in nsp.image_pieces():
            add(f"image {first}", Cmd.APP_TELEMETRY, bytes([4, first, count]), bytes(3 + 2 * count))
        return b

    @property
    def expected_transfer_s(self) -> float:
        """Line time of one capture (one poll, 8N1) at the configured baud rate.
        A pty does not pace bytes, so this is what a real RS-485 line adds."""
        return self.transfer_budget().seconds(self.baudrate)


def _sun_vector(v: dict) -> np.ndarray | None:
    """The sensor's vector, or None when it reports none (negative fit quality,
    zero or non-finite vector)."""
    s = np.asarray(v["sun_vector"], dtype=float)
    if v["fit_quality"] < 0 or not np.all(np.isfinite(s)) or not np.any(s):
        return None
    return s
