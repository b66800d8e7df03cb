"""Byte-stream servers for the wire-level emulators: a pseudo-terminal or TCP on loopback.

An emulator is a ``StreamDevice``: it is handed every chunk of bytes that
arrives and a ``reply`` callable that sends bytes back (thread-safe, so a
device may answer later from a timer, as a slow instrument does).  The same
device object can be served on a pty (``PtyServer``: the driver opens
``server.url``, a ``/dev/pts/N`` path) or on TCP (``TcpServer``: the driver
opens ``socket://127.0.0.1:PORT`` through ``serial.serial_for_url``).

``PtyServer(device, baudrate=19200)`` also models the line's baud rate: a pty
does not pace bytes, but the client's termios speed is visible from the
master end, so when the client opened the port at another rate the device
gets what a UART at the wrong rate delivers (junk bytes, never a line end or
a frame delimiter) and the client gets junk back.
"""

from __future__ import annotations

import os
import select
import socket
import termios
import threading
import tty
from typing import Callable, Protocol

Reply = Callable[[bytes], None]


class StreamDevice(Protocol):
    def on_bytes(self, data: bytes, reply: Reply) -> None:
        """Consume received bytes; send any answer with ``reply``."""

    def on_disconnect(self) -> None:
        """The peer went away (TCP); reset any partial input."""


class _Server:
    url: str

    def __init__(self, device: StreamDevice):
        self.device = device
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wlock = threading.Lock()

    def start(self) -> "_Server":
        self._thread = threading.Thread(target=self._serve, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def _serve(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def _close(self) -> None:
        pass

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def wrong_baud_junk(data: bytes) -> bytes:
    """What a UART set to another baud rate makes of ``data``: bytes 0xE0..0xEF (framing junk;
    never CR, LF, a SLIP FEND/FESC or printable ASCII), one per byte received."""
    return bytes(0xE0 | (b & 0x0F) for b in data)


class PtyServer(_Server):
    """Serve a device on the master end of a new pseudo-terminal (raw, 8N1).

    ``baudrate``: the device's line speed; a client that opened the pty at another speed
    talks junk both ways (None: any speed works, as the pty itself does)."""

    def __init__(self, device: StreamDevice, baudrate: int | None = None):
        super().__init__(device)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        # Keep the slave open ourselves: reads on the master raise EIO once the
        # last slave descriptor closes (a driver that reconnects would break).
        self.url = os.ttyname(self._slave)
        self.baudrate = baudrate
        self._speed = getattr(termios, f"B{baudrate}", None) if baudrate else None

    def baud_mismatch(self) -> bool:
        """The client's termios speed differs from the device's (a wrong ``baudrate`` in its config)."""
        if self._speed is None:
            return False
        try:
            attrs = termios.tcgetattr(self._master)
        except termios.error:
            return False
        return attrs[5] != self._speed

    def _write(self, data: bytes) -> None:
        if self.baud_mismatch():
            data = wrong_baud_junk(data)
        with self._wlock:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(self._master, view)
                except OSError:
                    return
                view = view[n:]

    def _serve(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.05)
            if not r:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                continue
            if data:
                if self.baud_mismatch():
                    data = wrong_baud_junk(data)
                self.device.on_bytes(data, self._write)

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpServer(_Server):
    """Serve a device on TCP (one client at a time); open ``socket://HOST:PORT``."""

    def __init__(self, device: StreamDevice, host: str = "127.0.0.1", port: int = 0):
        super().__init__(device)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(1)
        self.host, self.port = self._sock.getsockname()[:2]
        self.url = f"socket://{self.host}:{self.port}"
        self._conn: socket.socket | None = None

    def _write(self, data: bytes) -> None:
        with self._wlock:
            conn = self._conn
            if conn is None:
                return
            try:
                conn.sendall(data)
            except OSError:
                pass

    def _serve(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self._sock], [], [], 0.05)
            if not r:
                continue
            try:
                conn, _ = self._sock.accept()
            except OSError:
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conn = conn
            try:
                while not self._stop.is_set():
                    r, _, _ = select.select([conn], [], [], 0.05)
                    if not r:
                        continue
                    try:
                        data = conn.recv(4096)
                    except OSError:
                        data = b""
                    if not data:
                        break
                    self.device.on_bytes(data, self._write)
            finally:
                with self._wlock:
                    self._conn = None
                conn.close()
                self.device.on_disconnect()

    def _close(self) -> None:
        self._sock.close()


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)
