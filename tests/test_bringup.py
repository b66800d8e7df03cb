"""Bring-up on a rig that behaves like the real one: the emulators power up with their motors off
and the real drivers talk to them over ptys, driven through the command line exactly as an operator
would (``sail-rig survey --config RIG.toml``, ``stage``, ``--resume``).  The survey turns the motors
on; a power cycle mid-survey stops it resumably; ``--resume`` refuses to move on lost positions until
the axes are homed, then completes the run."""

import json
import time

import numpy as np
import pytest

from drivers.errors import NotReadyError, PositionLost
from sail_rig.cli import main
from sail_rig.config import sim_config
from sail_rig.reference import ReferenceRefused, plan_resume, run_reference_attrs
from sail_rig.runfile import read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig, read_resume_info
from sequences.engine import State
from sequences.plans import ring_survey
from sim_backends.link import PtyServer
from sim_backends.motion import AxisParams, RealClock
from sim_backends.sim_stage import MockStage
from sim_backends.world import World

AXES = "".join(f"[stage.axes.{a}]\nvelocity_deg_s = 360.0\nacceleration_deg_s2 = 3600.0\nsettle_s = 0.0\n"
               for a in "XYZ")


@pytest.fixture
def bench(tmp_path):
    """An ESP301 and an SS-330 emulator of one simulated world on ptys at their own baud rates, and a
    rig file that names them as real devices."""
    world = World(seed=5, clock=RealClock(),
                  axis_params=[AxisParams(velocity_deg_s=360, acceleration_deg_s2=3600, settle_s=0.01)] * 3)
    esp, nsp = world.esp301(), world.nsp(measurement_s=0.01)
    with PtyServer(esp, baudrate=19200) as s1, PtyServer(nsp, baudrate=115200) as s2:
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f'[stage]\ndriver = "esp301"\nport = "{s1.url}"\ntimeout_s = 0.3\n{AXES}'
                       f'[sensor]\ndriver = "ss330"\nport = "{s2.url}"\ntimeout_s = 0.5\n')
        yield world, esp, nsp, cfg


def survey(cfg, out, *extra):
    return main(["survey", "--config", str(cfg), "--out", str(out), "--rings", "5", "--settle", "0", "--quiet",
                 *extra])


def test_forty_point_survey_from_power_up_through_the_real_drivers(bench, tmp_path, capsys):
    world, esp, nsp, cfg = bench
    assert esp.handle_line("1MO?;2MO?;3MO?") == ["0", "0", "0"]  # powered up: motors off
    out = tmp_path / "run.h5"
    t0 = time.perf_counter()
    assert survey(cfg, out, "--n", "40") == 0
    wall = time.perf_counter() - t0
    cap = capsys.readouterr()
    text = cap.out + cap.err
    assert "motors on: axis X, Y, Z" in text and "pre-flight: " in text and "on the real rig" in text
    run = read_run(out)
    assert run.n == 40 and sorted(run.extra["point"]) == list(range(40))
    assert run.attrs["rig_kind"] == "real rig" and not run.attrs["simulated"]
    assert run.attrs["stage_reference"] == "power-up"  # not homed: positions count from power-up
    lines = esp.received
    first_mo = next(i for i, l in enumerate(lines) if "1MO" in l.split(";"))
    first_pa = next(i for i, l in enumerate(lines) if "PA" in l)
    assert first_mo < first_pa  # the motors went on before the first move...
    assert not [c for c in esp.error_log if c % 100 == 13]  # ...and nothing ever met a motor that was off
    # the joints recorded are where the table really stood (the emulator's reading is the truth here)
    np.testing.assert_allclose(esp.reading_deg(), world.motion.actual_deg(), atol=1e-9)
    print(f"\n40-point survey from power-up over ptys: {wall:.1f} s wall")


