"""Surveys through the real drivers against the wire-level emulators: faults, a sensor that goes away."""

import numpy as np
import pytest

from sail_rig.config import parse_config
from sail_rig.runfile import RunWriter, read_run
from sail_rig.session import RigOptions, create_run, make_engine, open_session_rig
from sequences.engine import EngineSettings, State
from sequences.plans import ring_survey

FAST_TIMEOUTS = """
[stage]
driver = "sim"
timeout_s = 0.3
retries = 3
[sensor]
driver = "sim"
timeout_s = 0.3
retries = 3
[sim]
velocity_deg_s = 360.0
acceleration_deg_s2 = 3600.0
settle_s = 0.0
"""
# The table at the fastest the configuration allows: the moves are real time on the wire, and what
# these surveys test (faults on both links, a sensor that goes away) does not depend on their length.


def wire_rig(fault_rate=0.0, wire="pty"):
    return open_session_rig(parse_config(FAST_TIMEOUTS), RigOptions(wire=wire, seed=5, fault_rate=fault_rate))


@pytest.mark.parametrize("wire", ["pty", "tcp"])
def test_survey_with_faults_on_both_links_completes_and_records_retries(tmp_path, wire):
    rig = wire_rig(fault_rate=0.04, wire=wire)
    plan = ring_survey(n=16, n_rings=4, settle_s=0.0)
    writer = create_run(tmp_path / "run.h5", rig, plan, RigOptions(wire=wire))
    try:
        engine = make_engine(rig, plan, writer)
        summary = engine.run()
    finally:
        writer.close()
        rig.close()
    assert summary.state is State.FINISHED, summary.message
    run = read_run(tmp_path / "run.h5")
    assert run.n == 16 and sorted(run.extra["point"]) == list(range(16))
    injected = rig.emulators["esp301"].faults.injected + sum(rig.emulators["ss330"].stats.injected.values())
    assert injected > 0
    assert run.extra["retries"].sum() == summary.retries > 0
    # Truth still matches the images: the peaks sit where the true unit puts them.
    from sail_rig.optics import forward_peaks
    from sail_rig.ppe import estimate_batch

    est = estimate_batch(run.image, rig.world.unit.params, "centroid")
    true_m = forward_peaks(rig.world.unit.params, run.truth.sun_vector)
    assert np.all(est.valid) and np.median(np.abs(est.peaks - true_m)) < 0.5


def test_sensor_that_goes_away_stops_the_survey_resumably(tmp_path):
    rig = wire_rig()
    plan = ring_survey(n=24, n_rings=4, settle_s=0.0)
    path = tmp_path / "run.h5"
    writer = create_run(path, rig, plan, RigOptions(wire="pty"))
    nsp = rig.emulators["ss330"]
    events = []

    def obs(ev):
        events.append(ev)
        if ev.kind == "recorded" and ev.n_done == 8:
            nsp.stop_answering()

    try:
        engine = make_engine(rig, plan, writer, observers=[obs],
                             settings=EngineSettings(suspend_poll_s=0.2, suspend_timeout_s=1.5))
        summary = engine.run()
        assert summary.state is State.FAILED
        assert "sensor not answering" in summary.message and "did not answer" in summary.message
        assert not rig.stage.busy()
        kinds = [e.kind for e in events]
        assert "suspended" in kinds and "fault" in kinds
        writer.close()
        n = read_run(path).n
        assert 8 <= n < 24
        # The sensor comes back: the run resumes where it stopped and completes.
        nsp.resume()
        writer = RunWriter.reopen(path)
        summary = make_engine(rig, plan, writer).run()
        assert summary.state is State.FINISHED and summary.n_this_run == 24 - n
    finally:
        writer.close()
        rig.close()
    run = read_run(path)
    assert sorted(run.extra["point"]) == list(range(24))
