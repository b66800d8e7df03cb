"""Estimation for the window: peaks, sun vector, expected direction and error, model curve.

The peak estimators (``sail_rig.ppe``) and the calibration (``sail_rig.calibration``)
are optional here: while a module is missing the window shows the raw image and
says why the estimate panels are disabled.  Everything in this module is plain
computation (no Qt); the window calls it from its analysis thread.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sail_rig.kinematics import LabParams, sun_vector_from_joints
from sail_rig.optics import SensorParams, angle_between, boresight_azimuth, solve_sun_vector

log = logging.getLogger("sail_rig.gui")

try:  # being written in parallel; guarded until it is on main
    from sail_rig import ppe as _ppe
except ImportError as _exc:  # pragma: no cover - depends on the branch
    _ppe = None
    PPE_MISSING = f"peak estimation not available ({_exc})"
else:
    PPE_MISSING = ""

try:
    from sail_rig import calibration as _calibration
except ImportError as _exc:  # pragma: no cover - depends on the branch
    _calibration = None
    CALIBRATION_MISSING = f"calibration not available ({_exc})"
else:
    CALIBRATION_MISSING = ""

DEFAULT_METHODS = ("peak", "centroid", "linear_phase", "nlsq", "nlsq_model")
PEAK_NAMES = ("x1", "x2", "y1", "y2")
N_PIXELS = 256
ADC_FULL_SCALE = 4095  # the SS-330's 12-bit converter: a pixel at this count is saturated


def ppe_available() -> bool:
    return _ppe is not None


def calibration_available() -> bool:
    return _calibration is not None


def methods() -> tuple[str, ...]:
    if _ppe is None:
        return ()
    return tuple(getattr(_ppe, "METHODS", DEFAULT_METHODS))


def prepare(image) -> np.ndarray:
    """Normalised image (integer counts: minus the minimum, over the maximum; float: as is)."""
    img = np.asarray(image)
    if _ppe is not None and hasattr(_ppe, "prepare_image"):
        try:
            return np.asarray(_ppe.prepare_image(img), dtype=float)
        except Exception:  # fall back to the grid recipe of docs/conventions.md section 6
            pass
    x = img.astype(float)
    if np.issubdtype(img.dtype, np.integer):
        x = x - x.min()
        top = x.max()
        if top > 0:
            x = x / top
    return x


def pixel_axis(n: int = N_PIXELS) -> np.ndarray:
    """Pixel index n (relative to pixel 0) of every array element: element = n + N/2."""
    return np.arange(n) - n // 2


def _sigma_px(params: SensorParams) -> float:
    if _ppe is not None:
        try:
            from sail_rig.ppe.nlsq import gaussian_sigma

            return float(gaussian_sigma(params))
        except Exception:
            pass
    try:
        from sail_rig.optics import slit_response

        return float(slit_response(params).sigma_px)
    except Exception:
        return 1.5


def gaussian_model(prepared: np.ndarray, peaks, params: SensorParams) -> np.ndarray | None:
    """The NLSQ model (Gaussian peaks at ``peaks``), amplitudes and background by least squares."""
    peaks = np.asarray(peaks, dtype=float)
    if peaks.shape != (4,) or not np.all(np.isfinite(peaks)):
        return None
    n = pixel_axis(prepared.size).astype(float)
    sigma = _sigma_px(params)
    # Peaks closer than a pixel are one physical peak sharing one amplitude (Table 2).
    cols, used = [], []
    for m in peaks:
        if any(abs(m - u) < 1.0 for u in used):
            continue
        used.append(m)
        cols.append(np.exp(-((n - m) ** 2) / (2 * sigma**2)))
    cols.append(np.ones_like(n))
    a = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(a, prepared, rcond=None)
    return a @ coef


@dataclass
class Analysis:
    """One image, estimated: what the live panel and the sky map show."""

    image: np.ndarray  # as read
    prepared: np.ndarray  # normalised
    method: str = ""
    joints_deg: np.ndarray | None = None
    point: int | None = None
    peaks: np.ndarray | None = None  # (4,) x1, x2, y1, y2 in pixels from pixel 0
    valid: bool = False
    reason: str = ""
    sun_vector: np.ndarray | None = None  # estimated s0
    expected: np.ndarray | None = None  # s0 from the joints (Eq. 51)
    expected_source: str = ""  # "calibration" or "nominal mounting"
    truth: np.ndarray | None = None  # the simulator's s0
    error_deg: float = float("nan")  # estimate vs expected
    truth_error_deg: float = float("nan")  # estimate vs truth
    model: np.ndarray | None = None  # NLSQ model curve over the image
    note: str = ""
    seq: int = 0
    exposure: float = float("nan")  # the sensor's exposure setting for this frame
    n_saturated: int = 0  # pixels at the 12-bit full scale (integer images)
    sample: int | None = None  # survey points: how many recorded so far, this one included

    @property
    def reference_error_deg(self) -> float:
        """The error the sky map colours by: against the truth when known, else the expected."""
        return self.truth_error_deg if np.isfinite(self.truth_error_deg) else self.error_deg


def angles_deg(s0) -> tuple[float, float]:
    """(boresight zeta, azimuth) in degrees of a sun vector."""
    z, a = boresight_azimuth(np.asarray(s0, dtype=float))
    return float(np.degrees(z)), float(np.degrees(a))


class Estimator:
    """Estimates images with the current method and calibration (set from the GUI thread)."""

    def __init__(self, method: str = "nlsq", calibration=None):
        self.method = method if method in methods() else (methods()[0] if methods() else "")
        self.calibration = calibration

    @property
    def params(self) -> SensorParams:
        cal = self.calibration
        return cal.sensor if cal is not None else SensorParams()

    @property
    def lab(self) -> LabParams:
        cal = self.calibration
        return cal.lab if cal is not None else LabParams()

    def estimate(self, image, method: str | None = None):
        """ppe result or None (no ppe / failure: the reason is logged)."""
        if _ppe is None:
            return None
        return _ppe.estimate(np.asarray(image), self.params, method or self.method)

    def analyse(self, image, joints_deg=None, truth=None, point=None, with_model: bool = True,
                exposure: float = float("nan"), sample: int | None = None) -> Analysis:
        image = np.asarray(image)
        a = Analysis(image=image, prepared=prepare(image), method=self.method, point=point,
                     joints_deg=None if joints_deg is None else np.asarray(joints_deg, dtype=float),
                     truth=None if truth is None else np.asarray(truth, dtype=float),
                     exposure=float(exposure) if exposure is not None else float("nan"), sample=sample)
        if image.dtype.kind in "ui":
            a.n_saturated = int(np.count_nonzero(image >= ADC_FULL_SCALE))
        params = self.params
        if a.joints_deg is not None and np.all(np.isfinite(a.joints_deg)):
            a.expected = sun_vector_from_joints(np.radians(a.joints_deg), self.lab)
            a.expected_source = "calibration" if self.calibration is not None else "nominal mounting"
        if _ppe is None:
            a.note = PPE_MISSING
            return a
        try:
            r = self.estimate(image)
        except Exception as exc:  # an estimator failure is a message, never a crash
            a.reason = f"the estimator failed: {exc}"
            log.exception("estimator %s failed", self.method)
            return a
        a.peaks = np.asarray(r.peaks, dtype=float)
        a.valid = bool(r.valid)
        a.reason = str(getattr(r, "reason", ""))
        if a.valid:
            a.sun_vector = np.asarray(r.sun_vector, dtype=float)
            if a.expected is not None:
                a.error_deg = float(np.degrees(angle_between(a.sun_vector, a.expected)))
            if a.truth is not None and np.all(np.isfinite(a.truth)):
                a.truth_error_deg = float(np.degrees(angle_between(a.sun_vector, a.truth)))
        if with_model:
            peaks = a.peaks
            if self.method not in ("nlsq", "nlsq_model"):
                try:
                    peaks = np.asarray(self.estimate(image, "nlsq").peaks, dtype=float)
                except Exception:
                    peaks = None
            if peaks is not None:
                a.model = gaussian_model(a.prepared, peaks, params)
        return a


# ------------------------------------------------------------------------- calibration
def load_calibration(path):
    if _calibration is None:
        raise RuntimeError(CALIBRATION_MISSING)
    return _calibration.load(path)


def save_calibration(cal, path) -> None:
    if _calibration is None:
        raise RuntimeError(CALIBRATION_MISSING)
    _calibration.save(cal, path, force=True)


# The display units of every other place (sail_rig.calibration.display_unit: one table for the
# terminal, the report and the window; psi in mrad as the paper's Table 1 gives it in rad).
PARAM_UNITS = {"h": ("mm", 1e3), "rho_x": ("µm", 1e6), "rho_y": ("µm", 1e6), "psi": ("mrad", 1e3),
               "phi": ("mrad", 1e3), "eta1": ("deg", 180 / np.pi), "eta2": ("deg", 180 / np.pi)}
LAMP_UNIT = ("mrad", 1e3)  # r1, r2: offsets over the lamp distance, i.e. the angle they subtend there
if _calibration is not None:
    PARAM_UNITS = dict(_calibration.DISPLAY_UNITS)
    LAMP_UNIT = _calibration.LAMP_DISTANCE_UNIT
PARAM_NOTES = {"h": "height of the slit mask over the array", "rho_x": "offset of the y-slit pair (paper's naming)",
               "rho_y": "offset of the x-slit pair (paper's naming)", "psi": "array angle to the x axis",
               "phi": "boresight clock angle (Eq. 1)", "eta1": "mounting tip (Eq. 51)", "eta2": "mounting tilt (Eq. 51)",
               "r1_x": "lamp off the rotation centre, x, over the lamp distance (mrad: the angle it subtends)",
               "r1_y": "lamp off the rotation centre, y, over the lamp distance (mrad: the angle it subtends)",
               "r2_x": "sensor origin to rotation centre, x, over the lamp distance (mrad)",
               "r2_y": "sensor origin to rotation centre, y, over the lamp distance (mrad)",
               "r2_z": "sensor origin to rotation centre, z, over the lamp distance (mrad)"}


def param_rows(cal) -> list[tuple[str, float, float, str]]:
    """(name, value, standard error, unit) in display units."""
    rows = []
    for k, v in cal.params.items():
        unit, f = PARAM_UNITS.get(k, LAMP_UNIT)
        rows.append((k, v * f, float(cal.stderr.get(k, 0.0)) * f, unit))
    return rows


@dataclass
class CalibrationOutcome:
    calibration: object
    zeta_deg: np.ndarray  # (n,) kinematic boresight angle per sample
    az_deg: np.ndarray
    residual_deg: np.ndarray  # (n,) angle measured vs kinematic, NaN where invalid


def residuals(cal, joints_deg, images, method: str = "nlsq") -> CalibrationOutcome:
    """Per-sample angle between the image's s0 (calibrated optics) and Eq. 51's (calibrated lab)."""
    joints_deg = np.asarray(joints_deg, dtype=float)
    kin = sun_vector_from_joints(np.radians(joints_deg), cal.lab)
    zeta, az = boresight_azimuth(kin)
    res = np.full(joints_deg.shape[0], np.nan)
    if _ppe is not None:
        if hasattr(_ppe, "estimate_batch"):
            b = _ppe.estimate_batch(np.asarray(images), cal.sensor, method)
            s0, ok = solve_sun_vector(cal.sensor, b.peaks)
            ok = ok & np.asarray(b.valid, dtype=bool)
        else:
            s0 = np.full((joints_deg.shape[0], 3), np.nan)
            ok = np.zeros(joints_deg.shape[0], dtype=bool)
            for i, img in enumerate(images):
                r = _ppe.estimate(img, cal.sensor, method)
                if r.valid:
                    s0[i], ok[i] = r.sun_vector, True
        res[ok] = np.degrees(angle_between(s0[ok], kin[ok]))
    return CalibrationOutcome(cal, np.degrees(zeta), np.degrees(az), res)


def run_calibration(run, method: str = "nlsq") -> CalibrationOutcome:
    """Calibrate a run (``read_run`` data) and compute its residuals (slow: call off the GUI thread)."""
    if _calibration is None:
        raise RuntimeError(CALIBRATION_MISSING)
    cal = _calibration.calibrate(run.joints_deg, run.image, method=method, weights=run.weights,
                                 name=str(run.path))
    return residuals(cal, run.joints_deg, run.image, method)


@dataclass
class RunErrors:
    """Per-sample estimation errors of a run (Results: sky map and residuals), in degrees."""

    zeta_deg: np.ndarray  # (n,) where the sample sits on the sky map (planned or expected direction)
    az_deg: np.ndarray
    vs_expected_deg: np.ndarray  # (n,) estimate (calibrated optics) vs Eq. 51 from the joints; NaN if invalid
    vs_truth_deg: np.ndarray  # (n,) vs the simulator's truth (NaN without truth)
    valid: np.ndarray  # (n,) bool

    @property
    def reference_deg(self) -> np.ndarray:
        """vs the truth where known, else vs expected (what the sky map colours by)."""
        return np.where(np.isfinite(self.vs_truth_deg), self.vs_truth_deg, self.vs_expected_deg)

    def extend(self, more: "RunErrors") -> "RunErrors":
        return RunErrors(*(np.concatenate([getattr(self, f), getattr(more, f)])
                           for f in ("zeta_deg", "az_deg", "vs_expected_deg", "vs_truth_deg", "valid")))


def run_errors(run, cal=None, method: str = "nlsq", start: int = 0, batch: int = 100) -> RunErrors:
    """Estimate samples ``start:`` of a run (``read_run`` data) and their errors (slow: off the GUI thread)."""
    params = cal.sensor if cal is not None else SensorParams()
    lab = cal.lab if cal is not None else LabParams()
    sl = slice(start, run.n)
    joints = np.asarray(run.joints_deg[sl], dtype=float)
    n = joints.shape[0]
    kin = sun_vector_from_joints(np.radians(joints), lab)
    point = run.extra.get("point")
    pz, pa = run.plan_points.get("zeta_deg"), run.plan_points.get("az_deg")
    if point is not None and pz is not None and pa is not None and len(point) >= run.n:
        idx = np.asarray(point[sl], dtype=int)
        ok = (idx >= 0) & (idx < len(pz))
        zk, ak = boresight_azimuth(kin)
        zeta = np.where(ok, np.asarray(pz)[np.clip(idx, 0, len(pz) - 1)], np.degrees(zk))
        az = np.where(ok, np.asarray(pa)[np.clip(idx, 0, len(pa) - 1)], np.degrees(ak))
    else:
        zk, ak = boresight_azimuth(kin)
        zeta, az = np.degrees(zk), np.degrees(ak)
    vs_exp = np.full(n, np.nan)
    vs_truth = np.full(n, np.nan)
    valid = np.zeros(n, dtype=bool)
    if _ppe is not None and n:
        images = np.asarray(run.image[sl])
        for b0 in range(0, n, batch):  # batches: bounded memory, and the GUI thread gets the GIL between
            b = _ppe.estimate_batch(images[b0:b0 + batch], params, method)
            s0, ok = solve_sun_vector(params, b.peaks)
            ok = ok & np.asarray(b.valid, dtype=bool)
            valid[b0:b0 + batch] = ok
            rows = np.arange(b0, b0 + ok.size)[ok]
            vs_exp[rows] = np.degrees(angle_between(s0[ok], kin[rows]))
            if run.truth is not None:
                t = np.asarray(run.truth.sun_vector[sl], dtype=float)[rows]
                good = np.all(np.isfinite(t), axis=1)
                vs_truth[rows[good]] = np.degrees(angle_between(s0[ok][good], t[good]))
    return RunErrors(np.asarray(zeta, dtype=float), np.asarray(az, dtype=float), vs_exp, vs_truth, valid)
