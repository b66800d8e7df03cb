"""The operator's report: one self-contained folder (index.html and PNG figures), or one PDF.

The report is a list of sections (``SECTIONS``): each builder takes the
``ReportContext`` and returns a ``Section`` (HTML, plain text for the terminal and
the PDF, figures) or None.  Add a section by appending a builder.  The figures'
data come from ``sail_rig.report_figures`` (tested there, not on pixels).

Sections: the header (date, software, rig and sensor, simulated or real, seed,
note, planned and recorded samples, valid samples per method, every warning);
Table 3 beside the paper's, with what each column means; image fidelity with its
noise floor; the figures (Figs. 10, 11, residual vectors, Fig. 7); the calibrated
parameters with standard errors and the strongly correlated pairs.
"""

from __future__ import annotations

import html
import json
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import report_figures as rf
from .calibration import CORRELATION_NOTE, PARAM_NAMES, Calibration, display_unit
from .evaluation import METHOD_LABELS, PAPER_FIDELITY_PERCENT, PAPER_TABLE3, TABLE3_LEGEND, Evaluation

MIN_VALID_FRACTION = 0.9  # fewer valid samples than this share of the run: a warning
MAX_REJECTED_FRACTION = 0.05  # calibration samples rejected beyond this share: a warning
SETTLED_STEP_SIGMA = 0.01  # the calibration's last Gauss-Newton step, in standard errors


# Header --------------------------------------------------------------------------------------


@dataclass
class ReportHeader:
    items: list[tuple[str, str]]  # (label, value) in order
    warnings: list[str]

    def text(self) -> str:
        w = max(len(k) for k, _ in self.items)
        lines = [f"  {k + ':':{w + 1}s} {v}" for k, v in self.items]
        lines += [f"  WARNING: {x}" for x in self.warnings] or ["  warnings: none"]
        return "\n".join(lines)

    def value(self, label: str) -> str:
        return dict(self.items)[label]


def _attr_json(attrs: dict, key: str) -> dict:
    try:
        v = json.loads(attrs.get(key) or "{}")
        return v if isinstance(v, dict) else {}
    except (TypeError, ValueError):
        return {}


def planned_samples(run) -> int | None:
    """The survey's planned samples (``evaluation.planned_samples``), or None without a run."""
    from .evaluation import planned_samples as planned

    return None if run is None else planned(run)


def _reason_counts(r, which) -> str:
    """'12 no peaks found, 3 ...' for the samples ``which`` of a MethodResult."""
    reason = np.asarray(r.reason, dtype=object)
    which = np.asarray(which, bool)
    if reason.size != which.size or not np.any(which):
        return ""
    why = [str(x) or "no sun direction from the peaks" for x in reason[which]]
    names, counts = np.unique(why, return_counts=True)
    order = np.argsort(counts)[::-1]
    return ", ".join(f"{counts[i]} {names[i]}" for i in order)