def test_power_cycle_mid_survey_then_resume_after_homing(bench, tmp_path, capsys):
    world, esp, nsp, cfg = bench
    out = tmp_path / "run.h5"
    esp.power_cycle_at_move = 12  # half way through the 12th move (the home is the first command, not a move)
    assert survey(cfg, out, "--n", "24", "--home") == 1
    text = capsys.readouterr().out
    assert esp.power_cycles == 1
    assert "homed: every axis referenced" in text
    assert "reason: PositionLost at point" in text and "power" in text
    assert f"sail-rig survey --resume {out} --home" in text
    run = read_run(out)
    n1 = run.n
    assert 8 <= n1 < 24 and run.attrs["stage_reference"] == "home"
    marker = json.loads(run.attrs["stage_positions_lost"])
    assert marker["point"] not in run.extra["point"] and "positions lost" in marker["message"]
    # --resume without homing: refused, nothing sent to the controller
    moves = esp.moves_received
    assert main(["survey", "--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "positions may be lost" in err and "--home" in err and "nothing moved" in err
    assert esp.moves_received == moves and not [c for c in esp.error_log if c % 100 == 13]
    # the operator homes by hand (another process), then resumes: the run completes
    assert main(["stage", "--config", str(cfg), "home", "--enable"]) == 0
    capsys.readouterr()
    assert main(["survey", "--resume", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "homed since" in text and "finished: 24/24" in text
    run = read_run(out)
    assert run.n == 24 and sorted(run.extra["point"]) == list(range(24))
    assert run.attrs["stage_positions_lost"] == "" and "homed since" in run.attrs["stage_rereferenced"]
    np.testing.assert_allclose(esp.reading_deg(), world.motion.actual_deg(), atol=1e-9)  # one frame again
    # every sample after the resume was taken where its joints say (the table's true angles)
    targets = read_resume_info(out).plan.targets_deg()
    np.testing.assert_allclose(run.joints_deg, targets[run.extra["point"]], atol=0.02)


def test_in_process_power_cycle_fails_the_survey_without_recording_on_lost_positions(tmp_path):
    rig = open_session_rig(sim_config(), RigOptions(seed=3))
    plan = ring_survey(n=30, n_rings=4, settle_s=0.0)
    writer = create_run(tmp_path / "run.h5", rig, plan, RigOptions(seed=3))

    def obs(ev):
        if ev.kind == "recorded" and ev.n_done == 9:
            rig.stage.power_cycle()

    try:
        summary = make_engine(rig, plan, writer, observers=[obs]).run()
    finally:
        writer.close()
        rig.close()
    assert summary.state is State.FAILED and isinstance(summary.error, PositionLost)
    assert "positions lost" in summary.message
    run = read_run(tmp_path / "run.h5")
    assert 9 <= run.n < 12  # the points after the cycle were not recorded on unknown positions
    targets = plan.targets_deg()[run.extra["point"]]
    assert np.max(np.abs(run.joints_deg - targets)) < 0.02


# ------------------------------------------------------------------ the resume decision, unit by unit
def mock(referenced=False, on=False, pos=(0.0, 0.0, 0.0)):
    m = MockStage()
    if on:
        m.enable()
    if referenced:
        m.mark_referenced()
    m._pos = np.array(pos, dtype=float)
    return m


def attrs(frame, lost=True):
    return {"stage_reference": frame,
            "stage_positions_lost": json.dumps({"point": 7, "message": "positions lost on axis X"}) if lost else ""}


def test_resume_with_nothing_lost_continues():
    assert plan_resume(mock(on=True, pos=(5, 5, 5)), attrs("home", lost=False), 10, home=False,
                       assume=False).action == "continue"


def test_resume_on_a_run_counted_from_home():
    with pytest.raises(ReferenceRefused, match="--home"):
        plan_resume(mock(), attrs("home"), 10, home=False, assume=False)
    assert plan_resume(mock(), attrs("home"), 10, home=True, assume=False).action == "home"
    p = plan_resume(mock(referenced=True, on=True), attrs("home"), 10, home=False, assume=False)
    assert p.action == "continue" and "homed since" in p.why


def test_resume_on_a_run_counted_from_power_up_cannot_be_homed_back():
    for kw in (dict(home=False), dict(home=True)):
        with pytest.raises(ReferenceRefused, match="cannot bring that frame back"):
            plan_resume(mock(referenced=True, on=True), attrs("power-up"), 10, assume=False, **kw)
    assert plan_resume(mock(), attrs("power-up"), 10, home=False, assume=True).action == "assume"


def test_resume_sees_a_power_up_without_a_marker():
    # killed, then the controller was switched off and on: motors off, every axis reads 0
    with pytest.raises(ReferenceRefused, match="as after a power-up"):
        plan_resume(mock(), attrs("home", lost=False), 10, home=False, assume=False)
    # but a run with nothing recorded has no frame to keep
    assert plan_resume(mock(), attrs("home", lost=False), 0, home=False, assume=False).action == "continue"


def test_run_reference_attrs():
    a = run_reference_attrs(mock(referenced=True))
    assert a["stage_reference"] == "home" and json.loads(a["stage_referenced"]) == [True] * 3
    assert run_reference_attrs(mock())["stage_reference"] == "power-up"


def test_mock_refusal_is_the_drivers():
    with pytest.raises(NotReadyError):
        mock().move([1, 1, 1])
