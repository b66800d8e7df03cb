"""Benchmark: the paper's Table 3 (synthetic column): the paper's algorithms as it describes them,
beside this implementation's enhanced ones, with the CRLB.

On 400-point ring surveys (Eqs. 48-50) of paper-model images (Table 1, sigma_G = 0.01,
several noise seeds), for every algorithm: the solid-angle-weighted mean angle error with its
standard error over the surveys, its rms, the max over all seeds and the valid count.

The surveys (``--grid``): by default ("fixed") the paper's ring survey itself on two grids
(azimuth offsets 0 and 1/2) reused over the seeds: its standard error holds the noise only
(the grid's quadrature error, about -4 % on NLSQ's mean, is the same in every seed).
"stratified" draws each of a survey's 400 directions uniformly in solid angle within that
point's own cell of the ring grid (its ring's zeta band times its azimuth step; Eq. 48's
weight is the cell's solid angle), a fresh draw per seed: each survey is then an unbiased
estimate of the field's mean, the spread over the surveys holds the quadrature error as well
as the noise (a complete standard error), and the mean is comparable with a Monte Carlo over
the field (``sail-rig study estimators``; benchmarks/study.py uses it).  "rotated" keeps the
rings and turns each by a random fraction of its step (the zeta quadrature of the ring
centres stays: about -1 % on NLSQ's mean).  Random directions reach the rare one where peak
detection finds no valid result (1 in ~8000), which the "every image valid" verdict counts.

The paper's algorithms, as written (labelled "paper"):
  * linear phase: one pass of Eq. 31 (no refinement) over the low-frequency bins k = 1..64
    (N/4; the paper names no band), overlapping peaks ignored in three-peak images only (no
    setting-aside of partial overlaps in four-peak images);
  * NLSQ: the Gaussian of Eq. 39 with the width "determined empirically" -- the least-squares
    Gaussian to the model's pixel response -- fitted (Eqs. 42-47) to the whole image for a fixed
    number of Gauss-Newton iterations from the centroid starts.
The enhanced ones (labelled "enhanced", the project's defaults): linear phase over every bin below
Nyquist, refined three times, with partial overlaps set aside; NLSQ with the Gaussian width that removes the pixel-phase bias,
fitted within 5 pixels of each peak; and the model-template NLSQ (the illumination model's own
pixel response as template), which the paper does not have.

Targets: peak detection and centroiding within 15% of the paper's 0.260 and 0.085 deg; the
enhanced linear phase and Gaussian NLSQ <= 0.015 deg; model-template NLSQ <= 1.15 x CRLB; no
valid LP/NLSQ result off by more than 0.1 deg, none of peak/centroid by more than 2 deg; every
image valid.  The paper's variants are reported against the paper's 0.021 / 0.025 (no target:
what they show is how much of the paper's figure its own algorithms explain).

    python benchmarks/table3.py [--seeds 5] [--grid fixed|stratified|rotated] [--json]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from sail_rig.optics import SensorParams, angle_between, render  # noqa: E402
from sail_rig.optics.geometry import sun_from_angles  # noqa: E402
from sail_rig.ppe import crlb, estimate_batch  # noqa: E402
from sail_rig.ppe.nlsq import gaussian_sigma  # noqa: E402
from sail_rig.survey import ring_grid, weighted_stats  # noqa: E402

PAPER = {"peak": 0.260, "centroid": 0.085, "linear_phase": 0.021, "nlsq": 0.025}
PAPER_LP_BINS = 64  # "low-frequency" bins of the paper's linear phase (N/4: our reading; the paper names none)


def variants(p: SensorParams) -> dict:
    """name -> (method, options, label, paper figure, gross-error limit (None: the paper's own))."""
    return {
        "peak": ("peak", {}, "Peak detection", 0.260, 2.0),
        "centroid": ("centroid", {}, "Centroiding", 0.085, 2.0),
        "linear_phase_paper": ("linear_phase", {"iterations": 1, "exclude_px": 0.0, "n_bins": PAPER_LP_BINS},
                               "Linear phase (paper: 1 pass)", 0.021, None),
        "linear_phase": ("linear_phase", {}, "Linear phase (enhanced)", 0.021, 0.1),
        "nlsq_paper": ("nlsq", {"sigma": gaussian_sigma(p, how="fit"), "half_width": None, "iterations": 4},
                       "NLSQ (paper: fitted sigma)", 0.025, None),
        "nlsq": ("nlsq", {}, "NLSQ (enhanced)", 0.025, 0.1),
        "nlsq_model": ("nlsq_model", {}, "NLSQ (model template)", None, 0.1),
    }


GRIDS = ("fixed", "stratified", "rotated")


def survey_directions(k: int, grid: str = "fixed", first_seed: int = 1):
    """Survey ``k``'s sun vectors (400, 3) and Eq. 48 weights: see the module for ``grid``."""
    if grid not in GRIDS:
        raise ValueError(f"grid must be one of {', '.join(GRIDS)}, got {grid!r}")
    if grid == "fixed":
        g = ring_grid(400, az_offset=0.5 * (k % 2))
        return g.sun_vectors, g.weights
    g = ring_grid(400)
    rng = np.random.default_rng([first_seed, k, 48])  # the directions' own stream (noise: first_seed + k)
    step = 2 * np.pi / g.count[g.ring]
    if grid == "rotated":
        az = g.az + step * rng.random(g.zeta_lo.size)[g.ring]
        return sun_from_angles(g.zeta, az), g.weights
    c_lo, c_hi = np.cos(g.zeta_lo[g.ring]), np.cos(g.zeta_hi[g.ring])
    zeta = np.arccos(c_lo - rng.random(g.n) * (c_lo - c_hi))  # uniform in solid angle within the band
    az = g.az + step * rng.random(g.n)  # within the point's own azimuth step
    return sun_from_angles(zeta, az), g.weights


def run(seeds: int, first_seed: int = 1, grid: str = "fixed"):
    p = SensorParams()
    table = variants(p)
    surveys = [survey_directions(k, grid, first_seed) for k in range(seeds)]
    out = {k: {"mean": [], "rms2": [], "max": 0.0, "n_valid": 0, "n": 0} for k in table}
    bound = {"mean": [], "rms2": []}
    known = {"mean": [], "rms2": []}
    for k, (s0, w) in enumerate(surveys):
        imgs = render(p, s0, np.random.default_rng(first_seed + k))
        for name, (method, opts, *_rest) in table.items():
            r = estimate_batch(imgs, p, method, **opts)
            err = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, s0), s0))
            st = weighted_stats(err, w, r.valid)
            o = out[name]
            o["mean"].append(st.mean)
            o["rms2"].append(st.rms**2)
            o["max"] = max(o["max"], st.max)
            o["n_valid"] += st.n_valid
            o["n"] += st.n
        c = crlb(p, s0)
        bound["mean"].append(weighted_stats(np.degrees(c.angle_mean), w).mean)
        bound["rms2"].append(weighted_stats(np.degrees(c.angle_rms), w).rms ** 2)
        ck = crlb(p, s0, amplitudes="known")
        known["mean"].append(weighted_stats(np.degrees(ck.angle_mean), w).mean)
        known["rms2"].append(weighted_stats(np.degrees(ck.angle_rms), w).rms ** 2)
    res = {k: {"mean_error_deg": float(np.mean(o["mean"])), "mean_error_stderr_deg": stderr(o["mean"]),
               "rms_error_deg": float(np.sqrt(np.mean(o["rms2"]))),
               "max_error_deg": float(o["max"]), "n_valid": o["n_valid"], "n": o["n"],
               "mean_error_deg_per_seed": [float(v) for v in o["mean"]], "label": table[k][2],
               "paper_mean_error_deg": table[k][3], "options": {a: b for a, b in table[k][1].items()}}
           for k, o in out.items()}
    res["crlb"] = {"mean_error_deg": float(np.mean(bound["mean"])), "mean_error_stderr_deg": stderr(bound["mean"]),
                   "rms_error_deg": float(np.sqrt(np.mean(bound["rms2"])))}
    res["crlb_known_amplitudes"] = {"mean_error_deg": float(np.mean(known["mean"])),
                                    "mean_error_stderr_deg": stderr(known["mean"]),
                                    "rms_error_deg": float(np.sqrt(np.mean(known["rms2"])))}
    res["grid"] = grid
    res["seeds"] = seeds
    res["paper_sigma_px"] = float(gaussian_sigma(p, how="fit"))
    res["enhanced_sigma_px"] = float(gaussian_sigma(p))
    res["ablation"] = ablation(p, surveys[0], first_seed)
    return res


