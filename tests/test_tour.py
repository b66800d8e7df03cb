"""The tour order: shorter than the serpentine, optimal where that can be checked, deterministic,
choosing among joint solutions within the limits, cached, and stored for --resume."""

import itertools
import json

import numpy as np
import pytest

from sail_rig.kinematics import LabParams, joint_candidates, sun_vector_from_joints
from sail_rig.survey import ring_grid
from sequences import ordering
from sequences.ordering import move_time_matrix, path_motion_s, solve_tour
from sequences.plans import plan_from_parameters, ring_survey

V, A = (20.0, 20.0, 20.0), (40.0, 40.0, 40.0)


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SAIL_RIG_CACHE_DIR", str(tmp_path / "tours"))
    ordering._memory.clear()


def test_tour_is_at_most_0_8_of_the_serpentine_at_20_deg_s():
    tour = ring_survey(velocity_deg_s=V, acceleration_deg_s2=A, settle_s=0.0)
    serp = ring_survey(velocity_deg_s=V, acceleration_deg_s2=A, settle_s=0.0, order="serpentine")
    t, s = tour.order_info["motion_s"], serp.order_info["motion_s"]
    assert t <= 0.80 * s, (t, s)
    assert sorted(p.index for p in tour.points) == list(range(400))
    # the order_info figure is the path the points really make
    assert t == pytest.approx(path_motion_s([p.target_deg for p in tour.points], V, A))


def test_open_path_is_optimal_on_a_small_instance():
    rng = np.random.default_rng(4)
    cands = [rng.uniform(-90, 90, (1, 3)) for _ in range(9)]
    start = np.array([5.0, -3.0, 0.0])
    got = solve_tour(cands, V, A, start, cache=False)
    pts = np.vstack([start] + cands)
    c = move_time_matrix(pts, pts, V, A)
    best = min(sum(c[a, b] for a, b in zip((0,) + perm, perm)) for perm in itertools.permutations(range(1, 10)))
    assert got.motion_s == pytest.approx(best, rel=1e-4)  # integer scaling in the solver: 1e-5 of the longest move


def test_tour_is_deterministic_and_cached(tmp_path):
    cands = [np.degrees(c) for c in joint_candidates(ring_grid(120, n_rings=6).sun_vectors)]
    a = solve_tour(cands, V, A)
    ordering._memory.clear()
    b = solve_tour(cands, V, A)  # from the file cache
    c = solve_tour(cands, V, A, cache=False)
    assert a.order == b.order == c.order and a.choice == b.choice == c.choice
    assert a.solve_s > 0 and b.solve_s == 0.0
    # a damaged cache file is ignored: solved again
    for f in (tmp_path / "tours").glob("*.json"):
        f.write_text(json.dumps({"order": [0, 0], "choice": [], "motion_s": 1, "solver": "x"}))
    ordering._memory.clear()
    d = solve_tour(cands, V, A)
    assert d.order == a.order and d.solve_s > 0


def test_tour_chooses_among_joint_solutions_within_the_limits():
    lab = LabParams(0.004, -0.003, 0.002, -0.001, 0.003, 0.001, -0.002)
    limits = [[-180, 180], [-80, 80], [-270, 270]]  # more than one turn of Z
    plan = ring_survey(n=150, n_rings=7, lab=lab, limits_deg=limits, velocity_deg_s=V, acceleration_deg_s2=A)
    t = plan.targets_deg()
    lim = np.array(limits)
    assert np.all(t >= lim[:, 0] - 1e-9) and np.all(t <= lim[:, 1] + 1e-9)
    grid = ring_grid(150, n_rings=7)
    np.testing.assert_allclose(sun_vector_from_joints(np.radians(t), lab), grid.sun_vectors, atol=1e-10)
    cands = joint_candidates(grid.sun_vectors, lab, limits_rad=np.radians(limits))
    # two tilt branches, one of them also at theta3 -/+ 360 where that is within +/-270
    assert max(len(c) for c in cands) == 3
    assert any(np.any(np.abs(np.diff(np.sort(c[:, 2]))) > np.radians(359)) for c in cands)
    assert plan.plan_points()["targets_deg"].shape == (150, 3)
    # with Z at +/-270 the tour is no longer than with a single turn
    one_turn = ring_survey(n=150, n_rings=7, lab=lab, limits_deg=[[-180, 180], [-80, 80], [-180, 180]],
                           velocity_deg_s=V, acceleration_deg_s2=A)
    assert plan.order_info["motion_s"] <= one_turn.order_info["motion_s"] + 1e-6


def test_free_theta1_candidates_give_the_direction_and_a_shorter_tour():
    grid = ring_grid(100, n_rings=6)
    cands = joint_candidates(grid.sun_vectors, theta1=None)
    for i, c in enumerate(cands):
        np.testing.assert_allclose(sun_vector_from_joints(c), np.repeat(grid.sun_vectors[i:i + 1],
                                                                                        len(c), 0), atol=1e-10)
    held = ring_survey(n=100, n_rings=6, velocity_deg_s=V, acceleration_deg_s2=A)
    free = ring_survey(n=100, n_rings=6, velocity_deg_s=V, acceleration_deg_s2=A, theta1_deg=None)
    assert free.order_info["motion_s"] <= held.order_info["motion_s"] + 1e-6
    assert np.ptp(free.targets_deg()[:, 0]) > 1.0  # it does use the X axis


def test_resume_rebuilds_the_stored_order_without_solving(monkeypatch):
    plan = ring_survey(n=60, n_rings=5, velocity_deg_s=V, acceleration_deg_s2=A, start_deg=(3.0, -2.0, 10.0))

    def no_solve(*a, **k):
        raise AssertionError("solved again")

    monkeypatch.setattr("sequences.plans.solve_tour", no_solve)
    again = plan_from_parameters(json.loads(json.dumps(plan.parameters)), stored=plan.plan_points())
    assert [p.index for p in again.points] == [p.index for p in plan.points]
    np.testing.assert_array_equal(again.targets_deg(), plan.targets_deg())
    # a stored order that does not fit the plan is not used (here: solving is refused, so it raises)
    bad = dict(plan.plan_points(), order=np.arange(59))
    with pytest.raises(AssertionError, match="solved again"):
        plan_from_parameters(plan.parameters, stored=bad)
