"""Design studies: Monte Carlo over many sun directions, noise levels and simulated units.

``estimators``: every peak-position method over directions uniform in solid angle,
reduced per block and combined (``run_estimator_study``); ``calibration``: candidate
survey plans on simulated units, calibrated, against the truth and against the
accuracy the plan predicts (``sail_rig.predicted_accuracy``).  Blocks run on Dask
(``runner``): a LocalCluster by default, an existing scheduler by address, or a plain
in-process loop; every block has its own seed, so the numbers do not depend on how
many workers ran them.
"""

from .directions import uniform_directions
from .reduce import ErrorAccumulator, p99_bin_edges_deg

__all__ = ["ErrorAccumulator", "p99_bin_edges_deg", "uniform_directions"]
