"""The report: each figure's data (colour limits, clipping, legends, arrow key), the header and
its warnings, the noise floor, one unit per quantity, a folder that travels and the PDF."""

import contextlib
import dataclasses
import io
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from sail_rig import report_figures as rf
from sail_rig.calibration import N_PARAMS, Calibration, display_unit
from sail_rig.cli import main
from sail_rig.evaluation import (Evaluation, MethodResult, evaluate, fidelity_noise_floor, image_fidelity,
                                 reference_sun_vectors)
from sail_rig.optics import render
from sail_rig.report import param_rows, report_header, write_report
from sail_rig.survey import ring_grid

from _calib_data import TRUE_LAB, TRUE_SENSOR, survey


def _cal(**kw):
    kw.setdefault("converged", True)
    return Calibration(sensor=TRUE_SENSOR, lab=TRUE_LAB, stderr={}, correlation=np.eye(N_PARAMS), **kw)


def _result(method, errors, weights, rng):
    errors = np.asarray(errors, float)
    valid = np.isfinite(errors)
    ang = rng.uniform(0, 2 * np.pi, errors.size)
    vec = np.where(valid[:, None], np.stack([errors * np.cos(ang), errors * np.sin(ang)], axis=1), np.nan)
    return MethodResult(method, errors, vec, valid, weights, reason=np.where(valid, "", "no signal").astype(object))


def _evaluation(errors: dict, fidelity=None, synthetic=True, n=400):
    """An Evaluation with chosen per-sample errors (deg) on the default ring grid."""
    g = ring_grid(n)
    rng = np.random.default_rng(0)
    real = {m: _result(m, e, g.weights, rng) for m, e in errors.items()}
    syn = {m: _result(m, np.abs(e) * 0.9, g.weights, rng) for m, e in errors.items()} if synthetic else {}
    fid = np.full(n, 0.02) if fidelity is None else fidelity
    return Evaluation(n=n, zeta_deg=np.degrees(g.zeta), az_deg=np.degrees(g.az), ring=g.ring, weights=g.weights,
                      zeta_hi_deg=np.degrees(g.zeta_hi), real=real, synthetic=syn, fidelity=fid,
                      fidelity_floor=np.full(n, 0.015))


def _tailed(n=400, seed=1):
    """Errors like peak detection's: most near 0.25 deg, a few up to 1.632 deg."""
    e = np.abs(np.random.default_rng(seed).normal(0.25, 0.12, n))
    e[[5, 50, 90, 200, 333]] = [1.632, 1.4, 1.3, 1.2, 1.1]
    return e


# Colour scales ---------------------------------------------------------------------------------


def test_colour_scale_fits_the_data_and_clips_only_a_long_tail():
    s = rf.colour_scale(np.linspace(1.8, 3.8, 300), "%")
    assert (s.vmin, s.vmax) == (1.8, 3.8) and not s.clipped and s.extend == "neither"
    e = _tailed()
    s = rf.colour_scale(e, "deg")
    assert s.clipped and s.extend == "max" and s.vmax == pytest.approx(np.percentile(e, 98))
    assert s.data_max == pytest.approx(1.632) and s.n_above == int(np.sum(e > s.vmax))
    assert "clipped at" in s.note and "max 1.63 deg" in s.note and f"{s.n_above} sample(s) above" in s.note
    empty = rf.colour_scale([np.nan, np.nan], "deg")
    assert empty.note == "no valid samples" and not empty.clipped


# Error map (Fig. 10) ---------------------------------------------------------------------------


