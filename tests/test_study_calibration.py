"""The calibration study: plans surveyed on simulated units in process, calibrated, scored."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from sail_rig.cli import main
from sail_rig.study.calibration import PlanSpec, build_plan, parse_plan


def test_plan_syntax_and_passes():
    assert parse_plan("n=200,rings=9,zeta=60") == PlanSpec(200, 9, 60.0, (0.0,))
    ps = parse_plan("n=120,rings=7,zeta=70,theta1=0+30")
    plan = build_plan(ps)
    first = [p for p in plan.points if p.ring < 7]
    second = [p for p in plan.points if p.ring >= 7]
    assert len(first) == 120 and 0 < len(second) < 120  # the 30 deg pass reaches zeta >= 30 only
    assert all(abs(p.target_deg[0] - 30.0) < 1e-9 and p.zeta_deg >= 30 - 1e-9 for p in second)
    assert sorted(p.index for p in plan.points) == list(range(plan.n))
    assert int(np.sum(plan.rings["count"])) == plan.n
    for bad, msg in [("n=400,rings=13,zeta=70,colour=red", "unknown key 'colour'"), ("n=ten", "not a number"),
                     ("n=400,theta1=75", "below the zeta limit"), ("n=5", "at least 20 points"),
                     # accepted before the qa round (the default plan ran; the last value won):
                     ("", "an empty plan"), ("n=40,zeta=70,zeta=60", "zeta is given twice")]:
        with pytest.raises(ValueError, match=msg):
            parse_plan(bad)


def test_small_study_achieved_against_predicted(tmp_path, capsys):
    out = tmp_path / "cal.nc"
    rc = main(["study", "calibration", "--plans", "n=60,rings=5,zeta=70", "--units", "2", "--seed", "3",
               "--in-process", "--quiet", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert (tmp_path / "cal.png").stat().st_size > 10_000
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    m = ds["model_rms_error_deg"].values
    assert m.shape == (1, 2) and np.all(np.isfinite(m)) and np.all(m < 0.05)
    ratio = ds["model_error_median_deg"].item() / ds["predicted_model_rms_deg"].item()
    assert 0.4 < ratio < 2.5, text
    assert ds["planned_time_s"].item() > 0 and ds["n_used"].values.min() >= 50
    assert list(ds.param.values)[:2] == ["h", "rho_x"]
    assert "n=60,rings=5,zeta=70" in text and "predicted" in text
    assert math.isfinite(ds["measured_noise_deg"].item())
