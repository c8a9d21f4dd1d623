"""periodic-ds: learn stable autonomous dynamical systems for complex periodic motion.

From a few demonstrations of a periodic motion, learn a Lyapunov energy whose
level set ``V = c`` passes through the demonstration and a corrected velocity
field whose trajectories converge onto that loop and keep cycling along it
(after "Learning an autonomous dynamic system to encode complex periodic human
motion skills", the paper in ``shared/paper``).

>>> from periodic_ds import PeriodicDS, datasets
>>> demo = datasets.synthetic("rose")
>>> model = PeriodicDS(random_state=0, epochs=300).fit(demo)   # doctest: +SKIP
>>> paths = model.rollout([[0.0, 0.0], [2.0, 2.0]], t_max=10.0)  # doctest: +SKIP
"""

__version__ = "0.1.0"

from . import baselines, datasets, dynamics, energy, evaluation, geometry, integrate, io, metrics, plotting, sim, tuning, verify
from .datasets import Demonstration, DemonstrationError
from .io import ModelFileError
from .model import NotFittedError, PeriodicDS

__all__ = [
    "PeriodicDS",
    "Demonstration",
    "DemonstrationError",
    "ModelFileError",
    "NotFittedError",
    "baselines",
    "datasets",
    "dynamics",
    "evaluation",
    "energy",
    "geometry",
    "integrate",
    "io",
    "metrics",
    "plotting",
    "sim",
    "tuning",
    "verify",
    "__version__",
]
