"""sail-rig: control and analysis for a two-axis digital sun sensor test rig.

The domain core (optics, ppe, survey, kinematics, calibration, evaluation,
runfile) lives here; devices are in ``drivers`` and ``sim_backends``, plans
in ``sequences``.
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("sail-rig")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0+src"
