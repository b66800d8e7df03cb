"""Power states through the real drivers and their emulators (docs/protocols.md sections 2 and 3): the
emulators power up as the devices do, a move to a motor that is off is refused before anything is
sent, enabling sends the software limits and speeds again, stop and abort with the motors off are
not errors, and a power cycle (between moves or mid-move) is reported as lost positions."""

import threading
import time

import numpy as np
import pytest

from drivers import azmodbus as az
from drivers.azmodbus import AzModbusStage
from drivers.errors import NotReadyError, PositionLost
from drivers.esp301 import Esp301Stage
from drivers.stage import AxisLimits, MotionSettings, MotorState
from sim_backends.esp301_emulator import Esp301Emulator
from sim_backends.link import PtyServer
from sim_backends.modbus_emulator import AzEmulator
from sim_backends.motion import AxisParams, MotionModel, RealClock, SimClock
from sim_backends.sim_stage import SimStage

FAST = dict(velocity_deg_s=100.0, acceleration_deg_s2=400.0, settle_s=0.02)
KW = dict(timeout_s=0.15, retries=2, velocity_deg_s=[90] * 3, acceleration_deg_s2=[400] * 3, settle_s=0.02,
          limits=[AxisLimits(-170, 170)] * 3, settings=MotionSettings(poll_interval_s=0.005, timeout_margin_s=0.3))


def real_model(seed=3):
    return MotionModel([AxisParams(**FAST) for _ in range(3)], clock=RealClock(), rng=np.random.default_rng(seed))


