"""Grid computations (tested as arrays) and the figures: every axis labelled, every mark in a legend."""

import warnings

import numpy as np
import pytest
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

import periodic_ds
from periodic_ds import datasets
from periodic_ds.evaluation import reproduce, settling_time, time_course
from periodic_ds.plotting import (
    ENERGY_LABEL,
    LEVEL_LABEL,
    default_starts,
    energy_color_limits,
    energy_grid,
    energy_time_limit,
    figure_text,
    grid_bounds,
    plot,
    plot_energy,
    plot_energy_along,
    plot_paths_3d,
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


def _panels(fig):
    """The figure's axes without colour bars."""
    return [ax for ax in fig.axes if not hasattr(ax, "_colorbar")]


def test_the_panel_is_a_figure_of_labelled_parts(panel):
    assert isinstance(panel, Figure)
    axes = _panels(panel)
    assert len(axes) == 6  # energy, vector field, V(t), then x(t), y(t), phase; no 3-D view for a planar model
    for ax in axes:
        assert ax.get_xlabel().strip() and ax.get_ylabel().strip(), ax.get_title()
    energy, field, along, x_t, y_t, phase = axes
    assert energy.get_xlabel() == "x (data units)" and energy.get_ylabel() == "y (data units)"
    assert along.get_xlabel() == "time $t$ (s)" and "energy" in along.get_ylabel()
    assert "eq. 15" in along.get_title() and "dashed" in along.get_title()
    assert (x_t.get_ylabel(), y_t.get_ylabel()) == ("x (data units)", "y (data units)")
    assert "phase" in phase.get_ylabel() and "(rad)" in phase.get_ylabel() and phase.get_ylim() == (0, 2 * np.pi)


def test_the_energy_colour_bar_is_labelled(panel):
    (cax,) = _panels(panel)[0].child_axes
    assert cax.get_ylabel() == ENERGY_LABEL + ", log scale"


def test_level_set_is_drawn_above_the_demonstration_and_named(panel):
    energy = panel.axes[0]
    (demo,) = _by_label(energy, "demonstration")
    level = [a for a in energy.lines if a.get_color() == "red"]
    assert level and _by_label(energy, LEVEL_LABEL)
    assert min(a.get_zorder() for a in level) > demo.get_zorder()
    assert min(a.get_zorder() for a in level) > max(c.get_zorder() for c in energy.collections)


def test_planar_panels_have_equal_aspect(panel):
    for ax in _panels(panel)[:2]:
        assert ax.get_aspect() == 1.0


def test_every_mark_is_in_its_axes_legend(panel):
    for ax in _panels(panel):
        legend = ax.get_legend()
        assert legend is not None, ax.get_title()
        shown = [t.get_text() for t in legend.get_texts()]
        assert _labelled(ax) == shown
    field = _panels(panel)[1]
    shown = [t.get_text() for t in field.get_legend().get_texts()]
    assert {"streamlines of the field", "rollout start points", "rollouts", "demonstration", LEVEL_LABEL,
            "centre $x_c$"} <= set(shown)
    assert {"demonstration", LEVEL_LABEL, "centre $x_c$"} <= set(_labelled(_panels(panel)[0]))


def test_titles_name_the_dataset(panel):
    assert "synthetic-rose" in panel.get_suptitle()
    for ax in _panels(panel):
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
    axes = _panels(fig)
    assert len(axes) == 8  # energy, field, 3-D view, V(t), then x(t), y(t), z(t), phase
    energy, field, view, along, *times = axes
    for ax in (energy, field):
        assert ax.get_xlabel() == "periodic plane $p_1$ (m)" and ax.get_ylabel() == "periodic plane $p_2$ (m)"
        assert ax.get_aspect() == 1.0 and "(periodic plane)" in ax.get_title()
    assert (view.get_xlabel(), view.get_ylabel(), view.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
    assert [ax.get_ylabel() for ax in times[:3]] == ["x (m)", "y (m)", "z (m)"]
    for ax in axes:
        assert ax.get_title().startswith("synthetic-saddle: ")
        assert _labelled(ax) == [t.get_text() for t in ax.get_legend().get_texts()]


def test_write_figures_writes_each_part(small_model, rose, rollouts, tmp_path):
    files = write_figures(small_model, tmp_path, *rollouts, demo=rose, grid_n=30)
    assert [f.name for f in files] == ["energy.png", "vector_field.png", "energy_time.png", "time.png"]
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


# ---------------------------------------------------------------- what the figures compute


def test_the_colour_scale_ignores_a_far_corner_and_keeps_c_inside():
    """An energy that is 0.01-10 over the grid and 340 in one corner (1 % of the points): the scale ends at the
    98 % quantile, not at 340; non-positive and non-finite values are ignored; c lies a factor 2 inside."""
    V = np.geomspace(0.01, 10.0, 9900)
    corner = np.full(100, 340.0)
    lo, hi = energy_color_limits(np.concatenate([V, corner, [0.0, -1.0, np.nan, np.inf]]), level=1.0)
    assert hi <= 10.0 and lo == pytest.approx(np.quantile(np.concatenate([V, corner]), 0.02))
    assert lo <= 0.5 and hi >= 2.0
    assert energy_color_limits(np.full(50, 3.0), level=3.0) == (1.5, 6.0)  # flat: c/2 to 2c
    assert energy_color_limits([np.nan, 0.0], level=2.0) == (1.0, 4.0)  # nothing positive: still a scale


def test_plot_and_verify_share_the_colour_scale(small_model):
    from periodic_ds.verify import verify

    report = verify(small_model, grid=30, basin=0)
    ax_energy, ax_verify = Figure().subplots(1, 2)
    cs = plot_energy(ax_energy, report.X, report.Y, report.V, level=report.level)
    cv = plot_verify(ax_verify, report)
    expected = energy_color_limits(report.V, report.level)
    for contours in (cs, cv):
        assert (contours.norm.vmin, contours.norm.vmax) == pytest.approx(expected)
        assert isinstance(contours.norm, LogNorm) and report.level in contours.levels


def test_the_vector_field_panel_draws_v_equal_c_on_top(panel):
    field = _panels(panel)[1]
    (level,) = _by_label(field, LEVEL_LABEL)
    others = [a for a in field.lines if a.get_label() in ("demonstration", "rollouts")]
    assert others and level.get_zorder() > max(a.get_zorder() for a in others)


def test_settling_time_of_eq_15_curves():
    """Along V = c + (V0 - c) exp(-r t) the band |V - c| <= tol c is entered at ln(|V0 - c| / (tol c)) / r; the
    settling time is the latest of the starts, to within one step."""
    c, r, tol, dt = 1.0, 3.0, 0.02, 0.01
    t = np.arange(0, 5, dt)
    v0 = np.array([40.0, 0.05, 1.01, 3.0])
    V = c + (v0[:, None] - c) * np.exp(-r * t)
    expected = max(np.log(abs(v - c) / (tol * c)) / r for v in v0 if abs(v - c) > tol * c)
    got = settling_time(t, V, c, tol)
    assert expected <= got <= expected + dt
    assert energy_time_limit(t, V, c, tol) == pytest.approx(1.5 * got)
    assert settling_time(t, V[:, :10], c, tol) == np.inf  # not settled by its end: the whole duration is kept
    assert energy_time_limit(t[:10], V[:, :10], c, tol) == t[9]
    assert settling_time(t, np.full((2, len(t)), c), c, tol) == 0.0


def test_the_energy_panel_is_cropped_to_the_settling(panel, rollouts):
    t, _, energies = rollouts
    along = _panels(panel)[2]
    assert along.get_xlim()[1] == pytest.approx(energy_time_limit(t, energies, 1.0))


def test_time_course_starts_at_the_first_sample_and_draws_what_it_computes(small_model, rose, panel):
    course = time_course(small_model, rose)
    n = rose.n_points
    assert course["reproduction"].shape == course["demonstration"].shape == (n, 2)
    np.testing.assert_array_equal(course["reproduction"][0], rose.positions[0])
    np.testing.assert_allclose(np.diff(course["t"]), rose.dt)
    for key in ("phase_demonstration", "phase_reproduction"):
        assert course[key].shape == (n,) and np.all((course[key] >= 0) & (course[key] < 2 * np.pi))
    x_t = _panels(panel)[3]
    (drawn,) = [a for a in x_t.lines if a.get_label().startswith("reproduction")]
    np.testing.assert_array_equal(drawn.get_ydata(), course["reproduction"][:, 0])


def test_the_3d_view_has_one_scale_on_every_axis(saddle_model):
    """After drawing, the three axes span lengths in the ratio of the box's sides (one data unit per inch
    on each), whatever the spread of the data in z."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    demo, model = saddle_model
    fig = Figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    plot_paths_3d(ax, [demo.positions], labels=("x (m)", "y (m)", "z (m)"))
    FigureCanvasAgg(fig).draw()
    spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    box = np.asarray(ax.get_box_aspect(), float)
    np.testing.assert_allclose(spans / spans[0], box / box[0], rtol=1e-6)


def test_the_phase_error_panel_draws_percent_of_a_lap_with_every_mark_named():
    """Radians in, % of a lap drawn: π/2 rad is 25 %; the held span, the release and every series in the legend."""
    from periodic_ds.plotting import plot_phase_error

    t = np.linspace(-1.5, 3.0, 10)
    err = {"a": np.full(10, np.pi / 2), "b": np.zeros(10)}
    ax = Figure().subplots()
    plot_phase_error(ax, t, err, held=(-1.0, 0.0), colors={"a": "tab:green"}, title="star2: hold")
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_array_equal(lines["a"].get_ydata(), np.full(10, 25.0))
    assert lines["a"].get_color() == "tab:green"
    legend = [x.get_text() for x in ax.get_legend().get_texts()]
    assert set(legend) == {"a", "b", "held still", "released"}
    assert "% of a lap" in ax.get_ylabel() and "(s)" in ax.get_xlabel() and ax.get_title() == "star2: hold"
    ax = Figure().subplots()
    plot_phase_error(ax, t, err)  # a push: no span, the push marked
    assert "pushed" in [x.get_text() for x in ax.get_legend().get_texts()] and "push" in ax.get_xlabel()
