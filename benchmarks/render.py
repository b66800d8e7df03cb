"""Benchmark: direct vs fast paper-model renderer on a 400-direction survey (issue 2).

Prints images/s of each (medians over repeats, one process, one core), their
ratio and the largest difference.  Target: fast >= 20,000 images/s batched and
>= 1,000x the direct renderer, max difference <= 1e-5.

    python benchmarks/render.py [--direct-images 20] [--repeats 7]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from _timing import median_time  # noqa: E402

from sail_rig.optics import SensorParams, forward_peaks, render_peaks_direct, render_peaks_fast, slit_response  # noqa: E402
from sail_rig.survey import ring_grid  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--direct-images", type=int, default=20, help="images per direct-renderer repeat")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()

    p = SensorParams()
    m = forward_peaks(p, ring_grid().sun_vectors)
    t0 = time.perf_counter()
    slit_response(p)
    build = time.perf_counter() - t0

    fast_t = median_time(lambda: render_peaks_fast(p, m), args.repeats)
    single_t = median_time(lambda: [render_peaks_fast(p, mi) for mi in m[:100]], args.repeats) / 100
    sub = m[np.linspace(0, len(m) - 1, args.direct_images).astype(int)]
    direct_t = median_time(lambda: render_peaks_direct(p, sub), max(1, args.repeats // 3)) / len(sub)

    fast_ips = len(m) / fast_t
    direct_ips = 1.0 / direct_t
    maxdiff = 0.0
    for chunk in np.array_split(m, 20):
        maxdiff = max(maxdiff, float(np.max(np.abs(render_peaks_fast(p, chunk) - render_peaks_direct(p, chunk)))))

    print(f"table build (once per optics): {build * 1e3:.0f} ms")
    print(f"direct renderer: {direct_ips:10.1f} images/s  (median, {len(sub)} images x repeats)")
    print(f"fast renderer:   {fast_ips:10.0f} images/s  (median, batch of {len(m)})")
    print(f"fast, one image at a time: {1 / single_t:10.0f} images/s")
    print(f"ratio fast/direct: {fast_ips / direct_ips:10.0f}x   (target >= 1000x)")
    print(f"max |fast - direct| over all {len(m)} images: {maxdiff:.2e}   (target <= 1e-5)")


if __name__ == "__main__":
    main()
