"""NSP codec: CRC check values, the example frames of docs/protocols.md section 1, SLIP, the decoder."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import nsp
from drivers.nsp import (CHANNELS, Cmd, Mcf, NspCrcError, NspDecoder, NspError, NspFrameError,
                         Packet, crc16, crc16_bitwise, slip_encode, slip_escape, slip_unescape)


def h(text: str) -> bytes:
    return bytes.fromhex(text)


# ---------------------------------------------------------------- CRC

@pytest.mark.parametrize("crc", [crc16, crc16_bitwise])
def test_crc_check_values(crc):
    assert crc(b"123456789") == 0x6F91
    assert crc(b"CCITT-16") == 0x2364
    assert crc(b"123456789") != 0x29B1  # not CRC-16/CCITT-FALSE


@given(st.binary(max_size=300))
def test_crc_table_equals_bitwise_and_whole_packet_gives_zero(data):
    c = crc16(data)
    assert c == crc16_bitwise(data)
    assert crc16(data + struct.pack("<H", c)) == 0


# ---------------------------------------------------------------- example frames

EXAMPLES = [
    ("PING", Cmd.PING, b"", "C0 39 11 80 C2 2B C0"),
    ("INIT", Cmd.INIT, nsp.init_data(), "C0 39 11 81 00 10 00 00 E3 A6 C0"),
    ("go", Cmd.APP_COMMAND, nsp.go_command(), "C0 39 11 88 00 4F FA 1A C0"),
    ("tlm6", Cmd.APP_TELEMETRY, nsp.telemetry_request(6), "C0 39 11 87 06 0B CD C0"),
]


@pytest.mark.parametrize("name,code,data,wire", EXAMPLES, ids=[e[0] for e in EXAMPLES])
def test_protocol_example_frames(name, code, data, wire):
    pkt = Packet.request(0x39, 0x11, code, data)
    assert pkt.encode() == h(wire)
    (decoded,) = NspDecoder().feed(h(wire))
    assert decoded == pkt
    assert decoded.poll and not decoded.ack and decoded.code == code


def test_mcf_round_trip_and_reply():
    for b in range(256):
        assert Mcf.from_byte(b).to_byte() == b
    req = Packet(0x39, 0x11, 0x80 | 0x40 | Cmd.APP_TELEMETRY, b"\x06")
    rep = req.reply(b"\x06" + bytes(14))
    assert (rep.dst, rep.src, rep.code, rep.ack, rep.poll) == (0x11, 0x39, Cmd.APP_TELEMETRY, True, True)
    assert rep.mcf & nsp.MCF_RESERVED  # reserved bit echoed
    assert not req.reply(ack=False).ack


# ---------------------------------------------------------------- SLIP

def test_slip_escapes_exactly_as_specified():
    assert slip_escape(h("01 C0 02 DB 03")) == h("01 DB DC 02 DB DD 03")
    assert slip_escape(h("DB DC")) == h("DB DD DC")  # FESC escaped before FEND
    assert slip_encode(b"\xc0") == h("C0 DB DC C0")


@given(st.binary(max_size=600))
def test_slip_round_trip(payload):
    esc = slip_escape(payload)
    assert nsp.FEND not in esc
    assert slip_unescape(esc) == payload


@pytest.mark.parametrize("body", [h("01 DB 02"), h("01 DB"), h("DB DB DC")])
def test_bad_escape_is_frame_error(body):
    with pytest.raises(NspFrameError):
        slip_unescape(body)


def test_packet_with_escaped_bytes_in_data_and_crc():
    # find data whose CRC contains C0 or DB so the CRC bytes themselves are escaped
    for i in range(5000):
        data = struct.pack("<H", i) + b"\xc0\xdb"
        pkt = Packet(0x11, 0x39, 0xA7, data)
        body = pkt.body()
        if {body[-1], body[-2]} & {0xC0, 0xDB}:
            break
    else:  # pragma: no cover
        pytest.fail("no CRC with special bytes found")
    assert NspDecoder().feed(pkt.encode()) == [pkt]


# ---------------------------------------------------------------- decoder

def good(data=b"\x06", dst=0x11, src=0x39):
    return Packet(dst, src, 0xA7, data)


def test_decoder_byte_by_byte_and_shared_fend():
    a, b = good(b"\x01"), good(b"\x02\xc0")
    stream = a.encode() + b.encode()[1:]  # closing FEND of a opens b
    dec = NspDecoder()
    out = []
    for byte in stream:
        out += dec.feed(bytes([byte]))
    assert out == [a, b]


def test_decoder_skips_leading_noise_and_ignores_empty_frames():
    p = good()
    out = NspDecoder().feed(b"\x01\x02garbage" + b"\xc0\xc0\xc0" + p.encode() + b"\xc0\xc0")
    assert out == [p]


def test_decoder_reports_crc_error_then_keeps_next_frame():
    p = good(b"\x07")
    bad = bytearray(p.encode())
    bad[4] ^= 0x01
    out = NspDecoder().feed(bytes(bad) + p.encode())
    assert isinstance(out[0], NspCrcError) and out[1:] == [p]


def test_decoder_reports_bad_escape_and_short_frame_then_keeps_next():
    p = good()
    stream = h("C0 39 DB 01 02 03 04 05 C0") + h("C0 01 02 C0") + p.encode()
    out = NspDecoder().feed(stream)
    assert [type(x) for x in out] == [NspFrameError, NspFrameError, Packet]
    assert out[-1] == p


def test_decoder_drops_overlong_frame_once():
    p = good()
    dec = NspDecoder()
    out = dec.feed(b"\xc0" + b"\x55" * 2000)
    out += dec.feed(b"\x55" * 2000 + p.encode())
    assert [type(x) for x in out] == [NspFrameError, Packet]
    assert len(dec._buf) == 0


packets_st = st.builds(
    Packet,
    dst=st.integers(0, 255), src=st.integers(0, 255), mcf=st.integers(0, 255),
    data=st.binary(max_size=nsp.MAX_DATA),
)


@settings(max_examples=150, deadline=None)
@given(
    segments=st.lists(st.tuples(st.binary(max_size=80), packets_st), min_size=1, max_size=6),
    tail_noise=st.binary(max_size=40),
    cuts=st.lists(st.integers(0, 4000), max_size=12),
)
def test_decoder_property_noise_never_loses_following_frames(segments, tail_noise, cuts):
    """Noise (any bytes, FEND/FESC included) before each good frame: every good
    frame is still decoded, in order, and nothing but NspError/Packet comes out."""
    stream = b"".join(noise + pkt.encode() for noise, pkt in segments) + tail_noise
    dec = NspDecoder()
    out = []
    prev = 0
    for c in sorted(set(min(c, len(stream)) for c in cuts)) + [len(stream)]:
        out += dec.feed(stream[prev:c])  # any exception here fails the test
        prev = c
    assert all(isinstance(x, (Packet, NspError)) for x in out)
    got = iter([x for x in out if isinstance(x, Packet)])
    for _, pkt in segments:  # good frames form an ordered subsequence
        assert any(g == pkt for g in got), f"lost {pkt.describe()}"


# ---------------------------------------------------------------- tables

def test_channel_table_sizes_match_protocols():
    sizes = {0: 1, 1: 10, 2: 12, 3: 2, 4: 512, 5: 512, 6: 14, 7: 1, 8: 4, 9: 8, 13: 6, 14: 4}
    assert {n: c.size for n, c in CHANNELS.items()} == sizes


def test_channel_pack_unpack():
    ch = CHANNELS[6]
    payload = ch.pack(sun_vector=(0.0, 0.5, -0.75), fit_quality=3, geometry_quality=-2)
    assert ch.unpack(payload) == {"sun_vector": (0.0, 0.5, -0.75), "fit_quality": 3,
                                  "geometry_quality": -2}
    with pytest.raises(NspFrameError):
        ch.unpack(payload[:-1])


def test_image_pieces_and_piece_codec():
    assert nsp.image_pieces() == [(0, 100), (100, 100), (200, 56)]
    data = nsp.pack_image_piece(4, 200, list(range(56)))
    assert len(data) <= nsp.MAX_DATA
    assert nsp.unpack_image_piece(data, 4, 200, 56) == tuple(range(56))
    with pytest.raises(NspFrameError):
        nsp.unpack_image_piece(data, 4, 100, 56)
