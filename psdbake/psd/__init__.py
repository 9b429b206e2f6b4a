"""psdbake.psd: the numeric core (pure numpy/scipy, no glTF).

- :mod:`~psdbake.psd.pose_space`: controls, pose features, per-control distances.
- :mod:`~psdbake.psd.kernels`: kernel table, polynomial tails, ``auto_sigma``.
- :mod:`~psdbake.psd.solve`: PSD cardinal weights (``build`` -> ``solve`` -> ``evaluate``).
- :mod:`~psdbake.psd.wpsd`: weighted PSD, one system per unique skin-weight row.
"""

from psdbake.psd import wpsd
from psdbake.psd.kernels import KERNELS, auto_sigma, scipy_epsilon
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import IllConditionedWarning, PSDSolver, PSDSystem, build, solve
from psdbake.psd.wpsd import WPSDSolver

__all__ = [
    "KERNELS",
    "Control",
    "IllConditionedWarning",
    "PSDSolver",
    "PSDSystem",
    "PoseSpace",
    "WPSDSolver",
    "auto_sigma",
    "build",
    "scipy_epsilon",
    "solve",
    "wpsd",
]
