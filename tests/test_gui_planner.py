"""The window's planner process: a child that does not answer costs a bounded wait, then the
plan is made in process (it hung a full-suite run once: the survey start waited for a reply
that never came, with no timeout)."""

from sail_rig.config import sim_config
from sail_rig.gui.planner import Planner
from sail_rig.session import ring_plan

LIMITS = [[-180.0, 180.0]] * 3
VALUES = {"n": 40, "n_rings": 4, "order": "serpentine"}


def test_a_child_that_answers_plans_as_the_cli_plans():
    pl = Planner()
    try:
        plan = pl.plan(sim_config(), [0.0, 0.0, 0.0], LIMITS, VALUES)
        assert pl.solved_in_child == 1 and not pl.fallback
        want = ring_plan(sim_config(), [0.0, 0.0, 0.0], LIMITS, **VALUES)
        assert [q.index for q in plan.points] == [q.index for q in want.points]
    finally:
        pl.close()


def test_no_reply_in_time_stops_the_child_and_plans_in_process():
    pl = Planner()
    pl.reply_timeout_s = 0.02  # the child's imports alone take longer
    try:
        plan = pl.plan(sim_config(), [0.0, 0.0, 0.0], LIMITS, VALUES)
        assert plan.n == 40 and pl.solved_in_child == 0
        assert "no reply" in pl.fallback
        assert pl._proc is None  # stopped, not left waiting
        again = pl.plan(sim_config(), [0.0, 0.0, 0.0], LIMITS, VALUES)  # in process from now on
        assert again.n == 40 and pl.solved_in_child == 0
    finally:
        pl.close()
