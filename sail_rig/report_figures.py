"""The report's figures: for each, a function computing what it shows (tested) and one drawing it.

Every angle is in degrees with the unit on the axis; colour scales are fitted to
the data and, where a few samples would flatten the rest, clipped with an
extended end and the clipping stated; every marker has a legend entry; arrows
have a scale key.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .evaluation import METHOD_LABELS, PAPER_FIDELITY_PERCENT, Evaluation

CLIP_PERCENTILE = 98.0
CLIP_RATIO = 2.0  # clip only when the maximum exceeds the percentile by this factor (a long tail)
VALID_LABEL = "valid sample (colour: value)"
INVALID_LABEL = "invalid sample (no estimate)"
CLIPPED_LABEL = "colour bar with a pointed end: colours clipped there (note under the map)"


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def nice_number(x: float) -> float:
    """1, 2 or 5 times a power of ten, at most ``x`` (x > 0)."""
    if not np.isfinite(x) or x <= 0:
        return 1.0
    p = 10.0 ** np.floor(np.log10(x))
    for f in (5.0, 2.0, 1.0):
        if f * p <= x * (1 + 1e-12):
            return float(f * p)
    return float(p)


@dataclass(frozen=True)
class ColourScale:
    """Colour limits of one map and whether (and how) the top is clipped."""

    vmin: float
    vmax: float
    data_min: float
    data_max: float
    n_above: int  # samples drawn in the top colour although above vmax
    unit: str

    @property
    def clipped(self) -> bool:
        return self.n_above > 0

    @property
    def extend(self) -> str:
        return "max" if self.clipped else "neither"

    @property
    def note(self) -> str:
        if not np.isfinite(self.data_max):
            return "no valid samples"
        if not self.clipped:
            return f"colour range {self.vmin:.3g}-{self.vmax:.3g} {self.unit} (all data)"
        return (f"colour clipped at {self.vmax:.3g} {self.unit} ({CLIP_PERCENTILE:g}th percentile):\n"
                f"{self.n_above} sample(s) above, max {self.data_max:.3g} {self.unit}")


def colour_scale(values, unit: str, clip_percentile: float = CLIP_PERCENTILE,
                 clip_ratio: float = CLIP_RATIO) -> ColourScale:
    """Limits fitted to the finite values; the top clipped at the percentile when the maximum
    lies beyond ``clip_ratio`` times it (a few outliers would otherwise flatten the map)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return ColourScale(0.0, 1.0, np.nan, np.nan, 0, unit)
    lo, hi = float(v.min()), float(v.max())
    top = float(np.percentile(v, clip_percentile))
    if hi > clip_ratio * top and top > lo:
        return ColourScale(lo, top, lo, hi, int(np.sum(v > top)), unit)
    if hi <= lo:
        hi = lo + max(abs(lo) * 1e-3, 1e-12)
    return ColourScale(lo, hi, lo, float(v.max()), 0, unit)


# Polar maps (Figs. 7 and 10) ----------------------------------------------------------------


@dataclass
class PolarPanel:
    title: str
    values: np.ndarray  # (n,), NaN where invalid
    valid: np.ndarray  # (n,) bool
    scale: ColourScale
    colour_label: str

    @property
    def n_invalid(self) -> int:
        return int(np.sum(~self.valid))


@dataclass
class PolarMap:
    zeta_deg: np.ndarray
    az_deg: np.ndarray
    rmax_deg: float
    panels: list[list[PolarPanel]]  # rows x columns
    suptitle: str
    valid_label: str = VALID_LABEL

    @property
    def legend(self) -> list[str]:
        """One entry per kind of marker drawn."""
        flat = [p for row in self.panels for p in row]
        out = [self.valid_label] if any(np.any(p.valid) for p in flat) else []
        if any(p.n_invalid for p in flat):
            out.append(INVALID_LABEL)
        if any(p.scale.clipped for p in flat):
            out.append(CLIPPED_LABEL)
        return out


def radial_ticks(rmax_deg: float) -> list[float]:
    step = 20.0 if rmax_deg > 45 else 10.0 if rmax_deg > 15 else 5.0
    return [float(t) for t in np.arange(step, rmax_deg + 1e-9, step)]


