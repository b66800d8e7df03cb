"""The simulated unit: the population draw, its tolerances, the truth round trip, the paper model,
the encoder errors of the motion model and the lamp's non-uniformity."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sail_rig.kinematics import LabParams
from sail_rig.optics import SensorParams
from sim_backends.clock import SimClock
from sim_backends.motion import AxisParams, EncoderError, MotionModel
from sim_backends.sensor_physics import Realism, SensorPhysics
from sim_backends.unit import Lamp, Tolerances, TrueUnit, draw_unit

NOM = SensorParams()


def test_draw_is_reproducible_and_units_differ():
    a = draw_unit(np.random.default_rng(7))
    b = draw_unit(np.random.default_rng(7))
    c = draw_unit(np.random.default_rng(8))
    assert a == b and a != c
    assert TrueUnit.from_dict(a.as_dict()) == a  # the run file's truth rebuilds the same unit


def test_resume_rebuilds_the_same_unit_from_the_run_files_truth():
    from sail_rig.config import sim_config
    from sail_rig.session import RigOptions, open_session_rig

    with open_session_rig(sim_config(), RigOptions(unit_seed=5)) as rig:
        truth = rig.world.describe()  # what create_run stores in /truth
        unit = rig.world.unit
    assert unit == draw_unit(np.random.default_rng(5))
    with open_session_rig(sim_config(), RigOptions(), truth) as again:  # as --resume does
        assert again.world.unit == unit
        assert [ax.encoder for ax in again.world.motion.axes] == list(unit.encoders)
    with open_session_rig(sim_config(), RigOptions(paper_model=True)) as paper:
        assert paper.world.unit.is_paper_model and paper.world.unit.lab == TrueUnit().lab


def test_population_within_tolerance():
    tol = Tolerances()
    rng = np.random.default_rng(1)
    units = [draw_unit(rng, tol) for _ in range(200)]
    p = np.array([[u.params.n_glass - NOM.n_glass, u.params.w / NOM.w - 1, u.params.d_x - NOM.d_x,
                   u.params.d_y - NOM.d_y, u.params.pixel_pitch / NOM.pixel_pitch - 1] for u in units])
    bound = np.array([tol.n_glass, tol.w_rel, tol.d_x, tol.d_y, tol.pixel_pitch_rel])
    assert np.all(np.abs(p) <= bound)
    # drawn across the whole tolerance, not a corner of it (uniform: |x| > 0.8 tol for ~20 %)
    assert np.all(np.mean(np.abs(p) > 0.8 * bound, axis=0) > 0.1)
    widths = np.array([u.realism.slit_widths for u in units])
    amps = np.array([u.realism.slit_amplitudes for u in units])
    assert np.all(np.abs(widths - 1) <= tol.slit_width_rel) and widths.std() > 0.3 * tol.slit_width_rel
    assert np.all(np.abs(amps - 1) <= tol.slit_amplitude_rel)
    enc = [e for u in units for e in u.encoders]
    assert all(0 <= e.cyclic_deg <= tol.cyclic_deg and 0 <= e.backlash_deg <= tol.backlash_deg for e in enc)
    assert all(e.repeatability_deg == tol.repeatability_deg for e in enc)
    g = np.array([math.hypot(u.lamp.gradient_x_per_mm, u.lamp.gradient_y_per_mm) for u in units])
    assert np.all(g <= tol.lamp_gradient_per_mm) and g.max() > 0.5 * tol.lamp_gradient_per_mm
    # the lamp is not the sun, and every unit sees the same lab lamp
    assert all(u.params.xi_max == pytest.approx(math.radians(tol.lamp_radius_deg)) for u in units)
    assert tol.lamp_radius_deg != pytest.approx(math.degrees(NOM.xi_max))
    # construction and mounting differ from unit to unit (the calibration has to find them)
    h = np.array([u.params.h for u in units])
    assert np.all(np.abs(h - NOM.h) <= tol.h) and h.std() > 0.3 * tol.h


def test_zero_tolerances_draw_the_paper_unit():
    u = draw_unit(np.random.default_rng(3), Tolerances.none(), realism=Realism.paper())
    assert u.is_paper_model and u.params == NOM and u.lab == LabParams()


def test_reference_unit_is_imperfect_and_its_paper_model_is_the_papers():
    u = TrueUnit()
    assert u.params.w == pytest.approx(NOM.w * 1.02) and u.params.n_glass == pytest.approx(NOM.n_glass + 2e-4)
    assert abs(u.params.d_x - NOM.d_x) == pytest.approx(1e-6) and not u.is_paper_model
    assert not any(e.perfect for e in u.encoders) and not u.lamp.uniform
    p = u.as_paper_model()
    assert p.is_paper_model and p.lab == u.lab and p.params.h == u.params.h and p.params.n_glass == NOM.n_glass
    assert p.params.xi_max == NOM.xi_max and p.realism == Realism.paper()


def test_run_files_written_before_encoder_errors_rebuild_the_same_unit():
    old = TrueUnit().as_dict()
    del old["encoders"], old["lamp"]
    del old["realism"]["slit_widths"]
    u = TrueUnit.from_dict(old)
    assert all(e.perfect for e in u.encoders) and u.lamp.uniform and u.realism.slit_widths == (1.0,) * 4


def test_bad_tolerances_are_refused():
    with pytest.raises(ValueError, match="n_glass"):
        Tolerances(n_glass=-1e-4)
    with pytest.raises(ValueError, match="lamp_radius_deg"):
        Tolerances(lamp_radius_deg=0.0)
    with pytest.raises(TypeError, match="Generator"):
        draw_unit(3)


def test_noise_is_at_least_the_papers_sigma_g():
    phys = SensorPhysics(NOM, Realism())
    rng = np.random.default_rng(0)
    s0 = np.array([0.0, 0.0, -1.0])
    frames = np.array([phys.expose(s0, rng).image.astype(float) for _ in range(400)])
    mean = frames.mean(axis=0)
    peak = mean.max() - mean.min()
    noise = frames.std(axis=0)
    dark = mean < mean.min() + 0.05 * peak
    # between the peaks 1 % of the peak (the read noise; std of 400 frames is good to 4 %),
    # more under the peaks (shot noise)
    assert np.median(noise[dark]) >= 0.0097 * peak
    assert np.median(noise[mean > mean.min() + 0.8 * peak]) > 0.0112 * peak


def _model(encoder):
    clock = SimClock(start=0.0)
    m = MotionModel([AxisParams(repeatability_deg=0.0)], clock=clock, rng=np.random.default_rng(0),
                    encoders=[encoder], n_axes=1)
    return m, clock


def _go(m, clock, target):
    m.move_to(0, target)
    clock.sleep(m.done_time(0) - clock.now() + 1e-6)
    return float(m.actual_deg()[0]), float(m.true_deg()[0])


def test_encoder_reads_where_the_axis_is_not():
    m, clock = _model(EncoderError())  # a perfect encoder: logged = true
    assert _go(m, clock, 37.0) == (37.0, 37.0)
    cyc = EncoderError(cyclic_deg=0.003, cyclic_phase=0.4)
    m, clock = _model(cyc)
    for target in (10.0, 100.0, -70.0):
        enc, true = _go(m, clock, target)
        assert enc == pytest.approx(target, abs=1e-12)
        assert true - enc == pytest.approx(0.003 * math.sin(math.radians(target) + 0.4), abs=1e-12)


def test_backlash_follows_the_direction_of_travel():
    m, clock = _model(EncoderError(backlash_deg=0.004))
    enc_up, true_up = _go(m, clock, 20.0)  # moving +
    enc_dn, true_dn = _go(m, clock, 10.0)  # moving -
    assert true_up - enc_up == pytest.approx(-0.002) and true_dn - enc_dn == pytest.approx(+0.002)


def test_unseen_repeatability_is_drawn_per_move():
    m, clock = _model(EncoderError(repeatability_deg=0.001))
    off = np.array([np.subtract(*_go(m, clock, t))[()] for t in np.tile([5.0, 15.0], 100)])
    assert 0.0007 < np.std(off) < 0.0013


def test_lamp_gradient_lights_the_slits_differently_as_the_table_turns():
    p = TrueUnit().params
    lamp = Lamp(gradient_x_per_mm=0.003)
    g0 = lamp.slit_gains(p, LabParams(), (0.0, 0.0, 0.0))
    g90 = lamp.slit_gains(p, LabParams(), (0.0, 0.0, 90.0))
    # the x slits lie along the sensor's x axis, 2 D_y = 0.5 mm apart: 0.15 % between them at theta3 = 0
    assert g0[1] - g0[0] == pytest.approx(0.003 * 2e3 * p.d_y, rel=1e-6) and g0[2] == pytest.approx(g0[3])
    # a quarter turn of Z puts the y pair (1.5 mm apart) along the gradient instead
    assert abs(g90[3] - g90[2]) == pytest.approx(0.003 * 2e3 * p.d_x, rel=1e-6)
    assert np.all(Lamp().slit_gains(p, LabParams(), (0.0, -30.0, 40.0)) == 1.0)


def _frames(unit, n=300, seed=0):
    phys = SensorPhysics(unit.params, unit.realism)
    rng = np.random.default_rng(seed)
    s0 = np.array([0.0, 0.0, -1.0])
    return np.array([phys.expose(s0, rng).image.astype(float) for _ in range(n)])


def test_sim_settings_set_the_noise_the_lamp_and_the_tolerances():
    from sail_rig.config import SimConfig
    from sim_backends.unit import sim_unit

    # sigma_g: white Gaussian noise of that fraction of the peak, no shot noise (the paper's, for any unit)
    for base in (SimConfig(sigma_g=0.02), SimConfig(sigma_g=0.02, paper_model=True)):
        unit, origin = sim_unit(base)
        f = _frames(unit)
        peak = f.mean(axis=0).max() - f.mean(axis=0).min()
        noise = f.std(axis=0)
        assert np.median(noise) == pytest.approx(0.02 * peak, rel=0.1)
        assert np.median(noise[f.mean(axis=0) > f.mean(axis=0).min() + 0.8 * peak]) == pytest.approx(0.02 * peak, rel=0.15)
        assert origin["sigma_g"] == 0.02 and origin["paper_model"] == base.paper_model
    # read and shot noise: inf electrons per count is no shot noise, only the read noise
    unit, _ = sim_unit(SimConfig(read_noise_counts=10.0, electrons_per_count=float("inf")))
    assert np.median(_frames(unit).std(axis=0)) == pytest.approx(10.0, rel=0.1)
    # the lamp's radius, over the reference unit and a drawn one; the tolerances a unit is drawn within
    ref, origin = sim_unit(SimConfig(lamp_radius_deg=0.31))
    assert ref == replace(TrueUnit(), params=TrueUnit().params.replace(xi_max=math.radians(0.31)))
    assert origin["kind"] == "reference"
    tol = {"n_glass": 0.0, "w_rel": 0.05, "slit_width_rel": 0.0}
    drawn, origin = sim_unit(SimConfig(unit_seed=9, tolerances=tol, lamp_radius_deg=0.31))
    assert drawn == draw_unit(np.random.default_rng(9), Tolerances(**tol, lamp_radius_deg=0.31))
    assert drawn.params.n_glass == NOM.n_glass and drawn.realism.slit_widths == (1.0,) * 4
    assert origin["unit_seed"] == 9 and origin["tolerances"]["w_rel"] == 0.05
    # --unit-seed over the table's
    assert sim_unit(SimConfig(unit_seed=9), unit_seed=4)[0] == draw_unit(np.random.default_rng(4))


def test_a_rig_toml_unit_is_in_the_run_files_truth_and_resumes():
    from sail_rig.config import parse_config
    from sail_rig.session import RigOptions, open_session_rig, resume_mismatch

    cfg = parse_config('[stage]\ndriver = "sim"\n[sensor]\ndriver = "sim"\n[sim]\nunit_seed = 3\n'
                       'lamp_radius_deg = 0.27\nsigma_g = 0.015\n[sim.tolerances]\nw_rel = 0.03\n', "rig.toml")
    with open_session_rig(cfg, RigOptions()) as rig:
        truth = rig.world.describe()  # what create_run stores in /truth
        unit = rig.world.unit
    assert truth["unit_origin"]["tolerances"]["w_rel"] == 0.03 and truth["unit_origin"]["unit_seed"] == 3
    assert truth["sensor_params"]["xi_max"] == pytest.approx(math.radians(0.27))
    assert truth["realism"]["read_noise"] == pytest.approx(0.015 * truth["realism"]["target_brightness"])
    with open_session_rig(cfg, RigOptions(), truth) as again:  # as --resume does
        assert again.world.unit == unit and again.world.describe() == truth
        # a run file from before the origin was kept: the same unit still continues in this rig
        old = {k: v for k, v in truth.items() if k != "unit_origin"}
        info = type("Info", (), {"config": cfg, "truth": old})()
        assert resume_mismatch(info, again) == ""


def test_resume_compares_a_unit_drawn_from_the_rig_files_sim_table():
    """A run made from ``[sim] unit_seed = 12`` (options unit_seed None) resumes with
    ``--unit-seed 12`` and refuses another seed; the same for ``paper_model``."""
    from types import SimpleNamespace

    from sail_rig.config import RigConfig, SimConfig, StageConfig, SensorConfig
    from sail_rig.session import Resumed, RigOptions, resume_conflicts

    plan = SimpleNamespace(parameters={"n": 40}, name="ring_survey")
    cfg = RigConfig(stage=StageConfig(driver="sim"), sensor=SensorConfig(driver="sim"),
                    sim=SimConfig(unit_seed=12, paper_model=True))
    info = Resumed(cfg, RigOptions(), plan, None, 10)
    assert resume_conflicts(info, {"unit_seed": 12, "paper_model": True}) == {}
    assert resume_conflicts(info, {"unit_seed": 13}) == {"unit_seed": (13, 12)}
    plain = Resumed(RigConfig(stage=StageConfig(driver="sim"), sensor=SensorConfig(driver="sim")),
                    RigOptions(unit_seed=5), plan, None, 10)
    assert resume_conflicts(plain, {"unit_seed": 5, "paper_model": False}) == {}
    assert resume_conflicts(plain, {"paper_model": True}) == {"paper_model": (True, False)}
