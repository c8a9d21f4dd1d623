"""Figures: drawing only.

The ``plot_*`` functions draw the arrays they are given on a matplotlib
``Axes``; the arrays come from :mod:`periodic_ds.grids`,
:func:`periodic_ds.evaluation.reproduce` and :func:`periodic_ds.verify.verify`
(the grid functions are re-exported here for convenience).  :func:`plot`
composes the standard panel of a fitted system into one ``Figure``;
``write_*`` write figure files from the same drawings, atomically, with
matplotlib's ``Figure`` (no pyplot state, no display needed).

Every axis is labelled (positions in the demonstration's units, see
:func:`figure_text`; time in seconds; the energy ``V`` is dimensionless),
every mark has a legend entry, and titles name the dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import offset_copy

from .evaluation import reproduce
from .grids import default_starts, energy_grid, grid_bounds, grid_starts, in_plane, velocity_grid
from .io import atomic_write, write_json
from .system import as_system
from .verify import VerifyReport, level_set_curves

__all__ = [
    "grid_bounds",
    "energy_grid",
    "velocity_grid",
    "default_starts",
    "grid_starts",
    "figure_text",
    "plot",
    "plot_energy",
    "plot_vector_field",
    "plot_energy_along",
    "plot_paths_3d",
    "plot_orientation_error",
    "in_plane",
    "plot_verify",
    "save_figure",
    "write_figures",
    "write_verify",
    "ENERGY_LABEL",
    "LEVEL_LABEL",
]

#: Label of the energy ``V`` (a colour bar or a y axis).
ENERGY_LABEL = "energy $V$ (dimensionless)"
#: Legend label of the level set ``V = c``, the learned loop.
LEVEL_LABEL = "$V = c$ (learned loop)"
_LEGEND = dict(fontsize=7, framealpha=0.9)
# drawing order: field < rollouts < demonstration < V = c < start points < centre
_Z = dict(field=1, rollout=2, demo=3, level=4, start=5, centre=6)


def figure_text(model, demo=None, *, units=None, name=None) -> dict:
    """The words a figure of ``model`` uses: dataset name, units and axis labels.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
    demo : Demonstration, optional
        Gives the name (``demo.name``) and the units (``demo.meta["units"]``)
        when the arguments below are not given.
    units : str, optional
        Units of the positions (e.g. ``"m"``); default the demonstration's,
        else ``"data units"``.
    name : str, optional
        Dataset name for the titles; default ``demo.name``, else ``"model"``.

    Returns
    -------
    dict
        ``name``, ``units``, ``planar`` (bool: two coordinates), ``plane``
        (x and y labels of the planar panels: the coordinates themselves for
        a planar model, the periodic plane's axes ``p1, p2`` otherwise) and
        ``space`` (one label per coordinate).
    """
    system = as_system(model)
    first = demo[0] if isinstance(demo, (list, tuple)) and demo else demo
    meta = getattr(first, "meta", None) or {}
    units = units if units is not None else meta.get("units") or "data units"
    name = name if name is not None else getattr(first, "name", None) or "model"
    dim = system.n_features
    axes = ["x", "y", "z"] if dim == 3 else ["x", "y"] if dim == 2 else [f"x{k + 1}" for k in range(dim)]
    space = tuple(f"{a} ({units})" for a in axes)
    plane = space if dim == 2 else (f"periodic plane $p_1$ ({units})", f"periodic plane $p_2$ ({units})")
    return {"name": str(name), "units": str(units), "planar": dim == 2, "plane": plane, "space": space}


def _legend(ax, **kw):
    """A legend of every labelled artist, below the axes and their x label (it hides no data and no label).

    Anchored a fixed 34 points below the axes (tick labels and x label), not
    a fraction of their height, which a short equal-aspect panel makes too small.
    """
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        below = offset_copy(ax.transAxes, fig=ax.figure, y=-34, units="points")
        ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), bbox_transform=below,
                  ncol=kw.pop("ncol", min(3, len(handles))), **{**_LEGEND, **kw})


def plot_energy(ax, X, Y, V, *, demonstrations=(), center=None, level=1.0, n_levels=20,
                xlabel="x (data units)", ylabel="y (data units)", title="energy $V(x)$"):
    """Filled contours of ``V``, the curve ``V = c`` above the demonstration, and the centre.

    The ``V = c`` lines come from :func:`periodic_ds.verify.level_set_curves`
    on the same grid; they are drawn above the demonstration's dots and carry
    the legend label :data:`LEVEL_LABEL`.  Equal aspect.  Returns the filled
    contour set (for a colour bar, label :data:`ENERGY_LABEL`).
    """
    levels = np.quantile(V, np.linspace(0.0, 0.95, n_levels))
    levels = np.unique(np.concatenate([levels, [level]]))
    if 0.0 <= levels[0] < 1e-3 * level:  # V's minimum at the centre: start the scale at 0
        levels[0] = 0.0
    cs = ax.contourf(X, Y, V, levels=levels, cmap="viridis", extend="max", zorder=0)
    for i, d in enumerate(demonstrations):
        ax.plot(d[:, 0], d[:, 1], "o", ms=2, mew=0, color="tab:orange", zorder=_Z["demo"],
                label="demonstration" if i == 0 else None)
    for i, c in enumerate(level_set_curves(X, Y, V, level)):
        ax.plot(c[:, 0], c[:, 1], "-", color="red", lw=1.3, zorder=_Z["level"],
                label=LEVEL_LABEL if i == 0 else None)
    if center is not None:
        ax.plot(center[0], center[1], "X", color="white", mec="black", ms=10, mew=1, zorder=_Z["centre"],
                label="centre $x_c$")
    ax.set_aspect("equal")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return cs


def plot_vector_field(ax, X, Y, U, W, *, demonstrations=(), rollouts=(), center=None,
                      xlabel="x (data units)", ylabel="y (data units)", title="vector field $o(x) + u(x)$"):
    """Streamlines of the corrected field, the demonstration, and rollouts with their start points.

    The streamlines get a legend entry through a proxy line.  Equal aspect;
    the limits are the grid's.
    """
    ax.streamplot(X, Y, U, W, color="0.6", density=1.2, linewidth=0.6, arrowsize=0.8, zorder=_Z["field"])
    ax.add_line(Line2D([], [], color="0.6", lw=0.8, label="streamlines of the field"))
    for i, r in enumerate(rollouts):
        ax.plot(r[:, 0], r[:, 1], "-", lw=0.9, color="black", zorder=_Z["rollout"],
                label="rollouts" if i == 0 else None)
    for i, d in enumerate(demonstrations):
        ax.plot(d[:, 0], d[:, 1], "o", ms=2.5, mew=0, color="tab:orange", zorder=_Z["demo"],
                label="demonstration" if i == 0 else None)
    if len(rollouts):
        starts = np.asarray([r[0] for r in rollouts])
        ax.plot(starts[:, 0], starts[:, 1], "o", ls="", color="tab:red", ms=3.5, zorder=_Z["start"],
                label="rollout start points")
    if center is not None:
        ax.plot(center[0], center[1], "x", color="tab:blue", ms=9, mew=2, zorder=_Z["centre"], label="centre $x_c$")
    ax.set_xlim(X.min(), X.max())
    ax.set_ylim(Y.min(), Y.max())
    ax.set_aspect("equal")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)


def plot_energy_along(ax, t, V, *, level=1.0, rate=None, title="energy along rollouts"):
    """``V(t)`` along rollouts ``V (m, n)`` on a log axis, with eq. 15's prescription if ``rate`` (d/c, 1/s) is given.

    Eq. 15 prescribes ``V(t) = c + (V(0) − c) exp(−(d/c) t)``; it is drawn
    dashed for every rollout.  ``t`` is in seconds.
    """
    V = np.atleast_2d(V)
    colours = [f"C{k % 10}" for k in range(len(V))]
    for k, v in enumerate(V):
        ax.plot(t, v, lw=1, color=colours[k], label="rollouts (one colour per start)" if k == 0 else None)
    if rate is not None:
        for k, v in enumerate(V):
            ax.plot(t, level + np.exp(-rate * t) * (v[0] - level), "--", color="black", lw=0.7,
                    label=r"eq. 15: $c + (V_0 - c)\,e^{-(d/c)\,t}$" if k == 0 else None)
    ax.axhline(level, color="red", lw=1.1, label=f"$V = c$ = {level:.3g}")
    ax.set_yscale("log")
    ax.set_xlabel("time $t$ (s)")
    ax.set_ylabel("energy $V$ (dimensionless, log scale)")
    ax.set_title(title)


def plot_paths_3d(ax, demonstrations=(), paths=(), *, labels=("x", "y", "z"), title="rollouts in 3-D"):
    """The demonstration and rollouts (with start points) on a 3-D ``Axes``; equal scale on all axes."""
    ax.computed_zorder = False  # draw in the order below, not by depth: the demonstration stays visible
    for k, p in enumerate(paths):
        ax.plot(*np.asarray(p).T, lw=0.7, color="black", alpha=0.6, zorder=_Z["rollout"],
                label="rollouts" if k == 0 else None)
    for k, d in enumerate(demonstrations):
        ax.plot(*np.asarray(d).T, "o", ms=2, mew=0, color="tab:orange", zorder=_Z["demo"],
                label="demonstration" if k == 0 else None)
    if len(paths):
        starts = np.asarray([p[0] for p in paths])
        ax.plot(*starts.T, "o", ls="", color="tab:red", ms=3, zorder=_Z["start"], label="rollout start points")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    ax.set_zlabel(labels[2])
    ax.set_aspect("equal")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(nbins=4))
    ax.set_title(title)


def _demo_arrays(system, demo):
    """The demonstrations to draw, ``(n_k, D)`` arrays: ``demo``'s if given, else the system's."""
    if demo is None:
        return [np.asarray(d, float) for d in system.demonstrations]
    items = demo if isinstance(demo, (list, tuple)) else [demo]
    return [np.asarray(getattr(d, "positions", d), float) for d in items]


class _Drawing:
    """What every figure of one system shares: its arrays in the plane, their box and the words."""

    def __init__(self, model, demo, t, paths, energies, *, units, name, grid_n, stream_n):
        self.system = as_system(model)
        self.text = figure_text(self.system, demo, units=units, name=name)
        self.demos = _demo_arrays(self.system, demo)
        self.planar_demos = [in_plane(self.system, d) for d in self.demos]
        self.t, self.paths, self.energies = t, np.asarray(paths), np.asarray(energies)
        self.planar_paths = in_plane(self.system, self.paths)
        self.bounds = grid_bounds(np.concatenate(self.planar_demos + [self.planar_paths.reshape(-1, 2)]), 0.05)
        self.grid_n, self.stream_n = grid_n, stream_n
        self.center = in_plane(self.system, self.system.center)
        self.plane_note = "" if self.text["planar"] else " (periodic plane)"

    def energy(self, fig, ax):
        X, Y, V = energy_grid(self.system, self.bounds, self.grid_n)
        cs = plot_energy(ax, X, Y, V, demonstrations=self.planar_demos, center=self.center,
                         level=self.system.level, xlabel=self.text["plane"][0], ylabel=self.text["plane"][1],
                         title=f"{self.text['name']}: energy $V${self.plane_note}")
        bar = fig.colorbar(cs, cax=ax.inset_axes([1.04, 0.0, 0.045, 1.0]), label=ENERGY_LABEL, format="%.2g")
        bar.set_ticks(cs.levels[::3])
        _legend(ax)

    def field(self, ax):
        plot_vector_field(ax, *velocity_grid(self.system, self.bounds, self.stream_n),
                          demonstrations=self.planar_demos, rollouts=self.planar_paths, center=self.center,
                          xlabel=self.text["plane"][0], ylabel=self.text["plane"][1],
                          title=f"{self.text['name']}: vector field and rollouts{self.plane_note}")
        _legend(ax, ncol=3)

    def paths_3d(self, ax):
        plot_paths_3d(ax, self.demos, self.paths, labels=self.text["space"],
                      title=f"{self.text['name']}: demonstration and rollouts in 3-D")
        _legend(ax)

    def energy_time(self, ax):
        plot_energy_along(ax, self.t, self.energies, level=self.system.level,
                          rate=self.system.rate / self.system.level,
                          title=f"{self.text['name']}: energy along rollouts\ndashed: the rate eq. 15 prescribes")
        _legend(ax)


def plot(model, demo=None, *, rollouts=None, t_max=20.0, dt=0.02, units=None, name=None, grid_n=150,
         stream_n=60) -> Figure:
    """The standard panel of a fitted system, as one matplotlib ``Figure``.

    Energy contours with ``V = c``; the vector field's streamlines with
    rollouts and their start points; ``V(t)`` along the rollouts against
    eq. 15; and, for a 3-D system, a 3-D view of the demonstration and
    rollouts.  Systems of more than two dimensions are drawn in their
    periodic plane.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
    demo : Demonstration, array (n, D) or a sequence of them, optional
        Drawn as the demonstration, and the source of the title's dataset
        name and of the units (see :func:`figure_text`); default the
        positions the model learned from, named ``name``.
    rollouts : tuple (t, paths, energies), optional
        Precomputed rollouts, as :func:`periodic_ds.evaluation.reproduce`
        returns them (its last three values); default computed with
        ``reproduce(model, t_max, dt)``.
    t_max, dt : float
        Rollout duration and step in seconds (when ``rollouts`` is not given).
    units, name : str, optional
        See :func:`figure_text`.
    grid_n, stream_n : int
        Grid points per axis of the energy contours and of the streamlines.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot; write it with :func:`save_figure` or
        ``fig.savefig``.
    """
    if rollouts is None:
        _, *rollouts = reproduce(model, t_max=t_max, dt=dt)
    d = _Drawing(model, demo, *rollouts, units=units, name=name, grid_n=grid_n, stream_n=stream_n)
    three_d = d.paths.shape[-1] == 3
    fig = Figure(figsize=(13, 11.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(1.35, 1))
    d.energy(fig, fig.add_subplot(grid[0, 0]))
    d.field(fig.add_subplot(grid[0, 1]))
    if three_d:
        d.paths_3d(fig.add_subplot(grid[1, 0], projection="3d"))
    d.energy_time(fig.add_subplot(grid[1, 1] if three_d else grid[1, :]))
    fig.suptitle(f"{d.text['name']}: the learned periodic system", fontsize=13)
    return fig


def write_figures(model, out_dir, t, paths, energies, *, name=None, units=None, demo=None, grid_n=200):
    """The panels of :func:`plot`, one PNG file each, in ``out_dir``; returns the paths.

    ``energy.png``, ``vector_field.png``, ``paths_3d.png`` (3-D systems) and
    ``energy_time.png``; ``name``, ``units`` and ``demo`` as in :func:`plot`
    (``name`` wins over ``demo.name``).
    """
    d = _Drawing(model, demo, t, paths, energies, units=units, name=name, grid_n=grid_n, stream_n=60)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []

    fig = Figure(figsize=(6.5, 6), layout="constrained")
    d.energy(fig, fig.subplots())
    files.append(save_figure(fig, out / "energy.png"))

    fig = Figure(figsize=(6.5, 6), layout="constrained")
    d.field(fig.subplots())
    files.append(save_figure(fig, out / "vector_field.png"))

    if d.paths.shape[-1] == 3:
        fig = Figure(figsize=(7, 5.5), layout="constrained")
        d.paths_3d(fig.add_subplot(projection="3d"))
        files.append(save_figure(fig, out / "paths_3d.png"))

    fig = Figure(figsize=(8, 4.5), layout="constrained")
    d.energy_time(fig.subplots())
    files.append(save_figure(fig, out / "energy_time.png"))
    return files


def save_figure(fig, path, dpi: int = 110):
    """Write a matplotlib ``Figure`` as PNG to ``path`` (atomic); returns the path.

    A figure without a layout engine is laid out tightly first.
    """
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    return path


def plot_verify(ax, report: VerifyReport, *, xlabel="x (data units)", ylabel="y (data units)", name=None):
    """Draw a :class:`VerifyReport`: contours of ``V`` and every problem region.

    Filled contours of ``log10 V``; ``V = c`` in red, above the
    demonstration (cyan dots); pale dashed regions where the correction is infeasible; red squares where
    ``V ≤ 0`` or the speed bound fails; critical points (crosses: saddles,
    triangles: extrema; red when near the loop or a trap); basin starts
    (green: settles, red: does not); the settled loop in black (under ``V = c``); the centre.

    Parameters
    ----------
    ax : matplotlib Axes
    report : VerifyReport
    xlabel, ylabel : str
        Axis labels (for a system of more than two dimensions the report's
        grid lies in its periodic plane; see :func:`figure_text`).
    name : str, optional
        Dataset name, put before the verdict in the title.

    Returns
    -------
    matplotlib artist
        The filled contour set (for a colour bar).
    """
    X, Y = report.X, report.Y
    logv = np.log10(np.clip(np.nan_to_num(report.V, nan=np.finfo(float).max), 1e-300, None))
    lo, hi = np.quantile(logv, [0.02, 0.98])
    cs = ax.contourf(X, Y, np.clip(logv, lo, hi), levels=20, cmap="viridis", alpha=0.85)
    if report.infeasible.any():
        mask = report.infeasible.astype(float)
        ax.contourf(X, Y, mask, levels=[0.5, 1.5], colors=["white"], alpha=0.55)
        ax.contour(X, Y, mask, levels=[0.5], colors="0.2", linewidths=0.7, linestyles="--")
        ax.fill([], [], facecolor=(1, 1, 1, 0.55), edgecolor="0.2", ls="--", label="infeasible correction")
    if report.settled is not None:
        ax.plot(report.settled[:, 0], report.settled[:, 1], "-", color="black", lw=2.6, label="settled loop")
    for k, c in enumerate(report.level_curves):
        ax.plot(c[:, 0], c[:, 1], color="red", lw=1.2, zorder=_Z["level"], label=LEVEL_LABEL if k == 0 else None)
    for k, d in enumerate(report.demonstrations):
        ax.plot(d[:, 0], d[:, 1], ".", ms=2, color="cyan", zorder=_Z["demo"],
                label="demonstration" if k == 0 else None)
    bad = report.nonpositive | report.unbounded
    if bad.any():
        ax.plot(X[bad], Y[bad], "s", ms=3, color="red", label="V <= 0 or speed bound violated")
    crit = report.critical
    if len(crit["points"]):
        alarm = crit["near_loop"] | crit["trap"]
        for sel, colour, lab in ((~alarm, "orange", "critical point"), (alarm, "red", "critical point near loop/trap")):
            for kind, marker in (("saddle", "X"), ("min", "v"), ("max", "^"), ("flat", "D")):
                m = sel & (crit["kind"] == kind)
                if m.any():
                    ax.plot(crit["points"][m, 0], crit["points"][m, 1], marker, ms=7, color=colour, mec="k",
                            label=f"{lab} ({kind})")
    if report.basin_starts is not None:
        ok = report.basin_ok
        ax.plot(*report.basin_starts[ok].T, "o", ms=3, color="limegreen", mec="k", mew=0.3, label="start settles")
        if (~ok).any():
            ax.plot(*report.basin_starts[~ok].T, "o", ms=4, color="red", mec="k", mew=0.3,
                    label="start does not settle")
    ax.plot(report.center[0], report.center[1], "kx", ms=9, mew=2, zorder=_Z["centre"], label="centre $x_c$")
    ax.set_xlim(report.bounds[0])
    ax.set_ylim(report.bounds[1])
    ax.set_aspect("equal")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    title = report.verdict if name is None else f"{name}: {report.verdict}"
    ax.set_title(title, fontsize=9, color="black" if report.passed else "darkred", wrap=True)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, framealpha=0.9, borderaxespad=0)
    return cs


def write_verify(report: VerifyReport, out_dir, *, name="verify", model=None, demo=None, units=None, dataset=None):
    """Write ``<name>.json`` and ``<name>.png`` into ``out_dir`` (atomically); returns both paths.

    ``model`` (the verified system), ``demo``, ``units`` and ``dataset`` (the
    dataset's name) give the figure's axis labels and title as in
    :func:`figure_text`; without ``model`` the axes are labelled in data units.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = write_json(out / f"{name}.json", report.to_dict())
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax = fig.subplots()
    if model is not None:
        text = figure_text(model, demo, units=units, name=dataset)
        plane = text["plane"]
        dataset = text["name"] if dataset is not None or demo is not None else None
    else:
        plane = (f"x ({units or 'data units'})", f"y ({units or 'data units'})")
    cs = plot_verify(ax, report, xlabel=plane[0], ylabel=plane[1], name=dataset)
    fig.colorbar(cs, ax=ax, label=r"$\log_{10}$ " + ENERGY_LABEL, location="bottom", shrink=0.6, aspect=40)
    png = save_figure(fig, out / f"{name}.png")
    return js, png



def plot_orientation_error(ax, t, errors, *, gain=None, limit=None, title="tool orientation error"):
    """A pose skill's orientation error (degrees) against time ``t`` (s), on a log axis.

    ``errors`` maps a label to an array ``(n,)`` or ``(m, n)`` (one row per
    rollout) of angles in degrees.  With ``gain`` (``k``, 1/s), the law's
    ``e(0) e^{−k t}`` is drawn dashed from the first series' start values
    (docs/design.md, section 2.22); with ``limit`` (degrees), a dotted line.
    The axis stops at 0.001°.
    """
    t = np.asarray(t, float)
    top = 1.0
    for k, (label, err) in enumerate(errors.items()):
        rows = np.atleast_2d(np.asarray(err, float))
        top = max(top, float(np.nanmax(rows)))
        for j, row in enumerate(rows):
            ax.plot(t[:len(row)], row, lw=1, color=f"C{k}", alpha=0.9 if j == 0 else 0.5,
                    label=label if j == 0 else None)
        if k == 0 and gain is not None:
            for j, row in enumerate(rows):
                ax.plot(t, row[0] * np.exp(-gain * t), "--", color="black", lw=0.7,
                        label=rf"law: $e(0)\,e^{{-{gain:g}\,t}}$" if j == 0 else None)
    if limit is not None:
        ax.axhline(limit, color="red", ls=":", lw=1, label=f"{limit:g}°")
    ax.set_yscale("log")
    ax.set_ylim(1e-3, 2 * top)  # below a thousandth of a degree is rounding and the integrator's error
    ax.set_xlabel("time $t$ (s)")
    ax.set_ylabel("orientation error (degrees, log scale)")
    ax.set_title(title)
    ax.legend(fontsize=7)
