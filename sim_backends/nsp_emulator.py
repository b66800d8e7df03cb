"""SS-330 wire-level emulator: answers NSP (SLIP, CRC-16) like the sensor, with fault injection.

Serve it with ``sim_backends.link.PtyServer``/``TcpServer`` or run
``sail-rig emulate ss330 [--pty | --tcp HOST:PORT]``.  It answers PING (an
ASCII id), INIT (start address 0x00001000), APP_COMMAND go (channel 0 =
0x4F; the go code reads 0 once ``measurement_s`` has passed) and settings
(channel 1), and APP_TELEMETRY channels 0-9, 13, 14 (4 and 5 in pieces of at
most 100 pixels).  Anything else is NACKed.  Images come from an injectable
``ImageSource`` (default: the Gaussian-peaks STAND-IN).  With ``baudrate`` each
reply is paced by the line time of its request and itself (10 bits a byte), as
on a real RS-485 line (a pty or a loopback socket takes next to none).  The
measured data stays until the next go: it can be read while the table moves.

Faults (constructor ``faults=Faults(...)``, CLI flags, or forced per reply
with ``inject(kind, n)``): ``crc`` (reply with a corrupted CRC), ``drop`` (no
reply), ``noise`` (random bytes, FEND/FESC included, before the reply),
``slow`` (reply ``slow_s`` late, from a timer), and a sensor that stops
answering after ``stop_after`` replies or on ``stop_answering()`` (SIGUSR1
to the ``emulate`` process; SIGUSR2 resumes).
"""

from __future__ import annotations

import argparse
import random
import signal
import struct
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from drivers import nsp
from drivers.nsp import CHANNELS, Cmd, NspDecoder, Packet
from drivers.sensor import SensorSettings
from sim_backends.image_source import ImageSource, SimMeasurement, StandInPeaksSource
from sim_backends.link import Reply

FAULT_KINDS = ("crc", "drop", "noise", "slow")


@dataclass
class Faults:
    """Random faults, each drawn per reply from one seeded generator."""

    crc_error_p: float = 0.0
    drop_p: float = 0.0
    noise_p: float = 0.0
    noise_bytes: int = 8
    slow_p: float = 0.0
    slow_s: float = 4.0  # later than the driver's default 3 s reply timeout
    stop_after: int | None = None  # stop answering after this many replies
    seed: int | None = None


@dataclass
class EmulatorStats:
    requests: int = 0
    replies: int = 0
    nacks: int = 0
    crc_errors_in: int = 0
    frame_errors_in: int = 0
    injected: dict = field(default_factory=lambda: {k: 0 for k in FAULT_KINDS + ("silent",)})
    measurements: int = 0