def report_warnings(ev: Evaluation, cal: Calibration, run=None, extra=()) -> list[str]:
    """Every condition a reader must know before trusting the numbers."""
    out = list(extra)
    use = ev.usability.warning()  # valid samples of those planned, and why the rest are not
    if use and use not in out:
        out.append(use)
    planned = planned_samples(run)
    if planned is not None and run is not None and run.n < planned:
        out.append(f"run incomplete: {run.n} of {planned} planned samples recorded")
    some = (np.any([np.asarray(r.valid, bool) for r in ev.real.values()], axis=0) if ev.real
            else np.zeros(ev.n, dtype=bool))
    for m, r in ev.real.items():
        s = r.stats
        label = METHOD_LABELS.get(m, m)
        valid = np.asarray(r.valid, bool)
        own = ~valid & some  # lost by this method although another measured them (not in the line above)
        reasons = _reason_counts(r, own)
        if s.n_valid == 0:
            out.append(f"{label}: no valid samples of {s.n}; its statistics are undefined")
        elif s.n_valid < MIN_VALID_FRACTION * s.n:
            out.append(f"{label}: too few valid samples, {s.n_valid} of {s.n} ({100 * s.n_valid / max(s.n, 1):.0f}%, "
                       f"below {100 * MIN_VALID_FRACTION:.0f}%)" + (f"; of those other methods measured: {reasons}"
                                                                     if reasons else ""))
        elif np.any(own):
            out.append(f"{label}: {int(own.sum())} sample(s) that other methods measured have no valid estimate "
                       f"({reasons})")
    for m, why in ev.unavailable.items():
        out.append(f"{METHOD_LABELS.get(m, m)} not run: {why}")
    if not cal.converged:
        out.append(f"calibration did not settle (not converged: {cal.message or 'no message'})")
    elif np.isfinite(cal.gn_step_sigma) and cal.gn_step_sigma > SETTLED_STEP_SIGMA:
        out.append(f"calibration did not settle: its last Gauss-Newton step was {cal.gn_step_sigma:.2g} "
                   f"standard errors (settled below {SETTLED_STEP_SIGMA:g})")
    total = cal.n_used + cal.n_rejected
    if total and cal.n_rejected > MAX_REJECTED_FRACTION * total:
        out.append(f"calibration rejected {cal.n_rejected} of {total} samples ("
                   + ", ".join(f"{v} {k}" for k, v in cal.rejected.items()) + ")")
    if cal.strong_pairs:
        out.append("calibration: strongly correlated parameters (|r| > 0.99): "
                   + ", ".join(f"{a}/{b} {r:+.4f}" for a, b, r in cal.strong_pairs))
    return out


def report_header(ev: Evaluation, cal: Calibration, run=None, run_name: str = "run", cal_name: str = "",
                  seed: int = 0, now: float | None = None, extra_warnings=()) -> ReportHeader:
    from sail_rig import __version__

    attrs = dict(run.attrs) if run is not None else {}
    options = _attr_json(attrs, "rig_options")
    simulated = attrs.get("simulated")
    sim = None if simulated is None else bool(simulated)
    planned = planned_samples(run)
    recorded = run.n if run is not None else ev.n
    valid = ", ".join(f"{METHOD_LABELS.get(m, m)} {r.stats.n_valid}" for m, r in ev.real.items()) or "none run"
    status = "converged" if cal.converged else "NOT CONVERGED"
    items = [
        ("report date", time.strftime("%Y-%m-%d %H:%M:%S %z", time.localtime(now))),
        ("software", f"sail-rig {__version__} (run written by {attrs.get('software_version', 'unknown')})"),
        ("run file", f"{run_name} (created {attrs.get('created', 'unknown')})"),
        ("rig", (attrs.get("rig_description") or "not recorded")
         + {True: " - SIMULATED", False: " - real hardware", None: " - simulated or real not recorded"}[sim]),
        ("sensor", str(attrs.get("sensor_id") or "not recorded")),
        ("simulator seed", ("not recorded" if options.get("seed") is None else str(options["seed"]))
         if sim else "not applicable (real rig)" if sim is False else "not recorded"),
        ("note", str(attrs.get("note") or "(none)")),
        ("plan", f"{attrs.get('plan_name', 'not recorded')}"),
        ("samples", f"{recorded} recorded of {planned if planned is not None else 'unknown'} planned"),
        ("valid samples (run images)", f"{valid} (of {ev.n})"),
        ("calibration", f"{cal_name or cal.source or '?'} ({status}; from {cal.source or '?'}; {cal.n_used} used, "
                        f"{cal.n_rejected} rejected; residual rms {cal.rms_error_deg:.4f} deg; peaks by {cal.method})"),
        ("synthetic images", f"paper model, calibrated sensor, noise sigma_g {cal.sensor.sigma_g:g}, seed {seed}"),
    ]
    return ReportHeader(items, report_warnings(ev, cal, run, extra_warnings))


# Sections ------------------------------------------------------------------------------------


@dataclass
class FigureSpec:
    name: str  # file name in the report folder
    caption: str
    draw: Callable[[], object]  # returns a matplotlib Figure


@dataclass
class Section:
    title: str
    html: str
    text: str
    figures: list[FigureSpec] = field(default_factory=list)


@dataclass
class ReportContext:
    ev: Evaluation
    cal: Calibration
    header: ReportHeader
    run: object = None
    run_name: str = "run"
    cal_name: str = ""


