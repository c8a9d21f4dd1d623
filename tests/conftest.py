import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def rose():
    from periodic_ds import datasets

    return datasets.synthetic("rose", n_loops=2, points_per_loop=120, noise=0.0, random_state=0)


@pytest.fixture(scope="session")
def small_model(rose):
    """A quickly trained model on a synthetic non-convex loop (shared by tests)."""
    from periodic_ds import PeriodicDS

    return PeriodicDS(epochs=300, random_state=0, gp_max_points=150, n_init=1).fit(rose)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def neum_model(rose):
    """The same loop with the paper's energy (``energy_type="neum"``), for what only that energy has."""
    from periodic_ds import PeriodicDS

    return PeriodicDS(energy_type="neum", epochs=300, random_state=0, gp_max_points=150, n_init=1).fit(rose)
