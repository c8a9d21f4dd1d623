"""Grid computations (tested as arrays) and the figures: every axis labelled, every mark in a legend."""

import warnings

import numpy as np
import pytest
from matplotlib.figure import Figure

import periodic_ds
from periodic_ds import datasets
from periodic_ds.evaluation import reproduce
from periodic_ds.plotting import (
    ENERGY_LABEL,
    LEVEL_LABEL,
    default_starts,
    energy_grid,
    figure_text,
    grid_bounds,
    plot,
    plot_energy,
    plot_energy_along,
    plot_vector_field,
    plot_verify,
    velocity_grid,
    write_figures,
)
from tolerances import assert_same_formula

FAST = dict(grid_n=40, stream_n=20)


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
    axs = Figure().subplots(1, 3)
    X, Y, V = energy_grid(small_model, n=25)
    plot_energy(axs[0], X, Y, V, demonstrations=small_model.demonstrations_, center=small_model.center_)
    paths = small_model.rollout(small_model.demonstrations_[0][:2], t_max=0.5, dt=0.05)
    plot_vector_field(axs[1], *velocity_grid(small_model, n=10), rollouts=paths)
    plot_energy_along(axs[2], np.arange(paths.shape[1]) * 0.05, small_model.energy(paths), rate=3.0)
    assert len(axs[0].collections) > 0 and len(axs[1].lines) >= 2 and len(axs[2].lines) >= 2
    for ax in axs:
        assert ax.get_xlabel() and ax.get_ylabel()


# ---------------------------------------------------------------- the standard panel


@pytest.fixture(scope="module")
def rollouts(small_model):
    _, t, paths, energies = reproduce(small_model, t_max=1.0, dt=0.05, n_starts=4, n_grid=2)
    return t, paths, energies


@pytest.fixture(scope="module")
def panel(small_model, rose, rollouts):
    return plot(small_model, rose, rollouts=rollouts, **FAST)


@pytest.fixture(scope="module")
def saddle_model():
    from periodic_ds import PeriodicDS

    demo = datasets.synthetic("saddle", n_loops=2, points_per_loop=80, noise=0.0)
    with warnings.catch_warnings():  # a short training: the quick check may complain
        warnings.simplefilter("ignore")
        return demo, PeriodicDS(epochs=20, n_init=1, random_state=0, gp_max_points=60).fit(demo)


def _labelled(ax):
    """Labels of the marks drawn on ``ax`` (lines, collections, patches), in drawing order."""
    artists = [*ax.lines, *ax.collections, *ax.patches]
    return [a.get_label() for a in artists if a.get_label() and not a.get_label().startswith("_")]


def _by_label(ax, label):
    return [a for a in ax.lines if a.get_label() == label]


def test_the_panel_is_a_figure_of_four_labelled_parts(panel):
    assert isinstance(panel, Figure)
    assert len(panel.axes) == 3  # energy, vector field, V(t); no 3-D view for a planar model
    for ax in panel.axes:
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), ax.get_title()
    energy, field, along = panel.axes
    assert energy.get_xlabel() == "x (data units)" and energy.get_ylabel() == "y (data units)"
    assert along.get_xlabel() == "time $t$ (s)" and "energy" in along.get_ylabel()
    assert "eq. 15" in along.get_title() and "dashed" in along.get_title()


def test_the_energy_colour_bar_is_labelled(panel):
    (cax,) = panel.axes[0].child_axes
    assert cax.get_ylabel() == ENERGY_LABEL


def test_level_set_is_drawn_above_the_demonstration_and_named(panel):
    energy = panel.axes[0]
    (demo,) = _by_label(energy, "demonstration")
    level = [a for a in energy.lines if a.get_color() == "red"]
    assert level and _by_label(energy, LEVEL_LABEL)
    assert min(a.get_zorder() for a in level) > demo.get_zorder()
    assert min(a.get_zorder() for a in level) > max(c.get_zorder() for c in energy.collections)


def test_planar_panels_have_equal_aspect(panel):
    for ax in panel.axes[:2]:
        assert ax.get_aspect() == 1.0


def test_every_mark_is_in_its_axes_legend(panel):
    for ax in panel.axes:
        legend = ax.get_legend()
        assert legend is not None, ax.get_title()
        shown = [t.get_text() for t in legend.get_texts()]
        assert _labelled(ax) == shown
    field = panel.axes[1]
    shown = [t.get_text() for t in field.get_legend().get_texts()]
    assert {"streamlines of the field", "rollout start points", "rollouts", "demonstration",
            "centre $x_c$"} <= set(shown)
    assert {"demonstration", LEVEL_LABEL, "centre $x_c$"} <= set(_labelled(panel.axes[0]))


def test_titles_name_the_dataset(panel):
    assert "synthetic-rose" in panel.get_suptitle()
    for ax in panel.axes:
        assert ax.get_title().startswith("synthetic-rose: ")


def test_units_and_name_come_from_the_demonstration_or_the_arguments(small_model, rose):
    metred = datasets.Demonstration(rose.positions, dt=rose.dt, name="table wipe", meta={"units": "m"})
    text = figure_text(small_model, metred)
    assert text["name"] == "table wipe" and text["plane"] == ("x (m)", "y (m)")
    text = figure_text(small_model, metred, units="mm", name="other")
    assert text["name"] == "other" and text["space"] == ("x (mm)", "y (mm)")
    assert figure_text(small_model) == {"name": "model", "units": "data units", "planar": True,
                                        "plane": ("x (data units)", "y (data units)"),
                                        "space": ("x (data units)", "y (data units)")}


def test_the_panel_of_a_3d_model_has_a_labelled_3d_view(saddle_model):
    demo, model = saddle_model
    fig = plot(model, demo, t_max=0.5, dt=0.05, units="m", **FAST)
    assert len(fig.axes) == 4
    energy, field, view, along = fig.axes
    for ax in (energy, field):
        assert ax.get_xlabel() == "periodic plane $p_1$ (m)" and ax.get_ylabel() == "periodic plane $p_2$ (m)"
        assert ax.get_aspect() == 1.0 and "(periodic plane)" in ax.get_title()
    assert (view.get_xlabel(), view.get_ylabel(), view.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
    for ax in fig.axes:
        assert ax.get_title().startswith("synthetic-saddle: ")
        assert _labelled(ax) == [t.get_text() for t in ax.get_legend().get_texts()]


def test_write_figures_writes_each_part(small_model, rose, rollouts, tmp_path):
    files = write_figures(small_model, tmp_path, *rollouts, demo=rose, grid_n=30)
    assert [f.name for f in files] == ["energy.png", "vector_field.png", "energy_time.png"]
    assert all(f.read_bytes()[:4] == b"\x89PNG" for f in files)


def test_verify_figure_axes_are_labelled(small_model):
    from periodic_ds.verify import verify

    report = verify(small_model, grid=30, basin=0)
    ax = Figure().subplots()
    plot_verify(ax, report, xlabel="x (m)", ylabel="y (m)", name="synthetic-rose")
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (m)", "y (m)")
    assert ax.get_title().startswith("synthetic-rose: ")
    (demo,) = _by_label(ax, "demonstration")
    assert _by_label(ax, LEVEL_LABEL)[0].get_zorder() > demo.get_zorder()
    assert set(_labelled(ax)) == {t.get_text() for t in ax.get_legend().get_texts()}


def test_plot_is_the_package_level_function():
    assert periodic_ds.plot is plot
