"""AZ Modbus driver: (sent, received) table tests against a scripted client, end to end against the
pymodbus emulator (RTU over a pty at 8N1, TCP on 127.0.0.1), and every fault."""

import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from drivers import azmodbus as az
from drivers.azmodbus import AzModbusStage
from drivers.errors import AxisError, DeviceTimeout, LimitError, MotionTimeout, MoveCancelled, NotReadyError
from drivers.stage import AxisLimits, MotionSettings
from sim_backends.modbus_emulator import AzEmulator
from sim_backends.motion import AxisParams, FaultKind, MotionModel, RealClock

ROOT = Path(__file__).resolve().parents[1]


class _RR:
    def __init__(self, registers=None, error=False):
        self.registers = registers or []
        self._error = error

    def isError(self):
        return self._error


class ScriptedClient:
    """Expect this request, answer that: ("r", station, address, count) -> registers,
    ("w", station, address, values) -> None; an exception instance is raised instead."""

    def __init__(self, script):
        self.script = deque(script)
        self.sent = []

    def connect(self):
        return True

    def close(self):
        pass

    def _next(self, req):
        self.sent.append(req)
        assert self.script, f"unexpected request {req}"
        expect, reply = self.script.popleft()
        assert req == expect, f"sent {req}, expected {expect}"
        if isinstance(reply, Exception):
            raise reply
        return reply

    def read_holding_registers(self, address, *, count=1, device_id=1):
        r = self._next(("r", device_id, address, count))
        return _RR(r)

    def write_registers(self, address, values, *, device_id=1):
        self._next(("w", device_id, address, list(values)))
        return _RR()

    def write_register(self, address, value, *, device_id=1):
        self._next(("w", device_id, address, [value]))
        return _RR()


POS0 = ([(("r", s, 0xCC, 2), [0, 0]) for s in (1, 2, 3)]  # initial commanded position read
        + [(("r", s, 0x7D, 1), [0]) for s in (1, 2, 3)])  # and the FREE level each drive holds
READY = az.OUT_READY


def status(word, alarm=0):
    """The reply to a read of 0x7E..0x81: status pair, present alarm pair."""
    return [0, word] + az.to_words(alarm)


def make(script, **kw):
    client = ScriptedClient(POS0 + list(script))
    kw.setdefault("timeout_s", 0.01)
    st = AzModbusStage(client, steps_per_deg=(100, 200, 50), **kw)
    return st, client


def test_words_are_big_endian_upper_first():
    assert az.to_words(-1) == [0xFFFF, 0xFFFF]
    assert az.to_words(0x12345678) == [0x1234, 0x5678]
    assert az.from_words([0xFFFF, 0xFFFE]) == -2


TABLE = [
    (lambda s: s.actual_deg(),
     [(("r", 1, 0xCC, 2), [0, 1000]), (("r", 2, 0xCC, 2), [0xFFFF, 0xFC18]), (("r", 3, 0xCC, 2), [0, 50])],
     [10.0, -5.0, 1.0]),
    (lambda s: s._hw_move(np.array([1.0, -2.0, 0.5])),
     [(("w", 1, 0x58, [0, 0, 0, 1, 0, 100, 0, 2000, 0, 4000, 0, 4000, 0, 1000, 0, 1]), None),
      (("w", 2, 0x58, [0, 0, 0, 1, 0xFFFF, 0xFE70, 0, 4000, 0, 8000, 0, 8000, 0, 1000, 0, 1]), None),
      (("w", 3, 0x58, [0, 0, 0, 1, 0, 25, 0, 1000, 0, 2000, 0, 2000, 0, 1000, 0, 1]), None)],
     None),
    (lambda s: s._hw_poll().tolist(),
     [(("r", 1, 0x7E, 2), [0, az.OUT_IN_POS | az.OUT_READY]), (("r", 2, 0x7E, 2), [0, az.OUT_MOVE]),
      (("r", 3, 0x7E, 2), [0, az.OUT_IN_POS])],
     [True, False, True]),
    (lambda s: s.stop(),
     [(("w", k, 0x7D, [v]), None) for k in (1, 2, 3) for v in (az.IN_STOP, 0)], None),
    (lambda s: s.disable(), [(("w", k, 0x7D, [az.IN_FREE]), None) for k in (1, 2, 3)], None),
    # power-up: not excited.  enable: a falling edge of FREE per drive, then READY is checked
    (lambda s: s.enable(),
     [r for k in (1, 2, 3) for r in ((("r", k, 0x7E, 4), status(0)), (("w", k, 0x7D, [az.IN_FREE]), None),
                                     (("w", k, 0x7D, [0]), None))]
     + [(("r", k, 0x7E, 4), status(READY)) for k in (1, 2, 3)], None),
    # a drive already excited is left alone (its shaft is never let go); one in alarm is reset first
    (lambda s: s.enable(),
     [(("r", 1, 0x7E, 4), status(READY)),
      (("r", 2, 0x7E, 4), status(az.OUT_ALM_A, 0x10)), (("w", 2, 0x180, [1]), None), (("w", 2, 0x180, [0]), None),
      (("w", 2, 0x7D, [az.IN_FREE]), None), (("w", 2, 0x7D, [0]), None),
      (("r", 3, 0x7E, 4), status(READY))]
     + [(("r", k, 0x7E, 4), status(READY)) for k in (1, 2, 3)], None),
    (lambda s: [m.enabled for m in s.motor_state()],
     [(("r", 1, 0x7E, 4), status(READY)), (("r", 2, 0x7E, 4), status(0)),
      (("r", 3, 0x7E, 4), status(az.OUT_ALM_A, 0x66))], [True, False, False]),
    (lambda s: s._hw_home(), [(("w", k, 0x7D, [v]), None) for k in (1, 2, 3) for v in (az.IN_ZHOME, 0)], None),
    (lambda s: s.read_alarms(),
     [(("r", 1, 0x80, 2), [0, 0]), (("r", 2, 0x80, 2), [0, 0x66]), (("r", 3, 0x80, 2), [0, 0x10])],
     [0, 0x66, 0x10]),
    (lambda s: s.reset_alarms(), [(("w", k, 0x180, [v]), None) for k in (1, 2, 3) for v in (1, 0)], None),
]


