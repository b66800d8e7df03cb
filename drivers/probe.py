"""Who answers at a port: the diagnosis behind a one-line port failure.

When a driver gets no reply or garbage at its port, ``probe`` asks the port
in each protocol the rig speaks (an NSP PING, an ESP301 ``VE?`` after a CR
that ends any partial line, a Modbus RTU read of station 1), first at the
configured baud rate and then at the standard rates of the device expected
there.  The answer turns "no reply" into "the SS-330 answers here: are the
stage and sensor ports swapped?" or "an ESP301 answers at 19200 baud, not
at the configured 9600".  The constants come from the codec modules.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

from drivers import esp301, nsp

STANDARD_BAUDS = {"esp301": (19200, 921600), "ss330": (115200,), "modbus": (9600, 19200, 38400, 115200)}
KIND_NAMES = {"esp301": "an ESP301 controller", "ss330": "an SS-330 sensor (NSP)", "modbus": "Modbus RTU drives"}


@dataclass(frozen=True)
class Found:
    kind: str  # "esp301", "ss330", "modbus"
    baudrate: int | None  # None: a socket (no baud rate)
    detail: str = ""

    def describe(self) -> str:
        at = f" at {self.baudrate} baud" if self.baudrate else ""
        return f"{KIND_NAMES[self.kind]} answers{at}" + (f" ({self.detail})" if self.detail else "")


def modbus_crc(data: bytes) -> int:
    """CRC-16/MODBUS (reflected 0xA001, init 0xFFFF), sent low byte first."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def _rtu_read(station: int, address: int, count: int) -> bytes:
    pdu = struct.pack(">BBHH", station, 3, address, count)
    return pdu + struct.pack("<H", modbus_crc(pdu))


def _read_for(ser, seconds: float) -> bytes:
    out = b""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        chunk = ser.read(max(1, ser.in_waiting or 1))
        if chunk:
            out += chunk
    return out


def _ask(ser, data: bytes, wait_s: float) -> bytes:
    ser.reset_input_buffer()
    ser.write(data)
    ser.flush()
    return _read_for(ser, wait_s)


def _try(ser, kinds, wait_s: float, address: int, host: int) -> tuple[str, str] | None:
    for kind in kinds:
        if kind == "ss330":
            raw = _ask(ser, nsp.Packet.request(address, host, nsp.Cmd.PING, b"").encode(), wait_s)
            for item in nsp.NspDecoder().feed(raw):
                if isinstance(item, nsp.Packet) and item.code == nsp.Cmd.PING:
                    return kind, f"PING: {item.data.decode('ascii', 'replace')[:40]!r}"
        elif kind == "esp301":
            raw = _ask(ser, ("\r" + esp301.render("version") + "\r").encode(), wait_s)
            if b"ESP30" in raw:
                line = next((l for l in raw.split(b"\n") if b"ESP30" in l), b"")
                return kind, f"VE?: {line.decode('ascii', 'replace').strip()[:40]!r}"
        elif kind == "modbus":
            raw = _ask(ser, _rtu_read(1, 0x007E, 2), wait_s)
            k = raw.find(b"\x01\x03\x04")
            if k >= 0 and len(raw) >= k + 9 and modbus_crc(raw[k:k + 7]) == struct.unpack("<H", raw[k + 7:k + 9])[0]:
                return kind, "station 1"
    return None


def probe(port: str, baudrate: int | None, expected: str, *, wait_s: float = 0.3,
          nsp_address: int = nsp.DEFAULT_SENSOR_ADDRESS,
          host_address: int = nsp.DEFAULT_HOST_ADDRESS) -> Found | None:
    """Who answers at ``port``; ``expected`` ("esp301", "ss330", "modbus") is the device that should."""
    import serial

    is_socket = "://" in port
    kinds = ["ss330", "esp301", "modbus"] if not is_socket else ["ss330", "esp301"]
    tries: list[tuple[int | None, list[str]]] = [(baudrate, kinds)]
    if not is_socket:
        tries += [(b, [expected]) for b in STANDARD_BAUDS.get(expected, ()) if b != baudrate]
    for baud, ks in tries:
        try:
            ser = serial.serial_for_url(port, baudrate=baud or 9600, timeout=0.05, write_timeout=wait_s)
        except (OSError, ValueError):
            return None
        try:
            hit = _try(ser, ks, wait_s, nsp_address, host_address)
        except (OSError, ValueError):
            hit = None
        finally:
            try:
                ser.close()
            except Exception:
                pass
        if hit:
            return Found(hit[0], None if is_socket else baud, hit[1])
    return None
