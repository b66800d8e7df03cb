"""The operator's report: PNG figures (matplotlib, Agg) and one HTML page.

Figures: error over the field of view per method (Fig. 10), cumulative weighted
error against boresight angle (Fig. 11), residual vectors, the image-fidelity map
(Fig. 7); the page adds Table 3 beside the paper's and the parameter table with
standard errors and the strongly correlated pairs.
"""

from __future__ import annotations

import html
import os

import numpy as np

from .calibration import CORRELATION_NOTE, PARAM_NAMES, Calibration
from .evaluation import METHOD_LABELS, PAPER_FIDELITY_PERCENT, PAPER_TABLE3, Evaluation


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _polar_scatter(ax, ev: Evaluation, values, label, vmax=None):
    r = np.radians(ev.zeta_deg)
    th = np.radians(ev.az_deg)
    ok = np.isfinite(values)
    sc = ax.scatter(th[ok], r[ok], c=values[ok], s=14, cmap="viridis", vmin=0, vmax=vmax)
    if np.any(~ok):
        ax.scatter(th[~ok], r[~ok], marker="x", s=14, c="red", label="invalid")
    ax.set_title(label, fontsize=9)
    ax.set_rlim(0, np.radians(max(ev.zeta_hi_deg.max(), 1.0)))
    ax.tick_params(labelsize=6)
    return sc