def error_map_data(ev: Evaluation) -> PolarMap:
    """Fig. 10: error of each method over the field of view; run and synthetic images share a scale."""
    methods = list(ev.real)
    rows: list[list[PolarPanel]] = [[], []] if ev.synthetic else [[]]
    for m in methods:
        sets = [("run images", ev.real[m])] + ([("synthetic images", ev.synthetic[m])] if ev.synthetic else [])
        scale = colour_scale(np.concatenate([r.errors_deg for _, r in sets]), "deg")
        for i, (name, r) in enumerate(sets):
            s = r.stats
            sub = (f"mean {s.mean:.3g} deg, {s.n_valid}/{s.n} valid" if s.n_valid else f"no valid samples of {s.n}")
            rows[i].append(PolarPanel(f"{METHOD_LABELS.get(m, m)}\n{name}: {sub}", r.errors_deg,
                                      np.asarray(r.valid, bool), scale, "error, deg"))
    return PolarMap(ev.zeta_deg, ev.az_deg, float(max(ev.zeta_hi_deg.max(), 1.0)), rows,
                    "Error over the field of view (radius: boresight angle, deg; angle: azimuth, deg)",
                    "valid sample (colour: error, deg)")


def fidelity_map_data(ev: Evaluation) -> PolarMap:
    """Fig. 7: rms image difference (percent of the peak) over the field of view."""
    values = 100 * np.asarray(ev.fidelity, dtype=float)
    valid = np.isfinite(values) & ev.fidelity_used
    values = np.where(valid, values, np.nan)
    panel = PolarPanel("rms difference, logged - simulated image", values, valid, colour_scale(values, "%"),
                       "rms image difference, % of peak")
    return PolarMap(ev.zeta_deg, ev.az_deg, float(max(ev.zeta_hi_deg.max(), 1.0)), [[panel]],
                    fidelity_title(ev), "sample (colour: rms image difference, %)")


def fidelity_title(ev: Evaluation) -> str:
    f, fl = ev.fidelity_stats(), ev.fidelity_floor_stats()
    excl = ev.n - f.n_valid
    return (f"Image fidelity: weighted mean {100 * f.mean:.2f}% of the peak; noise floor {100 * fl.mean:.2f}% "
            f"(a perfect model with this run's noise); paper {PAPER_FIDELITY_PERCENT}%"
            + (f"\n{excl} sample(s) without any valid estimate excluded" if excl else ""))


def _draw_polar_panel(fig, ax, pm: PolarMap, p: PolarPanel):
    ok = p.valid & np.isfinite(p.values)
    th = np.radians(pm.az_deg)
    sc = ax.scatter(th[ok], pm.zeta_deg[ok], c=p.values[ok], s=10, cmap="viridis", vmin=p.scale.vmin,
                    vmax=p.scale.vmax, label=pm.valid_label, zorder=2)
    if np.any(~p.valid):
        ax.scatter(th[~p.valid], pm.zeta_deg[~p.valid], marker="x", s=16, c="red", linewidths=0.9,
                   label=INVALID_LABEL, zorder=3)
    ax.set_rlim(0, pm.rmax_deg * 1.03)  # a margin: the outer ring's markers are drawn whole
    ticks = radial_ticks(pm.rmax_deg)
    ax.set_rticks(ticks)
    ax.set_yticklabels([f"{t:g}°" for t in ticks], fontsize=6,
                       bbox=dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.85))
    ax.set_rlabel_position(112.5)
    ax.set_axisbelow(False)  # grid and radial labels above the markers, labels on a white box
    ax.grid(True, alpha=0.35, lw=0.6)
    ax.tick_params(axis="x", labelsize=6, pad=0)
    ax.set_title(p.title, fontsize=7.5)
    if not np.isfinite(p.scale.data_max):  # nothing to colour: no bar that would claim a range
        ax.text(0.5, -0.1, "no valid samples: no colour scale", transform=ax.transAxes, ha="center", va="top",
                fontsize=6, color="#a00000")
        return sc, None
    cb = fig.colorbar(sc, ax=ax, shrink=0.8, extend=p.scale.extend, pad=0.12)
    cb.set_label(p.colour_label, fontsize=7)
    cb.ax.tick_params(labelsize=6)
    if p.scale.clipped:
        ax.text(0.5, -0.1, p.scale.note, transform=ax.transAxes, ha="center", va="top", fontsize=6,
                color="#a00000")
    return sc, cb


def _marker_legend(fig, labels: list[str]):
    from matplotlib.lines import Line2D

    handles = []
    for lab in labels:
        if lab == INVALID_LABEL:
            handles.append(Line2D([], [], marker="x", color="red", linestyle="none", label=lab))
        elif lab == CLIPPED_LABEL:
            handles.append(Line2D([], [], marker="^", color="#d8c020", linestyle="none", markersize=6, label=lab))
        else:
            handles.append(Line2D([], [], marker="o", color="#3b8a8c", linestyle="none", markersize=5, label=lab))

    if handles:
        fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)


