"""``sail-rig plan``: the plan, its order, planned motion, estimate and limit check, nothing moved."""

import json

import pytest

from sail_rig.cli import main
from sequences.ordering import path_motion_s
from sequences.plans import ring_survey


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SAIL_RIG_CACHE_DIR", str(tmp_path / "tours"))


def test_plan_json_reports_order_motion_estimate_and_limits(capsys):
    assert main(["plan", "--sim", "--n", "60", "--rings", "5", "--velocity", "20", "--acceleration", "40",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n"] == 60 and d["order"] == "tour" and sorted(d["visiting_order"]) == list(range(60))
    assert d["velocity_deg_s"] == [20.0] * 3 and d["acceleration_deg_s2"] == [40.0] * 3
    plan = ring_survey(n=60, n_rings=5, velocity_deg_s=[20.0] * 3, acceleration_deg_s2=[40.0] * 3,
                       limits_deg=[[-180, 180]] * 3)
    assert [p.index for p in plan.points] == d["visiting_order"]
    assert d["motion_s"] == pytest.approx(path_motion_s([p.target_deg for p in plan.points], [20] * 3, [40] * 3))
    e = d["estimate"]
    assert d["estimated_s"] == pytest.approx(d["motion_s"] + e["settle_s"] + e["measurement_s"] + e["transfer_s"])
    assert d["limits"] == {"ok": True, "n_violations": 0, "violations": []}
    # serpentine plans more motion; without overlap every transfer counts
    assert main(["plan", "--sim", "--n", "60", "--rings", "5", "--velocity", "20", "--acceleration", "40",
                 "--order", "serpentine", "--no-overlap", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["motion_s"] > d["motion_s"] and s["estimate"]["transfer_s"] == pytest.approx(60 * 0.06)


def test_plan_names_targets_outside_the_limits(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[stage]\ndriver = "sim"\n[stage.axes.Y]\nlo_deg = -45.0\nhi_deg = 45.0\n[sensor]\ndriver = "sim"\n')
    assert main(["plan", "--config", str(cfg), "--n", "50", "--rings", "5"]) == 1
    out = capsys.readouterr().out
    assert "outside the software limits" in out and "axis Y" in out


@pytest.mark.parametrize("args, message", [(["--velocity", "-3"], "--velocity must be a positive"),
                                           (["--theta1", "abc"], "--theta1 must be"),
                                           (["--start", "1,2"], "--start must be three"),
                                           # accepted before the qa round: a speed past the device's, a
                                           # start beyond the travel
                                           (["--velocity", "1e9"], "--velocity 1e+09 is above the stage's maximum 360"),
                                           (["--acceleration", "5000"], "is above the stage's maximum 3600"),
                                           (["--start", "500,0,0"], "axis X at 500 deg is beyond the stage's travel")])
def test_plan_refuses_bad_options(args, message, capsys):
    assert main(["plan", "--sim", "--n", "20", "--rings", "3", *args]) == 2
    assert message in capsys.readouterr().err


def test_plan_eta_is_the_remaining_estimate_times_actual_over_planned():
    import numpy as np

    from sequences.estimate import Estimate, PlanEta

    est = Estimate(n=4, motion_s=0, settle_s=0, measurement_s=0, transfer_s=0,
                   per_point_s=np.array([1.0, 2.0, 3.0, 4.0]))
    eta = PlanEta(est, prior_points=0)
    assert eta.eta_s(0, 0.0) == 10.0  # nothing done yet: the plan's own estimate
    assert eta.eta_s(2, 4.5) == pytest.approx(7.0 * 1.5)  # 1.5x slower than planned so far
    with_prior = PlanEta(est)  # five average points (12.5 s) of prior at ratio 1
    assert with_prior.eta_s(1, 3.0) == pytest.approx(9.0 * (3.0 + 12.5) / (1.0 + 12.5))
