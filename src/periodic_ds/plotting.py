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
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, MaxNLocator, NullFormatter
from matplotlib.transforms import offset_copy

from .evaluation import reproduce, settling_time, time_course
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
    "plot_time",
    "energy_color_limits",
    "energy_time_limit",
    "plot_orientation_error",
    "plot_phase_error",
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


def energy_color_limits(V, level: float = 1.0, quantiles=(0.02, 0.98)) -> tuple[float, float]:
    """The limits ``(vmin, vmax)`` of the log colour scale of ``V`` that :func:`plot` and :func:`plot_verify` share.

    The quantiles of the positive, finite values of ``V`` (so that the few
    points of a far corner, where ``V`` grows quadratically, do not take the
    whole scale), widened so that the level ``c`` lies at least a factor 2
    inside: ``vmin ≤ c/2`` and ``vmax ≥ 2c``.  Values outside are drawn in
    the end colours.

    Parameters
    ----------
    V : array_like
        Energies on a grid (any shape; NaN, infinite and non-positive values are ignored).
    level : float, default 1.0
        ``c``.
    quantiles : pair of float
        Lower and upper quantile of the positive values.

    Returns
    -------
    tuple of float
        ``0 < vmin < c < vmax``.
    """
    v = np.asarray(V, float).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    lo, hi = np.quantile(v, quantiles) if len(v) else (level, level)
    return float(min(lo, level / 2)), float(max(hi, 2 * level))


def energy_time_limit(t, energies, level: float = 1.0, tol: float = 0.02) -> float:
    """The right end of a ``V(t)`` axis: 1.5 × the settling time, at least 10 steps, at most ``t[-1]``.

    The settling time is :func:`periodic_ds.evaluation.settling_time` (every
    rollout within ``tol · c`` of ``c`` from then on); a rollout that has not
    settled keeps the whole duration.
    """
    t = np.asarray(t, float)
    settle = settling_time(t, energies, level, tol)
    if not np.isfinite(settle) or len(t) < 2:
        return float(t[-1])
    return float(min(t[-1], max(1.5 * (settle - t[0]), 10 * (t[1] - t[0])) + t[0]))


def _log_contours(ax, X, Y, V, level, n_levels, **kw):
    """Filled contours of ``V`` on the shared logarithmic scale (:func:`energy_color_limits`), ``c`` a level."""
    vmin, vmax = energy_color_limits(V, level)
    levels = np.unique(np.concatenate([np.geomspace(vmin, vmax, n_levels), [level]]))
    shown = np.clip(np.nan_to_num(np.asarray(V, float), nan=vmax, posinf=vmax), vmin / 2, 2 * vmax)
    return ax.contourf(X, Y, shown, levels=levels, norm=LogNorm(vmin, vmax), cmap="viridis", extend="both", **kw)


def _energy_bar(fig, cs, *, level, **kw):
    """The colour bar of :func:`_log_contours`' contours: ticks at the powers of ten inside the scale, and at ``c``."""
    lo, hi = cs.norm.vmin, cs.norm.vmax
    ticks = [10.0 ** k for k in range(int(np.ceil(np.log10(lo))), int(np.floor(np.log10(hi))) + 1)]
    ticks = sorted({*ticks, float(level)} - {t for t in ticks if t != level and 0.7 < t / level < 1.4})
    bar = fig.colorbar(cs, label=ENERGY_LABEL + ", log scale", ticks=ticks, format="%.3g", **kw)
    bar.minorticks_off()
    return bar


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

    The colours are logarithmic in ``V``, between the limits of
    :func:`energy_color_limits` (the scale :func:`plot_verify` uses too).
    The ``V = c`` lines come from :func:`periodic_ds.verify.level_set_curves`
    on the same grid; they are drawn above the demonstration's dots and carry
    the legend label :data:`LEVEL_LABEL`.  Equal aspect.  Returns the filled
    contour set (for a colour bar, label :data:`ENERGY_LABEL`).
    """
    cs = _log_contours(ax, X, Y, V, level, n_levels, zorder=0)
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


def plot_vector_field(ax, X, Y, U, W, *, demonstrations=(), rollouts=(), center=None, level_curves=(),
                      xlabel="x (data units)", ylabel="y (data units)", title="vector field $o(x) + u(x)$"):
    """Streamlines of the corrected field, the demonstration, rollouts with their start points, and ``V = c``.

    ``level_curves`` (arrays ``(k, 2)``: :func:`periodic_ds.verify.level_set_curves`)
    are drawn above the demonstration and the rollouts, labelled
    :data:`LEVEL_LABEL`.  The streamlines get a legend entry through a proxy
    line.  Equal aspect; the limits are the grid's.
    """
    ax.streamplot(X, Y, U, W, color="0.6", density=1.2, linewidth=0.6, arrowsize=0.8, zorder=_Z["field"])
    ax.add_line(Line2D([], [], color="0.6", lw=0.8, label="streamlines of the field"))
    for i, r in enumerate(rollouts):
        ax.plot(r[:, 0], r[:, 1], "-", lw=0.9, color="black", zorder=_Z["rollout"],
                label="rollouts" if i == 0 else None)
    for i, d in enumerate(demonstrations):
        ax.plot(d[:, 0], d[:, 1], "o", ms=2.5, mew=0, color="tab:orange", zorder=_Z["demo"],
                label="demonstration" if i == 0 else None)
    for i, c in enumerate(level_curves):
        ax.plot(c[:, 0], c[:, 1], "-", color="red", lw=1.3, zorder=_Z["level"], label=LEVEL_LABEL if i == 0 else None)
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


def plot_energy_along(ax, t, V, *, level=1.0, rate=None, title="energy along rollouts", crop=True):
    """``V(t)`` along rollouts ``V (m, n)`` on a log axis, with eq. 15's prescription if ``rate`` (d/c, 1/s) is given.

    Eq. 15 prescribes ``V(t) = c + (V(0) − c) exp(−(d/c) t)``; it is drawn
    dashed for every rollout.  ``t`` is in seconds.  With ``crop`` the time
    axis ends at :func:`energy_time_limit` (1.5 × the time every rollout
    takes to come within 2 % of ``c``), not at the rollouts' end.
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
    if crop and len(t) > 1:
        ax.set_xlim(t[0], energy_time_limit(t, V, level))
    ax.set_yscale("log")
    plain = FuncFormatter(lambda v, _: f"{v:g}")  # 0.3, 1, 10 as on the energy's colour bar
    lo, hi = ax.get_ylim()
    ax.yaxis.set_major_formatter(plain)
    some = FuncFormatter(lambda v, _: f"{v:g}" if round(v / 10 ** np.floor(np.log10(v))) in (2, 5) else "")
    ax.yaxis.set_minor_formatter(some if hi < 1000 * lo else NullFormatter())  # 2 and 5 named on a short axis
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
    ax.set_aspect("equal", adjustable="datalim")  # one scale on all three axes, in a box that fills its cell
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(nbins=4))
    ax.set_title(title)


