"""Compile (or load from numba's cache) the training kernels of both energies, on a tiny circle."""

from __future__ import annotations

import time

import numpy as np
import torch

from ._flow import FlowEnergy
from ._flow_train import shape_targets, train_flow
from ._neum import NeumEnergy
from ._train import EnergyTrainingSet, train_energy


def warmup_training() -> float:
    """Two Adam steps of each energy's compiled training on a 40-point circle; returns the seconds it took.

    numba compiles a kernel on its first call: without this, a cold first
    fit spends its first training step silently compiling (half a minute on
    a loaded 2-core machine).  ``periodic_ds.runtime.announce_first_compile``
    calls it with the run-time kernels, under its one announcement.  The
    trained energies are thrown away; torch's global random state is left
    as it was.
    """
    t0 = time.perf_counter()
    a = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    x = np.column_stack([np.cos(a), np.sin(a)])
    with torch.random.fork_rng():
        torch.manual_seed(0)
        flow = FlowEnergy(knots=4, n_layers=1).double()
        train_flow(flow, torch.tensor(x), a, epochs=2, shape=shape_targets([np.vstack([x, x[:1]])]))
        data = EnergyTrainingSet.build([x], [np.column_stack([-x[:, 1], x[:, 0]])], dtype=torch.float64)
        train_energy(NeumEnergy(2).double(), data, epochs=2)
    return time.perf_counter() - t0
