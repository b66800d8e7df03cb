"""Motion model, simulated clock, in-process simulated and mock stages, the stage CLI,
and the property that no out-of-limit command ever reaches the wire."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as hs

from drivers.errors import (AxisError, LimitError, MotionTimeout, MoveCancelled, NotReadyError, PositionLost,
                            WaitTimeout)
from drivers.esp301 import Esp301Stage
from drivers.stage import AxisLimits, MotionSettings, MoveStatus, Stage, trapezoid_time
from sail_rig.config import StageConfig
from sim_backends.motion import AxisParams, FaultKind, MotionModel, SimClock
from sim_backends.sim_stage import MockStage, SimStage
from stage_fakes import LoopbackPort

ROOT = Path(__file__).resolve().parents[1]


def model(**kw):
    clock = SimClock()
    return MotionModel([AxisParams(**kw) for _ in range(3)], clock=clock, rng=np.random.default_rng(0)), clock


# ------------------------------------------------------------------ motion model
def test_trapezoid_profile():
    m, c = model(velocity_deg_s=20, acceleration_deg_s2=40, settle_s=0.05, repeatability_deg=0.0)
    m.move_to(0, 30.0)  # accelerate 0.5 s (5 deg), cruise 1.0 s (20 deg), decelerate 0.5 s
    assert m.axes[0].t_end == pytest.approx(2.0)
    assert m.actual_deg(0.5)[0] == pytest.approx(5.0)
    assert m.actual_deg(1.0)[0] == pytest.approx(15.0)
    assert m.actual_deg(1.5)[0] == pytest.approx(25.0)
    assert m.actual_deg(2.0)[0] == pytest.approx(30.0)
    assert m.is_moving(0, 1.99) and not m.is_moving(0, 2.0)
    assert not m.is_done(0, 2.04) and m.is_done(0, 2.05)  # settle time
    assert trapezoid_time(30, 20, 40) == pytest.approx(2.0)


def test_triangular_profile_and_negative_direction():
    m, c = model(velocity_deg_s=20, acceleration_deg_s2=40, repeatability_deg=0.0)
    m.move_to(1, -4.0)  # peak speed 8.9 deg/s < 20
    t = 2 * np.sqrt(4 / 40)
    assert m.axes[1].t_end == pytest.approx(t)
    assert m.actual_deg(t / 2)[1] == pytest.approx(-2.0)


def test_resolution_and_repeatability():
    m, c = model(velocity_deg_s=100, acceleration_deg_s2=1000, settle_s=0.0)
    m.move_to(0, 1.23456)
    assert m.commanded_deg()[0] == pytest.approx(1.235)
    errs = []
    for k in range(400):
        target = 10.0 if k % 2 else -10.0
        m.move_to(2, target)
        c.sleep(1.0)
        errs.append(m.actual_deg()[2] - target)
    assert np.std(errs) == pytest.approx(0.002, rel=0.2)
    assert abs(np.mean(errs)) < 0.0005


def test_hard_limit_trips():
    m, c = model(hard_hi_deg=20.0, repeatability_deg=0.0)
    m.move_to(0, 25.0)
    c.sleep(10)
    assert m.is_done(0) and m.axes[0].limit_tripped == "+"
    assert m.actual_deg()[0] == pytest.approx(20.0)


def test_stop_decelerates_and_abort_halts():
    m, c = model(velocity_deg_s=20, acceleration_deg_s2=40, repeatability_deg=0.0)
    m.move_to(0, 100.0)
    c.sleep(2.0)  # cruising at 20 deg/s at 35 deg
    p = m.actual_deg()[0]
    m.stop(0)
    c.sleep(5)
    assert m.actual_deg()[0] == pytest.approx(p + 20 * 20 / (2 * 40))  # v^2 / 2a
    m.move_to(1, 100.0)
    c.sleep(2.0)
    p = m.actual_deg()[1]
    m.abort()
    c.sleep(1)
    assert m.actual_deg()[1] == pytest.approx(p)


def test_motor_off_refuses_moves():
    from sim_backends.motion import MotionError

    m, c = model()
    m.set_enabled(0, False)
    with pytest.raises(MotionError):
        m.move_to(0, 1.0)


def test_sim_clock_is_thread_safe():
    c = SimClock()
    threads = [threading.Thread(target=lambda: [c.sleep(0.001) for _ in range(1000)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert c.now() == pytest.approx(4.0)


# ------------------------------------------------------------------ simulated stage
def test_sim_stage_survey_is_instant_but_modelled_time_is_real():
    st = SimStage.from_config(StageConfig(driver="sim"))
    assert isinstance(st, Stage)
    st.enable()
    rng = np.random.default_rng(5)
    targets = rng.uniform(-70, 70, size=(400, 3))
    t0 = time.perf_counter()
    for t in targets:
        s = st.move(t)
        s.wait(30)
        np.testing.assert_allclose(s.actual_deg, t, atol=0.01)
        np.testing.assert_allclose(st.model.actual_deg(), t, atol=0.01)
    wall = time.perf_counter() - t0
    modelled = st.model.clock.now()
    assert wall < 10 and modelled > 400 * 1.0, (wall, modelled)


def test_sim_stage_stall_stops_every_axis():
    st = SimStage.from_config(StageConfig(driver="sim"))
    st.enable()
    st.model.arm_fault(2, FaultKind.STALL)
    s = st.move([50, 50, 1])
    with pytest.raises(MotionTimeout) as ei:
        s.wait(30)
    assert ei.value.axes == ["Z"]
    assert not any(st.model.is_moving(i) for i in range(2))


def test_sim_stage_limit_trip_stops_others():
    st = SimStage.from_config(StageConfig(driver="sim"))
    st.enable()
    st.model.arm_fault(0, FaultKind.LIMIT)
    s = st.move([2, 100, 0])
    with pytest.raises(AxisError) as ei:
        s.wait(30)
    assert ei.value.axis == "X"
    st.model.clock.sleep(10)
    assert st.model.actual_deg()[1] < 99


def test_move_status_api():
    st = MoveStatus([1, 2, 3], expected_s=1.0)
    seen, done = [], []
    st.watch(seen.append)
    st.add_callback(done.append)
    with pytest.raises(WaitTimeout):
        st.wait(0.01)
    st._progress(0.5)
    assert st.fraction == 0.5 and not st.done
    st._finish(MoveCancelled("x"))
    assert st.done and not st.success and isinstance(st.exception, MoveCancelled)
    assert done == [st] and seen == [0.5]
    with pytest.raises(MoveCancelled):
        st.wait(0)
    late = []
    st.add_callback(late.append)
    assert late == [st]


def test_mock_stage_checks_limits_and_motors_and_is_instant():
    m = MockStage.from_config(StageConfig(driver="mock"))
    assert isinstance(m, Stage)
    with pytest.raises(NotReadyError):  # powers up with the motors off, like the controllers
        m.move([1, 2, 3])
    m.enable()
    s = m.move([1, 2, 3])
    assert s.success and list(m.actual_deg()) == [1, 2, 3]
    with pytest.raises(LimitError):
        m.move([0, 0, 181])
    assert [e[0] for e in m.log] == ["enable", "move"]
    m.power_cycle()
    with pytest.raises(PositionLost):
        m.move([0, 0, 0])
    assert all(s.position_lost and not s.enabled for s in m.motor_state())
    m.enable()
    m.home()
    assert all(s.referenced and not s.position_lost for s in m.motor_state())


def test_one_move_at_a_time():
    from sim_backends.motion import RealClock

    st = SimStage(MotionModel(clock=RealClock()))  # real time: the move is still running below
    st.enable()
    st.model.arm_fault(0, FaultKind.STALL)
    s = st.move([10, 0, 0])
    with pytest.raises(Exception, match="in progress"):
        st.move([0, 0, 0])
    st.stop()
    with pytest.raises(MoveCancelled):
        s.wait(5)


# ------------------------------------------------------------------ the property
limits_st = hs.lists(hs.tuples(hs.floats(-200, 200), hs.floats(0.01, 200)), min_size=3, max_size=3)
# each target as a fraction of its axis's range: -0.5..1.5 (a third of them outside), or nan / inf
frac_st = hs.lists(hs.one_of(hs.floats(-0.5, 1.5), hs.sampled_from([0.0, 1.0, float("nan"), float("inf")])),
                   min_size=3, max_size=3)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lims=limits_st, fracs=frac_st, driver=hs.sampled_from(["esp301", "modbus"]))
def test_no_out_of_limit_command_reaches_the_wire(lims, fracs, driver):
    limits = [AxisLimits(lo, lo + w) for lo, w in lims]
    targets = [l.lo_deg + f * (l.hi_deg - l.lo_deg) if np.isfinite(f) else f for l, f in zip(limits, fracs)]
    if driver == "esp301":
        port = LoopbackPort()
        st = Esp301Stage(port, timeout_s=0.01, limits=[AxisLimits(-400, 400)] * 3, configure=False,
                         settings=MotionSettings(poll_interval_s=0.001))
        st.set_limits(limits)
        st.enable()
        sent = port.emu.received
    else:
        from test_stage_modbus import ScriptedClient

        class Recorder(ScriptedClient):
            def _next(self, req):
                self.sent.append(req)
                if req[0] == "r" and req[2] == 0x7E:  # status and alarm: READY, no alarm
                    return [0, 1 << 5, 0, 0][:req[3]]
                return [0] * req[3] if req[0] == "r" else None

        client = Recorder([])
        from drivers.azmodbus import AzModbusStage

        st = AzModbusStage(client, limits=limits, steps_per_deg=(1000,) * 3)
        sent = client.sent
    n = len(sent)
    try:
        st.move(targets)
    except LimitError as e:
        event("move refused")
        assert len(sent) == n  # refused before a single byte
        i = "XYZ".index(e.axis)
        assert not (limits[i].lo_deg <= targets[i] <= limits[i].hi_deg)
    else:
        st.abort()
        event("move accepted")
        assert len(sent) > n  # an accepted move did reach the wire
        assert all(l.lo_deg <= t <= l.hi_deg for l, t in zip(limits, targets))
    finally:
        st.close()
    # whatever happened, every position command on the wire is inside the limits
    if driver == "esp301":
        for line in sent:
            for cmd in line.split(";"):
                if cmd[1:3] in ("PA", "PR"):
                    assert cmd[1:3] == "PA"
                    i = int(cmd[0]) - 1
                    assert limits[i].lo_deg - 1e-4 <= float(cmd[3:]) <= limits[i].hi_deg + 1e-4
    else:
        for req in sent:
            if req[0] == "w" and req[2] == 0x58:
                from drivers.azmodbus import from_words

                i = req[1] - 1
                pos = from_words(req[3][4:6]) / 1000
                assert limits[i].lo_deg - 1e-3 <= pos <= limits[i].hi_deg + 1e-3


# ------------------------------------------------------------------ stage CLI
def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "sail_rig", "stage", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_cli_stage_sim():
    r = run_cli("--sim", "status")
    assert r.returncode == 0 and "actual_deg" in r.stdout
    r = run_cli("--sim", "move", "10", "-5", "3")  # motors off at power-up: refused, says what to do
    assert r.returncode == 1 and "motor off" in r.stderr and "--enable" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("--sim", "move", "10", "-5", "3", "--enable")
    assert r.returncode == 0 and "motors on (--enable)" in r.stdout
    line = next(l for l in r.stdout.splitlines() if l.startswith("actual_deg"))
    got = [float(x) for x in line.split()[1:4]]
    np.testing.assert_allclose(got, [10, -5, 3], atol=0.01)
    r = run_cli("--sim", "move", "0", "0", "999", "--enable")
    assert r.returncode == 2 and "axis Z" in r.stderr and "999" in r.stderr


def test_cli_stage_against_emulator(tmp_path):
    from sim_backends.esp301_emulator import Esp301Emulator
    from sim_backends.link import TcpServer
    from sim_backends.motion import RealClock

    emu = Esp301Emulator(MotionModel([AxisParams(velocity_deg_s=150, acceleration_deg_s2=400) for _ in range(3)],
                                     clock=RealClock()))
    with TcpServer(emu) as srv:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f'[stage]\ndriver = "esp301"\nport = "{srv.url}"\nbaudrate = 19200\n'
                       '[stage.axes.X]\nvelocity_deg_s = 100\nacceleration_deg_s2 = 400\n'
                       '[sensor]\ndriver = "ss330"\nport = "/dev/null"\n')
        r = run_cli("--config", str(cfg), "status")
        assert r.returncode == 0 and "OFF" in r.stdout  # the emulator powered up with its motors off
        r = run_cli("--config", str(cfg), "move", "5", "0", "0")
        assert r.returncode == 1 and f"stage --config {cfg} enable" in r.stderr
        assert not any("PA" in line for line in emu.received)  # refused before the wire
        r = run_cli("--config", str(cfg), "enable")
        assert r.returncode == 0 and "X on, Y on, Z on" in r.stdout, r.stderr
        assert emu.model.axes[0].params.velocity_deg_s == 100  # speeds sent again after enabling
        r = run_cli("--config", str(cfg), "move", "5", "0", "0")
        assert r.returncode == 0, r.stderr
        np.testing.assert_allclose(emu.model.actual_deg(), [5, 0, 0], atol=0.01)
        r = run_cli("--config", str(cfg), "status", "--json")
        assert r.returncode == 0 and '"actual_deg": [5.0' in r.stdout
        r = run_cli("--config", str(cfg), "home")
        assert r.returncode == 0
        r = run_cli("--config", str(cfg), "stop")
        assert r.returncode == 0 and "stopped" in r.stdout