def test_error_map_limits_clipping_legend_and_degrees():
    n = 400
    peak = _tailed(n)
    nlsq = np.abs(np.random.default_rng(2).normal(0.01, 0.004, n))
    nlsq[[3, 4, 7]] = np.nan  # three samples without an estimate
    ev = _evaluation({"peak": peak, "nlsq": nlsq})
    d = rf.error_map_data(ev)
    assert len(d.panels) == 2 and [len(r) for r in d.panels] == [2, 2]
    p_run, p_syn = d.panels[0][0], d.panels[1][0]
    assert p_run.scale is p_syn.scale  # run and synthetic share one scale per method
    both = np.concatenate([peak, 0.9 * peak])
    assert p_run.scale.clipped and p_run.scale.vmax == pytest.approx(np.percentile(both, 98))
    assert p_run.scale.data_max == pytest.approx(1.632)
    q = d.panels[0][1].scale
    assert not q.clipped and q.vmin == pytest.approx(np.nanmin(np.concatenate([nlsq, 0.9 * nlsq])))
    assert q.vmax == pytest.approx(np.nanmax(nlsq))
    assert d.panels[0][1].n_invalid == 3 and "397/400 valid" in d.panels[0][1].title
    assert rf.INVALID_LABEL in d.legend and rf.CLIPPED_LABEL in d.legend
    assert d.rmax_deg == pytest.approx(70.0) and "boresight angle, deg" in d.suptitle
    assert not re.search(r"\brad\b", d.suptitle)
    fig = rf.draw_polar_map(d)
    try:
        axes = [a for a in fig.axes if a.name == "polar"]
        assert axes[0].get_ylim()[1] == pytest.approx(70 * 1.03)  # the radius is in degrees
        assert [t.get_text() for t in axes[0].get_yticklabels()] == ["20°", "40°", "60°"]
        bars = [a for a in fig.axes if a.name != "polar"]
        extends = [b._colorbar.extend for b in bars]
        assert extends == ["max", "neither", "max", "neither"]
        texts = [t.get_text() for a in axes for t in a.texts]
        assert sum("clipped at" in t for t in texts) == 2
        legend = [t.get_text() for t in fig.legends[0].get_texts()]
        assert legend == d.legend
    finally:
        fig.clf()


def test_error_map_without_invalid_samples_has_no_invalid_legend():
    ev = _evaluation({"linear_phase": np.abs(np.random.default_rng(3).normal(0.01, 0.003, 400))}, synthetic=False)
    d = rf.error_map_data(ev)
    assert d.legend == ["valid sample (colour: error, deg)"]


# Residual vectors ------------------------------------------------------------------------------


def test_residual_vectors_have_a_scale_key():
    e = np.abs(np.random.default_rng(4).normal(0.01, 0.005, 400))
    e[10] = 0.0419
    ev = _evaluation({"nlsq": e}, synthetic=False)
    d = rf.residual_vector_data(ev, "nlsq")
    assert d.longest_deg == pytest.approx(0.0419)
    assert d.key_deg == 0.02 and d.key_length_plot == pytest.approx(0.02 * d.scale)
    assert d.longest_deg * d.scale == pytest.approx(rf.LONGEST_ARROW_PLOT_DEG)
    fig = rf.draw_residual_vectors(ev, "nlsq")
    try:
        ax = fig.axes[0]
        keys = [c for c in ax.get_children() if type(c).__name__ == "QuiverKey"]
        assert len(keys) == 1 and keys[0].U == pytest.approx(d.key_length_plot)
        assert keys[0].text.get_text() == "0.02 deg error"
        assert "deg" in ax.get_xlabel() and "deg" in ax.get_ylabel()
    finally:
        fig.clf()


def test_residual_vectors_with_no_valid_sample_claim_nothing():
    ev = _evaluation({"nlsq": np.full(400, np.nan)}, synthetic=False)
    d = rf.residual_vector_data(ev, "nlsq")
    assert np.isnan(d.longest_deg) and "no valid samples" in d.title and "longest" not in d.title
    assert d.legend == [rf.INVALID_LABEL]
    fig = rf.draw_residual_vectors(ev, "nlsq")
    try:
        ax = fig.axes[0]
        assert not [c for c in ax.get_children() if type(c).__name__ == "QuiverKey"]
        assert [t.get_text() for t in ax.get_legend().get_texts()] == [rf.INVALID_LABEL]
    finally:
        fig.clf()


# Fidelity and its noise floor -----------------------------------------------------------------


def test_fidelity_colour_range_fits_the_data_and_floor_is_shown():
    fid = np.linspace(0.018, 0.038, 400)
    ev = _evaluation({"nlsq": np.full(400, 0.01)}, fidelity=fid, synthetic=False)
    d = rf.fidelity_data(ev)
    s = d.map.panels[0][0].scale
    assert (s.vmin, s.vmax) == pytest.approx((1.8, 3.8)) and not s.clipped
    assert "noise floor 1.50%" in d.map.suptitle and "paper 3.2%" in d.map.suptitle
    assert any("noise floor" in x for x in d.legend) and len(d.legend) == 5
    fig = rf.draw_fidelity(ev)
    try:
        hist = [a for a in fig.axes if a.name != "polar" and a.get_legend() is not None][0]
        assert [t.get_text() for t in hist.get_legend().get_texts()] == d.legend
        assert "% of peak" in hist.get_xlabel()
    finally:
        fig.clf()


