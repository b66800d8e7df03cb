"""Sinclair NSP (SLIP-framed, CRC-16/MCRF4XX) codec and the SS-330 protocol tables.

Every protocol constant lives in this one module (docs/protocols.md
section 1): the SLIP bytes, the CRC, the message control field, the command
table and the telemetry channel table with its struct formats.  A vendor ICD
that differs is matched by editing the tables here, not the driver's logic.

Wire form of one packet, after un-escaping::

    [dst][src][MCF][data 0..255][crc_lo][crc_hi]

Decoding is incremental: :class:`NspDecoder` is fed arbitrary byte chunks and
returns, in stream order, every complete :class:`Packet` *and* every error as
an :class:`NspError` **instance** (not raised).  Returning errors as values
means a CRC or framing error never costs the good frames that follow it in
the same chunk; the caller decides whether to raise (``item.raise_()`` or
``raise item``), count or ignore it.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field
from typing import Union

from drivers.sensor import SensorError

# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------


class NspError(SensorError):
    """Any NSP protocol error."""


class NspFrameError(NspError):
    """A SLIP frame that cannot be a packet: bad escape, too short, too long."""

    def __init__(self, message: str, raw: bytes = b""):
        super().__init__(message)
        self.raw = bytes(raw)


class NspCrcError(NspError):
    """A frame whose CRC does not check."""

    def __init__(self, message: str, raw: bytes = b""):
        super().__init__(message)
        self.raw = bytes(raw)


class NspNack(NspError):
    """The device answered with ACK clear (it refused the command)."""

    def __init__(self, message: str, packet: "Packet | None" = None):
        super().__init__(message)
        self.packet = packet


# --------------------------------------------------------------------------
# SLIP framing
# --------------------------------------------------------------------------

FEND = 0xC0
FESC = 0xDB
TFEND = 0xDC
TFESC = 0xDD

_FEND_B = bytes([FEND])
_FESC_B = bytes([FESC])
_ESC_FEND = bytes([FESC, TFEND])
_ESC_FESC = bytes([FESC, TFESC])


def slip_escape(payload: bytes) -> bytes:
    """Escape FESC and FEND inside a frame body (FESC first)."""
    return bytes(payload).replace(_FESC_B, _ESC_FESC).replace(_FEND_B, _ESC_FEND)


def slip_encode(payload: bytes) -> bytes:
    """One complete SLIP frame: ``FEND escaped(payload) FEND``."""
    return _FEND_B + slip_escape(payload) + _FEND_B


def slip_unescape(body: bytes) -> bytes:
    """Undo :func:`slip_escape`; raise :class:`NspFrameError` on a bad escape."""
    if FESC not in body:
        return bytes(body)
    parts = bytes(body).split(_FESC_B)
    out = bytearray(parts[0])
    for part in parts[1:]:
        if not part:
            raise NspFrameError("SLIP escape at end of frame or doubled", body)
        b = part[0]
        if b == TFEND:
            out.append(FEND)
        elif b == TFESC:
            out.append(FESC)
        else:
            raise NspFrameError(f"bad SLIP escape 0xDB 0x{b:02X}", body)
        out += part[1:]
    return bytes(out)


# --------------------------------------------------------------------------
# CRC-16/MCRF4XX: reflected poly 0x1021 (0x8408), init 0xFFFF, no final XOR
# --------------------------------------------------------------------------

CRC_INIT = 0xFFFF
CRC_POLY_REFLECTED = 0x8408


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ (CRC_POLY_REFLECTED if crc & 1 else 0)
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes, crc: int = CRC_INIT) -> int:
    """CRC of docs/protocols.md section 1 (``b"123456789"`` -> 0x6F91)."""
    t = _CRC_TABLE
    for b in data:
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def crc16_bitwise(data: bytes, crc: int = CRC_INIT) -> int:
    """The bit-by-bit form of the vendor's description (reference for tests)."""
    for b in data:
        for _ in range(8):
            crc = (crc >> 1) ^ (CRC_POLY_REFLECTED if (b ^ crc) & 1 else 0)
            b >>= 1
    return crc


# --------------------------------------------------------------------------
# Packets and the message control field
# --------------------------------------------------------------------------

MIN_PACKET = 5  # dst src mcf crc crc
MAX_DATA = 255
MAX_PACKET = 3 + MAX_DATA + 2