def draw_polar_map(pm: PolarMap):
    plt = _plt()
    n_rows, n_cols = len(pm.panels), max(len(r) for r in pm.panels)
    fig, axes = plt.subplots(n_rows, n_cols, subplot_kw={"projection": "polar"},
                             figsize=(max(3.4 * n_cols, 5.5), 3.9 * n_rows + 0.8), squeeze=False)
    for i, row in enumerate(pm.panels):
        for j, p in enumerate(row):
            _draw_polar_panel(fig, axes[i, j], pm, p)
    fig.suptitle(pm.suptitle, fontsize=9)
    height = fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, 0.45 / height, 1, 1 - 0.35 / height))
    _marker_legend(fig, pm.legend)
    return fig


def draw_error_map(ev: Evaluation):
    return draw_polar_map(error_map_data(ev))


@dataclass
class FidelityData:
    map: PolarMap
    fidelity_percent: np.ndarray
    floor_percent: np.ndarray
    mean_percent: float
    floor_mean_percent: float
    paper_percent: float = PAPER_FIDELITY_PERCENT
    n_excluded: int = 0  # samples without any valid estimate (dark, lost): not in the statistics

    @property
    def legend(self) -> list[str]:
        return ["logged images", "perfect model, this run's noise (noise floor)",
                f"weighted mean {self.mean_percent:.2f}%", f"noise floor mean {self.floor_mean_percent:.2f}%",
                f"paper {self.paper_percent}%"]


def fidelity_data(ev: Evaluation) -> FidelityData:
    f, fl = ev.fidelity_stats(), ev.fidelity_floor_stats()
    floor = ev.fidelity_floor if ev.fidelity_floor is not None else np.full(ev.n, np.nan)
    used = ev.fidelity_used
    return FidelityData(fidelity_map_data(ev), np.where(used, 100 * np.asarray(ev.fidelity, float), np.nan),
                        np.where(used, 100 * np.asarray(floor, float), np.nan), 100 * f.mean, 100 * fl.mean,
                        n_excluded=int(np.sum(~used)))


