"""The estimator study: every PPE method over sun directions uniform in solid angle.

For each block of directions (uniform in solid angle inside the field, Eq. 49 total),
each unit (Table 1's, or units drawn with tolerances) and each noise level sigma_G
(Eq. 23, in the fast renderer's units: the peak of one slit's pattern is 1), the
paper-model image is rendered once (``render_peaks_fast``, with the unit's slit
amplitudes), one standard-normal noise image is drawn per block and unit and scaled
by each sigma_G (common random numbers across the noise levels), and every method
estimates the sun vector with the parameters a calibration of the unit would give
(its construction parameters on Table 1's optics, by default).  The error is the
angle to the true s0.  The Cramer-Rao bound per direction (``sail_rig.ppe.crlb``, at
sigma_G = 1 and scaled: it is linear in sigma_G) is reduced the same way.

Every sample carries the same solid angle, so the solid-angle weighted mean (Eq. 50)
is the plain mean of the valid samples; ``valid_fraction`` is reported beside it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..optics import angle_between, forward_peaks, peaks_on_array, render_peaks_fast
from ..ppe import METHODS, REASONS, crlb, estimate_batch
from .directions import STREAM_DIRECTIONS, STREAM_NOISE, block_ranges, stream, uniform_directions
from .malloc import tune_allocator
from .reduce import BIN_RATIO, BINS_PER_DECADE, ErrorAccumulator, p99_bin_edges_deg
from .runner import Progress, RunInfo, StudyInterrupted, run_blocks
from .units import StudyUnit

DEG = 180.0 / math.pi
PAPER_METHODS = ("peak", "centroid", "linear_phase", "nlsq")
DEFAULT_BLOCK = 4096
CHUNK = 512  # directions per sub-batch inside a block (temporaries of a few MiB: see malloc.py)
ZETA_BIN_DEG = 5.0
MAX_DIRECTIONS = 10**9


@dataclass(frozen=True)
class EstimatorStudy:
    """What an estimator study computes (small and picklable: it travels to the workers)."""

    n_directions: int
    noise: tuple[float, ...] = (0.01,)
    methods: tuple[str, ...] = PAPER_METHODS
    units: tuple[StudyUnit, ...] = (StudyUnit(),)
    seed: int = 0
    zeta_max_deg: float = 70.0
    block_size: int = DEFAULT_BLOCK
    knows: str = "construction"
    unit_draws: int = 0  # K of --tolerance-draws (0: the nominal unit)
    lamp_radius_deg: tuple[float, ...] = ()  # the lamp's apparent radius (xi_max): () = each unit's own

    def __post_init__(self):
        if not (isinstance(self.n_directions, int) and 0 < self.n_directions <= MAX_DIRECTIONS):
            raise ValueError(f"the number of directions must be an integer in 1..{MAX_DIRECTIONS}, "
                             f"got {self.n_directions!r}")
        if not (isinstance(self.block_size, int) and self.block_size > 0):
            raise ValueError(f"block size must be a positive integer, got {self.block_size!r}")
        if not self.noise:
            raise ValueError("give at least one noise level")
        for s in self.noise:
            if not (math.isfinite(s) and 0 <= s <= 1):
                raise ValueError(f"noise level sigma_G {s!r} must be in [0, 1] (units of the peak)")
        if len(set(self.noise)) != len(self.noise):
            raise ValueError(f"noise levels repeat: {self.noise}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(f"unknown method(s) {', '.join(bad) or '(none given)'}; choose from {', '.join(METHODS)}")
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods repeat: {self.methods}")
        if not 0 < self.zeta_max_deg < 90:
            raise ValueError(f"the field's limit must be in (0, 90) deg, got {self.zeta_max_deg}")
        for r in self.lamp_radius_deg:
            if not (math.isfinite(r) and 0 < r < 5):
                raise ValueError(f"lamp radius {r!r} deg must be in (0, 5) deg (the sun's is 0.26)")
        if len(set(self.lamp_radius_deg)) != len(self.lamp_radius_deg):
            raise ValueError(f"lamp radii repeat: {self.lamp_radius_deg}")

    @property
    def lamps(self) -> tuple:
        """The lamp axis: each radius in deg, or (None,) for each unit's own source radius."""
        return tuple(self.lamp_radius_deg) or (None,)

    @property
    def blocks(self) -> list[tuple[int, int]]:
        return block_ranges(self.n_directions, self.block_size)

    @property
    def n_zeta_bins(self) -> int:
        return int(math.ceil(self.zeta_max_deg / ZETA_BIN_DEG - 1e-9))


