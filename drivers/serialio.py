"""Writing to a serial port (or pyserial's ``socket://``) with a timeout that only fires on a
stuck line.

pyserial's ``write`` checks its clock after every ``os.write`` (and ``send``): a thread that gets
the CPU back later than ``write_timeout`` after the last byte went out raises
``SerialTimeoutException`` for a write that completed.  On a loaded host that is a false "write
failed" (the device got the command: a move, a stop); pymodbus's serial client turns it into
``ConnectionException`` ("[Connection]") and closes the port.  ``write_all`` waits only while bytes
remain, so a late wake-up after the last byte is no timeout; a line that does not take the bytes
(hardware flow control held off, a port gone) still fails after ``timeout_s``.
"""

from __future__ import annotations

import os
import select
import time

import serial


def write_all(port, data: bytes, timeout_s: float | None) -> int:
    """Write every byte of ``data`` to ``port``; ``SerialTimeoutException`` if the line has not
    taken them all within ``timeout_s`` (None: wait as long as it takes).  Ports that are not a
    pyserial POSIX port or ``socket://`` (test doubles, rfc2217) use their own ``write``."""
    fd = getattr(port, "fd", None) if isinstance(port, serial.Serial) else None
    sock = getattr(port, "_socket", None) if fd is None else None
    if fd is None and sock is None:
        return port.write(data)
    if not port.is_open:
        raise serial.PortNotOpenError()
    view = memoryview(bytes(data))
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while view:
        try:
            n = os.write(fd, view) if fd is not None else sock.send(view)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            raise serial.SerialException(f"write failed: {exc}") from exc
        view = view[n:]
        if not view:
            break
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            raise serial.SerialTimeoutException("Write timeout")
        select.select([], [fd if fd is not None else sock], [], left)
    return len(data)