MCF_POLL = 0x80
MCF_RESERVED = 0x40
MCF_ACK = 0x20
MCF_CODE = 0x1F

DEFAULT_SENSOR_ADDRESS = 0x39
DEFAULT_HOST_ADDRESS = 0x11


class Cmd(enum.IntEnum):
    """NSP command codes (MCF bits 4..0)."""

    PING = 0x00
    INIT = 0x01
    PEEK = 0x02
    POKE = 0x03
    TELEMETRY = 0x04
    CRC = 0x06
    APP_TELEMETRY = 0x07
    APP_COMMAND = 0x08


def command_name(code: int) -> str:
    try:
        return Cmd(code).name
    except ValueError:
        return f"command 0x{code:02X}"


@dataclass(frozen=True)
class Mcf:
    """Message control field: poll (bit 7), reserved (6, echoed), ACK (5), code (4..0)."""

    code: int
    poll: bool = True
    ack: bool = False
    reserved: bool = False

    @classmethod
    def from_byte(cls, b: int) -> "Mcf":
        return cls(code=b & MCF_CODE, poll=bool(b & MCF_POLL), ack=bool(b & MCF_ACK),
                   reserved=bool(b & MCF_RESERVED))

    def to_byte(self) -> int:
        if not 0 <= self.code <= MCF_CODE:
            raise ValueError(f"command code {self.code} out of range")
        return ((MCF_POLL if self.poll else 0) | (MCF_RESERVED if self.reserved else 0)
                | (MCF_ACK if self.ack else 0) | self.code)


@dataclass(frozen=True)
class Packet:
    """One NSP packet (addresses, MCF byte, data); ``encode()`` gives the SLIP frame."""

    dst: int
    src: int
    mcf: int
    data: bytes = b""

    @property
    def code(self) -> int:
        return self.mcf & MCF_CODE

    @property
    def ack(self) -> bool:
        return bool(self.mcf & MCF_ACK)

    @property
    def poll(self) -> bool:
        return bool(self.mcf & MCF_POLL)

    @classmethod
    def request(cls, dst: int, src: int, code: int, data: bytes = b"", poll: bool = True) -> "Packet":
        return cls(dst, src, Mcf(code, poll=poll).to_byte(), bytes(data))

    def reply(self, data: bytes = b"", ack: bool = True, src: int | None = None) -> "Packet":
        """The answer to this request: addresses swapped, same code, reserved bit echoed."""
        mcf = MCF_POLL | (self.mcf & MCF_RESERVED) | (MCF_ACK if ack else 0) | self.code
        return Packet(self.src, self.dst if src is None else src, mcf, bytes(data))

    def body(self) -> bytes:
        """Un-escaped bytes including the CRC (low byte first)."""
        if len(self.data) > MAX_DATA:
            raise ValueError(f"NSP data is at most {MAX_DATA} bytes, got {len(self.data)}")
        head = bytes([self.dst & 0xFF, self.src & 0xFF, self.mcf & 0xFF]) + self.data
        return head + struct.pack("<H", crc16(head))

    def encode(self) -> bytes:
        return slip_encode(self.body())

    @classmethod
    def parse(cls, body: bytes) -> "Packet":
        """From un-escaped bytes; raise :class:`NspFrameError`/:class:`NspCrcError`."""
        if len(body) < MIN_PACKET:
            raise NspFrameError(f"NSP frame of {len(body)} bytes (at least {MIN_PACKET})", body)
        if len(body) > MAX_PACKET:
            raise NspFrameError(f"NSP frame of {len(body)} bytes (at most {MAX_PACKET})", body)
        if crc16(body) != 0:
            got = body[-2] | (body[-1] << 8)
            raise NspCrcError(
                f"NSP CRC mismatch: frame says 0x{got:04X}, data gives 0x{crc16(body[:-2]):04X}", body)
        return cls(body[0], body[1], body[2], bytes(body[3:-2]))

    def describe(self) -> str:
        kind = "ACK" if self.ack else "NACK/request"
        return (f"{command_name(self.code)} 0x{self.src:02X}->0x{self.dst:02X} {kind} "
                f"data={self.data.hex(' ')}")


DecodedItem = Union[Packet, NspError]