def test_fidelity_leaves_out_samples_no_method_could_read():
    fid = np.linspace(0.018, 0.038, 400)
    e = np.full(400, 0.01)
    dark = np.arange(0, 400, 16)  # 25 dark frames: no estimate, and an image unlike any model
    fid[dark], e[dark] = 0.6, np.nan
    ev = _evaluation({"nlsq": e, "peak": e.copy()}, fidelity=fid, synthetic=False)
    assert ev.fidelity_stats().n_valid == 375 and ev.fidelity_stats().max < 0.04
    d = rf.fidelity_data(ev)
    s = d.map.panels[0][0].scale
    assert s.vmax < 3.9 and not s.clipped and d.n_excluded == 25
    assert "25 sample(s) without any valid estimate excluded" in d.map.suptitle
    assert rf.INVALID_LABEL in d.map.legend
    assert ev.to_dict()["fidelity"]["n_used"] == 375
    h = report_header(ev, _cal(), None, "run.h5")
    assert h.warnings == [ev.usability.warning()]  # said once, not again per method
    assert h.warnings[0].startswith("results from 375 of 400 planned samples valid")
    e2 = e.copy()
    e2[[1, 2]] = np.nan  # two more lost by NLSQ alone
    ev2 = _evaluation({"nlsq": e2, "peak": e.copy()}, fidelity=fid, synthetic=False)
    w2 = report_header(ev2, _cal(), None, "run.h5").warnings
    assert len(w2) == 2 and w2[1].startswith("NLSQ: 2 sample(s) that other methods measured have no valid estimate")


def test_noise_floor_of_a_perfect_model():
    cal = _cal()
    s = survey(0.0, seed=3, n=200)
    s_ref = reference_sun_vectors(s.joints_deg, cal)
    noisy = render(TRUE_SENSOR, s_ref, rng=np.random.default_rng(5))  # the paper model, sigma_g = 1%
    counts = np.round(noisy * 3000 + 200).astype(np.uint16)
    fid = image_fidelity(counts, s_ref, cal)
    floor = fidelity_noise_floor(counts, s_ref, cal, np.random.default_rng(6))
    # On raw counts the minimum subtraction alone lifts 1% noise to about 2.9% (the 2.95%) ...
    assert 0.026 < np.mean(fid) < 0.033
    # ... and a perfect model sits on its noise floor.
    assert np.mean(floor) == pytest.approx(np.mean(fid), abs=0.002)
    # Float (already normalised) images are not prepared: the floor is the noise itself.
    floor_f = fidelity_noise_floor(noisy.astype(np.float32), s_ref, cal, np.random.default_rng(7))
    assert np.mean(floor_f) == pytest.approx(0.01, abs=0.0015)
    # A model that is wrong scores above its floor.
    wide = render(dataclasses.replace(TRUE_SENSOR, w=12e-6), s_ref, rng=np.random.default_rng(8))
    wrong = np.round(wide * 3000 + 200).astype(np.uint16)
    assert np.mean(image_fidelity(wrong, s_ref, cal)) > np.mean(fidelity_noise_floor(wrong, s_ref, cal)) + 0.005


# Header, warnings, units ----------------------------------------------------------------------


class _Run:
    """What the header reads of a run file (attributes, plan, counts)."""

    def __init__(self, n, planned, attrs):
        self.n, self.attrs = n, attrs
        self.plan = {"n": planned}
        self.plan_points = {}
        self.count = np.array([planned])


def test_header_has_every_item_and_every_warning():
    n = 400
    e = np.abs(np.random.default_rng(9).normal(0.01, 0.003, n))
    e[:100] = np.nan  # 300 of 400 valid
    ev = _evaluation({"nlsq": e, "peak": np.full(n, np.nan)}, synthetic=False)
    attrs = {"created": "2026-01-02T03:04:05+0000", "software_version": "0.0.9", "rig_description": "rig A",
             "sensor_id": "SS-330 #17", "simulated": True, "note": "lamp at 1.2 m",
             "rig_options": '{"seed": 42}', "plan_name": "ring_survey"}
    cal = _cal(converged=False, message="maxeval reached", n_used=380, n_rejected=40,
               rejected={"beyond 45 deg": 40})
    h = report_header(ev, cal, _Run(380, 400, attrs), "run.h5", "unit.cal.json", now=0.0)
    assert h.value("report date").startswith("1970-01-01")
    assert "sail-rig" in h.value("software") and "0.0.9" in h.value("software")
    assert h.value("rig") == "rig A - SIMULATED" and h.value("sensor") == "SS-330 #17"
    assert h.value("simulator seed") == "42" and h.value("note") == "lamp at 1.2 m"
    assert h.value("samples") == "380 recorded of 400 planned"
    assert "NLSQ 300" in h.value("valid samples (run images)") and "Peak detection 0" in h.value(
        "valid samples (run images)")
    w = "\n".join(h.warnings)
    assert "run incomplete: 380 of 400" in w
    assert "NLSQ: too few valid samples, 300 of 400" in w
    assert "Peak detection: no valid samples of 400" in w
    assert "calibration did not settle (not converged: maxeval reached)" in w
    assert "rejected 40 of 420" in w
    real = report_header(ev, _cal(), _Run(400, 400, {**attrs, "simulated": False}), "run.h5")
    assert real.value("rig").endswith("real hardware") and real.value("simulator seed").startswith("not applicable")
    assert not any("incomplete" in x or "calibration" in x for x in real.warnings)


