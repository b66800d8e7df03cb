"""The sequencer on the simulated rig: record, pause/resume, abort, suspenders, pre-flight, observers."""

import threading

import numpy as np
import pytest

from drivers.stage import AxisLimits
from sail_rig.config import sim_config
from sail_rig.kinematics import sun_vector_from_joints
from sail_rig.optics import angle_between
from sail_rig.runfile import read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sequences.engine import EngineSettings, State
from sequences.ordering import compare_orders
from sequences.plans import dark_frames, evaluation_survey, ring_survey


@pytest.fixture
def rig():
    r = open_session_rig(sim_config(), RigOptions(seed=3))
    yield r
    r.close()


def small_plan(**kw):
    return ring_survey(n=40, n_rings=5, settle_s=0.1, **kw)


def run_plan(rig, plan, path, observers=(), settings=None):
    writer = create_run(path, rig, plan, RigOptions(seed=3))
    engine = make_engine(rig, plan, writer, observers=observers, settings=settings)
    try:
        return engine, engine.run()
    finally:
        writer.close()


def test_survey_records_every_point_with_truth(rig, tmp_path):
    plan = small_plan()
    events = []
    engine, summary = run_plan(rig, plan, tmp_path / "run.h5", observers=[events.append])
    assert summary.state is State.FINISHED and summary.n_recorded == 40
    run = read_run(tmp_path / "run.h5")
    assert sorted(run.extra["point"]) == list(range(40))
    # Measured joints are within the stage's repeatability of the commanded targets.
    targets = plan.targets_deg()[run.extra["point"]]
    assert np.max(np.abs(run.joints_deg - targets)) < 0.02
    # The simulator's truth is Eq. 51 at the table's true joints with the true mounting; the
    # logged (encoder) joints differ from the true ones by the encoder errors (a few mdeg).
    s_true = sun_vector_from_joints(np.radians(run.truth.joints_deg), rig.world.unit.lab)
    assert np.max(np.degrees(angle_between(s_true, run.truth.sun_vector))) < 1e-9
    enc = np.abs(run.joints_deg - run.truth.joints_deg)
    bound = [e.cyclic_deg + e.cyclic2_deg + e.backlash_deg / 2 + 5 * e.repeatability_deg for e in rig.world.unit.encoders]
    assert np.all(enc <= np.array(bound)) and enc.max() > 1e-4
    assert run.image.dtype == np.uint16 and run.image.max() > 2000
    assert [e.kind for e in events].count("recorded") == 40
    # the recorded events carry the simulator's true sun vector (a live view's truth)
    rec = {e.point: e.data["truth_sun_vector"] for e in events if e.kind == "recorded"}
    rows = {p: i for i, p in enumerate(run.extra["point"])}
    np.testing.assert_allclose([rec[p] for p in sorted(rec)], run.truth.sun_vector[[rows[p] for p in sorted(rec)]])
    assert summary.modelled_s > 10  # realistic motion time, though the test took well under that


def test_observer_that_raises_or_blocks_does_not_stop_acquisition(rig, tmp_path):
    gate = threading.Event()

    def bad(ev):
        raise RuntimeError("observer bug")

    def slow(ev):
        gate.wait(0.05)

    engine, summary = run_plan(rig, small_plan(), tmp_path / "run.h5", observers=[bad, slow])
    assert summary.state is State.FINISHED and summary.n_recorded == 40
    assert engine.events.errors > 0


def test_pause_holds_with_stage_stopped_then_resumes(rig, tmp_path):
    plan = small_plan()
    writer = create_run(tmp_path / "run.h5", rig, plan, RigOptions())
    paused = threading.Event()
    states = []

    def obs(ev):
        if ev.kind == "recorded" and ev.n_done == 10:
            engine.pause()
        if ev.kind == "state":
            states.append(ev.data["state"])
            if ev.data["state"] == "paused":
                paused.set()

    engine = make_engine(rig, plan, writer, observers=[obs])
    t = threading.Thread(target=lambda: setattr(engine, "summary", engine.run()))
    t.start()
    assert paused.wait(20)
    n_at_pause = writer.n_samples
    assert engine.state is State.PAUSED and not rig.stage.busy()
    assert n_at_pause in (10, 11)
    engine.resume()
    t.join(30)
    writer.close()
    assert engine.summary.state is State.FINISHED and engine.summary.n_recorded == 40
    assert "paused" in states and states[-1] == "finished"