class NspEmulator:
    """A ``StreamDevice`` speaking NSP as an SS-330 sensor."""

    def __init__(self, source: ImageSource | None = None, *, address: int = nsp.DEFAULT_SENSOR_ADDRESS,
                 measurement_s: float = 0.02, ident: str = "SS-330 sim (sail-rig NSP emulator)",
                 faults: Faults | None = None, settings: SensorSettings | None = None,
                 baudrate: float | None = None):
        self.source = source if source is not None else StandInPeaksSource()
        self.address = address
        self.measurement_s = float(measurement_s)
        # A real RS-485 line takes 10 bits a byte each way; a pty or loopback socket takes ~none.
        # With a baud rate each reply leaves after the line time of its request and itself.
        self.baudrate = float(baudrate) if baudrate else None
        self.ident = ident
        self.faults = faults or Faults()
        self.settings = settings or SensorSettings()
        self.stats = EmulatorStats()
        self._rng = random.Random(self.faults.seed)
        self._decoder = NspDecoder()
        self._lock = threading.RLock()
        self._forced: list[str] = []
        self._silent = False
        self._go_code = nsp.GO_DONE
        self._t_done = 0.0
        self._pending: SimMeasurement | None = None
        self._current: SimMeasurement | None = None
        self._timers: list[threading.Timer] = []

    # ------------------------------------------------------------ test hooks
    def inject(self, kind: str, n: int = 1) -> None:
        """Force fault ``kind`` on the next ``n`` replies."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault kind must be one of {FAULT_KINDS}")
        with self._lock:
            self._forced.extend([kind] * n)

    def stop_answering(self) -> None:
        self._silent = True

    def resume(self) -> None:
        with self._lock:
            self._silent = False
            self.faults.stop_after = None

    def close(self) -> None:
        for t in self._timers:
            t.cancel()

    # ------------------------------------------------------------ StreamDevice
    def on_disconnect(self) -> None:
        self._decoder.reset()

    def on_bytes(self, data: bytes, reply: Reply) -> None:
        for item in self._decoder.feed(data):
            if isinstance(item, nsp.NspCrcError):
                self.stats.crc_errors_in += 1
            elif isinstance(item, nsp.NspError):
                self.stats.frame_errors_in += 1
            elif item.dst == self.address:
                self._handle(item, reply)

    # ------------------------------------------------------------ protocol
    def _handle(self, req: Packet, reply: Reply) -> None:
        with self._lock:
            self.stats.requests += 1
            ans = self._answer(req)
            if not ans.ack:
                self.stats.nacks += 1
            if req.poll:
                self._send(ans, reply, len(req.encode()))
            if req.code == Cmd.APP_COMMAND and ans.ack and req.data[:1] == b"\x00":
                # measure after the ACK is out, as the sensor integrates
                self._pending = self.source.measure()
                self.stats.measurements += 1

    def _settle(self) -> None:
        """A measurement whose time is up is done: go code 0, its data current."""
        if self._go_code != nsp.GO_DONE and time.monotonic() >= self._t_done:
            self._go_code = nsp.GO_DONE
            self._current = self._pending

    def _measurement(self) -> SimMeasurement:
        self._settle()
        if self._current is None:  # telemetry before any go: measure once
            self._current = self.source.measure()
        return self._current

    def _answer(self, req: Packet) -> Packet:
        code, data = req.code, req.data
        nack = req.reply(ack=False, src=self.address)
        if code == Cmd.PING:
            return req.reply(self.ident.encode("ascii", "replace"), src=self.address)
        if code == Cmd.INIT:
            if len(data) == 4 and struct.unpack("<I", data)[0] == nsp.APP_START_ADDRESS:
                return req.reply(src=self.address)
            return nack
        if code == Cmd.APP_COMMAND:
            return self._app_command(req) or nack
        if code == Cmd.APP_TELEMETRY:
            payload = self._telemetry(data)
            return nack if payload is None else req.reply(payload, src=self.address)
        return nack

    def _app_command(self, req: Packet) -> Packet | None:
        data = req.data
        if len(data) == 2 and data[0] == nsp.GO_CHANNEL:
            if data[1] != nsp.GO_DEFAULT:
                return None
            self._settle()
            self._go_code = nsp.GO_DEFAULT
            self._t_done = time.monotonic() + self.measurement_s
            return req.reply(src=self.address)
        ch = CHANNELS.get(data[0]) if data else None
        if ch is not None and ch.number == nsp.CH_SETTINGS and len(data) == 1 + ch.size:
            v = ch.unpack(data[1:])
            if not 0 < v["min_exposure"] <= v["max_exposure"]:
                return None
            self.settings = SensorSettings(**v)
            return req.reply(src=self.address)
        return None

    def _telemetry(self, data: bytes) -> bytes | None:
        if not data or data[0] not in CHANNELS:
            return None
        n = data[0]
        ch = CHANNELS[n]
        if n in nsp.IMAGE_CHANNELS:
            if len(data) != 3:
                return None
            first, count = data[1], data[2]
            if count == 0 or count > nsp.IMAGE_PIECE or first + count > nsp.N_PIXELS:
                return None
            m = self._measurement()
            img = m.image if n == nsp.CH_IMAGE else m.offline_image
            return nsp.pack_image_piece(n, first, img[first:first + count])
        if len(data) != 1:
            return None
        if n == nsp.GO_CHANNEL:
            self._settle()
            return bytes([n]) + ch.pack(go_code=self._go_code)
        if n == nsp.CH_SETTINGS:
            s = self.settings
            return bytes([n]) + ch.pack(min_exposure=s.min_exposure, max_exposure=s.max_exposure,
                                        target_brightness=s.target_brightness)
        m = self._measurement()
        sv = m.sun_vector if m.sun_vector is not None else np.zeros(3)
        q = (m.fit_quality, m.geometry_quality) if m.sun_vector is not None else (-1, -1)
        values = {
            2: dict(min_brightness=min(m.min_brightness, 0xFFFF),
                    max_brightness=min(m.max_brightness, 0xFFFF),
                    integrated_brightness=m.integrated_brightness & 0xFFFFFFFF,
                    exposure=int(m.exposure)),
            # raw temperature: the emulator's own encoding (centi-kelvin), not the vendor's
            3: dict(raw_temperature=int(round((m.temperature_c + 273.15) * 100)) & 0xFFFF),
            6: dict(sun_vector=tuple(float(x) for x in sv), fit_quality=q[0], geometry_quality=q[1]),
            7: dict(iterations=5),
            8: dict(processing_time=int(self.measurement_s * 1e6)),
            9: dict(sun_vector_int=tuple(int(round(x * nsp.SUN_VECTOR_INT_SCALE)) for x in sv),
                    fit_quality=q[0], geometry_quality=q[1]),
            13: dict(diagnostics=(self.stats.requests & 0xFFFF, self.stats.crc_errors_in & 0xFFFF,
                                  self.stats.frame_errors_in & 0xFFFF)),
            14: dict(temperature_c=float(m.temperature_c)),
        }[n]
        return bytes([n]) + ch.pack(**values)

    # ------------------------------------------------------------ faults
    def _pick_fault(self) -> str | None:
        f = self.faults
        if self._silent or (f.stop_after is not None and self.stats.replies >= f.stop_after):
            return "silent"
        if self._forced:
            return self._forced.pop(0)
        r = self._rng.random
        for kind, p in (("drop", f.drop_p), ("crc", f.crc_error_p), ("slow", f.slow_p),
                        ("noise", f.noise_p)):
            if p and r() < p:
                return kind
        return None

    def _send(self, ans: Packet, reply: Reply, request_bytes: int = 0) -> None:
        fault = self._pick_fault()
        if fault is not None:
            self.stats.injected[fault] += 1
        if fault in ("silent", "drop"):
            return
        body = bytearray(ans.body())
        if fault == "crc":
            body[-1] ^= 0x5A
        wire = nsp.slip_encode(bytes(body))
        if fault == "noise":
            wire = bytes(self._rng.randrange(256) for _ in range(self.faults.noise_bytes)) + wire
        self.stats.replies += 1
        if self.baudrate:
            time.sleep(10.0 * (request_bytes + len(wire)) / self.baudrate)
        if fault == "slow":
            t = threading.Timer(self.faults.slow_s, reply, (wire,))
            t.daemon = True
            self._timers = [x for x in self._timers if x.is_alive()] + [t]
            t.start()
            return
        reply(wire)



# ---------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The SS-330 emulator's options, each range-checked by its argparse type (one line, exit 2)."""
    from sail_rig.commands._common import fraction, integer, number, seed

    def address(text: str) -> int:
        try:
            v = int(text, 0)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number 0..255 (e.g. 0x39 or 57), got {text!r}") from None
        if not 0 <= v <= 255:
            raise argparse.ArgumentTypeError(f"must be 0..255 (an NSP address is one byte), got {text}")
        return v

    address.__name__ = "address"
    g = parser.add_argument_group("SS-330 emulator")
    g.add_argument("--address", type=address, default=nsp.DEFAULT_SENSOR_ADDRESS,
                   metavar="ADDR", help="NSP address of the sensor (default 0x39)")
    g.add_argument("--measurement-ms", type=number(0, 60_000, unit="ms"), default=20.0, metavar="MS",
                   help="time from the go command until the go code reads 0, ms (the driver gives up after 5 s)")
    f = parser.add_argument_group("faults (probabilities per reply)")
    f.add_argument("--crc-error-p", type=fraction, default=0.0, metavar="P", help="reply with a corrupted CRC")
    f.add_argument("--drop-p", type=fraction, default=0.0, metavar="P", help="drop the reply")
    f.add_argument("--noise-p", type=fraction, default=0.0, metavar="P", help="random bytes before the reply")
    f.add_argument("--noise-bytes", type=integer(1, 4096), default=8, metavar="N",
                   help="length of each noise burst, bytes")
    f.add_argument("--slow-p", type=fraction, default=0.0, metavar="P", help="reply late, after --slow-s")
    f.add_argument("--slow-s", type=number(0, 600, lo_open=True, unit="s"), default=4.0, metavar="S",
                   help="delay of a slow reply, s (longer than the driver's 3 s reply timeout)")
    f.add_argument("--stop-after", type=integer(0), default=None, metavar="N",
                   help="stop answering after N replies (default: never)")
    f.add_argument("--seed", type=seed, default=None, help="fault random seed (default: a new one each run)")


