"""Test doubles for the stage tests: a scripted serial port and an in-process ESP301 loopback."""

from __future__ import annotations

import collections
import os
import threading
import time

from sim_backends.esp301_emulator import Esp301Emulator
from sim_backends.motion import MotionModel, SimClock


class ScriptedPort:
    """A tiny in-memory serial port: expect this write, reply that.  A read with nothing queued
    returns what there is (as a pyserial read does at its timeout)."""

    def __init__(self, script):
        self.script = collections.deque((s.encode() if isinstance(s, str) else s,
                                         r.encode() if isinstance(r, str) else r) for s, r in script)
        self.rx = bytearray()
        self.sent: list[bytes] = []

    def write(self, data: bytes) -> int:
        self.sent.append(bytes(data))
        assert self.script, f"unexpected write {data!r}"
        expect, reply = self.script.popleft()
        assert data == expect, f"sent {data!r}, expected {expect!r}"
        self.rx += reply
        return len(data)

    def flush(self) -> None:
        pass

    def read_until(self, term: bytes = b"\n") -> bytes:
        k = self.rx.find(term)
        if k < 0:
            out, self.rx = bytes(self.rx), bytearray()
            return out
        out = bytes(self.rx[:k + len(term)])
        del self.rx[:k + len(term)]
        return out

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        pass

    def done(self) -> bool:
        return not self.script


class LoopbackPort:
    """A serial port wired straight to an in-process ESP301 emulator (no threads, no pty)."""

    def __init__(self, emulator: Esp301Emulator | None = None):
        self.emu = emulator or Esp301Emulator(MotionModel(clock=SimClock()))
        self.rx = bytearray()
        self.lock = threading.Lock()

    def write(self, data: bytes) -> int:
        with self.lock:
            self.emu.on_bytes(bytes(data), self._reply)
        return len(data)

    def _reply(self, data: bytes) -> None:
        self.rx += data

    def flush(self) -> None:
        pass

    def read_until(self, term: bytes = b"\n") -> bytes:
        with self.lock:
            k = self.rx.find(term)
            if k < 0:
                out, self.rx[:] = bytes(self.rx), b""
                return out
            out = bytes(self.rx[:k + len(term)])
            del self.rx[:k + len(term)]
            return out

    def reset_input_buffer(self) -> None:
        with self.lock:
            self.rx.clear()

    def close(self) -> None:
        pass


class LateOs:
    """``os`` whose ``write`` returns 0.2 s after the bytes went out: the thread got the CPU back late."""

    def __getattr__(self, name):
        return getattr(os, name)

    @staticmethod
    def write(fd, data):
        n = os.write(fd, data)
        time.sleep(0.2)
        return n
