"""The report's section on the optics: the image model a calibration fitted, the error budget of
the optics it held fixed, and what the survey cannot separate (``sail_rig.budget``).

A section builder for ``sail_rig.report.SECTIONS``; it returns None for a calibration that has
neither (an older file, or ``--image-model off`` without a budget).
"""

from __future__ import annotations

import html
import math

from .budget import identifiability_lines, summary_lines
from .optics import SensorParams

OPTICS_UNITS = {"w": ("um", 1e6), "d_x": ("um", 1e6), "d_y": ("um", 1e6), "xi_max": ("deg", 180 / math.pi),
                "amp_x1": ("", 1.0), "amp_x2": ("", 1.0), "amp_y1": ("", 1.0), "amp_y2": ("", 1.0),
                "background": ("% of the peak", 100.0)}


def optics_section(ctx):
    """Section (from ``sail_rig.report``) with the image model, the error budget and identifiability."""
    from .report import Section

    cal = ctx.cal
    im, b = cal.image_model, cal.budget
    if not im and not b:
        return None
    parts, text = [], []
    if im and im.get("fitted", True):
        se, nom = im.get("stderr", {}), SensorParams()
        rows = []
        for k, v in cal.optics.items():
            unit, f = OPTICS_UNITS[k]
            s = se.get(k)
            rows.append((k, f"{v * f:.5g}", "-" if s is None else f"{s * f:.2g}", f"{getattr(nom, k) * f:.5g}", unit))
        parts.append(
            f"<p>Fitted to {im.get('n_images', 0)} images with four separated peaks (rms misfit "
            f"{100 * im.get('rms_residual', float('nan')):.2f}% of the peak; source radius "
            f"{'fitted' if im.get('fit_sun_radius') else 'held'}).  The estimators use these optics.</p>"
            "<table><tr><th>optic</th><th>value</th><th>std. error</th><th>Table 1</th><th>unit</th></tr>"
            + "".join(f"<tr><td>{a}</td><td>{v}</td><td>{s}</td><td>{n}</td><td>{html.escape(u)}</td></tr>"
                      for a, v, s, n, u in rows) + "</table>")
    elif im:
        parts.append(f"<p class=\"warn\">The image model was not fitted: {html.escape(str(im.get('message', '')))}; "
                     "the optics are the prior's.</p>")
    else:
        parts.append("<p>Image model off: the optics are Table 1's (or the prior calibration's).</p>")
    text += cal._image_model_lines()
    eb = (b or {}).get("error_budget") or {}
    if eb:
        rows = "".join(
            f"<tr><td>{k}</td><td>{e['tolerance']:.3g}</td><td>{e['model_error_rms_deg']:.4f}</td>"
            f"<td>{e['model_error_max_deg']:.4f}</td><td style=\"text-align:left\">"
            + html.escape(", ".join(f"{a['param']} ({a['shift_stderr']:+.1f} se)" for a in e["absorbed_by"]) or "-")
            + f"</td><td>{e['residual_rms_change_deg']:+.5f}</td></tr>" for k, e in eb.items())
        parts.append("<h3>Error budget</h3><p>Each optic the calibration holds fixed, moved by its tolerance (SI): "
                     "the model error it leaves over the surveyed field after re-calibration (deg), the parameters "
                     "that absorb it (shift in standard errors), and how much of it shows in the residuals.</p>"
                     "<table><tr><th>optic</th><th>tolerance</th><th>rms</th><th>max</th><th>absorbed by</th>"
                     f"<th>residual rms change</th></tr>{rows}</table>")
    ident = (b or {}).get("identifiability") or {}
    if ident:
        items = "".join(f"<li>{html.escape(line.strip())}</li>" for line in identifiability_lines(ident, eb))
        parts.append(f"<h3>Identifiability</h3><ul>{items}</ul><p>{html.escape(ident.get('note', ''))}</p>")
    if b:
        text += summary_lines(b)
    return Section("Optics: image model, error budget, identifiability", "".join(parts), "\n".join(text))