def from_args(args, baudrate: int | None = None) -> NspEmulator:
    faults = Faults(crc_error_p=args.crc_error_p, drop_p=args.drop_p, noise_p=args.noise_p,
                    noise_bytes=args.noise_bytes, slow_p=args.slow_p, slow_s=args.slow_s,
                    stop_after=args.stop_after, seed=args.seed)
    return NspEmulator(address=args.address, measurement_s=args.measurement_ms / 1000.0,
                       faults=faults, baudrate=baudrate)


def serve(args, transport: str, host: str, port: int, announce) -> None:
    from sim_backends.link import PtyServer, TcpServer

    baud = getattr(args, "baudrate", None) or 115200
    dev = from_args(args, baudrate=baud)  # each reply after its line time, as on the sensor's serial line
    server = PtyServer(dev, baudrate=baud) if transport == "pty" else TcpServer(dev, host, port)
    server.start()
    if hasattr(signal, "SIGUSR1"):  # "stops answering on command": kill -USR1 / -USR2
        signal.signal(signal.SIGUSR1, lambda *_: dev.stop_answering())
        signal.signal(signal.SIGUSR2, lambda *_: dev.resume())
    try:
        announce(server.url)
        forever = threading.Event()
        while not forever.wait(0.5):
            pass
    finally:
        server.stop()
        dev.close()