def _fmt(v, digits=4):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def header_section(ctx: ReportContext) -> Section:
    h = ctx.header
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in h.items)
    warn = ("<div class=\"warn\"><b>Warnings</b><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in h.warnings)
            + "</ul></div>") if h.warnings else "<p class=\"ok\">No warnings.</p>"
    return Section("Run and report", f"<table class=\"header\">{rows}</table>{warn}", h.text())


def table3_text(ev: Evaluation) -> str:
    return ev.table(legend=True)


def table3_section(ctx: ReportContext) -> Section:
    ev = ctx.ev
    d = ev.to_dict()["methods"]
    rows = []
    for m, r in d.items():
        syn = r.get("synthetic", {})
        paper = PAPER_TABLE3.get(m)
        if not r.get("available", True):
            rows.append(f"<tr><td>{METHOD_LABELS.get(m, m)}</td><td colspan=8>not run: "
                        f"{html.escape(str(r.get('reason', '')))}</td>"
                        + (f"<td>{paper[0]:.3f}</td><td>{paper[1]:.2f}</td><td>{paper[2]:.3f}</td>"
                           f"<td>{paper[3]:.2f}</td>" if paper else "<td></td>" * 4) + "</tr>")
            continue
        rows.append(
            f"<tr><td>{METHOD_LABELS.get(m, m)}</td>"
            f"<td>{_fmt(syn.get('mean_error_deg'))}</td><td>{_fmt(syn.get('rms_error_deg'))}</td>"
            f"<td>{_fmt(syn.get('performance_index'), 2)}</td>"
            f"<td>{_fmt(r.get('mean_error_deg'))}</td><td>{_fmt(r.get('rms_error_deg'))}</td>"
            f"<td>{_fmt(r.get('max_error_deg'), 3)}</td><td>{r.get('n_valid', 0)}</td>"
            f"<td>{_fmt(r.get('performance_index'), 2)}</td>"
            + (f"<td>{paper[0]:.3f}</td><td>{paper[1]:.2f}</td><td>{paper[2]:.3f}</td><td>{paper[3]:.2f}</td>"
               if paper else "<td></td>" * 4) + "</tr>")
    legend = list(TABLE3_LEGEND[:5]) + ["index: performance index, peak detection's mean on the run images "
                                        "divided by the method's mean (the paper's definition)"]
    body = ("<table><tr><th rowspan=2>method</th><th colspan=3>synthetic images</th>"
            "<th colspan=5>run images</th><th colspan=4>paper (Table 3)</th></tr>"
            "<tr><th>mean, deg</th><th>rms, deg</th><th>index</th><th>mean, deg</th><th>rms, deg</th>"
            "<th>max, deg</th><th>n valid</th><th>index</th><th>syn. mean, deg</th><th>index</th>"
            "<th>real mean, deg</th><th>index</th></tr>" + "".join(rows) + "</table>"
            "<ul class=\"legend\">" + "".join(f"<li>{html.escape(t)}</li>" for t in legend) + "</ul>")
    return Section("Accuracy of the peak-position methods (Table 3)", body, table3_text(ev))


def fidelity_section(ctx: ReportContext) -> Section:
    ev = ctx.ev
    f, fl = ev.fidelity_stats(), ev.fidelity_floor_stats()
    text = (f"Image fidelity (Fig. 7): solid-angle-weighted mean rms difference between the prepared logged images "
            f"and the noise-free paper-model images of the calibrated sensor: {100 * f.mean:.2f}% of the peak "
            f"(max {100 * f.max:.2f}%). Noise floor: {100 * fl.mean:.2f}%, what a perfect model would score with "
            f"this run's noise (each image's background noise, the same peak height, rounding and preparation); "
            f"the model's own misfit is what lies above it. Paper: {PAPER_FIDELITY_PERCENT}%."
            + (f" {ev.n - f.n_valid} sample(s) without a valid estimate by any method (a dark or lost image) are "
               f"not in these statistics." if f.n_valid < ev.n else ""))
    return Section("Image fidelity", f"<p>{html.escape(text)}</p>", text)


