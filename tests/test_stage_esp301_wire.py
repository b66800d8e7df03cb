"""ESP301 driver end to end against its wire-level emulator (pty and TCP), the emulator's
protocol, and every fault the emulator can inject."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.errors import AxisError, LimitError, MotionTimeout, MoveCancelled
from drivers.esp301 import Esp301Stage
from drivers.stage import AxisLimits, MotionSettings
from sim_backends.esp301_emulator import Esp301Emulator
from sim_backends.link import PtyServer, TcpServer
from sim_backends.motion import AxisParams, FaultKind, MotionModel, RealClock, SimClock

ROOT = Path(__file__).resolve().parents[1]
FAST = dict(velocity_deg_s=100.0, acceleration_deg_s2=400.0, settle_s=0.02)


def fast_model():
    return MotionModel([AxisParams(**FAST) for _ in range(3)], clock=RealClock(),
                       rng=np.random.default_rng(3))


def connect(url, timeout_s=0.15, margin=0.3):
    """The driver, motors on (the emulator powers up with them off)."""
    st = Esp301Stage(url, timeout_s=timeout_s, retries=2, velocity_deg_s=[100] * 3,
                     acceleration_deg_s2=[400] * 3, settle_s=0.02,
                     limits=[AxisLimits(-170, 170)] * 3,
                     settings=MotionSettings(poll_interval_s=0.005, timeout_margin_s=margin))
    st.enable()
    return st


@pytest.fixture(params=["pty", "tcp"])
def rig(request):
    emu = Esp301Emulator(fast_model())
    server = PtyServer(emu) if request.param == "pty" else TcpServer(emu)
    with server:
        st = connect(server.url)
        yield emu, st
        st.close()


# ------------------------------------------------------------------ emulator protocol
def test_emulator_answers_clients_in_the_wild():
    emu = Esp301Emulator(MotionModel(clock=SimClock()))
    assert emu.handle_line("1TP") == ["0.0000"]  # TP without ?
    assert emu.handle_line(";;1tp?; ;2 TP ?;") == ["0.0000", "0.0000"]  # empty commands, case, blanks
    tb = emu.handle_line("1MO;TB?")[0]
    code, ts, msg = (p.strip() for p in tb.split(","))
    assert code == "0" and ts.isdigit() and msg == "NO ERROR DETECTED"
    assert "ESP301" in emu.handle_line("VE?")[0]
    assert emu.handle_line("1SN?") == ["7"]


@pytest.mark.parametrize("line,code", [
    ("XX?", 6),         # unknown command
    ("PA1", 37),        # axis number missing
    ("9PA1", 9),        # axis out of range
    ("1MO;1SR5;1PA6", 106), # past the controller's right software limit
    ("1MO;1SL-5;1PA-6", 107),
    ("2MO;2MF;2PA1", 213),  # motor off
    ("2PA1", 213),      # power-up: every motor off
    ("3OR0", 313),      # a home search too
    ("1ST", 113),       # and a stop (docs/protocols.md section 2)
    # accepted before the qa round (the controller refuses them; stricter where unsure):
    ("1VA1e300", 7),    # faster than the controller's 360 deg/s (was taken, and read back)
    ("1AC3600.5", 7),   # its 3600 deg/s^2
    ("1ACinf", 38),     # Python's "inf", "nan", "1_0", "0x10" are no numbers to the controller
    ("1SRnan", 38),
    ("1MO;1PA1_0", 38), # (was a move to 10 deg)
    ("1MO;1PA1e400", 7),
    ("1MO;1OR99", 7),   # home modes are 0..6 (was a home search)
])
def test_emulator_errors(line, code):
    emu = Esp301Emulator(MotionModel(clock=SimClock()))
    assert emu.handle_line(line) == []
    assert emu.handle_line("TE?") == [str(code)]
    assert emu.handle_line("TE?") == ["0"]


def test_emulator_powers_up_as_the_controller_does():
    model = MotionModel([AxisParams(velocity_deg_s=50, repeatability_deg=0) for _ in range(3)], clock=SimClock())
    model.move_to(0, 30.0)  # the table stands at 30 deg when the controller powers up
    model.clock.sleep(10)
    emu = Esp301Emulator(model)
    assert emu.handle_line("1MO?;2MO?;3MO?") == ["0", "0", "0"]
    assert emu.handle_line("1TP;1DP?") == ["0.0000", "0.0000"]  # reads 0 wherever it stands
    assert emu.handle_line("1SL?;1SR?") == ["-190.0000", "190.0000"]  # the controller's own limits
    assert emu.handle_line("1PA5;TB?")[0].startswith("113,")
    # motors on, a client's limits and speeds, a move: all lost again by a power cycle
    assert emu.handle_line("1MO;1SR20;1VA10;1PA5;TE?") == ["0"]
    model.clock.sleep(10)
    assert emu.handle_line("1TP") == ["5.0000"] and model.actual_deg()[0] == pytest.approx(35.0)
    emu.power_cycle()
    assert emu.handle_line("1MO?;1TP;1SR?;1VA?;TE?") == ["0", "0.0000", "190.0000", "50.0000", "0"]
    assert model.actual_deg()[0] == pytest.approx(35.0)  # the table did not move
    # a home search finds the true zero, which reads 0 from then on
    emu.handle_line("1MO;1OR0")
    model.clock.sleep(10)
    assert model.actual_deg()[0] == pytest.approx(0.0) and emu.handle_line("1TP") == ["0.0000"]


def test_error_fifo_is_ten_deep():
    emu = Esp301Emulator(MotionModel(clock=SimClock()))
    emu.handle_line(";".join(["XX"] * 12))
    codes = [emu.handle_line("TB?")[0].split(",")[0] for _ in range(11)]
    assert codes == ["6"] * 10 + ["0"]


# ------------------------------------------------------------------ end to end
def test_move_and_settle(rig):
    emu, st = rig
    fractions = []
    status = st.move([5.0, -3.0, 2.5])
    status.watch(fractions.append)
    status.wait(10)
    assert status.done and status.success and status.exception is None
    np.testing.assert_allclose(st.actual_deg(), [5, -3, 2.5], atol=0.01)
    np.testing.assert_allclose(st.commanded_deg(), [5, -3, 2.5], atol=1e-9)
    np.testing.assert_allclose(emu.model.actual_deg(), [5, -3, 2.5], atol=0.01)
    assert fractions and fractions[-1] == 1.0


def test_home_and_velocity(rig):
    emu, st = rig
    st.move([3, 3, 3]).wait(10)
    st.set_velocity([50, 60, 70])
    assert emu.model.axes[2].params.velocity_deg_s == 70
    assert st.query([("velocity", 3)]) == [70.0]
    st.home().wait(10)
    np.testing.assert_allclose(st.actual_deg(), [0, 0, 0], atol=0.01)


def test_stop_interrupts_a_waiting_move(rig):
    emu, st = rig
    status = st.move([150, 0, 0])
    started = threading.Event()
    status.watch(lambda f: started.set() if f > 0.05 else None)
    assert started.wait(5)
    t = time.monotonic()
    st.stop()
    with pytest.raises(MoveCancelled):
        status.wait(5)
    assert time.monotonic() - t < 1.0
    deadline = time.monotonic() + 5
    while emu.model.is_moving(0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not emu.model.is_moving(0)
    assert 0 < emu.model.actual_deg()[0] < 140


def test_abort_halts_at_once(rig):
    emu, st = rig
    status = st.move([150, 0, 0])
    started = threading.Event()
    status.watch(lambda f: started.set() if f > 0.05 else None)
    assert started.wait(5)
    n = len(emu.received)
    st.abort()
    with pytest.raises(MoveCancelled):
        status.wait(5)
    deadline = time.monotonic() + 5
    while "AB" not in emu.received[n:] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "AB" in emu.received[n:]
    assert not emu.model.is_moving(0) and emu.model.actual_deg()[0] < 140


def test_out_of_limit_move_never_reaches_the_wire(rig):
    emu, st = rig
    n = len(emu.received)
    with pytest.raises(LimitError) as ei:
        st.move([0, 171, 0])
    assert ei.value.axis == "Y" and ei.value.limit_deg == 170
    assert len(emu.received) == n


# ------------------------------------------------------------------ wire faults
@pytest.mark.parametrize("kind", ["drop", "garble", "delay"])
def test_query_fault_is_retried(rig, kind):
    emu, st = rig
    st.move([1, 2, 3]).wait(10)
    emu.faults.delay_s = 0.3  # later than the driver's 0.15 s timeout
    getattr(emu.faults, kind).add(emu.replies_sent + 1)
    sent_before = len(emu.received)
    np.testing.assert_allclose(st.actual_deg(), [1, 2, 3], atol=0.01)
    assert len(emu.received) - sent_before >= 2  # the query went out again
    # no desync afterwards: the next answers belong to the next questions
    np.testing.assert_allclose(st.commanded_deg(), [1, 2, 3])
    st.move([0, 0, 0]).wait(10)


# ------------------------------------------------------------------ motion faults
def _st_lines(emu, since):
    return [l for l in emu.received[since:] if "ST" in l.upper()]


def test_stall_detected_by_motion_timeout_and_all_axes_stopped(rig):
    emu, st = rig
    emu.model.arm_fault(1, FaultKind.STALL)
    n = len(emu.received)
    status = st.move([10, 10, 10])
    with pytest.raises(MotionTimeout) as ei:
        status.wait(10)
    assert ei.value.axes == ["Y"]
    expected = status.expected_s
    assert ei.value.timeout_s == pytest.approx(1.5 * expected + 0.3)
    assert _st_lines(emu, n) == ["1ST;2ST;3ST;TB?"]
    assert not status.success


def test_limit_switch_trip_fails_move_and_stops_the_others(rig):
    emu, st = rig
    emu.model.arm_fault(1, FaultKind.LIMIT)
    n = len(emu.received)
    status = st.move([120, 2, 0])  # Y trips after 1 deg; X is still on its way to 120
    with pytest.raises(AxisError) as ei:
        status.wait(10)
    assert ei.value.axis == "Y" and ei.value.code == 204
    assert "LIMIT" in ei.value.message
    assert _st_lines(emu, n)
    deadline = time.monotonic() + 5
    while emu.model.is_moving(0) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert emu.model.actual_deg()[0] < 100  # X was stopped on its way


def test_drive_alarm_fails_move_and_stops_the_others(rig):
    emu, st = rig
    emu.model.arm_fault(1, FaultKind.ALARM)
    n = len(emu.received)
    status = st.move([120, 5, 120])
    with pytest.raises(AxisError) as ei:
        status.wait(10)
    assert ei.value.axis == "Y" and ei.value.code == 202
    assert _st_lines(emu, n)
    deadline = time.monotonic() + 5
    while (emu.model.is_moving(0) or emu.model.is_moving(2)) and time.monotonic() < deadline:
        time.sleep(0.01)
    a = emu.model.actual_deg()
    assert a[0] < 100 and a[2] < 100


# ------------------------------------------------------------------ command line
@pytest.mark.parametrize("transport", [["--tcp", "127.0.0.1:0"], ["--pty"]])
def test_cli_emulator_prints_url_and_serves(transport):
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "esp301", *transport,
                             "--velocity", "100", "--acceleration", "400"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:") if transport[0] == "--tcp" else url.startswith("/dev/")
        st = connect(url)
        st.move([2, 0, -2]).wait(10)
        np.testing.assert_allclose(st.actual_deg(), [2, 0, -2], atol=0.01)
        st.close()
    finally:
        proc.terminate()
        proc.wait(10)
    assert proc.returncode == 0


def test_cli_emulator_fault_option():
    proc = subprocess.Popen([sys.executable, "-m", "sail_rig", "emulate", "esp301", "--tcp", "127.0.0.1:0",
                             "--stall-axis", "3", "--velocity", "100", "--acceleration", "400"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        st = connect(proc.stdout.readline().strip())
        with pytest.raises(MotionTimeout) as ei:
            st.move([1, 1, 1]).wait(10)
        assert ei.value.axes == ["Z"]
        st.close()
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def tcp_rig():
    emu = Esp301Emulator(fast_model())
    with TcpServer(emu) as server:
        st = connect(server.url)
        yield emu, st
        st.close()


def test_link_lost_during_move_fails_it_and_tries_to_stop(tcp_rig):
    # the recovery logic does not depend on the transport: TCP only (it takes a few seconds)
    emu, st = tcp_rig
    st.set_velocity([20, 20, 20])  # a 7.5 s move: the link is found lost long before its end
    status = st.move([150, 0, 0])
    started = threading.Event()
    status.watch(lambda f: started.set() if f > 0.05 else None)
    assert started.wait(5)
    n = len(emu.received)
    emu.faults.drop.update(range(emu.replies_sent + 1, emu.replies_sent + 1000))
    from drivers.errors import DeviceTimeout

    with pytest.raises(DeviceTimeout):
        status.wait(10)
    # the stop went out (its TB? got no answer, so an abort followed; AB has no reply: poll for it)
    deadline = time.monotonic() + 5
    while "AB" not in emu.received[n:] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert any("ST" in l for l in emu.received[n:]) and "AB" in emu.received[n:]
    assert not emu.model.is_moving(0) and emu.model.actual_deg()[0] < 140
    emu.faults.drop.clear()


def test_close_during_move_stops_it(rig):
    emu, st = rig
    status = st.move([150, 0, 0])
    st.close()
    with pytest.raises(MoveCancelled):
        status.wait(5)
    assert any("ST" in l for l in emu.received[-3:])


def test_moves_on_a_noisy_line_complete_and_no_move_is_sent_twice():
    # 5 % of reply lines dropped or garbled (seed 3: the survey that failed with whole-line retries,
    # four attempts of a 4-line poll in a row each losing a line); retries = 3 per reply
    from sim_backends.esp301_emulator import WireFaults

    emu = Esp301Emulator(fast_model(), faults=WireFaults(drop_p=0.025, garble_p=0.025, seed=3))
    targets = [[5.0 * k, -3.0 * k, 2.0 * k] for k in range(1, 13)]
    with PtyServer(emu) as server:
        st = Esp301Stage(server.url, timeout_s=0.15, retries=3, velocity_deg_s=[100] * 3,
                         acceleration_deg_s2=[400] * 3, settle_s=0.0, limits=[AxisLimits(-170, 170)] * 3,
                         settings=MotionSettings(poll_interval_s=0.02, timeout_margin_s=2.0))
        try:
            st.enable()
            n0 = len(emu.received)
            for t in targets:
                status = st.move(t)
                status.wait(10)
                assert status.success
                np.testing.assert_allclose(emu.model.actual_deg() - emu.zero, t, atol=0.05)
        finally:
            st.close()
    moves = [line for line in emu.received[n0:] if "PA" in line]
    assert len(moves) == len(targets)  # never re-sent, whatever was lost
    assert emu.faults.injected >= 10 and st.retry_count > 0


def test_writes_whose_thread_wakes_late_are_not_write_failures(monkeypatch):
    # every write returns 0.2 s after its bytes went out (longer than the 0.15 s timeout): pyserial's
    # own write raised 'Write timeout' there, a PortError 'write failed' for a move the controller got
    from drivers import serialio
    from stage_fakes import LateOs

    emu = Esp301Emulator(fast_model())
    with PtyServer(emu) as server:
        st = connect(server.url)
        try:
            monkeypatch.setattr(serialio, "os", LateOs())
            n = st.retry_count
            st.move([1, 0, 0]).wait(10)
            np.testing.assert_allclose(st.actual_deg(), [1, 0, 0], atol=0.01)
            assert st.retry_count == n and sum("PA" in line for line in emu.received) == 1
        finally:
            monkeypatch.undo()
            st.close()
