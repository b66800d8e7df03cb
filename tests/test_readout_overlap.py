"""Readout during the next move: every point recorded once with its measurement's joints and
time, faster than sequential, and any fault during a readout retaken at the point."""

import numpy as np
import pytest

from drivers.sensor import SensorError, can_overlap
from sail_rig.config import sim_config
from sail_rig.kinematics import sun_vector_from_joints
from sail_rig.optics import angle_between
from sail_rig.runfile import read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sequences.engine import EngineSettings, State
from sequences.plans import ring_survey


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SAIL_RIG_CACHE_DIR", str(tmp_path / "tours"))


def survey(path, overlap=True, sensor_wrap=None, n=40):
    rig = open_session_rig(sim_config(), RigOptions(seed=3))
    if sensor_wrap is not None:
        rig.sensor = sensor_wrap(rig.sensor)
    plan = ring_survey(n=n, n_rings=5, settle_s=0.05, velocity_deg_s=[120.0] * 3, acceleration_deg_s2=[1800.0] * 3)
    writer = create_run(path, rig, plan, RigOptions(seed=3))
    try:
        engine = make_engine(rig, plan, writer, settings=EngineSettings(overlap_readout=overlap))
        summary = engine.run()
    finally:
        writer.close()
        rig.close()
    return rig, plan, engine, summary, read_run(path)


def test_overlap_records_every_point_with_its_measurement_joints_and_saves_the_transfers(tmp_path):
    _, plan, eng_seq, seq, run_seq = survey(tmp_path / "seq.h5", overlap=False)
    rig, _, eng, ovl, run = survey(tmp_path / "ovl.h5", overlap=True)
    assert not eng_seq.overlap and eng.overlap
    assert seq.state is ovl.state is State.FINISHED
    assert sorted(run.extra["point"]) == list(range(40))
    # the joints are those at the measurement, not somewhere on the way to the next point
    assert np.max(np.abs(run.joints_deg - plan.targets_deg()[run.extra["point"]])) < 0.02
    # the truth is Eq. 51 at the table's true joints at the measurement; the logged (encoder)
    # joints differ from those by the simulated unit's encoder errors only (a few mdeg)
    s_true = sun_vector_from_joints(np.radians(run.truth.joints_deg), rig.world.unit.lab)
    assert np.max(np.degrees(angle_between(s_true, run.truth.sun_vector))) < 1e-9
    assert np.max(np.abs(run.joints_deg - run.truth.joints_deg)) < 0.01
    # time is the measurement's: increasing, one measurement apart at least
    assert np.all(np.diff(run.time) > 0.02)
    # 39 of the 40 transfers (60 ms each) ran during moves
    saved = seq.modelled_s - ovl.modelled_s
    assert saved == pytest.approx(39 * 0.06, abs=0.05)
    assert ovl.timing["read_s"] == pytest.approx(0.06, abs=1e-6)  # only the last point's is sequential
    np.testing.assert_array_equal(run.image, run_seq.image)  # same seeds, same measurements


class FailingRead:
    """Wraps a sensor: the read of chosen measurements fails once (a link fault mid-transfer)."""

    def __init__(self, sensor, fail_at=(5, 17)):
        self._s = sensor
        self.n_measure = 0
        self.fail_at = set(fail_at)
        self.holds_frame = True

    def __getattr__(self, name):
        return getattr(self._s, name)

    def measure(self):
        self.n_measure += 1
        return self._s.measure()

    def read(self, m):
        if self.n_measure in self.fail_at:
            self.fail_at.discard(self.n_measure)
            raise SensorError("reply CRC error (injected)")
        return self._s.read(m)

    def capture(self):
        return self.read(self.measure())


def test_a_failed_readout_goes_back_to_the_point_and_records_it_once(tmp_path):
    rig, plan, eng, summary, run = survey(tmp_path / "run.h5", sensor_wrap=FailingRead)
    assert summary.state is State.FINISHED and summary.n_recorded == 40
    points = run.extra["point"]
    assert sorted(points) == list(range(40))
    assert np.max(np.abs(run.joints_deg - plan.targets_deg()[points])) < 0.02
    assert rig.sensor.n_measure == 42  # two measurements taken again
    assert run.extra["retries"].sum() == summary.retries == 2
    # the truth is Eq. 51 at the table's true joints at the measurement; the logged (encoder)
    # joints differ from those by the simulated unit's encoder errors only (a few mdeg)
    s_true = sun_vector_from_joints(np.radians(run.truth.joints_deg), rig.world.unit.lab)
    assert np.max(np.degrees(angle_between(s_true, run.truth.sun_vector))) < 1e-9
    assert np.max(np.abs(run.joints_deg - run.truth.joints_deg)) < 0.01


class CaptureOnly:
    """A sensor that cannot hold a frame: capture() only."""

    def __init__(self, sensor):
        self._s = sensor

    def identify(self):
        return self._s.identify()

    def capture(self):
        return self._s.capture()

    def close(self):
        self._s.close()


def test_a_sensor_that_cannot_hold_a_frame_is_read_sequentially(tmp_path):
    rig, plan, eng, summary, run = survey(tmp_path / "run.h5", sensor_wrap=CaptureOnly, n=20)
    assert not can_overlap(rig.sensor) and not eng.overlap and not summary.overlapped
    assert summary.state is State.FINISHED and sorted(run.extra["point"]) == list(range(20))
    assert np.max(np.abs(run.joints_deg - plan.targets_deg()[run.extra["point"]])) < 0.02


def test_real_driver_on_the_wire_reads_during_the_move(tmp_path):
    from sail_rig.config import parse_config

    cfg = parse_config('[stage]\ndriver = "sim"\n[sensor]\ndriver = "sim"\n')
    rig = open_session_rig(cfg, RigOptions(wire="pty", seed=2))
    plan = ring_survey(n=12, n_rings=3, settle_s=0.0, velocity_deg_s=[120.0] * 3, acceleration_deg_s2=[1800.0] * 3)
    writer = create_run(tmp_path / "run.h5", rig, plan, RigOptions(wire="pty"))
    try:
        summary = make_engine(rig, plan, writer).run()
    finally:
        writer.close()
        rig.close()
    assert summary.state is State.FINISHED and summary.overlapped
    # the NSP line at 115200 baud: about 50 ms of telemetry and image per point, 11 of 12 during moves
    assert summary.timing["read_overlapped_s"] > 11 * 0.03 and summary.timing["read_s"] < 0.2
    run = read_run(tmp_path / "run.h5")
    assert sorted(run.extra["point"]) == list(range(12))
    assert np.max(np.abs(run.joints_deg - plan.targets_deg()[run.extra["point"]])) < 0.02