def figures_section(ctx: ReportContext) -> Section:
    ev = ctx.ev
    figs = []
    if ev.real:
        figs.append(FigureSpec("error_map.png", "Error over the field of view per method, run and synthetic images "
                               "on one colour scale per method (cf. Fig. 10)", lambda: rf.draw_error_map(ev)))
        figs.append(FigureSpec("cumulative_error.png", "Cumulative weighted mean error against boresight angle "
                               "(cf. Fig. 11)", lambda: rf.draw_cumulative(ev)))
        vm = next((m for m in ("nlsq", "nlsq_model", "linear_phase") if m in ev.real), next(iter(ev.real)))
        figs.append(FigureSpec("residual_vectors.png", f"Error vectors of {METHOD_LABELS.get(vm, vm)} on the run "
                               "images (estimate minus Eq. 51 reference, exaggerated; see the key)",
                               lambda: rf.draw_residual_vectors(ev, vm)))
    figs.append(FigureSpec("fidelity.png", "Image fidelity: logged against simulated images, with the noise floor "
                           "(cf. Fig. 7)", lambda: rf.draw_fidelity(ev)))
    return Section("Figures", "", "\n".join(f"  {s.name}: {s.caption}" for s in figs), figs)


def param_rows(cal: Calibration) -> list[tuple[str, str, str, str]]:
    rows = []
    for k, v in cal.params.items():
        unit, f = display_unit(k)
        se = "fixed" if k in cal.fixed else f"{cal.stderr.get(k, 0.0) * f:.3g}"
        rows.append((k, f"{v * f:.6f}", se, unit))
    return rows


def params_section(ctx: ReportContext) -> Section:
    cal = ctx.cal
    rows = param_rows(cal)
    body = ("<table><tr><th>parameter</th><th>value</th><th>std. error</th><th>unit</th></tr>"
            + "".join(f"<tr><td>{a}</td><td>{b}</td><td>{c}</td><td>{d}</td></tr>" for a, b, c, d in rows)
            + "</table><p>Standard errors: one standard error of the fit, from its Jacobian at the optimum.</p>")
    pairs = cal.strong_pairs
    ptxt = ("Strongly correlated pairs (|r| > 0.99): " + ", ".join(f"{a}/{b} ({r:+.4f})" for a, b, r in pairs)
            + ". " + CORRELATION_NOTE if pairs else "No pair of parameters is correlated beyond |0.99|.")
    body += f"<p>{html.escape(ptxt)}</p>"
    text = "\n".join([f"  {'param':8s} {'value':>14s} {'std err':>10s}  unit"]
                     + [f"  {a:8s} {b:>14s} {c:>10s}  {d}" for a, b, c, d in rows]
                     + ["  (std err: one standard error of the fit, from its Jacobian at the optimum)", "  " + ptxt])
    return Section("Calibrated parameters", body, text)


def _optics_section(ctx: ReportContext) -> Section | None:
    from .report_optics import optics_section  # the image model and error budget (issue 13)

    return optics_section(ctx)


SECTIONS: list[Callable[[ReportContext], Section | None]] = [
    header_section, table3_section, fidelity_section, figures_section, params_section, _optics_section,
]


def build_sections(ctx: ReportContext, extra=()) -> list[Section]:
    return [s for s in (b(ctx) for b in list(SECTIONS) + list(extra)) if s is not None]


# Output ---------------------------------------------------------------------------------------

CSS = ("body{font-family:sans-serif;max-width:1150px;margin:auto;padding:0 1em}table{border-collapse:collapse}"
       "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}table.header th,table.header td"
       "{text-align:left}td:first-child{text-align:left}"
       ".warn{background:#fff0f0;border:1px solid #d08080;padding:4px 10px;margin:8px 0}"
       ".ok{color:#206020}img{max-width:100%}figcaption{font-size:90%;color:#333}ul.legend{font-size:90%}")


def _html_page(title: str, sections: list[Section], pdf_name: str | None) -> str:
    body = [f"<h1>{html.escape(title)}</h1>"]
    if pdf_name:
        body.append(f"<p>The same report as one file: <a href=\"{html.escape(pdf_name)}\">{html.escape(pdf_name)}</a>"
                    "</p>")
    for s in sections:
        body.append(f"<h2>{html.escape(s.title)}</h2>{s.html}")
        for spec in s.figures:
            body.append(f"<figure><img src=\"{html.escape(spec.name)}\" alt=\"{html.escape(spec.caption)}\">"
                        f"<figcaption>{html.escape(spec.caption)}</figcaption></figure>")
    return ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>" + html.escape(title) + "</title><style>"
            + CSS + "</style></head><body>" + "\n".join(body) + "</body></html>\n")