def _wrapped(phase):
    """A phase in ``[0, 2π)`` with NaN inserted where it wraps, so that a line plot does not join the jumps."""
    phase = np.asarray(phase, float)
    jumps = np.flatnonzero(np.abs(np.diff(phase)) > np.pi) + 1
    return np.insert(phase, jumps, np.nan), jumps


def plot_time(axes, course, *, labels=("x", "y", "z"), name="model"):
    """Each coordinate against time, and the phase, of the reproduction beside the demonstration.

    Parameters
    ----------
    axes : sequence of matplotlib Axes
        One per coordinate, then one for the phase if ``course`` has it.
    course : dict
        :func:`periodic_ds.evaluation.time_course`: ``t``, ``demonstration``,
        ``reproduction`` and their phases (radians, or None).
    labels : sequence of str
        Axis label of each coordinate (with its units).
    name : str
        Dataset name, for the titles.
    """
    t, demo, rep = course["t"], course["demonstration"], course["reproduction"]
    for k in range(demo.shape[1]):
        ax = axes[k]
        ax.plot(t, demo[:, k], "o", ms=2, mew=0, color="tab:orange", label="demonstration")
        ax.plot(t, rep[:, k], "-", lw=1.1, color="black", label="reproduction (from its first sample)")
        ax.set_xlabel("time $t$ (s)")
        ax.set_ylabel(labels[k])
        ax.set_title(f"{name}: {labels[k].split(' ')[0]}$(t)$")
    if course.get("phase_reproduction") is not None and len(axes) > demo.shape[1]:
        ax = axes[demo.shape[1]]
        for key, style, colour, label in (("phase_demonstration", "o", "tab:orange", "demonstration"),
                                          ("phase_reproduction", "-", "black", "reproduction")):
            phase, jumps = _wrapped(course[key])
            ax.plot(np.insert(t, jumps, np.nan), phase, style, ms=2, mew=0, lw=1.1, color=colour, label=label)
        ax.set_ylim(0, 2 * np.pi)
        ax.set_yticks([0, np.pi, 2 * np.pi], ["0", r"$\pi$", r"$2\pi$"])
        ax.set_xlabel("time $t$ (s)")
        ax.set_ylabel(r"phase $\varphi$ along the loop (rad)")
        ax.set_title(f"{name}: phase $\\varphi(t)$")
    for ax in axes:
        _legend(ax, ncol=1)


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
        self.demo = demo
        self._grid, self._course = None, None

    @property
    def grid(self):  # the energy on the grid: its contours and its V = c for both planar panels
        if self._grid is None:
            self._grid = energy_grid(self.system, self.bounds, self.grid_n)
        return self._grid

    @property
    def course(self):
        if self._course is None:
            first = self.demo[0] if isinstance(self.demo, (list, tuple)) else self.demo
            self._course = time_course(self.system, first)
        return self._course

    @property
    def n_time_axes(self) -> int:
        return self.system.n_features + (self.course["phase_reproduction"] is not None)

    def energy(self, fig, ax):
        X, Y, V = self.grid
        cs = plot_energy(ax, X, Y, V, demonstrations=self.planar_demos, center=self.center,
                         level=self.system.level, xlabel=self.text["plane"][0], ylabel=self.text["plane"][1],
                         title=f"{self.text['name']}: energy $V${self.plane_note}")
        _energy_bar(fig, cs, level=self.system.level, cax=ax.inset_axes([1.04, 0.0, 0.045, 1.0]))
        _legend(ax)

    def field(self, ax):
        X, Y, V = self.grid
        plot_vector_field(ax, *velocity_grid(self.system, self.bounds, self.stream_n),
                          demonstrations=self.planar_demos, rollouts=self.planar_paths, center=self.center,
                          level_curves=level_set_curves(X, Y, V, self.system.level),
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
                          title=f"{self.text['name']}: energy along rollouts, until they settle\n"
                                "dashed: the rate eq. 15 prescribes")
        _legend(ax)

    def time(self, axes):
        plot_time(axes, self.course, labels=self.text["space"], name=self.text["name"])