def stderr(per_survey) -> float:
    """Standard error of the mean over independent surveys (NaN for one survey)."""
    v = np.asarray(per_survey, dtype=float)
    return float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else float("nan")


SIGMA_FACTORS = (0.8, 1.0, 1.25, 1.5, 1.65, 1.8, 2.0)


def ablation(p: SensorParams, survey, seed: int) -> dict:
    """On one survey (sun vectors, weights): the paper's NLSQ against the Gaussian's width, and linear
    phase with and without the enhanced variant's two changes (refinement passes, partial overlaps set aside)."""
    s0, w = survey
    imgs = render(p, s0, np.random.default_rng(seed))

    def mean(method, **opts):
        r = estimate_batch(imgs, p, method, **opts)
        err = np.degrees(angle_between(np.where(r.valid[:, None], r.sun_vector, s0), s0))
        st = weighted_stats(err, w, r.valid)
        return {"mean_error_deg": st.mean, "median_error_deg": float(np.median(err[r.valid])),
                "max_error_deg": st.max}

    sf = gaussian_sigma(p, how="fit")
    out = {"nlsq_paper_sigma_factor": {f"{f:g}": mean("nlsq", sigma=sf * f, half_width=None, iterations=4)
                                       for f in SIGMA_FACTORS}}
    out["linear_phase"] = {f"bins 1..{nb if nb else p.n_pixels // 2 - 1}, passes {it}, partial overlaps "
                           f"{'set aside' if ex else 'kept'}":
                           mean("linear_phase", iterations=it, n_bins=nb, **({} if ex else {"exclude_px": 0.0}))
                           for nb in (PAPER_LP_BINS, None) for it in (1, 3) for ex in (False, True)}
    return out