def _text_pages(plt, pdf, title: str, text: str, lines_per_page: int = 56) -> None:
    lines = text.splitlines() or [""]
    import textwrap

    wrapped = []
    for ln in lines:
        indent = len(ln) - len(ln.lstrip())
        wrapped += textwrap.wrap(ln, 112, subsequent_indent=" " * (indent + 2)) or [""]
    for start in range(0, len(wrapped), lines_per_page):
        fig = plt.figure(figsize=(11.69, 8.27))  # A4 landscape
        fig.text(0.04, 0.95, title + (f" (page {start // lines_per_page + 1})" if start else ""), fontsize=13,
                 weight="bold", va="top")
        fig.text(0.04, 0.91, "\n".join(wrapped[start:start + lines_per_page]), family="monospace", fontsize=8,
                 va="top")
        pdf.savefig(fig)
        plt.close(fig)


def write_report(ev: Evaluation, cal: Calibration, out_dir, run_name: str = "run", cal_name: str = "", run=None,
                 pdf: str | bool | None = None, seed: int = 0, extra_sections=(), extra_warnings=(),
                 header: ReportHeader | None = None) -> list[str]:
    """Write the PNG figures and index.html into ``out_dir`` (and, with ``pdf``, the same content as one
    PDF: True for ``out_dir/report.pdf`` or a path); returns the files written."""
    os.makedirs(out_dir, exist_ok=True)
    header = header or report_header(ev, cal, run, run_name, cal_name, seed=seed, extra_warnings=extra_warnings)
    ctx = ReportContext(ev, cal, header, run, run_name, cal_name)
    sections = build_sections(ctx, extra_sections)
    plt = rf._plt()
    files = []
    pdf_path = None
    if pdf:
        pdf_path = os.path.join(out_dir, "report.pdf") if pdf is True else os.fspath(pdf)
    title = f"sail-rig report: {os.path.basename(str(run_name))}"
    pages = None
    if pdf_path:
        from matplotlib.backends.backend_pdf import PdfPages

        pages = PdfPages(pdf_path, metadata={"Title": title, "Creator": "sail-rig"})
    pending: list[str] = []  # text sections waiting for a PDF page

    def flush():
        if pages is not None and pending:
            _text_pages(plt, pages, title, "\n\n".join(pending))
        pending.clear()

    try:
        for s in sections:
            if s.text and not s.figures:
                pending.append(s.title.upper() + "\n" + s.text)
                continue
            flush()
            for spec in s.figures:
                fig = spec.draw()
                try:
                    p = os.path.join(out_dir, spec.name)
                    fig.savefig(p, dpi=100)
                    files.append(p)
                    if pages is not None:
                        fig.text(0.01, 0.003, spec.caption, fontsize=7, va="bottom", ha="left", style="italic")
                        pages.savefig(fig)
                finally:
                    plt.close(fig)
        flush()
    finally:
        if pages is not None:
            pages.close()
            files.append(pdf_path)
    rel_pdf = None
    if pdf_path and os.path.dirname(os.path.abspath(pdf_path)) == os.path.abspath(out_dir):
        rel_pdf = os.path.basename(pdf_path)
    page = os.path.join(out_dir, "index.html")
    with open(page, "w") as fh:
        fh.write(_html_page(title, sections, rel_pdf))
    files.append(page)
    return files


def terminal_summary(ev: Evaluation, header: ReportHeader) -> str:
    """What ``sail-rig report`` prints: the header block and Table 3 with its legend."""
    return "Report\n" + header.text() + "\n\n" + ev.table(legend=True, warning=False)  # the header has it


__all__ = ["PARAM_NAMES", "SECTIONS", "Section", "FigureSpec", "ReportContext", "ReportHeader", "build_sections",
           "report_header", "report_warnings", "write_report", "terminal_summary"]
