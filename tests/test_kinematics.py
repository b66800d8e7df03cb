import numpy as np
import pytest

from sail_rig.kinematics import (
    LabParams, joints_for_sun, k_inverse, nominal_joints, r1, r2, r3, sun_vector_from_joints,
)
from sail_rig.survey import ring_grid


def test_frame_rotations_follow_the_aerospace_convention():
    a = 0.3
    c, s = np.cos(a), np.sin(a)
    np.testing.assert_allclose(r1(a), [[1, 0, 0], [0, c, s], [0, -s, c]])
    np.testing.assert_allclose(r2(a), [[c, 0, -s], [0, 1, 0], [s, 0, c]])
    np.testing.assert_allclose(r3(a), [[c, s, 0], [-s, c, 0], [0, 0, 1]])
    th = np.array([0.1, -0.2, 0.7])
    np.testing.assert_allclose(k_inverse(th), r3(0.7) @ r2(-0.2) @ r1(0.1))


def test_eq51_nominal_zero_joints_is_boresight():
    np.testing.assert_allclose(sun_vector_from_joints(np.zeros(3)), [0, 0, -1], atol=1e-15)


def test_eq51_lab_parameters_move_the_sun():
    lab = LabParams(eta1=0.01)
    s = sun_vector_from_joints(np.zeros(3), lab)
    assert np.degrees(np.arccos(-s[2])) == pytest.approx(np.degrees(0.01))


def test_inverse_kinematics_round_trip():
    s0 = ring_grid().sun_vectors
    th = nominal_joints(s0)
    np.testing.assert_allclose(sun_vector_from_joints(th), s0, atol=1e-14)
    lab = LabParams(0.004, -0.003, 0.002, -0.001, 0.003, 0.001, -0.002)
    th = joints_for_sun(s0, lab)
    np.testing.assert_allclose(sun_vector_from_joints(th, lab), s0, atol=1e-13)


def test_inverse_kinematics_respects_limits():
    s0 = ring_grid().sun_vectors
    lim = np.radians([[-1, 1], [-75, 75], [-100, 190]])
    th = joints_for_sun(s0, limits_rad=lim)
    assert np.all(th >= lim[:, 0] - 1e-9) and np.all(th <= lim[:, 1] + 1e-9)
    np.testing.assert_allclose(sun_vector_from_joints(th), s0, atol=1e-13)
    with pytest.raises(ValueError, match="within the limits"):
        joints_for_sun(s0, limits_rad=np.radians([[-1, 1], [-30, 30], [-180, 180]]))