@pytest.mark.parametrize("call,script,expected", TABLE)
def test_request_table(call, script, expected):
    st, client = make(script)
    result = call(st)
    if expected is not None:
        if isinstance(result, np.ndarray):
            np.testing.assert_allclose(result, expected)
        else:
            assert result == expected
    assert not client.script, f"not sent: {list(client.script)}"


def test_old_in_pos_right_after_a_move_is_not_done():
    st, _ = make([(("r", k, 0x7E, 2), [0, az.OUT_IN_POS]) for k in (1, 2, 3)] +
                 [(("r", 1, 0x7E, 2), [0, az.OUT_MOVE]), (("r", 2, 0x7E, 2), [0, az.OUT_IN_POS]),
                  (("r", 3, 0x7E, 2), [0, az.OUT_IN_POS])])
    st._arm_done_check()  # as a move does
    st.start_grace_s = 1e9
    assert st._hw_poll().tolist() == [False, False, False]  # MOVE not seen yet anywhere
    assert st._hw_poll().tolist() == [False, False, False]  # X moving; Y, Z still unconfirmed


def test_alarm_bit_raises_axis_error_with_code():
    st, _ = make([(("r", 1, 0x7E, 2), [0, az.OUT_IN_POS]), (("r", 2, 0x7E, 2), [0, az.OUT_ALM_A]),
                  (("r", 2, 0x80, 2), [0, 0x66])])
    with pytest.raises(AxisError) as ei:
        st._hw_poll()
    assert (ei.value.axis, ei.value.code, ei.value.message) == ("Y", 0x66, "hardware overtravel")


def test_read_retried_write_never():
    from pymodbus.exceptions import ModbusIOException

    st, client = make([(("r", 1, 0xCC, 2), ModbusIOException("timeout")), (("r", 1, 0xCC, 2), [0, 100]),
                       (("r", 2, 0xCC, 2), [0, 0]), (("r", 3, 0xCC, 2), [0, 0])])
    np.testing.assert_allclose(st.actual_deg(), [1, 0, 0])
    st, client = make([(("w", 1, 0x7D, [az.IN_FREE]), ModbusIOException("timeout"))])
    with pytest.raises(DeviceTimeout):
        st.disable()
    assert sum(1 for r in client.sent if r[0] == "w") == 1


def test_free_is_a_level_kept_through_every_pulse():
    # after disable, a STOP pulse must not clear FREE (that would excite the drive again)
    st, client = make([(("w", k, 0x7D, [az.IN_FREE]), None) for k in (1, 2, 3)]
                      + [(("w", k, 0x7D, [v]), None) for k in (1, 2, 3) for v in (az.IN_STOP | az.IN_FREE, az.IN_FREE)])
    st.disable()
    st.stop()
    assert not client.script


