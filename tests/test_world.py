"""The simulated rig: stage and sensor agree through Eq. 51 with the true mounting and unit."""

import numpy as np
import pytest

from sail_rig.kinematics import sun_vector_from_joints
from sail_rig.optics import SensorParams, forward_peaks
from sail_rig.ppe import estimate_batch, prepare_image
from sim_backends.sensor_physics import Realism, SensorPhysics
from sim_backends.world import TrueUnit, World


def test_sensor_sees_the_stage_true_angles_through_eq51():
    world = World(seed=4)
    stage, sensor = world.stage(), world.sensor()
    stage.enable()  # a controller powers up with its motors off
    targets = [(0.0, -20.0, 30.0), (0.0, -45.0, -120.0), (0.0, -65.0, 170.0), (0.0, 0.0, 0.0)]
    images, truth = [], []
    for t in targets:
        stage.move(t).wait(30)
        frame = sensor.capture()
        actual = stage.actual_deg()  # the encoders' reading, as logged
        true = world.motion.true_deg()
        s_true = sun_vector_from_joints(np.radians(true), world.unit.lab)
        np.testing.assert_allclose(world.last_truth["sun_vector"], s_true, atol=1e-12)
        np.testing.assert_array_equal(world.last_truth["joints_deg"], true)
        assert np.max(np.abs(actual - np.array(t))) < 0.02  # repeatability, not the target exactly
        assert 1e-5 < np.max(np.abs(true - actual)) < 0.01  # the encoders do not see everything
        images.append(frame.image)
        truth.append(forward_peaks(world.unit.params, s_true))
    est = estimate_batch(np.array(images), world.unit.params, "nlsq")
    assert np.all(est.valid)
    assert np.max(np.abs(est.peaks - np.array(truth))) < 0.3


def test_true_unit_differs_from_table_1():
    unit = TrueUnit()
    nominal = SensorParams()
    assert unit.params.h != nominal.h and unit.params.psi != nominal.psi and unit.params.rho_x != 0
    assert unit.lab.eta1 != 0 and unit.lab.r2_z != 0
    assert TrueUnit.from_dict(unit.as_dict()) == unit


def test_realism_effects_are_present_and_paper_setting_removes_them():
    s0 = np.array([0.0, 0.0, -1.0])
    real = SensorPhysics(TrueUnit().params, Realism())
    paper = SensorPhysics(TrueUnit().params, Realism.paper())
    rng = np.random.default_rng(0)
    img = np.mean([real.expose(s0, rng).image.astype(float) for _ in range(50)], axis=0)
    # Dark current slope and the gain step between the 128-pixel halves show in the background.
    far_left, far_right = img[:20].mean(), img[-20:].mean()
    assert far_right > far_left + 5
    # 12-bit counts.
    assert real.expose(s0, rng).image.max() <= 4095
    # Paper setting: the paper's image, only scaled to counts; the realistic one departs from it.
    from sail_rig.optics import render

    model = render(paper.params, s0)
    basis = np.stack([model, np.ones_like(model)], axis=1)

    def misfit(image):
        coef, *_ = np.linalg.lstsq(basis, image, rcond=None)
        return np.std(image - basis @ coef) / coef[0]

    p_img = np.mean([paper.expose(s0, rng).image.astype(float) for _ in range(50)], axis=0)
    assert misfit(p_img) < 0.003 < 0.01 < misfit(img)


def test_lamp_off_gives_a_dark_frame_and_outage_ends():
    world = World(seed=2)
    sensor = world.sensor()
    world.schedule_lamp_outage(0.0, 5.0)
    dark = sensor.capture().image.astype(float)
    assert dark.max() - np.median(dark) < 1000 and prepare_image(dark).shape == (256,)
    world.clock.sleep(6.0)
    lit = sensor.capture().image
    assert lit.max() > 3000


@pytest.mark.parametrize("zeta_deg", [80.0, 100.0])
def test_sun_outside_the_field_is_handled(zeta_deg):
    world = World(seed=3)
    stage = world.stage(limits=None)
    stage.enable()
    stage.move((0.0, -zeta_deg, 0.0)).wait(30)
    frame = world.sensor().capture()
    assert frame.image.shape == (256,)
    if zeta_deg > 90:
        assert not world.last_truth["lamp_on"]
