"""Result types of peak-position estimation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Table 2 image classes (logical peaks A = x1, B = x2, C = y1, D = y2).
IMAGE_CLASS_NAMES = {
    -1: "unclassified",
    0: "four peaks",
    1: "x1/y1 overlap",  # A and C
    2: "x2/y1 overlap",  # B and C
    3: "x1/y2 overlap",  # A and D
    4: "x2/y2 overlap",  # B and D
}

# Short, stable reasons for an invalid result ("" when valid).
NON_FINITE = "non-finite pixels"
OUT_OF_RANGE = "pixels out of range"
NO_SIGNAL = "no signal"
SATURATED = "saturated"
FEW_PEAKS = "fewer than three peaks"
NO_PAIRING = "no consistent pairing"
DIVERGED = "fit diverged"
CRITICAL = "beyond critical angle"
OFF_ARRAY = "peak off array"
REASONS = (NON_FINITE, OUT_OF_RANGE, NO_SIGNAL, SATURATED, FEW_PEAKS, NO_PAIRING, DIVERGED, CRITICAL, OFF_ARRAY)


def class_name(image_class: int) -> str:
    return IMAGE_CLASS_NAMES.get(int(image_class), "unclassified")


@dataclass(frozen=True)
class PeakResult:
    """One image's estimate.

    ``peaks`` are the logical peaks (m_x1, m_x2, m_y1, m_y2) in pixels; ``sun_vector``
    is s0 (NaN when not valid); ``image_class`` is Table 2's 0-4 (-1 when the image
    never got that far); ``iterations`` counts Gauss-Newton / phase-refinement steps
    (0 for the direct methods); ``residual`` is the rms of image minus fitted model
    (NaN for methods without a model fit).
    """

    peaks: np.ndarray
    sun_vector: np.ndarray
    valid: bool
    reason: str
    image_class: int
    iterations: int
    residual: float
    method: str

    @property
    def image_class_name(self) -> str:
        return class_name(self.image_class)


@dataclass(frozen=True)
class BatchResult:
    """Estimates for a batch of B images (arrays with a leading B axis)."""

    peaks: np.ndarray  # (B, 4)
    sun_vector: np.ndarray  # (B, 3)
    valid: np.ndarray  # (B,) bool
    reason: np.ndarray  # (B,) str ("" when valid)
    image_class: np.ndarray  # (B,) int
    iterations: np.ndarray  # (B,) int
    residual: np.ndarray  # (B,) float
    method: str

    def __len__(self) -> int:
        return int(self.valid.shape[0])

    def __getitem__(self, i: int) -> PeakResult:
        return PeakResult(peaks=self.peaks[i].copy(), sun_vector=self.sun_vector[i].copy(),
                          valid=bool(self.valid[i]), reason=str(self.reason[i]),
                          image_class=int(self.image_class[i]), iterations=int(self.iterations[i]),
                          residual=float(self.residual[i]), method=self.method)

    @property
    def image_class_name(self) -> list[str]:
        return [class_name(c) for c in self.image_class]
