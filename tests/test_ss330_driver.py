"""SS-330 driver against an in-memory fake port: (sent, received) tables."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from drivers import nsp
from drivers.nsp import Cmd, NspCrcError, NspNack
from drivers.sensor import Frame, SensorGone, SensorSettings, SensorTimeout, SunSensor
from drivers.ss330 import SS330
from nsp_helpers import FakeSerial, ans, h, req

TLM, CMD = Cmd.APP_TELEMETRY, Cmd.APP_COMMAND


def driver(pairs, **kw):
    fake = FakeSerial(pairs)
    sleeps = []
    kw.setdefault("timeout_s", 0.05)
    d = SS330(serial_port=fake, sleep=sleeps.append, **kw)
    return d, fake, sleeps


def tlm(ch: int, payload: bytes) -> bytes:
    return ans(TLM, bytes([ch]) + payload)


def image_pairs(img):
    out = []
    for first, count in [(0, 100), (100, 100), (200, 56)]:
        head = bytes([4, first, count])
        out.append((req(TLM, head), ans(TLM, head + struct.pack(f"<{count}H", *img[first:first + count]))))
    return out


def capture_pairs(img, go_polls=(0x4F, 0x00)):
    pairs = [(h("C0 39 11 88 00 4F FA 1A C0"), ans(CMD))]
    pairs += [(req(TLM, b"\x00"), tlm(0, bytes([g]))) for g in go_polls]
    pairs += [
        (req(TLM, b"\x02"), tlm(2, struct.pack("<HHII", 55, 4000, 123456, 777))),
        (req(TLM, b"\x0e"), tlm(14, struct.pack("<f", 23.25))),
        (h("C0 39 11 87 06 0B CD C0"), tlm(6, struct.pack("<3fbb", 0.6, 0.0, -0.8, 7, 9))),
    ]
    return pairs + image_pairs(img)


# Image with every byte value, 0xC0 and 0xDB included (they travel escaped).
RAMP = (np.arange(256) * 257).astype(np.uint16)


def test_ping_init_go_are_the_protocol_example_frames():
    d, fake, _ = driver([
        (h("C0 39 11 80 C2 2B C0"), ans(Cmd.PING, b"SS-330 sim 1.0")),
        (h("C0 39 11 81 00 10 00 00 E3 A6 C0"), ans(Cmd.INIT)),
        (h("C0 39 11 88 00 4F FA 1A C0"), ans(CMD)),
    ])
    assert d.ping() == "SS-330 sim 1.0"
    d.init()
    assert d.go() == 0
    fake.assert_done()


def test_capture_table():
    d, fake, sleeps = driver(capture_pairs(RAMP), poll_first_s=0.1, poll_interval_s=0.02)
    f = d.capture()
    fake.assert_done()
    assert isinstance(f, Frame)
    assert f.image.dtype == np.uint16 and np.array_equal(f.image, RAMP)
    assert (f.min_brightness, f.max_brightness, f.integrated_brightness, f.exposure) == (55, 4000, 123456, 777)
    assert f.temperature_c == 23.25
    np.testing.assert_allclose(f.sun_vector, [0.6, 0.0, -0.8], rtol=1e-6)
    assert f.extras["fit_quality"] == 7 and f.extras["geometry_quality"] == 9
    assert f.extras["polls"] == 2 and f.retries == 0
    assert f.timestamp > 1.6e9
    # first poll about 100 ms after the go, then the poll interval
    assert 0.05 < sleeps[0] <= 0.1 and sleeps[1:] == [0.02]


def test_no_sun_vector_when_sensor_reports_none():
    pairs = capture_pairs(RAMP, go_polls=(0,))
    pairs[4] = (pairs[4][0], tlm(6, struct.pack("<3fbb", 0, 0, 0, -1, -1)))
    d, fake, _ = driver(pairs)
    assert d.capture().sun_vector is None


def test_crc_error_is_retried_and_counted():
    good = tlm(6, struct.pack("<3fbb", 0, 0, -1, 1, 1))
    bad = bytearray(good)
    bad[-2] ^= 0x01
    d, fake, _ = driver([(req(TLM, b"\x06"), bytes(bad)), (req(TLM, b"\x06"), good)])
    v, retries = d.telemetry(6)
    assert retries == 1 and v["sun_vector"] == (0.0, 0.0, -1.0)
    assert d.stats["crc_errors"] == 1
    fake.assert_done()


def test_capture_counts_retries_of_all_its_requests():
    pairs = capture_pairs(RAMP, go_polls=(0,))
    go = pairs[0]
    pairs = [(go[0], None)] + pairs  # go unanswered once
    piece = pairs[-1]
    bad = bytearray(piece[1])
    bad[10] ^= 0xFF
    pairs.insert(len(pairs) - 1, (piece[0], bytes(bad)))  # last image piece corrupted once
    d, fake, _ = driver(pairs)
    f = d.capture()
    fake.assert_done()
    assert f.retries == 2 and np.array_equal(f.image, RAMP)


def test_noise_before_reply_needs_no_retry():
    noise = h("13 C0 55 DB 01 C0 C0 7E")
    d, fake, _ = driver([(req(Cmd.PING), noise + ans(Cmd.PING, b"SS-330"))])
    assert d.ping() == "SS-330"


def test_stale_and_foreign_replies_are_ignored():
    img = RAMP
    pairs = image_pairs(img)
    stale = ans(TLM, bytes([4, 0, 100]) + bytes(200))  # piece 0 again
    foreign = nsp.Packet(0x22, 0x39, 0xA7, b"\x04\x64\x64").encode()
    pairs[1] = (pairs[1][0], stale + foreign + pairs[1][1])
    d, fake, _ = driver(pairs)
    out, retries = d.read_image()
    assert np.array_equal(out, img) and retries == 0
    assert d.stats["stale"] == 2


def test_nack_raises_without_retry():
    d, fake, _ = driver([(req(TLM, b"\x0a"), ans(TLM, b"", ack=False))], retries=3)
    with pytest.raises(NspNack, match="fake://ss330"):
        d.transact(TLM, b"\x0a", what="channel 10")
    fake.assert_done()


def test_sensor_gone_names_port_and_request():
    r = req(TLM, bytes([4, 100, 100]))
    d, fake, _ = driver([(r, None)] * 3, retries=2, timeout_s=0.03)
    with pytest.raises(SensorGone) as ei:
        d.transact(TLM, bytes([4, 100, 100]), what="image channel 4 pixels 100..199")
    msg = str(ei.value)
    assert "fake://ss330" in msg and "pixels 100..199" in msg and "3 attempts" in msg
    assert isinstance(ei.value, TimeoutError)
    fake.assert_done()


def test_persistent_crc_errors_raise_crc_error():
    bad = bytearray(ans(Cmd.PING, b"x"))
    bad[3] ^= 0x01
    d, fake, _ = driver([(req(Cmd.PING), bytes(bad))] * 2, retries=1)
    with pytest.raises(NspCrcError, match="fake://ss330.*PING"):
        d.ping()


def test_measurement_that_never_finishes_times_out():
    pairs = [(req(CMD, b"\x00\x4f"), ans(CMD))] + [(req(TLM, b"\x00"), tlm(0, b"\x4f"))] * 4
    d, fake, _ = driver(pairs, poll_first_s=0.0, poll_interval_s=0.01, go_timeout_s=0.0)
    with pytest.raises(SensorTimeout, match="not done"):
        d.capture()


def test_settings_read_and_configure():
    s = struct.pack("<IIH", 10, 5000, 3000)
    s2 = struct.pack("<IIH", 10, 5000, 2500)
    d, fake, _ = driver([
        (req(TLM, b"\x01"), tlm(1, s)),
        (req(TLM, b"\x01"), tlm(1, s)),
        (req(CMD, b"\x01" + s2), ans(CMD)),
        (req(TLM, b"\x01"), tlm(1, s2)),
    ])
    assert d.read_settings() == SensorSettings(10, 5000, 3000)
    assert d.configure(target_brightness=2500) == SensorSettings(10, 5000, 2500)
    with pytest.raises(ValueError):
        d.configure(gain=3)
    fake.assert_done()


def test_expected_transfer_time_at_115200():
    d = SS330("/dev/null", baudrate=115200)
    # go 9+7, poll 8+9, ch2 8+20, ch14 8+12, ch6 8+22, image 3 x 10 + 210+210+122 bytes
    assert 683 <= d.transfer_budget().total_bytes <= 683 + 2 * 16
    assert d.expected_transfer_s == pytest.approx(d.transfer_budget().total_bytes * 10 / 115200)
    assert 0.059 <= d.expected_transfer_s <= 0.062
    assert SS330("/dev/null", baudrate=921600).expected_transfer_s < 0.008


def test_from_config_reads_sensor_config_attributes():
    cfg = SimpleNamespace(driver="ss330", port="socket://127.0.0.1:1", baudrate=57600, address=0x3A,
                          host_address=0x12, timeout_s=1.5, retries=5)
    d = SS330.from_config(cfg)
    assert (d.port, d.baudrate, d.address, d.host_address, d.timeout_s, d.retries) == (
        "socket://127.0.0.1:1", 57600, 0x3A, 0x12, 1.5, 5)
    assert d.poll.first_s == 0.1 and d.poll.interval_s == 0.01 and d.poll.give_up_s == 5.0
    assert isinstance(d, SunSensor)


def test_addresses_from_constructor_go_on_the_wire():
    p = nsp.Packet.request(0x3A, 0x12, Cmd.PING).encode()
    r = nsp.Packet.request(0x3A, 0x12, Cmd.PING).reply(b"id").encode()
    d, fake, _ = driver([(p, r)], address=0x3A, host_address=0x12)
    assert d.ping() == "id"


def test_poll_interval_below_10ms_rejected():
    with pytest.raises(ValueError):
        SS330("/dev/null", poll_interval_s=0.005)
