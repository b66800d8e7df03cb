"""The SS-330 driver against the wire-level NSP emulator, over a pty and over TCP, with faults."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.nsp import Cmd, NspCrcError, NspNack
from drivers.sensor import SensorError, SensorGone, SensorSettings
from drivers.ss330 import SS330
from sim_backends.image_source import SimMeasurement, StandInPeaksSource
from sim_backends.link import PtyServer, TcpServer
from sim_backends.nsp_emulator import Faults, NspEmulator

ROOT = Path(__file__).resolve().parents[1]


class RampSource:
    """Every u16 byte value in the image, so 0xC0/0xDB travel escaped."""

    def __init__(self):
        self.count = 0

    def measure(self) -> SimMeasurement:
        self.count += 1
        img = ((np.arange(256) * 257 + self.count) & 0xFFFF).astype(np.uint16)
        return SimMeasurement(image=img, exposure=4321, temperature_c=-5.5,
                              sun_vector=(0.0, 0.6, -0.8), fit_quality=2, geometry_quality=3)


@pytest.fixture(params=["pty", "tcp"])
def link(request):
    servers = []

    def make(emu):
        srv = (PtyServer if request.param == "pty" else TcpServer)(emu).start()
        servers.append((srv, emu))
        return srv

    yield make
    for srv, emu in servers:
        srv.stop()
        emu.close()


@pytest.fixture
def pty():
    started = []

    def make(emu):
        srv = PtyServer(emu).start()
        started.append((srv, emu))
        return srv

    yield make
    for srv, emu in started:
        srv.stop()
        emu.close()


# Generous reply timeout where timeouts are not under test (a loaded CI box
# must not turn into spurious retries); TIMING where a fault costs a timeout.
FAST = dict(poll_first_s=0.03, timeout_s=2.0, retries=3)
TIMING = dict(poll_first_s=0.03, timeout_s=0.5, retries=3)


def test_ping_init_capture_over_link(link):
    src = RampSource()
    emu = NspEmulator(src, measurement_s=0.02)
    srv = link(emu)
    with SS330(srv.url, **FAST) as d:
        assert d.ping().startswith("SS-330 sim")
        d.init()
        for k in (1, 2):
            f = d.capture()
            assert src.count == k
            expected = ((np.arange(256) * 257 + k) & 0xFFFF).astype(np.uint16)
            assert np.array_equal(f.image, expected)
            assert (f.exposure, f.temperature_c, f.retries) == (4321, -5.5, 0)
            assert f.max_brightness == expected.max() and f.min_brightness == expected.min()
            assert f.integrated_brightness == int(expected.astype(np.int64).sum()) & 0xFFFFFFFF
            np.testing.assert_allclose(f.sun_vector, [0, 0.6, -0.8], rtol=1e-6)
            assert f.extras["capture_s"] >= 0.02


def test_standin_source_image_and_measurement_time(pty):
    emu = NspEmulator(StandInPeaksSource(seed=3), measurement_s=0.06)
    srv = pty(emu)
    with SS330(srv.url, poll_first_s=0.0, poll_interval_s=0.01, timeout_s=1.0) as d:
        f = d.capture()
    assert f.extras["polls"] >= 2  # the go code read 0x4F while measuring
    assert f.extras["capture_s"] >= 0.06
    peaks = sorted(np.argsort(f.image)[-40:])  # bright pixels sit around the 4 stand-in peaks
    for m in StandInPeaksSource().positions:
        assert min(abs(p - (m + 128)) for p in peaks) <= 1
    assert f.image.max() <= 4095


def test_all_telemetry_channels_and_offline_image(pty):
    emu = NspEmulator(RampSource())
    srv = pty(emu)
    with SS330(srv.url, **FAST) as d:
        d.capture()
        got = {ch: d.telemetry(ch)[0] for ch in (0, 1, 2, 3, 6, 7, 8, 9, 13, 14)}
        assert got[0] == {"go_code": 0}
        assert got[3]["raw_temperature"] == round((273.15 - 5.5) * 100)
        assert got[9]["sun_vector_int"] == (0, round(0.6 * 32767), round(-0.8 * 32767))
        assert got[8]["processing_time"] == 20000
        assert got[13]["diagnostics"][0] > 0
        assert got[14]["temperature_c"] == -5.5
        off, _ = d.read_image(channel=5)
        assert np.array_equal(off, emu._current.image)


def test_nacks(pty):
    srv = pty(NspEmulator())
    with SS330(srv.url, **FAST) as d:
        with pytest.raises(NspNack):
            d.transact(Cmd.APP_TELEMETRY, b"\x0a", what="channel 10")
        with pytest.raises(NspNack):
            d.transact(Cmd.APP_TELEMETRY, bytes([4, 200, 100]), what="pixels 200..299")
        with pytest.raises(NspNack):
            d.go(0x12)
        with pytest.raises(NspNack):
            d.init(0x2000)
        with pytest.raises(NspNack):
            d.transact(Cmd.PEEK, b"\x00\x00\x00\x00")
        assert d.retry_count == 0


def test_settings_round_trip(pty):
    emu = NspEmulator()
    srv = pty(emu)
    with SS330(srv.url, **FAST) as d:
        new = d.configure(max_exposure=2000, target_brightness=1234)
        assert new == SensorSettings(min_exposure=1, max_exposure=2000, target_brightness=1234)
        assert emu.settings == new


def test_other_address_is_ignored(pty):
    srv = pty(NspEmulator(address=0x40))
    with SS330(srv.url, timeout_s=0.1, retries=1) as d:
        with pytest.raises(SensorGone):
            d.ping()
    with SS330(srv.url, address=0x40, timeout_s=0.5) as d:
        assert d.ping()


# ---------------------------------------------------------------- faults

def test_fault_crc_retried(pty):
    emu = NspEmulator(RampSource())
    srv = pty(emu)
    with SS330(srv.url, **FAST) as d:
        emu.inject("crc", 2)
        f = d.capture()
    assert f.retries == 2 and d.stats["crc_errors"] == 2
    assert np.array_equal(f.image, emu._current.image)


def test_fault_dropped_frames_retried(pty):
    emu = NspEmulator(RampSource())
    srv = pty(emu)
    with SS330(srv.url, **TIMING) as d:
        emu.inject("drop", 1)
        f = d.capture()
    assert f.retries == 1 and d.stats["timeouts"] == 1
    assert emu.stats.injected["drop"] == 1


def test_fault_noise_between_frames_resynchronises(pty):
    emu = NspEmulator(RampSource(), faults=Faults(noise_p=1.0, noise_bytes=64, seed=7))
    srv = pty(emu)
    with SS330(srv.url, **FAST) as d:
        for _ in range(3):
            f = d.capture()
            assert np.array_equal(f.image, emu._current.image)
            assert f.retries == 0
    assert emu.stats.injected["noise"] == 3 * 8  # every reply of 3 captures
    assert d._decoder.skipped > 0 and d.stats["crc_errors"] + d.stats["frame_errors"] > 0


def test_fault_slow_reply_times_out_and_retries(pty):
    emu = NspEmulator(RampSource(), faults=Faults(slow_s=0.8))
    srv = pty(emu)
    with SS330(srv.url, **TIMING) as d:
        emu.inject("slow", 1)  # the go ACK comes after the driver's 0.5 s timeout
        f1 = d.capture()
        (late,) = emu._timers
        late.join(timeout=5)  # the late ACK is now on the line, unread
        assert not late.is_alive()
        f2 = d.capture()  # ... and must not confuse the next capture
    assert f1.retries == 1 and f2.retries == 0
    assert emu.stats.injected["slow"] == 1
    assert np.array_equal(f2.image, emu._current.image)


def test_random_faults_with_seed(pty):
    emu = NspEmulator(RampSource(), faults=Faults(crc_error_p=0.15, drop_p=0.05, noise_p=0.2, seed=11))
    srv = pty(emu)
    total = 0
    with SS330(srv.url, poll_first_s=0.03, timeout_s=0.15, retries=6) as d:
        for _ in range(6):
            f = d.capture()
            assert np.array_equal(f.image, emu._current.image)
            total += f.retries
    assert total > 0 and total == d.retry_count


def test_fault_persistent_crc_errors(pty):
    srv = pty(NspEmulator(faults=Faults(crc_error_p=1.0)))
    with SS330(srv.url, timeout_s=0.2, retries=2) as d:
        with pytest.raises(NspCrcError, match=r"/dev/pts/\d+.*PING.*3 attempts"):
            d.ping()


def test_fault_stops_after_n_replies(link):
    emu = NspEmulator(faults=Faults(stop_after=3))
    srv = link(emu)
    with SS330(srv.url, timeout_s=0.3, retries=2) as d:
        for _ in range(3):
            d.ping()
        with pytest.raises(SensorGone) as ei:
            d.capture()
    msg = str(ei.value)
    assert srv.url in msg and "go 0x4F" in msg and "3 attempts" in msg


def test_fault_stop_answering_on_command_and_resume(pty):
    emu = NspEmulator()
    srv = pty(emu)
    with SS330(srv.url, timeout_s=0.3, retries=1) as d:
        d.ping()
        emu.stop_answering()
        with pytest.raises(SensorGone, match="PING"):
            d.ping()
        emu.resume()
        assert d.ping().startswith("SS-330")


def test_port_that_goes_away_is_sensor_gone(pty):
    emu = NspEmulator()
    srv = pty(emu)
    with SS330(srv.url, timeout_s=1.0, retries=1) as d:
        d.ping()
        srv.stop()
        with pytest.raises(SensorGone, match="PING"):
            d.ping()


def test_missing_port_is_a_sensor_error():
    with pytest.raises(SensorError, match="/dev/nonexistent-ss330"):
        SS330("/dev/nonexistent-ss330").ping()


def test_driver_does_not_busy_wait(pty):
    """CPU time of a capture that waits 0.3 s for the sensor stays far below 0.3 s."""
    srv = pty(NspEmulator(measurement_s=0.3))
    with SS330(srv.url, poll_first_s=0.25, poll_interval_s=0.01, timeout_s=1.0) as d:
        d.ping()
        c0, t0 = time.process_time(), time.monotonic()
        d.capture()
        cpu, wall = time.process_time() - c0, time.monotonic() - t0
    assert wall >= 0.3
    assert cpu < 0.5 * wall  # the emulator thread's CPU is included


# ---------------------------------------------------------------- CLI

def _first_line(proc, timeout=20.0) -> str:
    buf = b""
    deadline = time.monotonic() + timeout
    fd = proc.stdout.fileno()
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0 or proc.poll() is not None:
            raise AssertionError(f"no first line from emulator: {buf!r} {proc.stderr.read()!r}")
        r, _, _ = select.select([fd], [], [], left)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                continue
            buf += chunk
    return buf.split(b"\n", 1)[0].decode()


@pytest.mark.parametrize("transport", [["--tcp", "127.0.0.1:0"], ["--pty"]])
def test_cli_emulator_prints_url_first_and_serves(transport):
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "ss330", *transport],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        url = _first_line(proc)
        assert url.startswith("socket://127.0.0.1:") if transport[0] == "--tcp" else url.startswith("/dev/")
        with SS330(url, poll_first_s=0.03, timeout_s=3.0) as d:
            assert d.ping().startswith("SS-330 sim")
            f = d.capture()
        assert f.image.shape == (256,) and f.image.max() > 1000 and f.retries == 0
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:  # pragma: no cover
            proc.kill()
            proc.wait()
    assert proc.returncode == 0


def test_cli_emulator_replies_take_the_line_time_of_its_baud_rate():
    # `sail-rig emulate ss330` answered at once whatever --baudrate said; the sensor's serial line takes
    # 10 bits a byte, so a capture at 9600 baud needs at least its image's 512 bytes of line time.
    import time as _time

    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "ss330", "--tcp", "127.0.0.1:0",
                             "--baudrate", "9600"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        url = _first_line(proc)
        with SS330(url, poll_first_s=0.03, timeout_s=5.0) as d:
            t0 = _time.monotonic()
            f = d.capture()
            elapsed = _time.monotonic() - t0
        assert f.image.shape == (256,)
        assert elapsed >= 10 * 512 / 9600, elapsed  # a lower bound only: a loaded machine is slower still
    finally:
        proc.terminate()
        proc.wait(timeout=10)
