"""drivers.serialio.write_all: a write timeout that fires only on a stuck line, never on a thread
that wakes late after the last byte went out (pyserial's own write does: the [Connection] flake of
the AZ pty tests and a false "write failed" of the ESP301 under load)."""

import os
import socket
import time
import tty

import pytest
import serial

from drivers import serialio
from drivers.serialio import write_all
from stage_fakes import LateOs


@pytest.fixture
def pty_port():
    master, slave = os.openpty()
    tty.setraw(slave)
    port = serial.Serial(os.ttyname(slave), timeout=0.1, write_timeout=0.1)
    yield master, port
    port.close()
    os.close(slave)
    os.close(master)


def test_late_wake_up_after_the_last_byte_is_not_a_timeout(pty_port, monkeypatch):
    import serial.serialposix

    master, port = pty_port
    monkeypatch.setattr(serial.serialposix, "os", LateOs())  # the cause: pyserial fails this write...
    with pytest.raises(serial.SerialTimeoutException):
        port.write(b"1PA1.0000;TB?\r")
    assert os.read(master, 100) == b"1PA1.0000;TB?\r"  # ...which the device did get
    monkeypatch.setattr(serialio, "os", LateOs())
    assert write_all(port, b"1PA2.0000;TB?\r", 0.1) == 14
    assert os.read(master, 100) == b"1PA2.0000;TB?\r"


def test_a_line_that_does_not_take_the_bytes_times_out(pty_port):
    master, port = pty_port  # nobody reads the master: the pty's buffer fills and stays full
    t0 = time.monotonic()
    with pytest.raises(serial.SerialTimeoutException):
        write_all(port, b"x" * (1 << 20), 0.2)
    assert 0.2 <= time.monotonic() - t0 < 5


def test_socket_url_and_a_closed_port():
    srv = socket.create_server(("127.0.0.1", 0))
    port = serial.serial_for_url(f"socket://127.0.0.1:{srv.getsockname()[1]}", timeout=0.1, write_timeout=0.1)
    conn, _ = srv.accept()
    try:
        assert write_all(port, b"VE?\r", 0.1) == 4
        conn.settimeout(2)
        assert conn.recv(10) == b"VE?\r"
    finally:
        port.close()
        conn.close()
        srv.close()
    with pytest.raises(serial.SerialException):
        write_all(port, b"VE?\r", 0.1)


def test_other_ports_use_their_own_write():
    class Fake:
        def __init__(self):
            self.got = b""

        def write(self, data):
            self.got += data
            return len(data)

    f = Fake()
    assert write_all(f, b"abc", 0.1) == 3 and f.got == b"abc"
