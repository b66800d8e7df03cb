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


def method_errors(images, s_ref, cal: Calibration, method: str, weights) -> MethodResult:
    """Estimate peaks by ``method`` with the calibrated sensor (its optics too), sun vectors
    (Eqs. 4-8), errors to s_ref."""
    pk = estimate_batch(np.asarray(images), cal.sensor, method)
    s_est, ok = solve_sun_vector(cal.sensor, np.where(pk.valid[:, None], pk.peaks, 0.0))
    ok &= pk.valid
    err = np.where(ok, angle_between(np.where(ok[:, None], s_est, s_ref), s_ref), np.nan) * DEG
    vec = np.where(ok[:, None], error_vectors(np.where(ok[:, None], s_est, s_ref), s_ref), np.nan) * DEG
    return MethodResult(method=method, errors_deg=err, vectors_deg=vec, valid=ok,
                        weights=np.asarray(weights, dtype=float), reason=pk.reason,
                        sun_vectors=np.where(ok[:, None], s_est, np.nan))


def image_fidelity(images, s_ref, cal: Calibration) -> np.ndarray:
    """RMS difference (fraction of the peak) between each prepared image and the noise-free
    model image for the same direction (Fig. 7): the paper's model, or the calibrated image
    model when the calibration fitted one.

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
        b = cal.sensor.background  # the pedestal a prepared image keeps under its peaks
        sim = b + (1.0 - b) * sim
    return np.sqrt(np.mean((real - sim) ** 2, axis=-1))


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

    def fidelity_stats(self):
        return weighted_stats(self.fidelity, self.weights)

    def cumulative(self, which: str = "real") -> dict:
        table = {"real": self.real, "synthetic": self.synthetic, "truth": self.truth}[which]
        k = self.zeta_hi_deg.size
        return {m: dict(zip(("mean_deg", "rms_deg"), cumulative_error(r.errors_deg, r.weights, r.valid,
                                                                      self.ring, k)))
                for m, r in table.items()}

    def to_dict(self) -> dict:
        """CONVENTIONS evaluate --json: {"n", "methods": {m: {mean/rms/max_error_deg, n_valid}}}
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
        f = self.fidelity_stats()
        return {"n": self.n, "methods": methods,
                "fidelity": {"weighted_mean_percent": 100 * f.mean, "rms_percent": 100 * f.rms,
                             "max_percent": 100 * f.max, "paper_weighted_mean_percent": PAPER_FIDELITY_PERCENT},
                "cumulative": {"zeta_hi_deg": self.zeta_hi_deg.tolist(), "real": self.cumulative("real"),
                               "synthetic": self.cumulative("synthetic")}}

    def table(self) -> str:
        """Table 3 side by side with the paper's."""
        f = self.fidelity_stats()
        lines = [f"Table 3 ({self.n} samples; mean = solid-angle weighted, Eq. 50; deg)",
                 f"  {'method':24s} {'synthetic':>28s}   {'run images':>28s}   {'paper syn':>9s} {'paper real':>10s}",
                 f"  {'':24s} {'mean':>8s} {'rms':>8s} {'max':>6s} {'n':>4s}   {'mean':>8s} {'rms':>8s} "
                 f"{'max':>6s} {'n':>4s}"]

        def cells(r):
            if r is None:
                return f"{'-':>8s} {'-':>8s} {'-':>6s} {'-':>4s}"
            s = r.stats
            return f"{s.mean:8.4f} {s.rms:8.4f} {s.max:6.3f} {s.n_valid:4d}"

        for m in tuple(PPE_METHODS) + tuple(k for k in self.real if k not in PPE_METHODS):
            paper = PAPER_TABLE3.get(m)
            ptxt = f"{paper[0]:9.3f} {paper[2]:10.3f}" if paper else f"{'':9s} {'':10s}"
            if m not in self.real:
                lines.append(f"  {METHOD_LABELS.get(m, m):24s} (unavailable: {self.unavailable.get(m, 'not run')})"
                             f" {ptxt}")
                continue
            lines.append(f"  {METHOD_LABELS.get(m, m):24s} {cells(self.synthetic.get(m))}   {cells(self.real[m])}   {ptxt}")
        lines.append(f"  image fidelity (Fig. 7): weighted mean rms difference {100 * f.mean:.2f}% "
                     f"(max {100 * f.max:.2f}%; paper {PAPER_FIDELITY_PERCENT}%)")
        if self.truth:
            lines.append("  against the simulator's truth (run images): "
                         + ", ".join(f"{m} rms {r.stats.rms:.4f}" for m, r in self.truth.items()))
        return "\n".join(lines)


def evaluate(joints_deg, images, cal: Calibration, ring, weights, zeta_hi_deg, methods=None,
             seed: int = 0, synthetic: bool = True, truth_sun_vectors=None) -> Evaluation:
    """Table 3, fidelity and the figures' data for one run under one calibration."""
    joints_deg = np.asarray(joints_deg, dtype=float)
    images = np.asarray(images)
    ring = np.asarray(ring)
    weights = np.asarray(weights, dtype=float)
    s_ref = reference_sun_vectors(joints_deg, cal)
    zeta, az = boresight_azimuth(s_ref)
    methods = tuple(methods or default_methods())
    unavailable = {}
    run_methods = [m for m in methods if m not in unavailable]
    syn_images = render(cal.sensor, s_ref, rng=np.random.default_rng(seed)) if synthetic else None
    real, syn, truth = {}, {}, {}
    for m in run_methods:
        real[m] = method_errors(images, s_ref, cal, m, weights)
        if synthetic:
            syn[m] = method_errors(syn_images, s_ref, cal, m, weights)
        if truth_sun_vectors is not None:
            st = np.asarray(truth_sun_vectors, dtype=float)
            r = real[m]
            # Same estimates, measured against the simulator's truth instead of Eq. 51.
            s_est = np.where(r.valid[:, None], r.sun_vectors, st)
            err = np.where(r.valid, angle_between(s_est, st), np.nan) * DEG
            vec = np.where(r.valid[:, None], error_vectors(s_est, st), np.nan) * DEG
            truth[m] = MethodResult(m, err, vec, r.valid, weights, r.reason, r.sun_vectors)
    return Evaluation(n=int(joints_deg.shape[0]), zeta_deg=zeta * DEG, az_deg=az * DEG, ring=ring,
                      weights=weights, zeta_hi_deg=np.asarray(zeta_hi_deg, dtype=float), real=real,
                      synthetic=syn, fidelity=image_fidelity(images, s_ref, cal), truth=truth,
                      unavailable=unavailable)


def evaluate_run(run, cal: Calibration, methods=None, seed: int = 0, synthetic: bool = True) -> Evaluation:
    """``evaluate`` for a ``sail_rig.runfile.RunData`` (truth used when the run carries it)."""
    truth = getattr(run, "truth", None)
    st = getattr(truth, "sun_vector", None) if truth is not None else None
    return evaluate(run.joints_deg, run.image, cal, run.ring, run.weights, run.zeta_hi_deg,
                    methods=methods, seed=seed, synthetic=synthetic, truth_sun_vectors=st)