@dataclass
class BlockResult:
    block: int
    n: int
    errors: ErrorAccumulator  # cells (unit, lamp, method, noise)
    crlb_n: np.ndarray  # (unit, lamp) directions with a finite bound
    crlb_mean_sum: np.ndarray  # (unit, lamp) sum of the expected mean angle error at sigma_G = 1, deg
    crlb_rms2_sum: np.ndarray  # (unit, lamp) sum of the squared rms angle error at sigma_G = 1, deg^2
    seconds: float = 0.0  # wall time of the block where it ran
    cpu_s: float = 0.0  # CPU time of the thread that ran it (time.thread_time: what load does not change)
    minor_faults: int = 0  # page faults the process took meanwhile
    pid: int = 0  # the process that ran it
    allocator: str = ""  # malloc.tune_allocator's description there


_REASON_INDEX = {r: i for i, r in enumerate(REASONS)}
N_REASONS = len(REASONS) + 1  # + "other"


def _reason_codes(reason) -> np.ndarray:
    return np.array([_REASON_INDEX.get(str(r), len(REASONS)) if r else -1 for r in reason], dtype=np.intp)


def _bound(params, s0):
    """CRLB at sigma_G = 1 for the directions whose peaks are on the array: (mean, rms) deg, NaN elsewhere."""
    mean = np.full(s0.shape[0], np.nan)
    rms = np.full(s0.shape[0], np.nan)
    on = peaks_on_array(params, forward_peaks(params, s0))
    idx = np.flatnonzero(on)
    if idx.size:
        try:
            c = crlb(params, s0[idx], sigma_g=1.0)
            mean[idx], rms[idx] = c.angle_mean * DEG, c.angle_rms * DEG
        except np.linalg.LinAlgError:  # a singular Fisher matrix in the batch: one at a time
            for i in idx:
                try:
                    c = crlb(params, s0[i:i + 1], sigma_g=1.0)
                    mean[i], rms[i] = c.angle_mean[0] * DEG, c.angle_rms[0] * DEG
                except np.linalg.LinAlgError:
                    pass
    return mean, rms