def test_one_unit_per_parameter_everywhere():
    cal = _cal()
    rows = {r[0]: r for r in param_rows(cal)}
    assert rows["psi"][3] == "mrad" and float(rows["psi"][1]) == pytest.approx(-785.0)
    summary = cal.summary()
    assert re.search(r"psi\s+-785\.0+\s+\S+\s+mrad", summary)
    from sail_rig.gui.analysis import param_rows as gui_rows

    gui = {r[0]: r for r in gui_rows(cal)}
    for k in cal.params:
        assert gui[k][3] == rows[k][3] == display_unit(k)[0]
        assert gui[k][1] == pytest.approx(float(rows[k][1]), rel=1e-6)


# The report as files -------------------------------------------------------------------------


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]


def test_report_folder_is_self_contained_and_pdf_holds_the_same(tmp_path):
    cal = _cal()
    s = survey(0.5, seed=4, n=60)
    g = s.grid
    ev = evaluate(s.joints_deg, s.images(), cal, g.ring, g.weights, np.degrees(g.zeta_hi), methods=("nlsq",))
    out = tmp_path / "rep"
    files = write_report(ev, cal, out, run_name="eval.h5", cal_name="unit.cal.json", pdf=True)
    names = sorted(Path(f).name for f in files)
    assert names == ["cumulative_error.png", "error_map.png", "fidelity.png", "index.html", "report.pdf",
                     "residual_vectors.png"]
    page = (out / "index.html").read_text()
    p = _Refs()
    p.feed(page)
    assert p.refs and all(not re.match(r"^[a-z]+:|^/|\.\.", r) for r in p.refs)  # relative, inside the folder
    assert all((out / r).is_file() for r in p.refs) and "report.pdf" in p.refs
    assert "http" not in page and "@import" not in page
    for item in ("report date", "software", "samples", "Warnings" if "WARNING" in page else "No warnings"):
        assert item in page
    assert "noise floor" in page.lower() and "what each method does on ideal images" in page
    pdf = (out / "report.pdf").read_bytes()
    assert pdf[:5] == b"%PDF-"
    n_pages = len(re.findall(rb"/Type\s*/Page[^s]", pdf))
    assert n_pages == 4 + 2  # the four figures, the text (header, Table 3, fidelity), the parameters


def test_report_command_prints_header_once_and_table_unless_told(tmp_path):
    from _calib_data import write_run
    from sail_rig.calibration import save

    s = survey(0.5, seed=5, n=60)
    run = tmp_path / "eval.h5"
    write_run(run, s, image_dtype="uint16")
    cal_file = tmp_path / "true.cal.json"
    save(_cal(), cal_file)

    def call(argv):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(argv)
        return rc, out.getvalue(), err.getvalue()

    rc, out, err = call(["report", str(run), "--cal", str(cal_file), "--out", str(tmp_path / "r1"),
                         "--methods", "nlsq", "--pdf", str(tmp_path / "one.pdf")])
    assert rc == 0, err
    assert out.count("Table 3 (") == 1 and out.count("report date:") == 1 and "noise floor" in out
    assert "simulated or real not recorded" in out  # a minimal file does not say
    assert (tmp_path / "one.pdf").read_bytes()[:5] == b"%PDF-"
    rc, out, err = call(["report", str(run), "--cal", str(cal_file), "--out", str(tmp_path / "r2"),
                         "--methods", "nlsq", "--no-table"])
    assert rc == 0, err
    assert "Table 3 (" not in out and "report date:" in out
    rc, _, err = call(["report", str(run), "--cal", str(cal_file), "--out", str(tmp_path / "r3"),
                       "--pdf", str(tmp_path / "x.png")])
    assert rc == 2 and "must end in .pdf" in err