def fig_error_map(ev: Evaluation, path):
    """Fig. 10: error (deg) over the FOV (radius = boresight angle in rad), per method."""
    plt = _plt()
    methods = list(ev.real)
    rows = 2 if ev.synthetic else 1
    fig, axes = plt.subplots(rows, len(methods), subplot_kw={"projection": "polar"},
                             figsize=(max(3.0 * len(methods) + 1, 6.0), 3.2 * rows), squeeze=False)
    for j, m in enumerate(methods):
        sets = [("run images", ev.real[m])] + ([("synthetic", ev.synthetic[m])] if ev.synthetic else [])
        vals = np.concatenate([r.errors_deg for _, r in sets])
        vmax = np.nanpercentile(vals, 98) if np.any(np.isfinite(vals)) else 1.0
        for i, (name, r) in enumerate(sets):
            sc = _polar_scatter(axes[i, j], ev, r.errors_deg, f"{METHOD_LABELS.get(m, m)}\n{name}", vmax)
            fig.colorbar(sc, ax=axes[i, j], shrink=0.7, label="error, deg")
    fig.suptitle("Error over the field of view (radius: boresight angle, rad)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_cumulative(ev: Evaluation, path):
    """Fig. 11: cumulative solid-angle-weighted mean error from the boresight outwards."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    real, syn = ev.cumulative("real"), ev.cumulative("synthetic") if ev.synthetic else {}
    for k, m in enumerate(real):
        c = colors[k % len(colors)]
        ax.plot(ev.zeta_hi_deg, real[m]["mean_deg"], "-o", ms=3, color=c, label=f"{METHOD_LABELS.get(m, m)} (run)")
        if m in syn:
            ax.plot(ev.zeta_hi_deg, syn[m]["mean_deg"], "--", color=c, label=f"{METHOD_LABELS.get(m, m)} (synthetic)")
    ax.set_xlabel("boresight angle, deg (samples from 0 to here)")
    ax.set_ylabel("cumulative weighted mean error, deg")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_residual_vectors(ev: Evaluation, path, method: str):
    """Error vectors of one method over the FOV (tangent-plane components, exaggerated)."""
    plt = _plt()
    r = ev.real[method]
    zeta, az = ev.zeta_deg, np.radians(ev.az_deg)
    x, y = zeta * np.cos(az), zeta * np.sin(az)
    ok = r.valid
    fig, ax = plt.subplots(figsize=(6, 6))
    mag = np.nanmax(np.hypot(*r.vectors_deg.T)) if np.any(ok) else 1.0
    scale = 5.0 / max(mag, 1e-9)  # the largest arrow is 5 deg long on the plot
    ax.quiver(x[ok], y[ok], r.vectors_deg[ok, 0] * scale, r.vectors_deg[ok, 1] * scale, angles="xy",
              scale_units="xy", scale=1, width=0.003)
    ax.scatter(x[~ok], y[~ok], marker="x", c="red", s=12, label="invalid")
    ax.set_aspect("equal")
    ax.set_xlabel("zeta cos(az), deg")
    ax.set_ylabel("zeta sin(az), deg")
    ax.set_title(f"{METHOD_LABELS.get(method, method)} error vectors (longest = {mag:.4f} deg)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def fig_fidelity(ev: Evaluation, path):
    """Fig. 7: rms difference between each logged and simulated image, percent of the peak."""
    plt = _plt()
    fig, ax = plt.subplots(subplot_kw={"projection": "polar"}, figsize=(5.5, 5))
    sc = _polar_scatter(ax, ev, 100 * ev.fidelity, "")
    f = ev.fidelity_stats()
    ax.set_title(f"Image fidelity: weighted mean {100 * f.mean:.2f}% (paper {PAPER_FIDELITY_PERCENT}%)", fontsize=9)
    fig.colorbar(sc, ax=ax, shrink=0.8, label="rms image difference, %")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(v, digits=4):
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _param_table(cal: Calibration) -> str:
    units = {"h": ("mm", 1e3), "rho_x": ("um", 1e6), "rho_y": ("um", 1e6), "psi": ("rad", 1.0),
             "phi": ("mrad", 1e3), "eta1": ("deg", np.degrees(1.0)), "eta2": ("deg", np.degrees(1.0))}
    rows = []
    for k, v in cal.params.items():
        unit, f = units.get(k, ("1e-3 lamp distance", 1e3))
        se = "fixed" if k in cal.fixed else f"{cal.stderr.get(k, 0.0) * f:.3g}"
        rows.append(f"<tr><td>{k}</td><td>{v * f:.6f}</td><td>{se}</td><td>{unit}</td></tr>")
    pairs = cal.strong_pairs
    ptxt = ("<p><b>Strongly correlated pairs (|r| &gt; 0.99):</b> "
            + ", ".join(f"{a}/{b} ({r:+.4f})" for a, b, r in pairs) + f"</p><p>{html.escape(CORRELATION_NOTE)}</p>"
            if pairs else "<p>No pair of parameters is correlated beyond |0.99|.</p>")
    return ("<table><tr><th>parameter</th><th>value</th><th>std. error</th><th>unit</th></tr>"
            + "".join(rows) + "</table>" + ptxt)


def _table3(ev: Evaluation) -> str:
    d = ev.to_dict()["methods"]
    rows = []
    for m, r in d.items():
        syn = r.get("synthetic", {})
        paper = PAPER_TABLE3.get(m)
        rows.append(
            f"<tr><td>{METHOD_LABELS.get(m, m)}</td>"
            f"<td>{_fmt(syn.get('mean_error_deg'))}</td><td>{_fmt(syn.get('rms_error_deg'))}</td>"
            f"<td>{_fmt(syn.get('performance_index'), 2)}</td>"
            f"<td>{_fmt(r.get('mean_error_deg'))}</td><td>{_fmt(r.get('rms_error_deg'))}</td>"
            f"<td>{_fmt(r.get('max_error_deg'), 3)}</td><td>{r.get('n_valid', 0)}</td>"
            f"<td>{_fmt(r.get('performance_index'), 2)}</td>"
            + (f"<td>{paper[0]:.3f}</td><td>{paper[1]:.2f}</td><td>{paper[2]:.3f}</td><td>{paper[3]:.2f}</td>"
               if paper else "<td></td>" * 4) + "</tr>")
    return ("<table><tr><th rowspan=2>method</th><th colspan=3>synthetic images</th>"
            "<th colspan=5>run images</th><th colspan=4>paper (Table 3)</th></tr>"
            "<tr><th>mean</th><th>rms</th><th>index</th><th>mean</th><th>rms</th><th>max</th><th>n valid</th>"
            "<th>index</th><th>syn. mean</th><th>index</th><th>real mean</th><th>index</th></tr>"
            + "".join(rows) + "</table><p>Errors in degrees; mean is solid-angle weighted (Eq. 50); the "
            "performance index is relative to peak detection on the run's images.</p>")


def write_report(ev: Evaluation, cal: Calibration, out_dir, run_name: str = "run", cal_name: str = "") -> list[str]:
    """Write the PNG figures and index.html into ``out_dir``; returns the files written."""
    os.makedirs(out_dir, exist_ok=True)
    files = []

    def out(name):
        p = os.path.join(out_dir, name)
        files.append(p)
        return p

    figures = []
    if ev.real:
        fig_error_map(ev, out("error_map.png"))
        figures.append(("error_map.png", "Error over the field of view per method (cf. Fig. 10)"))
        fig_cumulative(ev, out("cumulative_error.png"))
        figures.append(("cumulative_error.png", "Cumulative weighted error against boresight angle (cf. Fig. 11)"))
        vec_method = next((m for m in ("nlsq", "nlsq_model", "linear_phase") if m in ev.real), next(iter(ev.real)))
        fig_residual_vectors(ev, out("residual_vectors.png"), vec_method)
        figures.append(("residual_vectors.png", f"Error vectors, {METHOD_LABELS.get(vec_method, vec_method)}"))
    fig_fidelity(ev, out("fidelity.png"))
    figures.append(("fidelity.png", "Image fidelity: logged against simulated images (cf. Fig. 7)"))
    f = ev.fidelity_stats()
    status = "converged" if cal.converged else "NOT CONVERGED"
    body = [
        f"<h1>sail-rig report: {html.escape(run_name)}</h1>",
        f"<p>Calibration {html.escape(cal_name or cal.source)} ({status}; {cal.n_used} samples used, "
        f"{cal.n_rejected} rejected; residual rms {cal.rms_error_deg:.4f} deg, max {cal.max_error_deg:.4f} deg; "
        f"peaks by {html.escape(cal.method)}).</p>",
    ]
    warning = ev.usability.warning()
    if warning:
        body.append(f"<p class=\"warning\"><b>Warning:</b> {html.escape(warning)}. Statistics are over the "
                    "valid samples only.</p>")
    body += [
        "<h2>Accuracy of the peak-position methods (Table 3)</h2>", _table3(ev),
        f"<p>Image fidelity: solid-angle-weighted mean rms difference between logged and simulated images "
        f"{100 * f.mean:.2f}% (paper: {PAPER_FIDELITY_PERCENT}%).</p>",
    ]
    if ev.unavailable:
        body.append("<p>Not run: " + ", ".join(f"{m} ({html.escape(w)})" for m, w in ev.unavailable.items()) + "</p>")
    for name, caption in figures:
        body.append(f"<figure><img src=\"{name}\" alt=\"{html.escape(caption)}\"><figcaption>{html.escape(caption)}"
                    "</figcaption></figure>")
    body += ["<h2>Calibrated parameters</h2>", _param_table(cal)]
    page = ("<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>sail-rig report</title><style>"
            "body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
            "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}img{max-width:100%}"
            ".warning{background:#fff3cd;border:1px solid #e0b400;padding:6px}</style>"
            "</head><body>" + "\n".join(body) + "</body></html>\n")
    with open(out("index.html"), "w") as fh:
        fh.write(page)
    return files


__all__ = ["PARAM_NAMES", "write_report", "fig_error_map", "fig_cumulative", "fig_residual_vectors", "fig_fidelity"]