def _minor_faults() -> int:
    try:
        import resource
    except ImportError:  # not POSIX
        return 0
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def run_block(spec: EstimatorStudy, b: int) -> BlockResult:
    """Block ``b`` of ``spec``: its directions, images, estimates and their reduction.

    The block's random numbers are drawn whole (they depend on the seed and the block
    index only); the images are rendered, estimated and reduced in sub-batches of
    ``CHUNK`` directions, whose temporaries stay a few MiB, with the allocator set by
    ``malloc.tune_allocator``: the same cost in the loop and in any Dask worker.
    """
    alloc = tune_allocator()
    t0, c0, f0 = time.perf_counter(), time.thread_time(), _minor_faults()
    start, stop = spec.blocks[b]
    n = stop - start
    s0 = uniform_directions(stream(spec.seed, STREAM_DIRECTIONS, b), n, spec.zeta_max_deg)
    zeta_deg = np.degrees(np.arccos(np.clip(-s0[:, 2], -1.0, 1.0)))
    zbin = np.minimum((zeta_deg // ZETA_BIN_DEG).astype(np.intp), spec.n_zeta_bins - 1)
    nu, na, nm, nl = len(spec.units), len(spec.lamps), len(spec.methods), len(spec.noise)
    acc = ErrorAccumulator.empty((nu, na, nm, nl), N_REASONS, spec.n_zeta_bins)
    cn, cmean, crms2 = np.zeros((nu, na), dtype=np.int64), np.zeros((nu, na)), np.zeros((nu, na))
    for u, unit in enumerate(spec.units):
        n_px = int(np.diff(unit.params.pixel_range)[0])
        z = stream(spec.seed, STREAM_NOISE, b, u).standard_normal((n, n_px))  # the same for every lamp
        amps = np.asarray(unit.amplitudes)
        for a, lamp in enumerate(spec.lamps):
            # a lamp of another size: the unit's images and the estimator's template both with it
            # (the operator knows the iris setting), the CRLB too
            true_p, est_params = unit.params, unit.estimator_params(spec.knows)
            if lamp is not None:
                true_p = true_p.replace(xi_max=math.radians(lamp))
                est_params = est_params.replace(xi_max=math.radians(lamp))
            for lo in range(0, n, CHUNK):
                part = slice(lo, min(n, lo + CHUNK))
                s, zb = s0[part], zbin[part]
                clean = render_peaks_fast(true_p, forward_peaks(true_p, s), amplitudes=amps)
                for j, sigma in enumerate(spec.noise):
                    img = clean + sigma * z[part]
                    for i, method in enumerate(spec.methods):
                        r = estimate_batch(img, est_params, method)
                        ok = np.asarray(r.valid, dtype=bool)
                        err = np.where(ok, angle_between(np.where(ok[:, None], r.sun_vector, s), s) * DEG, np.nan)
                        acc.add((u, a, i, j), err, ok, _reason_codes(r.reason), zb)
                mean, rms = _bound(true_p, s)
                fin = np.isfinite(mean) & np.isfinite(rms)
                cn[u, a] += fin.sum()
                cmean[u, a] += mean[fin].sum()
                crms2[u, a] += np.dot(rms[fin], rms[fin])
    return BlockResult(block=b, n=n, errors=acc, crlb_n=cn, crlb_mean_sum=cmean, crlb_rms2_sum=crms2,
                       seconds=time.perf_counter() - t0, cpu_s=time.thread_time() - c0,
                       minor_faults=_minor_faults() - f0, pid=os.getpid(), allocator=alloc)


@dataclass
class EstimatorStudyResult:
    spec: EstimatorStudy
    errors: ErrorAccumulator  # (unit, lamp, method, noise), all blocks
    crlb_n: np.ndarray
    crlb_mean_sum: np.ndarray
    crlb_rms2_sum: np.ndarray
    info: RunInfo = field(default_factory=lambda: RunInfo("loop"))
    block_seconds: float = 0.0  # sum of the blocks' own wall times where they ran
    block_cpu_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per block: thread CPU time
    block_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per block: wall time where it ran
    block_faults: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    blocks_done: tuple = ()  # the blocks combined (all of them unless the study was interrupted)
    allocator: str = ""

    @property
    def complete(self) -> bool:
        return len(self.blocks_done) == len(self.spec.blocks)

    @property
    def n_directions_done(self) -> int:
        return int(sum(self.spec.blocks[b][1] - self.spec.blocks[b][0] for b in self.blocks_done))

    @classmethod
    def from_blocks(cls, spec, blocks, info, partial: bool = False) -> "EstimatorStudyResult":
        """Combine block results (in block order).  ``partial``: a subset of the blocks (an
        interrupted study); each block is a uniform sample of its own, so the subset is a
        smaller study of the same kind, marked incomplete."""
        blocks = sorted(blocks, key=lambda r: r.block)
        idx = [r.block for r in blocks]
        if not blocks or len(set(idx)) != len(idx) or (not partial and idx != list(range(len(spec.blocks)))):
            raise ValueError("blocks missing or repeated")
        return cls(spec=spec, errors=ErrorAccumulator.combine(r.errors for r in blocks),
                   crlb_n=np.sum([r.crlb_n for r in blocks], axis=0),
                   crlb_mean_sum=np.sum([r.crlb_mean_sum for r in blocks], axis=0),
                   crlb_rms2_sum=np.sum([r.crlb_rms2_sum for r in blocks], axis=0),
                   info=info, block_seconds=float(sum(r.seconds for r in blocks)),
                   block_cpu_s=np.array([r.cpu_s for r in blocks]), block_wall_s=np.array([r.seconds for r in blocks]),
                   block_faults=np.array([r.minor_faults for r in blocks], dtype=np.int64),
                   blocks_done=tuple(idx), allocator=blocks[0].allocator)

    def status(self) -> str:
        if self.complete:
            return "complete"
        return (f"INTERRUPTED: {len(self.blocks_done)} of {len(self.spec.blocks)} blocks, "
                f"{self.n_directions_done:,} of {self.spec.n_directions:,} directions")

    # CRLB (unit, lamp, noise), deg
    def crlb_mean(self) -> np.ndarray:
        per = np.divide(self.crlb_mean_sum, self.crlb_n, out=np.full(self.crlb_n.shape, np.nan), where=self.crlb_n > 0)
        return per[..., None] * np.asarray(self.spec.noise)

    def crlb_rms(self) -> np.ndarray:
        per = np.sqrt(np.divide(self.crlb_rms2_sum, self.crlb_n, out=np.full(self.crlb_n.shape, np.nan),
                                where=self.crlb_n > 0))
        return per[..., None] * np.asarray(self.spec.noise)

    def to_dataset(self):
        """The xarray Dataset: dimensions method, noise (and lamp_radius with lamp radii given,
        unit when K > 1)."""
        import xarray as xr

        import sail_rig

        spec, a = self.spec, self.errors
        squeeze = len(spec.units) == 1
        lamps = bool(spec.lamp_radius_deg)
        dims = ("method", "noise") + (("lamp_radius",) if lamps else ()) + (() if squeeze else ("unit",))

        def order(x, lead):  # (unit, lamp, *lead, *extra) -> (*lead, [lamp,] [unit,] *extra)
            x = np.asarray(x)
            x = np.moveaxis(x, (0, 1), (lead + 1, lead))  # (*lead, lamp, unit, *extra)
            if squeeze:
                x = np.take(x, 0, axis=lead + 1)
            if not lamps:
                x = np.take(x, 0, axis=lead)
            return x

        def cells(x, *extra):  # (unit, lamp, method, noise, *extra) -> dims order
            return (dims + extra, order(x, 2))

        def by_unit_noise(x):  # (unit, lamp, noise) -> (noise[, lamp][, unit])
            return (("noise",) + dims[2:], order(x, 1))

        crlb_rms = self.crlb_rms()
        rms = a.rms
        ratio = np.divide(rms, crlb_rms[:, :, None, :], out=np.full(rms.shape, np.nan),
                          where=crlb_rms[:, :, None, :] > 0)
        edges = p99_bin_edges_deg()
        zeta_edges = np.minimum(np.arange(spec.n_zeta_bins + 1) * ZETA_BIN_DEG, spec.zeta_max_deg)
        data = {
            "mean_error_deg": cells(a.mean),
            "mean_error_stderr_deg": cells(a.mean_stderr),
            "rms_error_deg": cells(rms),
            "p99_error_deg": cells(a.quantile(0.99)),
            "median_error_deg": cells(a.quantile(0.5)),
            "max_error_deg": cells(a.maximum),
            "valid_fraction": cells(a.valid_fraction),
            "n_valid": cells(a.n_valid),
            "n_samples": cells(a.n),
            "invalid_count": cells(a.reasons, "reason"),
            "mean_error_by_zeta_deg": cells(a.zeta_mean, "zeta_bin"),
            "rms_error_by_zeta_deg": cells(a.zeta_rms, "zeta_bin"),
            "n_valid_by_zeta": cells(a.zeta_n, "zeta_bin"),
            "error_histogram": cells(a.hist[..., 1:-1], "error_bin"),
            "error_underflow": cells(a.hist[..., 0]),
            "error_overflow": cells(a.hist[..., -1]),
            "crlb_mean_error_deg": by_unit_noise(self.crlb_mean()),
            "crlb_rms_error_deg": by_unit_noise(crlb_rms),
            "rms_over_crlb": cells(ratio),
        }
        coords = {
            "method": ("method", list(spec.methods)),
            "noise": ("noise", np.asarray(spec.noise, dtype=float), {"long_name": "sigma_G", "units": "peak"}),
            "reason": ("reason", list(REASONS) + ["other"]),
            "zeta_bin": ("zeta_bin", 0.5 * (zeta_edges[:-1] + zeta_edges[1:]), {"units": "deg"}),
            "zeta_lo_deg": ("zeta_bin", zeta_edges[:-1]),
            "zeta_hi_deg": ("zeta_bin", zeta_edges[1:]),
            "error_bin": ("error_bin", np.sqrt(edges[:-1] * edges[1:]), {"units": "deg"}),
            "error_lo_deg": ("error_bin", edges[:-1]),
            "error_hi_deg": ("error_bin", edges[1:]),
        }
        if lamps:
            coords["lamp_radius"] = ("lamp_radius", np.asarray(spec.lamp_radius_deg, dtype=float),
                                     {"long_name": "the lamp's apparent radius (xi_max)", "units": "deg"})
        if squeeze:
            for k, v in spec.units[0].describe().items():
                data[k] = ((), v)
        else:
            coords["unit"] = ("unit", np.arange(len(spec.units)))
            for k in spec.units[0].describe():
                data[k] = (("unit",), np.array([u.describe()[k] for u in spec.units]))
        ds = xr.Dataset(data, coords=coords)
        units = {k: "deg" for k in data if k.endswith("_deg")}
        for k, u in units.items():
            ds[k].attrs["units"] = u
        ds["mean_error_deg"].attrs["long_name"] = "solid-angle weighted mean angle error (Eq. 50; plain mean of uniform samples)"
        ds["p99_error_deg"].attrs["long_name"] = (f"99th percentile of the angle error, from fixed log bins "
                                                  f"1/{BINS_PER_DECADE} decade wide (within {100 * (BIN_RATIO - 1):.2f} %)")
        ds["crlb_mean_error_deg"].attrs["long_name"] = "Cramer-Rao bound: expected mean angle error (amplitudes free)"
        ds["crlb_rms_error_deg"].attrs["long_name"] = "Cramer-Rao bound: rms angle error (amplitudes free)"
        ds.attrs.update({
            "title": "sail-rig estimator study",
            "sail_rig_version": sail_rig.__version__,
            "n_directions": spec.n_directions, "block_size": spec.block_size, "n_blocks": len(spec.blocks),
            "seed": spec.seed, "zeta_max_deg": spec.zeta_max_deg, "tolerance_draws": spec.unit_draws,
            "unit_source": spec.units[0].source, "estimator_knows": spec.knows,
            "sampling": ("sun directions uniform in solid angle within zeta <= zeta_max_deg: every sample "
                         "carries Omega_T / N, so the solid-angle weighted mean (Eq. 50) is the plain mean "
                         "over the valid samples"),
            "seeds": ("numpy SeedSequence(seed, spawn_key=(stream, block, ...)): directions (1, block), "
                      "noise (2, block, unit), units (0, unit); independent of the number of workers"),
            "noise_model": ("white Gaussian sigma_G (Eq. 23) on the fast renderer's paper-model image; one "
                            "standard-normal draw per block and unit, scaled to each sigma_G"),
            "p99_bins": f"log10 bins of 1/{BINS_PER_DECADE} decade from 1e-7 to 1e3 deg",
            "run": self.info.describe(), "wall_time_s": self.info.wall_s,
            "block_compute_s": self.block_seconds, "block_cpu_s": float(np.sum(self.block_cpu_s)),
            "allocator": self.allocator or "unchanged",
            "status": self.status(), "n_directions_done": self.n_directions_done,
        })
        if not self.complete:
            ds.attrs["blocks_done"] = np.asarray(self.blocks_done, dtype=np.int64)
        return ds

    def pooled(self) -> ErrorAccumulator:
        """The errors of every unit together (cells (1, lamp, method, noise))."""
        a = self.errors
        return ErrorAccumulator(**{f: (getattr(a, f).max(axis=0, keepdims=True) if f == "max"
                                       else getattr(a, f).sum(axis=0, keepdims=True))
                                   for f in (x.name for x in dataclasses.fields(ErrorAccumulator))})

    def table(self) -> str:
        spec = self.spec
        p = self.pooled()
        k = len(spec.units)
        crlb_mean = np.nanmean(self.crlb_mean(), axis=0)  # (lamp, noise)
        crlb_rms = np.sqrt(np.nanmean(self.crlb_rms() ** 2, axis=0))
        head = ("" if self.complete else f"{self.status()} (the statistics are of those directions only)\n") + (
                f"Estimator study: {self.n_directions_done:,} directions uniform in solid angle to "
                f"{spec.zeta_max_deg:g} deg, " + (f"{k} units drawn with tolerances" if spec.unit_draws
                                                   else "Table 1 unit") + f", seed {spec.seed}; "
                f"{self.info.describe()}, {self.info.wall_s:.1f} s")
        lamp_col = f"{'lamp':>6s} " if spec.lamp_radius_deg else ""
        lines = [head, "(deg; mean = solid-angle weighted, Eq. 50; p99 within 1.2 %; CRLB amplitudes free"
                 + ("; all units pooled" if k > 1 else "") + ("; lamp = apparent radius" if lamp_col else "") + ")",
                 f"  {lamp_col}{'sigma_G':>8s} {'method':14s} {'mean':>9s} {'+-':>8s} {'rms':>9s} {'p99':>9s} "
                 f"{'max':>8s} {'valid':>8s} {'rms/CRLB':>8s}"]
        q99, vfs = p.quantile(0.99), p.valid_fraction
        for a, lamp in enumerate(spec.lamps):
            lc = f"{lamp:6.3f} " if lamp_col else ""
            for j, s in enumerate(spec.noise):
                for i, m in enumerate(spec.methods):
                    c = (0, a, i, j)
                    ratio = p.rms[c] / crlb_rms[a, j] if crlb_rms[a, j] > 0 else float("nan")
                    lines.append(f"  {lc}{s:8.4f} {m:14s} {p.mean[c]:9.5f} {p.mean_stderr[c]:8.1e} "
                                 f"{p.rms[c]:9.5f} {q99[c]:9.5f} {p.maximum[c]:8.4f} "
                                 f"{100 * vfs[c]:7.3f}% {ratio:8.3f}")
                lines.append(f"  {lc}{s:8.4f} {'CRLB':14s} {crlb_mean[a, j]:9.5f} {'':8s} {crlb_rms[a, j]:9.5f}")
        return "\n".join(lines)


def run_estimator_study(spec: EstimatorStudy, scheduler: str | None = None, n_workers: int | None = None,
                        quiet: bool = False) -> EstimatorStudyResult:
    """Run every block of ``spec`` (LocalCluster, ``scheduler`` address, or "loop") and combine them."""
    ranges = spec.blocks
    prog = Progress(len(ranges), lambda b: ranges[b][1] - ranges[b][0], quiet=quiet)
    try:
        blocks, info = run_blocks(run_block, spec, len(ranges), scheduler=scheduler, n_workers=n_workers,
                                  progress=prog)
    except StudyInterrupted as exc:
        done = [r for r in exc.results if r is not None]
        exc.partial = EstimatorStudyResult.from_blocks(spec, done, exc.info, partial=True) if done else None
        exc.total, exc.unit = len(ranges), "blocks"
        raise
    return EstimatorStudyResult.from_blocks(spec, blocks, info)


def write_dataset(ds, path, overwrite: bool = False) -> str:
    """Write ``ds`` to netCDF (``.nc``) or zarr (``.zarr``, a directory), chosen by the extension."""
    import os
    import shutil

    path = os.fspath(path)
    kind = output_kind(path)
    if os.path.exists(path):
        if not overwrite:
            raise FileExistsError(f"{path} exists; not overwriting a study (use --overwrite)")
    tmp = path + ".partial"
    if os.path.isdir(tmp):
        shutil.rmtree(tmp)
    elif os.path.exists(tmp):
        os.remove(tmp)
    # Strings as variable-length text: readable by every netCDF and zarr (v2) tool.
    ds = ds.assign_coords({k: ds[k].astype(object) for k in ds.coords if ds[k].dtype.kind == "U"})
    if kind == "netcdf":
        ds.to_netcdf(tmp, engine=netcdf_engine())
    else:
        ds.to_zarr(tmp, mode="w", zarr_format=2, consolidated=True)
    if os.path.isdir(path):
        shutil.rmtree(path)
    elif os.path.exists(path):
        os.remove(path)
    os.replace(tmp, path)
    return kind


def interrupted_path(path) -> str:
    """Where an interrupted study's partial results go: ``S.nc`` -> ``S.interrupted.nc`` (zarr alike)."""
    p = str(path).rstrip("/")
    stem, ext = os.path.splitext(p)
    return f"{stem}.interrupted{ext}"


def output_kind(path) -> str:
    p = str(path).rstrip("/")
    if p.endswith(".nc"):
        return "netcdf"
    if p.endswith(".zarr"):
        return "zarr"
    raise ValueError(f"{path}: the output's extension chooses its format: FILE.nc (netCDF) or DIR.zarr (zarr)")


def netcdf_engine() -> str:
    """The netCDF backend installed with the package (h5netcdf, else netCDF4)."""
    import importlib.util

    for mod, engine in (("h5netcdf", "h5netcdf"), ("netCDF4", "netcdf4")):
        if importlib.util.find_spec(mod) is not None:
            return engine
    raise RuntimeError("no netCDF backend (h5netcdf or netCDF4) is installed; reinstall sail-rig")