def plot(model, demo=None, *, rollouts=None, t_max=20.0, dt=0.02, units=None, name=None, grid_n=150,
         stream_n=60) -> Figure:
    """The standard panel of a fitted system, as one matplotlib ``Figure``.

    Energy contours with ``V = c`` (a logarithmic colour scale,
    :func:`energy_color_limits`); the vector field's streamlines with
    rollouts, their start points and ``V = c``; ``V(t)`` along the rollouts
    against eq. 15, until they settle; for a 3-D system, a 3-D view of the
    demonstration and rollouts (one scale on all axes); and a row of time
    panels (:func:`plot_time`): each coordinate and the phase against time,
    the reproduction from the first demonstrated sample beside the
    demonstration.  The planar panels of a system of more than two
    dimensions lie in its periodic plane.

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
    (x0, x1), (y0, y1) = d.bounds
    top = float(np.clip(1.2 * (y1 - y0) / (x1 - x0) + 0.3, 0.8, 1.7))  # the equal-aspect panels' row, legends included
    fig = Figure(figsize=(13, 5 * (top + 1.75) + 0.5), layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=(top, 1, 0.75))
    d.energy(fig, fig.add_subplot(grid[0, 0]))
    d.field(fig.add_subplot(grid[0, 1]))
    if three_d:
        d.paths_3d(fig.add_subplot(grid[1, 0], projection="3d"))
    d.energy_time(fig.add_subplot(grid[1, 1] if three_d else grid[1, :]))
    row = grid[2, :].subgridspec(1, d.n_time_axes)
    d.time([fig.add_subplot(row[0, k]) for k in range(d.n_time_axes)])
    fig.suptitle(f"{d.text['name']}: the learned periodic system", fontsize=13)
    return fig


def write_figures(model, out_dir, t, paths, energies, *, name=None, units=None, demo=None, grid_n=200):
    """The panels of :func:`plot`, one PNG file each, in ``out_dir``; returns the paths.

    ``energy.png``, ``vector_field.png``, ``paths_3d.png`` (3-D systems),
    ``energy_time.png`` and ``time.png`` (:func:`plot_time`); ``name``,
    ``units`` and ``demo`` as in :func:`plot` (``name`` wins over ``demo.name``).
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

    fig = Figure(figsize=(3.6 * d.n_time_axes, 3.8), layout="constrained")
    d.time(list(np.atleast_1d(fig.subplots(1, d.n_time_axes))))
    files.append(save_figure(fig, out / "time.png"))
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

    Filled contours of ``V`` on the logarithmic scale that :func:`plot` uses
    (:func:`energy_color_limits`); ``V = c`` in red, above the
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
    cs = _log_contours(ax, X, Y, report.V, report.level, 20, alpha=0.85)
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
    _energy_bar(fig, cs, level=report.level, ax=ax, location="bottom", shrink=0.6, aspect=40)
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


def plot_phase_error(ax, t, errors, *, held=None, colors=None, title="phase against the clock"):
    """Phase errors against the clock (% of a lap; positive: behind it) against time ``t (n,)`` (s).

    ``errors`` maps a label to an array ``(n,)`` of phase errors in radians
    (:func:`periodic_ds.benchmark._perturb.phase_error`:
    ``wrap(ψ_clock − ψ(x))``); ``colors`` optionally maps the same labels to
    colours.  ``held`` ``(t0, t1)`` (s): the span the robot was held still,
    shaded; the release (or the push, ``held=None``) is at ``t = 0``, marked
    dashed.
    """
    t = np.asarray(t, float)
    if held is not None:
        ax.axvspan(held[0], held[1], color="0.88", label="held still")
    for k, (label, err) in enumerate(errors.items()):
        color = (colors or {}).get(label, f"C{k}")
        ax.plot(t, 100.0 * np.asarray(err, float) / (2 * np.pi), color=color, lw=1.3, label=label)
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.axvline(0.0, color="0.5", lw=0.8, ls="--", label="released" if held is not None else "pushed")
    ax.set_xlabel("time after the release $t$ (s)" if held is not None else "time after the push $t$ (s)")
    ax.set_ylabel("phase behind the clock (% of a lap)")
    ax.set_title(title)
    _legend(ax)
