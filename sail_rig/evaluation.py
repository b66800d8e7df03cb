"""Evaluation of the peak-position methods against a calibration (Section IV C-E).

For a run and a calibration: the reference sun directions come from Eq. 51 with
the calibrated lab parameters and the logged joint angles (the paper's "known"
s0).  Every method estimates peaks on the run's own images and on paper-model
images simulated for the same directions with the calibrated sensor (noise
sigma_g), the sun vector follows from Eqs. 4-8 with the calibrated construction
parameters, and the error is the angle to the reference: Table 3 (solid-angle
weighted mean, Eq. 50; rms; max; n_valid), Fig. 10 (error over the field of
view), Fig. 11 (cumulative weighted error against boresight angle).  The image
fidelity (Fig. 7) is the rms difference between each prepared logged image and
the noise-free simulated one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .calibration import Calibration, tangent_basis
from .kinematics import sun_vector_from_joints
from .optics import angle_between, boresight_azimuth, render, solve_sun_vector
from .ppe import METHODS as PPE_METHODS
from .ppe import estimate_batch, prepare_image
from .survey import weighted_stats

DEG = 180.0 / np.pi
# Table 3 of the paper: (synthetic mean deg, index, real mean deg, index).
PAPER_TABLE3 = {
    "peak": (0.260, 1.14, 0.298, 1.00),
    "centroid": (0.085, 3.49, 0.156, 1.90),
    "linear_phase": (0.021, 13.7, 0.099, 3.01),
    "nlsq": (0.025, 11.7, 0.120, 2.48),
}
PAPER_FIDELITY_PERCENT = 3.2  # Fig. 7: solid-angle-weighted mean rms image difference
METHOD_LABELS = {"peak": "Peak detection", "centroid": "Centroiding", "linear_phase": "Linear phase",
                 "nlsq": "NLSQ", "nlsq_model": "NLSQ (model template)"}


# evaluate and report refuse a run on which fewer than this share of the planned samples are
# valid (``--min-valid``): Table 3 over part of the field is not Table 3.
DEFAULT_MIN_VALID = 0.9
# The estimator whose reason is quoted for a sample no method could use (the first that ran).
REASON_ORDER = ("nlsq", "nlsq_model", "linear_phase", "centroid", "peak")


def data_problems(joints_deg, images) -> np.ndarray:
    """Per sample, why its data cannot give a result ("" when it can): non-finite joint angles
    (no reference direction), non-finite pixels, or a flat image (no signal at all)."""
    joints = np.asarray(joints_deg, dtype=float)
    img = np.asarray(images)
    why = np.full(joints.shape[0], "", dtype=object)
    if np.issubdtype(img.dtype, np.floating):
        bad_px = ~np.all(np.isfinite(img), axis=1)
        why[bad_px] = "non-finite pixels"
        flat = ~bad_px & (np.ptp(np.where(np.isfinite(img), img, 0.0), axis=1) == 0)
    else:
        flat = np.ptp(img, axis=1) == 0
    why[flat & (why == "")] = "no signal (flat image)"
    why[~np.all(np.isfinite(joints), axis=1)] = "non-finite joint angles"
    return why


@dataclass(frozen=True)
class Usability:
    """How much of the planned survey gave valid samples, and why the rest did not."""

    n_planned: int
    n_recorded: int
    n_valid: int  # recorded samples at least one method measured
    not_valid: dict  # reason -> count over the planned samples that are not valid

    @property
    def share(self) -> float:
        return self.n_valid / self.n_planned if self.n_planned else 0.0

    def summary(self) -> str:
        why = ", ".join(f"{v} {k}" for k, v in sorted(self.not_valid.items(), key=lambda kv: -kv[1]))
        return (f"{self.n_valid} of {self.n_planned} planned samples valid ({100 * self.share:.1f}%"
                + (f"; not valid: {why})" if why else ")"))

    def refusal(self, min_valid: float) -> str | None:
        """Why no result is reported at ``min_valid`` (a share of the planned samples), or None."""
        if self.n_valid == 0 or self.share < min_valid:
            return (f"only {self.summary()}: fewer than the {100 * min_valid:g}% needed for results "
                    "(--min-valid); nothing reported")
        return None

    def warning(self) -> str | None:
        return None if self.n_valid >= self.n_planned else f"results from {self.summary()}"

    def as_dict(self) -> dict:
        return {"n_planned": self.n_planned, "n_recorded": self.n_recorded, "n_valid": self.n_valid,
                "share": self.share, "not_valid": dict(self.not_valid)}


def data_usability(joints_deg, images, n_planned: int | None = None) -> Usability:
    """Usability from the data alone (before any estimator ran): an upper bound of the final one."""
    why = data_problems(joints_deg, images)
    return _usability(why, why == "", n_planned)


def _usability(why, valid, n_planned) -> Usability:
    n = int(np.asarray(valid).size)
    planned = max(int(n_planned if n_planned is not None else n), n)
    counts: dict = {}
    for r in np.asarray(why, dtype=object)[~np.asarray(valid, dtype=bool)]:
        counts[str(r) or "invalid"] = counts.get(str(r) or "invalid", 0) + 1
    if planned > n:
        counts["not recorded"] = planned - n
    return Usability(n_planned=planned, n_recorded=n, n_valid=int(np.count_nonzero(valid)), not_valid=counts)


def default_methods() -> tuple[str, ...]:
    return PPE_METHODS


@dataclass
class MethodResult:
    """One method on one image set: per-sample errors and their Eq. 50 statistics."""

    method: str
    errors_deg: np.ndarray  # (n,), NaN where not valid
    vectors_deg: np.ndarray  # (n, 2) error on the reference's tangent basis, deg
    valid: np.ndarray  # (n,) bool
    weights: np.ndarray
    reason: np.ndarray = field(default_factory=lambda: np.array([]))
    sun_vectors: np.ndarray | None = None  # (n, 3) estimated s0, NaN where not valid
    peaks: np.ndarray | None = None  # (n, 4) peak positions m_x1, m_x2, m_y1, m_y2 (pixels), NaN where not valid

    @property
    def stats(self):
        return weighted_stats(self.errors_deg, self.weights, self.valid)

    def as_dict(self) -> dict:
        s = self.stats
        return {"mean_error_deg": s.mean, "rms_error_deg": s.rms, "max_error_deg": s.max,
                "n_valid": s.n_valid, "n": s.n}


def reference_sun_vectors(joints_deg, cal: Calibration) -> np.ndarray:
    """Eq. 51 with the calibrated lab parameters: s0 (n, 3) for logged joints (deg)."""
    return sun_vector_from_joints(np.radians(np.asarray(joints_deg, dtype=float)), cal.lab)


def error_vectors(s_est, s_ref) -> np.ndarray:
    """Estimate minus reference on the reference's tangent basis (rad), (n, 2)."""
    e1, e2 = tangent_basis(-s_ref)
    return np.stack([np.sum(s_est * e1, axis=-1), np.sum(s_est * e2, axis=-1)], axis=-1)


