"""The whole path on the simulated rig: survey --sim (realism effects) -> calibrate -> evaluate."""

import contextlib
import io
import json

import pytest

from sail_rig.cli import main
from sail_rig.estimation import ppe_available


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.skipif(not ppe_available(), reason="needs sail_rig.ppe")
def test_simulated_rig_calibrates_and_evaluates_against_truth(tmp_path):
    cal_run, ev_run, cal = tmp_path / "cal.h5", tmp_path / "eval.h5", tmp_path / "unit.cal.json"
    for argv in (["survey", "--sim", "--out", str(cal_run), "--quiet", "--seed", "3"],
                 ["survey", "--sim", "--evaluation", "--out", str(ev_run), "--quiet", "--seed", "4"]):
        rc, _, err = _main(argv)
        assert rc == 0, err
    rc, out, err = _main(["calibrate", str(cal_run), "--out", str(cal), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert d["converged"] and d["n_used"] >= 380 and d["rms_error_deg"] < 0.02
    rc, out, err = _main(["evaluate", str(ev_run), "--cal", str(cal), "--json"])
    assert rc == 0, err
    ev = json.loads(out)
    nlsq = ev["methods"]["nlsq"]
    # The run's own truth (the simulator's sun vectors) against the calibrated model.
    assert nlsq["vs_truth"]["n_valid"] >= 395 and nlsq["vs_truth"]["rms_error_deg"] <= 0.025
    assert ev["methods"]["peak"]["mean_error_deg"] > 5 * nlsq["mean_error_deg"]  # Table 3's ordering
    assert 0.5 < ev["fidelity"]["weighted_mean_percent"] < 10