def wait_until(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return cond()


# ------------------------------------------------------------------ ESP301 over a pty
@pytest.fixture
def esp():
    emu = Esp301Emulator(real_model())
    with PtyServer(emu, baudrate=19200) as srv:
        st = Esp301Stage(srv.url, **KW)
        yield emu, st
        st.close()


def test_esp301_from_power_up(esp):
    emu, st = esp
    assert [s.enabled for s in st.motor_state()] == [False] * 3
    assert not any(s.referenced for s in st.motor_state())
    n = len(emu.received)
    with pytest.raises(NotReadyError) as ei:
        st.move([5, 0, 0])
    assert "enable" in str(ei.value)
    assert not any("PA" in l for l in emu.received[n:])  # refused before the wire
    st.stop()  # motors off: not an error, and no nST goes out
    st.abort()
    assert not any("ST" in l.replace("TB", "").replace("TE", "") and "MO?" not in l for l in emu.received[n:])
    st.enable()
    assert [s.enabled for s in st.motor_state()] == [True] * 3
    assert emu.right == [170.0] * 3 and emu.model.axes[0].params.velocity_deg_s == 90  # sent again
    st.move([5, -2, 1]).wait(10)
    np.testing.assert_allclose(st.actual_deg(), [5, -2, 1], atol=0.01)


def test_esp301_power_cycle_between_moves(esp):
    emu, st = esp
    st.enable()
    st.move([20, 10, 5]).wait(10)
    emu.power_cycle()
    assert emu.right == [190.0] * 3  # the client's limits are gone
    n = len(emu.received)
    with pytest.raises(PositionLost) as ei:
        st.move([21, 10, 5])
    assert "home" in str(ei.value) and "assume-referenced" in str(ei.value)
    assert not any("PA" in l for l in emu.received[n:])
    assert all(s.position_lost and not s.enabled for s in st.motor_state())
    np.testing.assert_allclose(emu.model.actual_deg(), [20, 10, 5], atol=0.01)  # the table stayed put
    np.testing.assert_allclose(st.actual_deg(), 0, atol=1e-9)  # ...but reads 0
    st.enable()
    assert emu.right == [170.0] * 3  # limits sent again
    with pytest.raises(PositionLost):
        st.move([1, 1, 1])  # still lost: enabling does not bring positions back
    st.home().wait(10)  # a home search finds the true zero
    assert all(s.referenced and not s.position_lost for s in st.motor_state())
    np.testing.assert_allclose(emu.model.actual_deg(), 0, atol=0.01)
    st.move([2, 2, 2]).wait(10)


def test_esp301_power_cycle_mid_move_fails_the_move_and_sends_no_stop(esp):
    emu, st = esp
    st.enable()
    st.move([1, 1, 1]).wait(10)
    emu.power_cycle_at_move = emu.moves_received + 1  # half way through the next move
    status = st.move([120, 0, 0])
    with pytest.raises(PositionLost, match="went off during the move"):
        status.wait(10)
    assert emu.power_cycles == 1
    cycle_at = max(i for i, l in enumerate(emu.received) if "PA" in l)
    after = emu.received[cycle_at + 1:]
    assert not any(c.endswith("ST") for l in after for c in l.split(";"))  # no nST to motors that are off
    assert emu.errors.maxlen and not emu.errors  # nothing left in the error FIFO


def test_a_power_cycle_the_monitor_saw_first_is_still_lost_positions(esp):
    """The window reads motor_state() every second from its monitor thread; when that read is the
    first to see the motors off, the move in progress still ends as lost positions, not a plain miss."""
    emu, st = esp
    st.settings = MotionSettings(poll_interval_s=0.25, timeout_margin_s=0.3)  # the watcher looks late
    st.enable()
    st.move([1, 1, 1]).wait(10)
    emu.power_cycle_at_move = emu.moves_received + 1
    seen, done = [], threading.Event()

    def monitor():
        while not done.is_set():
            if any(s.position_lost for s in st.motor_state()):
                seen.append(time.monotonic())
                return
            time.sleep(0.005)
    t = threading.Thread(target=monitor)
    t.start()
    status = st.move([120, 0, 0])
    try:
        with pytest.raises(PositionLost, match="went off during the move"):
            status.wait(10)
    finally:
        done.set()
        t.join(5)
    assert seen  # the monitor saw it (first, with the watcher polling every 0.25 s)


# ------------------------------------------------------------------ AZ drives over TCP
@pytest.fixture(scope="module")
def az_emu():
    emu = AzEmulator(real_model(4), steps_per_deg=100).start("tcp")
    yield emu
    emu.stop()


def test_az_drives_from_power_up_and_a_power_cycle(az_emu):
    emu = az_emu
    emu.power_cycle()
    st = AzModbusStage(emu.url, steps_per_deg=(100,) * 3, **KW)
    try:
        assert [s.enabled for s in st.motor_state()] == [False] * 3  # not excited at power-up
        n = len(emu.requests)
        with pytest.raises(NotReadyError):
            st.move([3, 0, 0])
        assert not any(fc == 16 or v for _, fc, a, v in emu.requests[n:])  # not one write
        st.enable()
        assert all(s.ready for s in st.motor_state())
        st.move([3, -1, 2]).wait(10)
        np.testing.assert_allclose(st.actual_deg(), [3, -1, 2], atol=0.011)
        st.disable()
        st.stop()  # FREE kept through the STOP pulse: the drive stays de-excited
        assert [s.enabled for s in st.motor_state()] == [False] * 3
        st.enable()
        emu.power_cycle()
        n = len(emu.requests)
        with pytest.raises(PositionLost):
            st.move([4, 0, 0])
        assert not any(a == az.REG_DIRECT for _, fc, a, v in emu.requests[n:])
        st.enable()
        st.home().wait(10)
        assert all(s.referenced for s in st.motor_state())
        np.testing.assert_allclose(emu.model.actual_deg(), 0, atol=0.011)
    finally:
        st.close()


def test_az_start_to_a_drive_not_ready_does_nothing(az_emu):
    emu = az_emu
    emu.power_cycle()
    regs = az.direct_data(500, 1000, 4000, 4000)
    emu._write(0, az.REG_DIRECT, regs, [0] * 0x200, 0)  # START while not excited
    assert not emu.model.is_moving(0) and emu.model.axes[0].alarm == 0


# ------------------------------------------------------------------ in process
def test_sim_stage_power_cycle_and_motor_state():
    st = SimStage(MotionModel([AxisParams(repeatability_deg=0) for _ in range(3)], clock=SimClock()))
    assert [s.enabled for s in st.motor_state()] == [False] * 3
    with pytest.raises(NotReadyError):
        st.move([1, 1, 1])
    st.enable()
    st.move([10, 20, 30]).wait(30)
    st.power_cycle()
    st.stop()  # not an error with the motors off
    st.abort()
    with pytest.raises(PositionLost):
        st.move([11, 20, 30])
    s = st.motor_state()[0]
    assert isinstance(s, MotorState) and s.position_lost and "POSITION LOST" in s.describe()
    np.testing.assert_allclose(st.actual_deg(), 0, atol=1e-9)
    np.testing.assert_allclose(st.model.actual_deg(), [10, 20, 30], atol=1e-6)  # the table stayed put
    st.enable()
    st.home().wait(30)
    assert st.motor_state()[0].describe() == "on, referenced"


def test_a_position_jump_at_rest_is_lost_positions():
    # a controller that restarted with its motor on (another program turned it on): the reading jumped
    st = SimStage(MotionModel([AxisParams(repeatability_deg=0) for _ in range(3)], clock=SimClock()))
    st.enable()
    st.move([10, 0, 0]).wait(30)
    st.zero[0] += 10.0  # the reading now says 0 where it said 10
    with pytest.raises(PositionLost, match="reads 0.0000 deg at rest"):
        st.move([12, 0, 0])


# ------------------------------------------------------------------ the reference between processes
def test_the_reference_is_remembered_between_sessions_and_lapses_with_a_power_cycle(tmp_path):
    from sail_rig.config import parse_config
    from sail_rig.rig import close_stage, open_stage
    from sim_backends.link import TcpServer

    emu = Esp301Emulator(real_model(5))
    with TcpServer(emu) as srv:
        cfg = parse_config(f'[stage]\ndriver = "esp301"\nport = "{srv.url}"\ntimeout_s = 0.2\n'
                           '[stage.axes.X]\nvelocity_deg_s = 100\nacceleration_deg_s2 = 400\n'
                           '[sensor]\ndriver = "ss330"\nport = "/dev/null"\n')

        def session():
            st, notes = open_stage(cfg)
            return st, notes, st.motor_state()

        st, notes, states = session()
        assert not any(s.referenced for s in states) and notes == []  # nothing remembered yet
        st.enable()
        st.home().wait(30)
        close_stage(st, cfg.stage)
        st, notes, states = session()  # the next process
        assert all(s.referenced for s in states) and "homed earlier" in notes[0]
        st.move([0.5, 0, 0]).wait(30)
        close_stage(st, cfg.stage)
        st, notes, states = session()
        assert all(s.referenced for s in states)  # moved by sail-rig: still the same frame
        close_stage(st, cfg.stage)
        emu.power_cycle()  # while no sail-rig runs
        st, notes, states = session()
        assert all(s.position_lost and not s.referenced for s in states) and "power cycle" in notes[0]
        with pytest.raises(PositionLost):
            st.enable(), st.move([1, 0, 0])
        close_stage(st, cfg.stage)
        st, notes, states = session()
        assert all(s.position_lost for s in states) and "not homed since" in notes[0]  # still lost
        st.enable()
        st.disable()  # motors off by hand: the reference lapses (a power cycle could not be told)
        st.enable()
        st.home().wait(30)
        st.disable()
        close_stage(st, cfg.stage)
        st, notes, states = session()
        assert not any(s.referenced or s.position_lost for s in states)
        close_stage(st, cfg.stage)


# ------------------------------------------------------------------ motors off: the reference lapses
def test_motors_off_lets_the_reference_lapse_on_every_stage(esp):
    """``disable()`` gives up the reference at once (with the motors off an axis may be turned by hand,
    and a power cycle cannot be told from the wire), as ``sail-rig stage disable`` says; moves are still
    sent once the motors are on again, counting from where the table stands (not positions lost)."""
    from sail_rig.reference import run_reference_attrs
    from sim_backends.sim_stage import MockStage

    emu, real = esp
    sim = SimStage(MotionModel([AxisParams(**FAST) for _ in range(3)], clock=SimClock()))
    for st in (real, sim, MockStage()):
        st.enable()
        if hasattr(st, "home"):
            st.home().wait(30)
        assert all(s.referenced for s in st.motor_state()), type(st).__name__
        st.disable()
        states = st.motor_state()
        assert not any(s.enabled or s.referenced or s.position_lost for s in states), type(st).__name__
        assert run_reference_attrs(st)["stage_reference"] == "power-up"
        st.enable()
        assert not any(s.referenced for s in st.motor_state())
        st.move([1.0, 0.0, 0.0]).wait(30)  # not refused: nothing says the positions were lost
        st.home().wait(30)
        assert all(s.referenced for s in st.motor_state())
