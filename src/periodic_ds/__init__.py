"""periodic-ds: learn stable autonomous dynamical systems for complex periodic motion.

From a few demonstrations of a periodic motion, learn a Lyapunov energy whose
level set ``V = c`` passes through the demonstration and a corrected velocity
field whose trajectories converge onto that loop and keep cycling along it
(after "Learning an autonomous dynamic system to encode complex periodic human
motion skills", the paper in ``shared/paper``).

>>> from periodic_ds import PeriodicDS, datasets, plot
>>> demo = datasets.synthetic("rose")
>>> model = PeriodicDS(random_state=0, epochs=300).fit(demo)   # doctest: +SKIP
>>> paths = model.rollout([[0.0, 0.0], [2.0, 2.0]], t_max=10.0)  # doctest: +SKIP
>>> fig = plot(model, demo)   # the standard panel, a matplotlib Figure  # doctest: +SKIP

The public names load on first use (PEP 562), so ``import periodic_ds`` does
not import torch or matplotlib or compile anything.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._version import __version__
from .errors import DemonstrationError, ModelFileError, NotFittedError, TuningError

#: public name -> module that defines it
_LAZY = {
    "PeriodicDS": "periodic_ds.fit",
    "PeriodicSystem": "periodic_ds.system",
    "Demonstration": "periodic_ds.datasets",
    "plot": "periodic_ds.plotting",
}
_SUBMODULES = ("baselines", "control", "datasets", "dynamics", "energy", "evaluation", "export_c", "fit",
               "geometry", "integrate", "io", "metrics", "plotting", "runtime", "sim", "system", "tuning", "verify")

__all__ = ["PeriodicDS", "PeriodicSystem", "Demonstration", "plot", "DemonstrationError", "ModelFileError",
           "NotFittedError", "TuningError", *_SUBMODULES, "__version__"]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load lazily
    from . import (
        baselines,
        control,
        datasets,
        dynamics,
        energy,
        evaluation,
        export_c,
        fit,
        geometry,
        integrate,
        io,
        metrics,
        plotting,
        runtime,
        sim,
        system,
        tuning,
        verify,
    )
    from .datasets import Demonstration
    from .fit import PeriodicDS
    from .plotting import plot
    from .system import PeriodicSystem


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"periodic_ds.{name}")
    else:
        raise AttributeError(f"module 'periodic_ds' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