class NspDecoder:
    """Incremental SLIP/NSP decoder.

    ``feed(chunk)`` returns a list, in stream order, of :class:`Packet` and
    :class:`NspError` instances (returned, never raised: the good frames after
    an error are kept).  Rules:

    - bytes before the first FEND after construction/``reset()`` are skipped
      (counted in ``skipped``), as docs/protocols.md section 1 says;
    - every FEND ends the current frame and starts the next (so a frame's
      closing FEND may be the next one's opening FEND); empty frames are ignored;
    - a bad escape, a frame shorter than 5 or longer than 260 bytes gives
      :class:`NspFrameError`, a bad CRC :class:`NspCrcError`;
    - a frame that grows past the longest legal escaped length is reported
      once and dropped up to the next FEND (line noise without FENDs cannot
      grow the buffer without bound).
    """

    MAX_ESCAPED = 2 * MAX_PACKET

    def __init__(self) -> None:
        self.reset()
        self.packets = 0
        self.crc_errors = 0
        self.frame_errors = 0
        self.skipped = 0

    def reset(self) -> None:
        """Forget any partial frame and hunt for the next FEND."""
        self._buf = bytearray()
        self._hunting = True
        self._overflow = False

    def feed(self, chunk: bytes) -> list[DecodedItem]:
        out: list[DecodedItem] = []
        chunk = bytes(chunk)
        pos = 0
        n = len(chunk)
        while pos < n:
            end = chunk.find(_FEND_B, pos)
            if end < 0:
                self._take(chunk[pos:], out)
                break
            self._take(chunk[pos:end], out)
            self._end_frame(out)
            pos = end + 1
        return out

    def _take(self, piece: bytes, out: list[DecodedItem]) -> None:
        if not piece:
            return
        if self._hunting:
            self.skipped += len(piece)
            return
        if self._overflow:
            return
        self._buf += piece
        if len(self._buf) > self.MAX_ESCAPED:
            self.frame_errors += 1
            out.append(NspFrameError(f"NSP frame longer than {self.MAX_ESCAPED} bytes: dropped",
                                     bytes(self._buf[:32])))
            self._buf = bytearray()
            self._overflow = True

    def _end_frame(self, out: list[DecodedItem]) -> None:
        if self._hunting:
            self._hunting = False
            return
        if self._overflow:
            self._overflow = False
            self._buf = bytearray()
            return
        body = bytes(self._buf)
        self._buf = bytearray()
        if not body:
            return
        try:
            out.append(Packet.parse(slip_unescape(body)))
            self.packets += 1
        except NspCrcError as exc:
            self.crc_errors += 1
            out.append(exc)
        except NspFrameError as exc:
            self.frame_errors += 1
            out.append(exc)


# --------------------------------------------------------------------------
# Application layer: INIT, go code, telemetry channels
# --------------------------------------------------------------------------

APP_START_ADDRESS = 0x00001000
INIT_FORMAT = "<I"

GO_CHANNEL = 0
GO_DEFAULT = 0x4F  # default operation; the go code reads back 0 when done
GO_DONE = 0

N_PIXELS = 256
IMAGE_PIECE = 100  # pixels per APP_TELEMETRY image reply (100 + 100 + 56)
IMAGE_PIXEL_FORMAT = "<H"


@dataclass(frozen=True)
class Channel:
    """One APP_TELEMETRY channel: payload struct format and field names."""

    number: int
    name: str
    fmt: str | None  # None for the image channels (read in pieces)
    fields: tuple[str, ...] = ()
    # True if APP_COMMAND [channel][payload] may write it (this project's
    # reading: the go command is "set channel 0"; settings on channel 1 are
    # written the same way - not in the public record, check with the ICD).
    writable: bool = False

    @property
    def size(self) -> int:
        return struct.calcsize(self.fmt) if self.fmt else 2 * N_PIXELS

    def unpack(self, payload: bytes) -> dict:
        if self.fmt is None:
            raise ValueError(f"channel {self.number} ({self.name}) is an image: read it in pieces")
        if len(payload) != self.size:
            raise NspFrameError(
                f"channel {self.number} ({self.name}): {len(payload)} bytes, expected {self.size}", payload)
        values = struct.unpack(self.fmt, payload)
        return _group(self.fields, values)

    def pack(self, **values) -> bytes:
        flat = []
        for name in self.fields:
            if name.endswith("]"):
                base, k = name[:-1].split("[")
                v = list(values[base])
                if len(v) != int(k):
                    raise ValueError(f"{base} needs {k} values, got {len(v)}")
                flat.extend(v)
            else:
                flat.append(values[name])
        return struct.pack(self.fmt, *flat)


