"""The benchmark's demonstrations: a shared dataset, optionally with noise (shared by the runner and the report)."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from .. import datasets
from ..datasets import Demonstration
from ..fit import PeriodicDS
from ..metrics import bounding_box_diagonal

__all__ = ["load_demo", "fitted_model", "PUBLISHED", "PAPER_PARAMS", "METHOD_LABELS"]

#: Table II of the paper (RMSE, SEA), copied from ``shared/datasets/README.md``.
PUBLISHED = {
    "star2": {"dmp": (0.01856, 0.005095), "gp": (0.01247, 0.002541), "paper": (0.01097, 0.002385)},
    "RShape": {"dmp": (0.4195, 4.505), "gp": None, "paper": (0.2585, 1.801)},
    "SShape": {"dmp": (0.3756, 4.023), "gp": None, "paper": (0.2273, 1.625)},
}

#: The paper's own choices where ours differ: its loss (no J_s), its system
#: (``tangential="none"``), the centre started at the data mean, one training.
PAPER_PARAMS = {"energy_type": "neum", "mu3": 0.0, "tangential": "none", "center_init": "mean", "n_init": 1}

METHOD_LABELS = {"ours": "ours (periodic-ds)", "paper": "paper's choices", "dmp": "rhythmic DMP",
                 "gp": "GP periodic"}

def load_demo(name, noise=0.0, seed=0):
    demo = datasets.load(name)
    demo = demo[0] if isinstance(demo, list) else demo
    if noise > 0:
        rng = np.random.default_rng(seed)
        pos = demo.positions + rng.normal(scale=noise * bounding_box_diagonal(demo.positions),
                                          size=demo.positions.shape)
        demo = Demonstration(pos, dt=demo.dt, name=f"{name}+noise{noise}")
    return demo


def fitted_model(name, models=None, seed=0):
    """``PeriodicDS(random_state=seed)`` fitted on ``name`` with its defaults, and the fit's time (s; 0 if loaded).

    With ``models`` (a folder), the model is read from
    ``models/<name>/seed<seed>.safetensors`` when it is there and written
    there after a fit otherwise, so that several benchmarks (Table II by
    replay mode, the perturbations, Fig. 9c) measure the same fits without
    refitting.  The loaded model is the fitted one bit for bit (model files
    keep every fitted number).
    """
    path = None if models is None else Path(models) / name / f"seed{seed}.safetensors"
    if path is not None and path.exists():
        return PeriodicDS.load(path), 0.0
    demo = load_demo(name)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model = PeriodicDS(random_state=seed).fit(demo)
    fit_s = time.perf_counter() - t0
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
    return model, fit_s
