"""Sun directions uniform in solid angle within a field, with per-block seeds.

Uniform in solid angle inside ``zeta <= zeta_max`` means ``cos zeta`` uniform on
``[cos zeta_max, 1]`` and the azimuth uniform on ``[0, 2 pi)``.  Every sample then
carries the same solid angle ``Omega_T / N`` (Eq. 49), so the solid-angle weighted
mean of Eq. 50 is the plain mean over the samples (and so is every weighted moment
or quantile): the study's statistics are plain sample statistics for that reason.

Seeds: block ``b`` of a study with seed ``S`` draws from
``SeedSequence(S, spawn_key=(stream, b, ...))``, a child stream that depends only on
``S``, the stream's role and the block index, never on how many blocks or workers
there are.
"""

from __future__ import annotations

import numpy as np

from ..optics.geometry import sun_from_angles

# Roles of the random streams (the first element of every spawn key).
STREAM_UNITS = 0  # drawing simulated units (spawn key (0, unit))
STREAM_DIRECTIONS = 1  # a block's sun directions (1, block)
STREAM_NOISE = 2  # a block's image noise (2, block, unit)


def stream(seed: int, *key: int) -> np.random.Generator:
    """The Generator of child stream ``key`` of ``seed`` (numpy SeedSequence spawn keys)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)))


def uniform_directions(rng: np.random.Generator, n: int, zeta_max_deg: float) -> np.ndarray:
    """``n`` sun vectors s0 (n, 3) uniform in solid angle with boresight angle <= zeta_max."""
    if not 0 < zeta_max_deg < 90:
        raise ValueError(f"the field's limit must be in (0, 90) deg, got {zeta_max_deg}")
    u = rng.random((2, int(n)))
    cos_lo = np.cos(np.radians(zeta_max_deg))
    zeta = np.arccos(1.0 - u[0] * (1.0 - cos_lo))
    return sun_from_angles(zeta, 2 * np.pi * u[1])


def block_ranges(n: int, block_size: int) -> list[tuple[int, int]]:
    """[start, stop) of every block of ``n`` samples in blocks of ``block_size``."""
    return [(s, min(n, s + block_size)) for s in range(0, n, block_size)]