def estimate_sun_vectors(images, sensor, method: str):
    """Peaks by ``method`` (``sail_rig.ppe``, with the sensor's optics) and the sun vectors of
    Eqs. 4-8 with ``sensor``: (BatchResult, s0 (n, 3) NaN where not valid, valid (n,))."""
    pk = estimate_batch(np.asarray(images), sensor, method)
    s_est, ok = solve_sun_vector(sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    ok = np.asarray(ok, dtype=bool) & pk.valid
    return pk, np.where(ok[:, None], s_est, np.nan), ok


def method_errors(images, s_ref, cal: Calibration, method: str, weights, data_reason=None) -> MethodResult:
    """Estimate peaks by ``method`` with the calibrated sensor (its optics too), sun vectors
    (Eqs. 4-8), errors to s_ref.

    ``data_reason`` (n,): samples whose data cannot give a result ("" otherwise, see
    ``data_problems``) are invalid with that reason, whatever the estimator made of them.
    """
    pk, s_est, ok = estimate_sun_vectors(images, cal.sensor, method)
    reason = np.asarray(pk.reason, dtype=object)
    if data_reason is not None:
        bad = np.asarray(data_reason, dtype=object) != ""
        ok = ok & ~bad
        reason = np.where(bad, data_reason, reason)
    reason = np.where(ok, "", np.where(reason == "", "beyond critical angle", reason))
    s_est = np.where(ok[:, None], s_est, np.nan)
    peaks = np.where(ok[:, None], pk.peaks, np.nan)
    s_safe = np.where(ok[:, None], s_est, s_ref)
    err = np.where(ok, angle_between(s_safe, s_ref), np.nan) * DEG
    vec = np.where(ok[:, None], error_vectors(s_safe, s_ref), np.nan) * DEG
    return MethodResult(method=method, errors_deg=err, vectors_deg=vec, valid=ok,
                        weights=np.asarray(weights, dtype=float), reason=reason, sun_vectors=s_est,
                        peaks=peaks)


def image_fidelity(images, s_ref, cal: Calibration) -> np.ndarray:
    """RMS difference (fraction of the peak) between each prepared image and the noise-free
    model image for the same direction (Fig. 7): the paper's model, with the calibrated slit
    width, separations, source radius and slit amplitudes when the calibration fitted them.

    Raw (integer) images are prepared as the paper does (minimum subtracted, maximum
    scaled to 1); the simulated image then gets the same normalisation, so that the
    comparison is of shapes, not of the unknown gain.  Float images are taken as
    normalised already and compared with the simulation as it is.
    """
    real = prepare_image(np.asarray(images))
    sim = render(cal.sensor, s_ref)
    if np.issubdtype(np.asarray(images).dtype, np.integer):
        sim = sim - sim.min(axis=-1, keepdims=True)
        sim = sim / sim.max(axis=-1, keepdims=True)
    return np.sqrt(np.mean((real - sim) ** 2, axis=-1))


def image_noise(images, light_fraction: float = 0.1, margin_px: int = 3) -> np.ndarray:
    """Per-image noise rms, in the image's own units (counts, or fractions of the peak for float
    images): the robust spread (MAD) of neighbouring-pixel differences over sqrt(2), on the
    background only (pixels below ``light_fraction`` of the height above the median, and at least
    ``margin_px`` from any brighter one), so that the peaks' slopes do not count as noise.  The
    shot noise in the peaks is not in it."""
    a = np.atleast_2d(np.asarray(images, dtype=float))
    base = np.median(a, axis=-1, keepdims=True)
    height = a.max(axis=-1, keepdims=True) - base
    lit = a > base + light_fraction * height
    k = 2 * margin_px + 1
    pad = np.pad(lit, ((0, 0), (margin_px, margin_px)))
    near = np.zeros_like(lit)
    for j in range(k):
        near |= pad[:, j:j + lit.shape[1]]
    dark = ~near
    d = np.diff(a, axis=-1)
    pair = dark[:, 1:] & dark[:, :-1]
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        di = d[i][pair[i]] if pair[i].sum() >= 20 else d[i]
        out[i] = 1.4826 * np.median(np.abs(di - np.median(di))) / np.sqrt(2.0)
    return out


def fidelity_noise_floor(images, s_ref, cal: Calibration, rng=None) -> np.ndarray:
    """The image fidelity a perfect model would get on this run (per sample, fraction of the peak).

    For each sample: the noise-free paper-model image of the calibrated sensor, scaled to the
    logged image's background and peak height, with Gaussian noise of the logged image's own
    level (``image_noise``), rounded and clipped like the logged counts when they are integer;
    then ``image_fidelity`` on it, i.e. prepared exactly as the logged images are.  On raw
    images the minimum subtraction alone lifts the floor well above the noise rms (about 2.9%
    for 1% noise).  A lower bound: the peaks' shot noise is not in the noise estimate.
    """
    images = np.asarray(images)
    rng = np.random.default_rng(0) if rng is None else rng
    clean = render(cal.sensor, s_ref)
    sigma = image_noise(images)[:, None]
    noise = sigma * rng.standard_normal(clean.shape)
    if np.issubdtype(images.dtype, np.integer):
        top = clean.max(axis=-1, keepdims=True)
        clean = np.divide(clean, top, out=np.zeros_like(clean), where=top > 0)
        a = images.astype(float)
        base = np.median(a, axis=-1, keepdims=True)
        height = a.max(axis=-1, keepdims=True) - base
        info = np.iinfo(images.dtype)
        sim = np.clip(np.round(base + height * clean + noise), info.min, info.max).astype(images.dtype)
    else:
        sim = (clean + noise).astype(images.dtype)
    return image_fidelity(sim, s_ref, cal)


def cumulative_error(errors_deg, weights, valid, ring, n_rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 11: weighted mean and rms error (Eq. 50) of the valid samples in rings 0..i, per i."""
    mean = np.full(n_rings, np.nan)
    rms = np.full(n_rings, np.nan)
    for i in range(n_rings):
        sel = ring <= i
        s = weighted_stats(errors_deg[sel], np.asarray(weights)[sel], np.asarray(valid)[sel])
        mean[i], rms[i] = s.mean, s.rms
    return mean, rms


@dataclass
class Evaluation:
    """Everything ``evaluate`` and ``report`` show for one run and one calibration."""

    n: int
    zeta_deg: np.ndarray
    az_deg: np.ndarray
    ring: np.ndarray
    weights: np.ndarray
    zeta_hi_deg: np.ndarray
    real: dict  # method -> MethodResult on the run's images
    synthetic: dict  # method -> MethodResult on simulated paper-model images
    fidelity: np.ndarray  # (n,) rms image difference, fraction of the peak
    truth: dict = field(default_factory=dict)  # method -> MethodResult vs the simulator's truth
    unavailable: dict = field(default_factory=dict)  # method -> why
    fidelity_floor: np.ndarray | None = None  # (n,) the same for a perfect model with the run's noise
    n_planned: int | None = None  # samples the survey planned (rings/count); default n
    data_reason: np.ndarray | None = None  # (n,) why a sample's data cannot give a result, "" if it can

    @property
    def usability(self) -> Usability:
        """Valid samples (at least one method measured them on the run's images) of those planned."""
        data = self.data_reason if self.data_reason is not None else np.full(self.n, "", dtype=object)
        if self.real:
            valid = np.any([r.valid for r in self.real.values()], axis=0)
            first = next(self.real[m] for m in REASON_ORDER + tuple(self.real) if m in self.real)
            why = np.where(data != "", data, first.reason)
        else:
            valid, why = data == "", data
        return _usability(why, valid, self.n_planned)

    @property
    def fidelity_used(self) -> np.ndarray:
        """Samples the fidelity statistics use: those with a valid estimate by at least one method
        on the run images (a dark frame or a lost image says nothing about the model); all of
        them when no method ran or none found any."""
        if self.real:
            any_valid = np.any([np.asarray(r.valid, bool) for r in self.real.values()], axis=0)
            if np.any(any_valid):
                return any_valid
        return np.ones(self.n, dtype=bool)

    def fidelity_stats(self):
        return weighted_stats(self.fidelity, self.weights, self.fidelity_used)

    def fidelity_floor_stats(self):
        floor = self.fidelity_floor if self.fidelity_floor is not None else np.full(self.n, np.nan)
        return weighted_stats(floor, self.weights, self.fidelity_used)

    def cumulative(self, which: str = "real") -> dict:
        table = {"real": self.real, "synthetic": self.synthetic, "truth": self.truth}[which]
        k = self.zeta_hi_deg.size
        return {m: dict(zip(("mean_deg", "rms_deg"), cumulative_error(r.errors_deg, r.weights, r.valid,
                                                                      self.ring, k)))
                for m, r in table.items()}

    def to_dict(self) -> dict:
        """The evaluate --json object (docs/conventions.md section 9):
        {"n", "methods": {m: {mean/rms/max_error_deg, n_valid}}}
        (the run's own images), with the synthetic images, the paper and fidelity beside."""
        base = self.real.get("peak")
        base_mean = base.stats.mean if base is not None else np.nan
        methods = {}
        for m in tuple(PPE_METHODS) + tuple(k for k in self.real if k not in PPE_METHODS):
            if m in self.real:
                d = self.real[m].as_dict()
                d["performance_index"] = base_mean / d["mean_error_deg"] if d["n_valid"] else None
                if m in self.synthetic:
                    syn = self.synthetic[m].as_dict()
                    syn["performance_index"] = base_mean / syn["mean_error_deg"] if syn["n_valid"] else None
                    d["synthetic"] = syn
                if m in self.truth:
                    d["vs_truth"] = self.truth[m].as_dict()
                d["available"] = True
            else:
                d = {"mean_error_deg": None, "rms_error_deg": None, "max_error_deg": None, "n_valid": 0,
                     "available": False, "reason": self.unavailable.get(m, "not run")}
            if m in PAPER_TABLE3:
                ps, pis, pr, pir = PAPER_TABLE3[m]
                d["paper"] = {"synthetic_mean_error_deg": ps, "synthetic_performance_index": pis,
                              "real_mean_error_deg": pr, "real_performance_index": pir}
            methods[m] = d
        f, fl = self.fidelity_stats(), self.fidelity_floor_stats()
        use = self.usability
        warning = use.warning()
        return {"n": self.n, "methods": methods, "usable": use.as_dict(), "warnings": [warning] if warning else [],
                "fidelity": {"weighted_mean_percent": 100 * f.mean, "rms_percent": 100 * f.rms,
                             "max_percent": 100 * f.max, "noise_floor_weighted_mean_percent": 100 * fl.mean,
                             "n_used": f.n_valid,
                             "paper_weighted_mean_percent": PAPER_FIDELITY_PERCENT},
                "cumulative": {"zeta_hi_deg": self.zeta_hi_deg.tolist(), "real": self.cumulative("real"),
                               "synthetic": self.cumulative("synthetic")}}

    def table(self, legend: bool = True, warning: bool = True) -> str:
        """Table 3 side by side with the paper's (and, with ``legend``, what each column means;
        with ``warning``, the usability warning first when not every planned sample is valid)."""
        f, fl = self.fidelity_stats(), self.fidelity_floor_stats()
        warning = self.usability.warning() if warning else None
        lines = ([f"WARNING: {warning}"] if warning else []) + [
                 f"Table 3 ({self.n} samples; errors in deg; mean = solid-angle weighted, Eq. 50)",
                 f"  {'method':24s} {'synthetic images':^28s}   {'run images':^28s}   {'paper (Table 3)':^20s}",
                 f"  {'':24s} {'mean':>8s} {'rms':>8s} {'max':>6s} {'n':>4s}   {'mean':>8s} {'rms':>8s} "
                 f"{'max':>6s} {'n':>4s}   {'syn mean':>9s} {'real mean':>10s}"]

        def cells(r):
            if r is None:
                return f"{'-':>8s} {'-':>8s} {'-':>6s} {'-':>4s}"
            s = r.stats
            return f"{s.mean:8.4f} {s.rms:8.4f} {s.max:6.3f} {s.n_valid:4d}"

        for m in tuple(PPE_METHODS) + tuple(k for k in self.real if k not in PPE_METHODS):
            paper = PAPER_TABLE3.get(m)
            ptxt = f"{paper[0]:9.3f} {paper[2]:10.3f}" if paper else f"{'-':>9s} {'-':>10s}"
            if m not in self.real:
                lines.append(f"  {METHOD_LABELS.get(m, m):24s} (unavailable: {self.unavailable.get(m, 'not run')})"
                             f" {ptxt}")
                continue
            lines.append(f"  {METHOD_LABELS.get(m, m):24s} {cells(self.synthetic.get(m))}   {cells(self.real[m])}   {ptxt}")
        used = "" if f.n_valid == self.n else f"; over the {f.n_valid} samples with an estimate"
        lines.append(f"  image fidelity (Fig. 7): weighted mean rms difference {100 * f.mean:.2f}% of the peak "
                     f"(max {100 * f.max:.2f}%); noise floor {100 * fl.mean:.2f}%; paper {PAPER_FIDELITY_PERCENT}%"
                     + used)
        if self.truth:
            lines.append("  against the simulator's truth (run images), rms deg: "
                         + ", ".join(f"{METHOD_LABELS.get(m, m)} {r.stats.rms:.4f}" for m, r in self.truth.items()))
        if legend:
            lines += ["", *("  " + t for t in TABLE3_LEGEND)]
        return "\n".join(lines)


# What each column of Table 3 means (printed under the table, and on the report page).
TABLE3_LEGEND = (
    "synthetic images: paper-model images rendered for the same sun directions with the calibrated "
    "sensor and noise sigma_g (what each method does on ideal images)",
    "run images: the run's own logged images",
    "reference direction: Eq. 51 with the calibrated lab parameters and the logged joint angles",
    "mean: solid-angle-weighted mean error (Eq. 50); rms: weighted rms; max: largest error; "
    "n: valid samples (a method that finds no usable peaks has none)",
    "paper syn mean / real mean: the paper's Table 3 means on its synthetic and its real images",
    "noise floor: the fidelity a perfect model would get with this run's noise, prepared the same way",
)


def evaluate(joints_deg, images, cal: Calibration, ring, weights, zeta_hi_deg, methods=None,
             seed: int = 0, synthetic: bool = True, truth_sun_vectors=None, n_planned: int | None = None
             ) -> Evaluation:
    """Table 3, fidelity and the figures' data for one run under one calibration.

    Samples whose data cannot give a result (``data_problems``: non-finite joint angles,
    non-finite pixels, a flat image) are invalid in every table, with that reason, and
    left out of the fidelity; ``n_planned`` (the survey's planned samples) is what the
    ``usability`` share is of.
    """
    from .calibration import check_usable

    check_usable(cal, getattr(cal, "source", "") or "calibration")
    joints_deg = np.asarray(joints_deg, dtype=float)
    images = np.asarray(images)
    ring = np.asarray(ring)
    weights = np.asarray(weights, dtype=float)
    data_reason = data_problems(joints_deg, images)
    joints_ok = np.all(np.isfinite(joints_deg), axis=1)
    # Reference directions for the finite joints; the others get a placeholder (the boresight),
    # masked out of every result below.
    s_ref = reference_sun_vectors(np.where(joints_ok[:, None], joints_deg, 0.0), cal)
    zeta, az = boresight_azimuth(s_ref)
    methods = tuple(methods or default_methods())
    unavailable = {}
    run_methods = [m for m in methods if m not in unavailable]
    syn_images = render(cal.sensor, s_ref, rng=np.random.default_rng(seed)) if synthetic else None
    real, syn, truth = {}, {}, {}
    joint_reason = np.where(joints_ok, "", "non-finite joint angles").astype(object)
    for m in run_methods:
        real[m] = method_errors(images, s_ref, cal, m, weights, data_reason)
        if synthetic:
            syn[m] = method_errors(syn_images, s_ref, cal, m, weights, joint_reason)
        if truth_sun_vectors is not None:
            st = np.asarray(truth_sun_vectors, dtype=float)
            r = real[m]
            # Same estimates, measured against the simulator's truth instead of Eq. 51.
            s_est = np.where(r.valid[:, None], r.sun_vectors, st)
            err = np.where(r.valid, angle_between(s_est, st), np.nan) * DEG
            vec = np.where(r.valid[:, None], error_vectors(s_est, st), np.nan) * DEG
            truth[m] = MethodResult(m, err, vec, r.valid, weights, r.reason, r.sun_vectors, r.peaks)
    # The fidelity of the samples whose data can give a result (placeholders elsewhere, masked).
    safe_images = (np.where(np.isfinite(images), images, 0.0).astype(images.dtype)
                   if np.issubdtype(images.dtype, np.floating) else images)
    usable = data_reason == ""
    fidelity = np.where(usable, image_fidelity(safe_images, s_ref, cal), np.nan)
    floor = np.where(usable, fidelity_noise_floor(safe_images, s_ref, cal, np.random.default_rng(seed + 1)), np.nan)
    return Evaluation(n=int(joints_deg.shape[0]), zeta_deg=np.where(joints_ok, zeta * DEG, np.nan),
                      az_deg=np.where(joints_ok, az * DEG, np.nan), ring=ring,
                      weights=weights, zeta_hi_deg=np.asarray(zeta_hi_deg, dtype=float), real=real,
                      synthetic=syn, fidelity=fidelity, truth=truth, unavailable=unavailable,
                      fidelity_floor=floor, n_planned=n_planned, data_reason=data_reason)


def evaluate_run(run, cal: Calibration, methods=None, seed: int = 0, synthetic: bool = True) -> Evaluation:
    """``evaluate`` for a ``sail_rig.runfile.RunData`` (truth used when the run carries it)."""
    truth = getattr(run, "truth", None)
    st = getattr(truth, "sun_vector", None) if truth is not None else None
    return evaluate(run.joints_deg, run.image, cal, run.ring, run.weights, run.zeta_hi_deg,
                    methods=methods, seed=seed, synthetic=synthetic, truth_sun_vectors=st,
                    n_planned=planned_samples(run))


def planned_samples(run) -> int:
    """The samples a run's survey planned (the sum of its rings' planned counts, Eq. 48's N_i)."""
    return max(int(np.sum(run.count)), int(run.n))
