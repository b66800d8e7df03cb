"""Peak-position estimation (Section III): detection, classification, centroiding,
linear phase, NLSQ (Gaussian and model template), and the Cramer-Rao bound.

    from sail_rig.ppe import estimate, estimate_batch
    r = estimate(image, params, method="nlsq")    # PeakResult
    rb = estimate_batch(images, params, "peak")    # BatchResult
"""

from .crlb import CRLBResult, crlb
from .estimate import METHODS, estimate, estimate_batch
from .prepare import prepare_image
from .result import IMAGE_CLASS_NAMES, REASONS, BatchResult, PeakResult

__all__ = ["BatchResult", "CRLBResult", "IMAGE_CLASS_NAMES", "METHODS", "PeakResult", "REASONS",
           "crlb", "estimate", "estimate_batch", "prepare_image"]
