"""In-process simulated sensors, the image-source protocol and the stand-in source."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sensor import Frame, SensorSettings, SunSensor
from sim_backends.image_source import ImageSource, SimMeasurement, StandInPeaksSource
from sim_backends.nsp_emulator import NspEmulator
from sim_backends.sim_sensor import ManualClock, MockSensor, SimSensor


def test_standin_source_is_12_bit_with_four_peaks():
    src = StandInPeaksSource(seed=1)
    assert isinstance(src, ImageSource)
    m = src.measure()
    assert m.image.dtype == np.uint16 and m.image.shape == (256,)
    assert m.image.max() <= 4095 and m.min_brightness == m.image.min()
    assert m.integrated_brightness == int(m.image.sum(dtype=np.int64))
    for pos in src.positions:
        i = int(round(pos)) + 128
        assert m.image[i] > 2000 > m.image[(i + 10) % 256]
    assert not np.array_equal(m.image, src.measure().image)  # noise differs per measurement
    assert np.array_equal(StandInPeaksSource(seed=5).measure().image,
                          StandInPeaksSource(seed=5).measure().image)


def test_sim_measurement_validates_and_quantises():
    with pytest.raises(ValueError):
        SimMeasurement(image=np.zeros(255))
    m = SimMeasurement(image=np.full(256, 70000.4))
    assert m.image.dtype == np.uint16 and m.image.max() == 0xFFFF


def test_sim_sensor_takes_measurement_and_transfer_time_on_its_clock():
    clock = ManualClock(start=1_900_000_000.0)
    s = SimSensor(StandInPeaksSource(seed=2), measurement_s=0.02, transfer_s=0.06, clock=clock)
    assert isinstance(s, SunSensor)
    f = s.capture()
    assert isinstance(f, Frame)
    assert f.timestamp == 1_900_000_000.0
    assert clock.now() == pytest.approx(1_900_000_000.08)
    assert f.extras["capture_s"] == pytest.approx(0.08)
    assert f.image.max() > 2000 and f.retries == 0 and f.temperature_c == 21.5
    np.testing.assert_allclose(f.sun_vector, [0, 0, -1])
    assert s.identify().startswith("SS-330 sim")


def test_sim_sensor_uses_injected_source():
    class Flat:
        def measure(self):
            return SimMeasurement(image=np.full(256, 7), exposure=9, temperature_c=30.0)

    f = SimSensor(Flat(), clock=ManualClock()).capture()
    assert (f.image == 7).all() and f.exposure == 9 and f.integrated_brightness == 7 * 256
    assert f.sun_vector is None


def test_mock_sensor_is_instant_and_settings_validate():
    m = MockSensor()
    assert isinstance(m, SunSensor)
    f = m.capture()
    assert f.image.shape == (256,) and m.captures == 1
    assert m.configure(target_brightness=100) == SensorSettings(target_brightness=100)
    with pytest.raises(ValueError):
        m.configure(min_exposure=10, max_exposure=5)
    with pytest.raises(ValueError):
        m.configure(gain=1)


def test_frame_validates_image():
    with pytest.raises(ValueError):
        Frame(image=np.zeros((2, 256)))
    f = Frame(image=np.arange(256))
    assert f.image.dtype == np.uint16
    with pytest.raises(ValueError):
        Frame(image=np.full(256, -1))


def test_emulator_protocol_level_go_code_timing():
    """The emulator alone (no driver): go code 0x4F until the measurement time is up."""
    from drivers import nsp
    from drivers.nsp import Cmd, NspDecoder, Packet

    emu = NspEmulator(measurement_s=10.0)
    out = []
    dec = NspDecoder()

    def send(code, data):
        emu.on_bytes(Packet.request(0x39, 0x11, code, data).encode(), lambda b: out.extend(dec.feed(b)))
        return out[-1]

    assert send(Cmd.APP_COMMAND, nsp.go_command()).ack
    assert send(Cmd.APP_TELEMETRY, b"\x00").data == b"\x00\x4f"
    emu._t_done = 0.0  # time is up
    assert send(Cmd.APP_TELEMETRY, b"\x00").data == b"\x00\x00"
    r = send(Cmd.APP_TELEMETRY, bytes([4, 0, 100]))
    assert r.data[:3] == bytes([4, 0, 100]) and len(r.data) == 203
    # no reply when the poll bit is clear
    n = len(out)
    emu.on_bytes(Packet.request(0x39, 0x11, Cmd.PING, poll=False).encode(), lambda b: out.extend(dec.feed(b)))
    assert len(out) == n


def test_cli_fault_flags_reach_the_emulator():
    from sail_rig.cli import build_parser
    from sim_backends.nsp_emulator import from_args

    args = build_parser().parse_args(
        ["emulate", "ss330", "--tcp", "127.0.0.1:0", "--crc-error-p", "0.5", "--drop-p", "0.1",
         "--noise-p", "0.2", "--noise-bytes", "3", "--slow-p", "0.05", "--slow-s", "6",
         "--stop-after", "7", "--seed", "2", "--measurement-ms", "50", "--address", "0x3a"])
    emu = from_args(args)
    f = emu.faults
    assert (f.crc_error_p, f.drop_p, f.noise_p, f.noise_bytes, f.slow_p, f.slow_s, f.stop_after, f.seed) == (
        0.5, 0.1, 0.2, 3, 0.05, 6.0, 7, 2)
    assert emu.measurement_s == 0.05 and emu.address == 0x3A