def test_move_to_a_drive_not_ready_is_refused_before_any_write():
    st, client = make([(("r", 1, 0x7E, 4), status(READY)), (("r", 2, 0x7E, 4), status(0)),
                       (("r", 3, 0x7E, 4), status(az.OUT_ALM_A, 0x66))]
                      + [(("r", k, 0xCC, 2), [0, 0]) for k in (1, 2, 3)])
    with pytest.raises(NotReadyError) as ei:
        st.move([1, 1, 1])
    assert ei.value.reasons == {"Y": "motor off", "Z": "alarm 0x66 (hardware overtravel)"}
    assert not client.script and not any(r[0] == "w" for r in client.sent)


def test_limit_refused_before_any_request():
    st, client = make([], limits=[AxisLimits(-1, 1)] * 3)
    n = len(client.sent)
    with pytest.raises(LimitError) as ei:
        st.move([0, -1.5, 0])
    assert (ei.value.axis, ei.value.limit_deg) == ("Y", -1)
    assert len(client.sent) == n


# ------------------------------------------------------------------ end to end
FAST = dict(velocity_deg_s=100.0, acceleration_deg_s2=400.0, settle_s=0.02)


def connect(url, margin=0.3):
    st = AzModbusStage(url, timeout_s=0.15, retries=2, steps_per_deg=(100,) * 3,
                       velocity_deg_s=[100] * 3, acceleration_deg_s2=[400] * 3, settle_s=0.02,
                       limits=[AxisLimits(-170, 170)] * 3,
                       settings=MotionSettings(poll_interval_s=0.005, timeout_margin_s=margin))
    st.enable()
    return st


@pytest.fixture(scope="module", params=["pty", "tcp"])
def server(request):
    model = MotionModel([AxisParams(**FAST) for _ in range(3)], clock=RealClock(), rng=np.random.default_rng(2))
    emu = AzEmulator(model, steps_per_deg=100).start(request.param)
    yield emu
    emu.stop()


@pytest.fixture
def rig(server):
    server.faults.drop.clear(); server.faults.garble.clear(); server.faults.delay.clear()
    for i in range(3):
        server.model.clear_fault(i)
        server.model.reset_alarm(i)
    st = connect(server.url)
    yield server, st
    st.close()


def test_move_and_settle(rig):
    emu, st = rig
    status = st.move([4.0, -2.5, 1.25])
    status.wait(10)
    assert status.success
    np.testing.assert_allclose(st.actual_deg(), [4, -2.5, 1.25], atol=0.011)
    np.testing.assert_allclose(emu.model.actual_deg(), [4, -2.5, 1.25], atol=0.011)
    st.home().wait(10)
    np.testing.assert_allclose(st.actual_deg(), 0, atol=0.011)