def _group(fields: tuple[str, ...], values: tuple) -> dict:
    """Map struct values onto field names; a name ending in ``[k]`` takes k values."""
    out: dict = {}
    i = 0
    for name in fields:
        if name.endswith("]"):
            base, k = name[:-1].split("[")
            k = int(k)
            out[base] = tuple(values[i:i + k])
            i += k
        else:
            out[name] = values[i]
            i += 1
    return out


def _ch(number, name, fmt, fields, writable=False):
    return number, Channel(number, name, fmt, tuple(fields), writable)


CHANNELS: dict[int, Channel] = dict([
    _ch(0, "go_code", "<B", ["go_code"], writable=True),
    _ch(1, "exposure_settings", "<IIH", ["min_exposure", "max_exposure", "target_brightness"],
        writable=True),
    _ch(2, "brightness", "<HHII",
        ["min_brightness", "max_brightness", "integrated_brightness", "exposure"]),
    _ch(3, "raw_temperature", "<H", ["raw_temperature"]),
    _ch(4, "operating_image", None, []),
    _ch(5, "offline_image", None, []),
    _ch(6, "sun_vector", "<3fbb", ["sun_vector[3]", "fit_quality", "geometry_quality"]),
    _ch(7, "iterations", "<B", ["iterations"]),
    _ch(8, "processing_time", "<I", ["processing_time"]),
    _ch(9, "sun_vector_int", "<3hbb", ["sun_vector_int[3]", "fit_quality", "geometry_quality"]),
    _ch(13, "diagnostics", "<3H", ["diagnostics[3]"]),
    _ch(14, "temperature", "<f", ["temperature_c"]),
])

IMAGE_CHANNELS = (4, 5)
CH_SETTINGS = 1
CH_BRIGHTNESS = 2
CH_RAW_TEMPERATURE = 3
CH_IMAGE = 4
CH_OFFLINE_IMAGE = 5
CH_SUN_VECTOR = 6
CH_TEMPERATURE = 14

# Scale of the int16 sun vector of channel 9 (emulator's choice: unit = 32767).
SUN_VECTOR_INT_SCALE = 32767


def image_pieces(n_pixels: int = N_PIXELS, piece: int = IMAGE_PIECE) -> list[tuple[int, int]]:
    """``(first, count)`` of each image request: [(0,100), (100,100), (200,56)]."""
    return [(first, min(piece, n_pixels - first)) for first in range(0, n_pixels, piece)]


def telemetry_request(channel: int, first: int | None = None, count: int | None = None) -> bytes:
    if channel in IMAGE_CHANNELS:
        if first is None or count is None:
            raise ValueError("image channels need first pixel and count")
        return bytes([channel, first, count])
    return bytes([channel])


def go_command(code: int = GO_DEFAULT) -> bytes:
    return bytes([GO_CHANNEL, code])


def init_data(address: int = APP_START_ADDRESS) -> bytes:
    return struct.pack(INIT_FORMAT, address)


def pack_image_piece(channel: int, first: int, pixels) -> bytes:
    count = len(pixels)
    return bytes([channel, first, count]) + struct.pack(f"<{count}H", *[int(p) for p in pixels])


def unpack_image_piece(data: bytes, channel: int, first: int, count: int) -> tuple[int, ...]:
    """Pixels of an image reply ``[channel][first][count][count x u16]``; checks the header."""
    if len(data) < 3 or data[0] != channel or data[1] != first or data[2] != count:
        raise NspFrameError(f"image reply header {data[:3].hex(' ')} does not match "
                            f"channel {channel} first {first} count {count}", data)
    if len(data) != 3 + 2 * count:
        raise NspFrameError(f"image reply of {len(data)} bytes for {count} pixels", data)
    return struct.unpack(f"<{count}H", data[3:])


@dataclass
class TransferBudget:
    """Bytes on the wire for one capture, for the expected transfer time."""

    frames: list[tuple[str, int, int]] = field(default_factory=list)  # (what, request, reply)

    def add(self, what: str, request: Packet, reply: Packet) -> None:
        self.frames.append((what, len(request.encode()), len(reply.encode())))

    @property
    def total_bytes(self) -> int:
        return sum(a + b for _, a, b in self.frames)

    def seconds(self, baudrate: int, bits_per_byte: int = 10) -> float:
        return self.total_bytes * bits_per_byte / float(baudrate)
