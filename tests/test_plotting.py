"""Grid computations (tested as arrays) and the drawing functions."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from periodic_ds.plotting import (  # noqa: E402
    default_starts,
    energy_grid,
    grid_bounds,
    plot_energy,
    plot_energy_along,
    plot_vector_field,
    velocity_grid,
)
from tolerances import assert_same_formula  # noqa: E402


def test_grids_agree_with_pointwise_evaluation(small_model):
    X, Y, V = energy_grid(small_model, n=30)
    assert X.shape == Y.shape == V.shape == (30, 30)
    idx = [(0, 0), (7, 19), (29, 29)]
    pts = np.array([[X[i], Y[i]] for i in idx])
    assert_same_formula([V[i] for i in idx], small_model.energy(pts))  # a grid batch may take another kernel
    X, Y, U, W = velocity_grid(small_model, n=12)
    v = small_model.velocity(np.array([[X[3, 4], Y[3, 4]]]))[0]
    assert_same_formula([U[3, 4], W[3, 4]], v)


def test_bounds_and_starts():
    pts = np.array([[0.0, 0.0], [2.0, 1.0]])
    b = grid_bounds(pts, 0.25)
    np.testing.assert_allclose(b, [[-0.5, 2.5], [-0.25, 1.25]])
    s = default_starts(pts, 8)
    on_x = np.isclose(s[:, 0], -0.5) | np.isclose(s[:, 0], 2.5)
    on_y = np.isclose(s[:, 1], -0.25) | np.isclose(s[:, 1], 1.25)
    assert (on_x | on_y).all() and len(np.unique(s, axis=0)) == 8


def test_plot_functions_draw(small_model):
    fig, axs = plt.subplots(1, 3)
    X, Y, V = energy_grid(small_model, n=25)
    plot_energy(axs[0], X, Y, V, demonstrations=small_model.demonstrations_, center=small_model.center_)
    paths = small_model.rollout(small_model.demonstrations_[0][:2], t_max=0.5, dt=0.05)
    plot_vector_field(axs[1], *velocity_grid(small_model, n=10), rollouts=paths)
    plot_energy_along(axs[2], np.arange(paths.shape[1]) * 0.05, small_model.energy(paths), rate=3.0)
    assert len(axs[0].collections) > 0 and len(axs[1].lines) >= 2 and len(axs[2].lines) >= 2
    plt.close(fig)