@pytest.mark.parametrize("overlap", [True, False])
def test_hold_stops_the_table_and_the_point_is_taken_afresh(rig, tmp_path, overlap):
    """hold() (the window's Stop): the table stops, the plan holds without recording the point
    in progress, and resume() goes on to the end with every point once; also when the hold comes
    during a readout overlapped with the move to the next point."""
    plan = small_plan()
    writer = create_run(tmp_path / "run.h5", rig, plan, RigOptions())
    held = threading.Event()
    states = []

    def obs(ev):
        if ev.kind == "moving" and ev.n_done == 12 and not held.is_set():
            engine.hold()
        if ev.kind == "state":
            states.append((ev.data["state"], ev.data.get("held")))
            if ev.data["state"] == "paused":
                held.set()

    engine = make_engine(rig, plan, writer, observers=[obs], settings=EngineSettings(overlap_readout=overlap))
    assert engine.overlap is overlap
    t = threading.Thread(target=lambda: setattr(engine, "summary", engine.run()))
    t.start()
    assert held.wait(20)
    n_held = writer.n_samples
    assert engine.state is State.PAUSED and not rig.stage.busy() and t.is_alive()
    assert 12 <= n_held <= 14
    engine.resume()
    t.join(30)
    writer.close()
    assert engine.summary.state is State.FINISHED
    run = read_run(tmp_path / "run.h5")
    assert sorted(run.extra["point"]) == list(range(40))
    assert ("paused", True) in states and states[-1][0] == "finished"


def test_abort_stops_stage_and_resume_completes_without_duplicates(rig, tmp_path):
    plan = small_plan()
    path = tmp_path / "run.h5"
    writer = create_run(path, rig, plan, RigOptions())

    def obs(ev):
        if ev.kind == "moving" and ev.n_done == 15:
            engine.abort()

    engine = make_engine(rig, plan, writer, observers=[obs])
    summary = engine.run()
    writer.close()
    assert summary.state is State.ABORTED
    assert not rig.stage.busy()
    n = read_run(path).n
    assert 15 <= n < 40
    from sail_rig.runfile import RunWriter

    writer = RunWriter.reopen(path)
    engine = make_engine(rig, plan, writer)
    summary = engine.run()
    writer.close()
    run = read_run(path)
    assert summary.state is State.FINISHED and run.n == 40
    assert sorted(run.extra["point"]) == list(range(40))


def test_lamp_off_suspends_and_lamp_on_resumes(rig, tmp_path):
    plan = small_plan()
    kinds = []
    rig.world.schedule_lamp_outage(start_in_s=10.0, duration_s=30.0)  # modelled time
    engine, summary = run_plan(rig, plan, tmp_path / "run.h5", observers=[lambda ev: kinds.append(ev.kind)],
                               settings=EngineSettings(suspend_poll_s=1.0, suspend_timeout_s=600))
    assert summary.state is State.FINISHED and summary.n_recorded == 40
    assert "suspended" in kinds and "unsuspended" in kinds and summary.suspensions == 1
    run = read_run(tmp_path / "run.h5")
    assert run.image.max(axis=1).min() > 2000  # no dark frame recorded as a measurement


def test_lamp_that_never_returns_fails_resumably(rig, tmp_path):
    rig.world.schedule_lamp_outage(start_in_s=5.0, duration_s=1e9)
    engine, summary = run_plan(rig, small_plan(), tmp_path / "run.h5",
                               settings=EngineSettings(suspend_poll_s=5.0, suspend_timeout_s=120))
    assert summary.state is State.FAILED and "dark image" in summary.message
    assert 0 < summary.n_recorded < 40 and not rig.stage.busy()
    assert read_run(tmp_path / "run.h5").n == summary.n_recorded


def test_dark_frames_plan_records_lamp_off_images(rig, tmp_path):
    rig.world.lamp_on = False
    engine, summary = run_plan(rig, dark_frames(5), tmp_path / "dark.h5")
    assert summary.state is State.FINISHED and summary.n_recorded == 5
    run = read_run(tmp_path / "dark.h5")
    assert np.all(run.image.max(axis=1) < 2000) and np.all(run.extra["exposure"] == run.extra["exposure"].max())


def test_preflight_lists_every_offending_point():
    plan = ring_survey()
    bad = plan.preflight([AxisLimits(-1, 1), AxisLimits(-60, 60), AxisLimits(-180, 180)])
    offending = {b.point for b in bad}
    assert offending == {p.index for p in plan.points if p.zeta_deg > 60 + 1e-9}
    assert "axis Y" in str(bad[0]) and "limit -60.000" in str(bad[0])


def test_serpentine_order_beats_grid_order():
    v, a = (20.0, 20.0, 20.0), (40.0, 40.0, 40.0)
    chosen = ring_survey(velocity_deg_s=v, acceleration_deg_s2=a)
    grid = ring_survey(order="grid", velocity_deg_s=v, acceleration_deg_s2=a)
    cmp = compare_orders(grid.points, chosen.points, v, a)
    assert cmp["chosen_order_s"] < 0.9 * cmp["grid_order_s"]
    assert sorted(p.index for p in chosen.points) == list(range(400))


def test_evaluation_survey_points_differ_from_calibration_survey():
    cal, ev = ring_survey(), evaluation_survey()
    a = np.array([[p.zeta_deg, p.az_deg] for p in cal.points])
    b = np.array([[p.zeta_deg, p.az_deg] for p in ev.points])
    common = {tuple(np.round(x, 6)) for x in a} & {tuple(np.round(x, 6)) for x in b}
    assert len(common) == 1  # only the boresight point