def draw_fidelity(ev: Evaluation):
    """The fidelity map beside the distribution of the per-sample values and of the noise floor."""
    plt = _plt()
    d = fidelity_data(ev)
    fig = plt.figure(figsize=(10.5, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="polar")
    _draw_polar_panel(fig, ax, d.map, d.map.panels[0][0])
    hx = fig.add_subplot(1, 2, 2)
    vals = [v[np.isfinite(v)] for v in (d.fidelity_percent, d.floor_percent)]
    allv = np.concatenate(vals) if any(v.size for v in vals) else np.array([0.0, 1.0])
    bins = np.linspace(min(allv.min(), d.paper_percent) * 0.95, max(allv.max(), d.paper_percent) * 1.05, 40)
    labels = d.legend
    hx.hist(vals[0], bins=bins, color="#3b8a8c", alpha=0.75, label=labels[0])
    hx.hist(vals[1], bins=bins, color="#999999", alpha=0.6, label=labels[1])
    hx.axvline(d.mean_percent, color="#1b5a5c", lw=1.5, label=labels[2])
    hx.axvline(d.floor_mean_percent, color="#555555", lw=1.5, ls="--", label=labels[3])
    hx.axvline(d.paper_percent, color="#c03000", lw=1.2, ls=":", label=labels[4])
    hx.set_xlabel("rms image difference, % of peak")
    hx.set_ylabel("samples")
    hx.legend(fontsize=7)
    hx.set_title("Per-sample values and the noise floor", fontsize=8)
    fig.suptitle(d.map.suptitle, fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    _marker_legend(fig, d.map.legend)
    return fig


# Residual vectors --------------------------------------------------------------------------


@dataclass
class VectorData:
    method: str
    x_deg: np.ndarray  # sample positions: zeta cos(az), zeta sin(az)
    y_deg: np.ndarray
    u_deg: np.ndarray  # error components on the reference's tangent basis, deg (NaN where invalid)
    v_deg: np.ndarray
    valid: np.ndarray
    longest_deg: float  # NaN with no valid sample
    scale: float  # plot degrees of position per degree of error
    key_deg: float  # the arrow key's error length, deg (NaN with no valid sample)
    title: str

    @property
    def key_length_plot(self) -> float:
        """Length of the key arrow in the plot's position units (deg of field of view)."""
        return self.key_deg * self.scale

    @property
    def legend(self) -> list[str]:
        out = []
        if np.any(self.valid):
            out.append("error vector (estimate - reference)")
        if np.any(~self.valid):
            out.append(INVALID_LABEL)
        return out


LONGEST_ARROW_PLOT_DEG = 6.0  # the longest arrow spans this much of the field of view


def residual_vector_data(ev: Evaluation, method: str) -> VectorData:
    r = ev.real[method]
    zeta, az = ev.zeta_deg, np.radians(ev.az_deg)
    ok = np.asarray(r.valid, bool) & np.all(np.isfinite(r.vectors_deg), axis=1)
    label = METHOD_LABELS.get(method, method)
    if not np.any(ok):
        return VectorData(method, zeta * np.cos(az), zeta * np.sin(az), r.vectors_deg[:, 0], r.vectors_deg[:, 1], ok,
                          float("nan"), float("nan"), float("nan"),
                          f"{label} error vectors: no valid samples (of {ok.size}), nothing to draw")
    mag = np.hypot(*r.vectors_deg[ok].T)
    longest = float(mag.max())
    scale = LONGEST_ARROW_PLOT_DEG / max(longest, 1e-12)
    key = nice_number(longest)
    title = (f"{label} error vectors, {int(ok.sum())}/{ok.size} valid; longest {longest:.3g} deg, "
             f"arrows drawn {scale:.3g} x their size")
    return VectorData(method, zeta * np.cos(az), zeta * np.sin(az), r.vectors_deg[:, 0], r.vectors_deg[:, 1], ok,
                      longest, scale, key, title)


def draw_residual_vectors(ev: Evaluation, method: str):
    plt = _plt()
    d = residual_vector_data(ev, method)
    fig, ax = plt.subplots(figsize=(6.4, 6.6))
    ok = d.valid
    if np.any(ok):
        q = ax.quiver(d.x_deg[ok], d.y_deg[ok], d.u_deg[ok] * d.scale, d.v_deg[ok] * d.scale, angles="xy",
                      scale_units="xy", scale=1, width=0.003, label=d.legend[0])
        ax.quiverkey(q, 0.80, 0.035, d.key_length_plot, f"{d.key_deg:g} deg error", labelpos="E",
                     coordinates="axes", fontproperties={"size": 8})
    if np.any(~ok):
        ax.scatter(d.x_deg[~ok], d.y_deg[~ok], marker="x", c="red", s=14, label=INVALID_LABEL)
    lim = float(max(ev.zeta_hi_deg.max(), 1.0)) * 1.08
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.set_xlabel("zeta cos(az), deg")
    ax.set_ylabel("zeta sin(az), deg")
    ax.set_title(d.title, fontsize=8)
    if d.legend:
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


# Cumulative error (Fig. 11) ----------------------------------------------------------------


@dataclass
class CumulativeData:
    zeta_hi_deg: np.ndarray
    lines: list[tuple[str, np.ndarray, str]] = field(default_factory=list)  # (label, mean deg, style)

    @property
    def legend(self) -> list[str]:
        return [lab for lab, v, _ in self.lines if np.any(np.isfinite(v))]


def cumulative_data(ev: Evaluation) -> CumulativeData:
    d = CumulativeData(np.asarray(ev.zeta_hi_deg, float))
    real, syn = ev.cumulative("real"), ev.cumulative("synthetic") if ev.synthetic else {}
    for m in real:
        d.lines.append((f"{METHOD_LABELS.get(m, m)} (run images)", real[m]["mean_deg"], "-o"))
        if m in syn:
            d.lines.append((f"{METHOD_LABELS.get(m, m)} (synthetic images)", syn[m]["mean_deg"], "--"))
    return d


def draw_cumulative(ev: Evaluation):
    plt = _plt()
    d = cumulative_data(ev)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    k = -1
    for label, mean, style in d.lines:
        if style == "-o":
            k += 1
        if not np.any(np.isfinite(mean)):
            continue
        ax.plot(d.zeta_hi_deg, mean, style, ms=3, color=colors[k % len(colors)], label=label)
    ax.set_xlabel("boresight angle, deg (samples from 0 to here)")
    ax.set_ylabel("cumulative weighted mean error, deg")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    if d.legend:
        ax.legend(fontsize=7, ncol=2)
    ax.set_title("Cumulative solid-angle-weighted mean error (Eq. 50) from the boresight outwards", fontsize=9)
    fig.tight_layout()
    return fig

