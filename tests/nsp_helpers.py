"""Test helpers for NSP devices: an in-memory serial port that expects writes
and replies (PyMeasure's ``expected_protocol`` manner), and frame builders."""

from __future__ import annotations

import time

from drivers.nsp import Packet

SENSOR, HOST = 0x39, 0x11


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def req(code: int, data: bytes = b"") -> bytes:
    """A host->sensor request frame as the driver must send it."""
    return Packet.request(SENSOR, HOST, code, data).encode()


def ans(code: int, data: bytes = b"", ack: bool = True) -> bytes:
    """A sensor->host reply frame."""
    return Packet.request(SENSOR, HOST, code).reply(data, ack=ack).encode()


class FakeSerial:
    """Expect-this-write, reply-that.  ``pairs`` is a list of ``(sent,
    received)``: each write must equal the next ``sent``; its ``received``
    bytes (or None: no answer) become readable.  A read with nothing to read
    waits ``timeout`` like a real port and returns b""."""

    def __init__(self, pairs, port: str = "fake://ss330"):
        self.pairs = [(bytes(s), None if r is None else bytes(r)) for s, r in pairs]
        self.index = 0
        self.port = port
        self.timeout = 0.01
        self.is_open = True
        self._rx = bytearray()

    def write(self, data: bytes) -> int:
        assert self.index < len(self.pairs), f"unexpected write {bytes(data).hex(' ')}"
        sent, received = self.pairs[self.index]
        assert bytes(data) == sent, (f"write #{self.index}: expected {sent.hex(' ')}, "
                                     f"got {bytes(data).hex(' ')}")
        self.index += 1
        if received:
            self._rx += received
        return len(data)

    def read(self, size: int = 1) -> bytes:
        if not self._rx:
            time.sleep(self.timeout or 0)
            return b""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def close(self) -> None:
        self.is_open = False

    def assert_done(self) -> None:
        assert self.index == len(self.pairs), f"only {self.index} of {len(self.pairs)} writes made"