def verdicts(res):
    cr = res["crlb"]["mean_error_deg"]
    v = {}
    for name in variants(SensorParams()):
        r = res[name]
        mean = r["mean_error_deg"]
        gross_limit = variants(SensorParams())[name][4]
        if name in ("peak", "centroid"):
            ok, t = abs(mean / PAPER[name] - 1) <= 0.15, f"within 15% of {PAPER[name]:.3f}"
        elif name in ("linear_phase", "nlsq"):
            ok, t = mean <= 0.015, "<= 0.015"
        elif name == "nlsq_model":
            ok, t = mean <= 1.15 * cr, f"<= 1.15 x CRLB ({mean / cr:.3f} x)"
        else:
            ok, t = True, f"(no target) {mean / r['paper_mean_error_deg']:.2f} x the paper's"
        v[name] = {"target": t, "mean_ok": bool(ok),
                   "max_ok": bool(gross_limit is None or r["max_error_deg"] <= gross_limit),
                   "all_valid": bool(r["n_valid"] == r["n"])}
    return v


EXPLANATION = """\
What separates the paper's 0.021 (LP) and 0.025 (NLSQ) from this implementation (see the
ablation above, on the first survey):
  * Linear phase: with the slope fitted over the low-frequency bins (1..64), the mean is dominated
    by a few gross errors in four-peak images whose peaks of the two axes partly overlap: the
    paper's LP (which ignores overlapping peaks only when detection merged them into three) keeps
    such a peak in its sub-image.  Setting those peaks aside brings the mean down; the refinement
    passes change little.  With them kept, the paper's own algorithm gives {lp_paper:.4f} deg here
    against its 0.021: most of the paper's figure is explained.  The enhanced LP also fits every bin
    below Nyquist: the magnitude weight gives each bin its share of the pattern's power, and the
    bins above N/4 (the pattern is about a pixel wide) carry a third of the slope's information.
  * NLSQ: the Gaussian's width "determined empirically".  With the least-squares Gaussian to the
    model's pixel response (sigma {ps:.3f} px; the enhanced NLSQ uses {es:.3f} px, the width without a
    pixel-phase bias) the paper's NLSQ gives {nl_paper:.4f} deg, far below 0.025.  The error grows fast
    with a wrong width: narrower, every image is biased (median = mean: the centre swings with the
    pixel phase); wider, the median stays near 0.01 deg and a growing number of gross errors where
    peaks overlap lift the mean.  The paper's 0.025 corresponds to a Gaussian about {f25:.2f} times the
    least-squares width ({f25px:.2f} px), as one measured on real images (broader than the model's, the
    paper's Section II.C.5) would be.  That is our reading: the paper does not give its sigma.
The peak-detection and centroiding columns match the paper's within a few %: those algorithms are
fully specified by it."""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="surveys (400 points each, a noise seed each)")
    ap.add_argument("--grid", choices=GRIDS, default="fixed",
                    help="each survey's directions: the two fixed ring grids (the paper's survey), a random "
                         "point in every cell of the ring grid (complete standard error), or rings rotated at random")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.seeds < 2:
        ap.error("--seeds: at least 2 surveys (the standard error is their spread)")
    res = run(args.seeds, grid=args.grid)
    v = verdicts(res)
    if args.json:
        print(json.dumps({"results": res, "verdicts": v}, indent=2))
        return
    grid_text = {"stratified": "each direction random in its cell of the ring grid",
                 "rotated": "each ring rotated at random", "fixed": "two fixed ring grids"}[args.grid]
    print(f"Table 3, synthetic images: {args.seeds} x 400-point ring surveys ({grid_text}), sigma_G = 0.01, "
          "Table 1 parameters")
    print("solid-angle-weighted (Eq. 50), mean over surveys +- its standard error"
          + (" (noise only: the fixed grids' quadrature error is not in it)" if args.grid == "fixed" else "")
          + "; rms pooled; max over all images\n")
    print(f"{'algorithm':30s} {'paper':>7s} {'mean':>8s} {'+-':>8s} {'rms':>8s} {'max':>8s} {'valid':>10s}  target")
    for name in variants(SensorParams()):
        r = res[name]
        paper = f"{r['paper_mean_error_deg']:.3f}" if r["paper_mean_error_deg"] else "-"
        ok = v[name]
        flag = "PASS" if ok["mean_ok"] and ok["max_ok"] and ok["all_valid"] else "FAIL"
        flag = "" if name.endswith("_paper") else flag
        print(f"{r['label']:30s} {paper:>7s} {r['mean_error_deg']:8.4f} {r['mean_error_stderr_deg']:8.5f} "
              f"{r['rms_error_deg']:8.4f} "
              f"{r['max_error_deg']:8.4f} {r['n_valid']:>5d}/{r['n']:<4d}  {ok['target']} {flag}")
    c = res["crlb"]
    print(f"{'CRLB (amplitudes free)':30s} {'-':>7s} {c['mean_error_deg']:8.4f} {c['mean_error_stderr_deg']:8.5f} "
          f"{c['rms_error_deg']:8.4f}")
    c = res["crlb_known_amplitudes"]
    print(f"{'CRLB (amplitudes known)':30s} {'-':>7s} {c['mean_error_deg']:8.4f} {c['mean_error_stderr_deg']:8.5f} "
          f"{c['rms_error_deg']:8.4f}")
    print("\n(deg; CRLB mean = expected mean angle error of the bound's 2-D Gaussian, rms = sqrt(trace))\n")
    ab = res["ablation"]
    print("Ablation (first survey): the paper's NLSQ against the Gaussian width (x the least-squares sigma)")
    for f, r in ab["nlsq_paper_sigma_factor"].items():
        print(f"  sigma x {f:5s} ({float(f) * res['paper_sigma_px']:.3f} px): mean {r['mean_error_deg']:.4f} deg, "
              f"median {r['median_error_deg']:.4f}, max {r['max_error_deg']:.3f}")
    print("Ablation (first survey): linear phase")
    for k, r in ab["linear_phase"].items():
        print(f"  {k:52s} mean {r['mean_error_deg']:.4f} deg, median {r['median_error_deg']:.4f}, "
              f"max {r['max_error_deg']:.3f}")
    sweep = ab["nlsq_paper_sigma_factor"]
    fs = np.array([float(f) for f in sweep if float(f) >= 1])
    ms = np.array([sweep[f]["mean_error_deg"] for f in sweep if float(f) >= 1])
    f25 = float(np.interp(0.025, ms, fs))  # the error rises with the width beyond the fit
    print()
    print(EXPLANATION.format(ps=res["paper_sigma_px"], es=res["enhanced_sigma_px"],
                             lp_paper=res["linear_phase_paper"]["mean_error_deg"],
                             nl_paper=res["nlsq_paper"]["mean_error_deg"], f25=f25,
                             f25px=f25 * res["paper_sigma_px"]))


if __name__ == "__main__":
    main()