def test_stop_interrupts_a_waiting_move(rig):
    emu, st = rig
    status = st.move([150, 0, 0])
    started = threading.Event()
    status.watch(lambda f: started.set() if f > 0.05 else None)
    assert started.wait(5)
    st.stop()
    with pytest.raises(MoveCancelled):
        status.wait(5)
    deadline = time.monotonic() + 5
    while emu.model.is_moving(0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert 0 < emu.model.actual_deg()[0] < 140
    st.move([0, 0, 0]).wait(10)



def test_rtu_requests_whose_thread_wakes_late_are_not_link_failures(monkeypatch):
    # every write returns 0.2 s after its bytes went out (longer than the 0.15 s timeout): pyserial's
    # own write called that a timeout, and pymodbus a '[Connection]' failure of a request the drive had
    # got (the pty flake); through drivers.serialio neither a read nor a write fails, nothing is retried
    from drivers import serialio
    from stage_fakes import LateOs

    model = MotionModel([AxisParams(**FAST) for _ in range(3)], clock=RealClock(), rng=np.random.default_rng(2))
    emu = AzEmulator(model, steps_per_deg=100).start("pty")
    try:
        st = AzModbusStage(emu.url, timeout_s=0.15, retries=0, steps_per_deg=(100,) * 3)
        try:
            monkeypatch.setattr(serialio, "os", LateOs())
            np.testing.assert_allclose(st.actual_deg(), [0, 0, 0])
            st.reset_alarms()  # six writes
            assert st.read_alarms() == [0, 0, 0] and st.retry_count == 0
        finally:
            monkeypatch.undo()
            st.close()
    finally:
        emu.stop()

@pytest.mark.parametrize("kind", ["drop", "garble", "delay"])
def test_read_fault_is_retried(rig, kind):
    emu, st = rig
    st.move([1, 2, 3]).wait(10)
    emu.faults.delay_s = 0.2  # later than the driver's 0.15 s timeout
    getattr(emu.faults, kind).add(emu.replies_sent + 1)
    n = len(emu.requests)
    np.testing.assert_allclose(st.actual_deg(), [1, 2, 3], atol=0.011)
    assert len(emu.requests) - n == 4  # one read sent twice
    np.testing.assert_allclose(st.actual_deg(), [1, 2, 3], atol=0.011)  # still in step
    st.move([0, 0, 0]).wait(10)


def _stops(emu, since):
    return sorted(s for s, fc, a, v in emu.requests[since:] if a == az.REG_INPUT_CMD and v == [az.IN_STOP])


def test_stall_detected_by_motion_timeout(rig):
    emu, st = rig
    emu.model.arm_fault(0, FaultKind.STALL)
    n = len(emu.requests)
    status = st.move([5, 5, 5])
    with pytest.raises(MotionTimeout) as ei:
        status.wait(10)
    assert ei.value.axes == ["X"]
    assert _stops(emu, n) == [1, 2, 3]


def test_limit_switch_trip_fails_and_stops_others(rig):
    emu, st = rig
    emu.model.arm_fault(1, FaultKind.LIMIT)
    n = len(emu.requests)
    status = st.move([120, 2, 0])
    with pytest.raises(AxisError) as ei:
        status.wait(10)
    assert ei.value.axis == "Y" and ei.value.code == 0x66
    assert _stops(emu, n) == [1, 2, 3]
    deadline = time.monotonic() + 5
    while emu.model.is_moving(0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emu.model.actual_deg()[0] < 100
    assert st.read_alarms()[1] == 0x66
    emu.model.clear_fault(1)
    st.reset_alarms()
    assert st.read_alarms() == [0, 0, 0]
    st.move([0, 0, 0]).wait(10)


def test_drive_alarm_fails_and_stops_others(rig):
    emu, st = rig
    emu.model.arm_fault(2, FaultKind.ALARM)
    n = len(emu.requests)
    status = st.move([120, 120, 1])
    with pytest.raises(AxisError) as ei:
        status.wait(10)
    assert ei.value.axis == "Z" and ei.value.code == 0x10
    assert _stops(emu, n) == [1, 2, 3]
    st.reset_alarms()
    st.move([0, 0, 0]).wait(10)


@pytest.mark.parametrize("transport", [["--tcp", "127.0.0.1:0"], ["--pty"]])
def test_cli_modbus_emulator(transport):
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "modbus", *transport,
                             "--velocity", "100", "--acceleration", "400"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("tcp://127.0.0.1:") if transport[0] == "--tcp" else url.startswith("/dev/")
        st = connect(url)
        st.move([1, -1, 2]).wait(10)
        np.testing.assert_allclose(st.actual_deg(), [1, -1, 2], atol=0.011)
        st.close()
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_emulator_missing_station_is_silent_and_a_broadcast_reaches_every_drive_unanswered(transport):
    # Before the qa round a request to station 4 was answered with exception 4 (SERVER DEVICE FAILURE,
    # from a drive that is not on the line), and a broadcast (station 0) was answered and reached no drive.
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient
    from pymodbus.exceptions import ModbusIOException
    from pymodbus.framer import FramerType

    model = MotionModel([AxisParams(**FAST) for _ in range(3)], clock=RealClock(), rng=np.random.default_rng(2))
    emu = AzEmulator(model, steps_per_deg=100).start(transport)
    if transport == "tcp":
        host, port = emu.url.replace("tcp://", "").split(":")
        client = ModbusTcpClient(host, port=int(port), timeout=0.5, retries=0)
    else:
        client = ModbusSerialClient(emu.url, framer=FramerType.RTU, baudrate=19200, timeout=0.5, retries=0)
    try:
        assert client.connect()

        def ready(s):
            return bool(client.read_holding_registers(az.REG_OUTPUT_STATUS, count=2, device_id=s).registers[1]
                        & az.OUT_READY)

        for s in (1, 2, 3):  # excite: a falling edge of FREE
            client.write_register(az.REG_INPUT_CMD, az.IN_FREE, device_id=s)
            client.write_register(az.REG_INPUT_CMD, 0, device_id=s)
        assert all(ready(s) for s in (1, 2, 3))
        with pytest.raises(ModbusIOException):
            client.read_holding_registers(az.REG_OUTPUT_STATUS, count=2, device_id=4)
        assert emu.unanswered == 1
        replies = emu.replies_sent
        client.write_register(az.REG_INPUT_CMD, az.IN_FREE, device_id=0, no_response_expected=True)
        time.sleep(0.3)
        assert emu.replies_sent == replies and emu.unanswered == 1  # no answer was even made
        assert not any(ready(s) for s in (1, 2, 3))  # every drive took the FREE
    finally:
        client.close()
        emu.stop()
