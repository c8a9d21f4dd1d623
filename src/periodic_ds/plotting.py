"""Figures: drawing only.

The ``plot_*`` functions draw the arrays they are given on a matplotlib
``Axes``; the arrays come from :mod:`periodic_ds.grids`,
:func:`periodic_ds.evaluation.reproduce` and :func:`periodic_ds.verify.verify`
(the grid functions are re-exported here for convenience).  ``write_*``
compose a figure file from them, atomically, with matplotlib's ``Figure``
(no pyplot state, no display needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from .grids import default_starts, energy_grid, grid_bounds, grid_starts, in_plane, velocity_grid
from .io import atomic_write, write_json
from .system import as_system
from .verify import VerifyReport

__all__ = [
    "grid_bounds",
    "energy_grid",
    "velocity_grid",
    "default_starts",
    "grid_starts",
    "plot_energy",
    "plot_vector_field",
    "plot_energy_along",
    "in_plane",
    "plot_verify",
    "save_figure",
    "write_figures",
    "write_verify",
]


def plot_energy(ax, X, Y, V, *, demonstrations=(), center=None, level=1.0, n_levels=20):
    """Contours of ``V`` with the level ``c`` highlighted, the demonstration and the centre."""
    levels = np.quantile(V, np.linspace(0.0, 0.95, n_levels))
    levels = np.unique(np.concatenate([levels, [level]]))
    cs = ax.contourf(X, Y, V, levels=levels, cmap="viridis", extend="max")
    ax.contour(X, Y, V, levels=[level], colors="red", linewidths=1.5)
    for i, d in enumerate(demonstrations):
        ax.plot(d[:, 0], d[:, 1], ".", ms=2, color="tab:blue", label="demonstration" if i == 0 else None)
    if center is not None:
        ax.plot(center[0], center[1], "kx", ms=10, mew=2, label="centre $x_c$")
    ax.set_aspect("equal")
    ax.set_title("energy $V(x)$ (red: $V = c$)")
    return cs


def plot_vector_field(ax, X, Y, U, W, *, demonstrations=(), rollouts=()):
    """Streamlines of the corrected field, the demonstration and reproductions."""
    speed = np.hypot(U, W)
    ax.streamplot(X, Y, U, W, color=speed, cmap="Greys", density=1.2, linewidth=0.7, arrowsize=0.8)
    for i, d in enumerate(demonstrations):
        ax.plot(d[:, 0], d[:, 1], ".", ms=2, color="tab:blue", label="demonstration" if i == 0 else None)
    for i, r in enumerate(rollouts):
        ax.plot(r[:, 0], r[:, 1], "-", lw=0.9, color="black", label="reproduction" if i == 0 else None)
        ax.plot(r[0, 0], r[0, 1], "o", color="tab:red", ms=3)
    ax.set_xlim(X.min(), X.max())
    ax.set_ylim(Y.min(), Y.max())
    ax.set_aspect("equal")
    ax.set_title("vector field $o(x) + u(x)$")


def plot_energy_along(ax, t, V, *, level=1.0, rate=None):
    """``V(t)`` along rollouts ``V (m, n)``, with eq. 15's prediction if ``rate`` (d/c) is given."""
    V = np.atleast_2d(V)
    for v in V:
        ax.plot(t, v, lw=1)
    if rate is not None:
        for v in V:
            ax.plot(t, level + np.exp(-rate * t) * (v[0] - level), "k:", lw=0.8)
    ax.axhline(level, color="red", lw=1, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V")
    ax.set_title("energy along rollouts (dotted: eq. 15)")


def write_figures(model, out_dir, t, paths, energies, *, name="model", grid_n=200):
    """Energy contours, vector field with reproductions, and ``V(t)``: PNG files in ``out_dir``."""
    model = as_system(model)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dim = paths.shape[-1]
    demos = [in_plane(model, d) for d in model.demonstrations]
    planar_paths = in_plane(model, paths)
    bounds = grid_bounds(np.concatenate(demos + [planar_paths.reshape(-1, 2)]), 0.05)
    files = []

    fig = Figure(figsize=(6, 5))
    ax = fig.subplots()
    X, Y, V = energy_grid(model, bounds, grid_n)
    cs = plot_energy(ax, X, Y, V, demonstrations=demos, center=in_plane(model, model.center),
                     level=model.level)
    fig.colorbar(cs, ax=ax)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{name}: energy $V$ (red: $V = c$)")
    files.append(save_figure(fig, out / "energy.png"))

    fig = Figure(figsize=(6, 5))
    ax = fig.subplots()
    plot_vector_field(ax, *velocity_grid(model, bounds, 60), demonstrations=demos, rollouts=planar_paths)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{name}: vector field and reproductions" + (" (periodic plane)" if dim > 2 else ""))
    files.append(save_figure(fig, out / "vector_field.png"))

    if dim == 3:
        fig = Figure(figsize=(6, 5))
        ax = fig.add_subplot(projection="3d")
        for k, d in enumerate(model.demonstrations):
            ax.plot(*d.T, "k.", ms=1.5, label="demonstration" if k == 0 else None)
        for k, p in enumerate(paths):
            ax.plot(*p.T, lw=0.8, label="reproductions" if k == 0 else None)
        ax.legend(loc="upper right", fontsize=7)
        ax.set_title(f"{name}: reproductions in 3-D")
        files.append(save_figure(fig, out / "paths_3d.png"))

    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    plot_energy_along(ax, t, energies, level=model.level, rate=model.rate / model.level)
    files.append(save_figure(fig, out / "energy_time.png"))
    return files


def save_figure(fig, path, dpi: int = 110):
    """Write a matplotlib ``Figure`` as PNG to ``path`` (atomic); returns the path."""
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))
    return path


def plot_verify(ax, report: VerifyReport):
    """Draw a :class:`VerifyReport`: contours of ``V`` and every problem region.

    Filled contours of ``log10 V``; ``V = c`` in red; the demonstration in
    blue; pale dashed regions where the correction is infeasible; red squares where
    ``V ≤ 0`` or the speed bound fails; critical points (crosses: saddles,
    triangles: extrema; red when near the loop or a trap); basin starts
    (green: settles, red: does not); the settled loop in black (under ``V = c``); the centre.

    Parameters
    ----------
    ax : matplotlib Axes
    report : VerifyReport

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
        ax.plot(c[:, 0], c[:, 1], color="red", lw=1.2, label="$V = c$" if k == 0 else None)
    for k, d in enumerate(report.demonstrations):
        ax.plot(d[:, 0], d[:, 1], ".", ms=2, color="cyan", label="demonstration" if k == 0 else None)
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
    ax.plot(report.center[0], report.center[1], "kx", ms=9, mew=2, label="centre $x_c$")
    ax.set_xlim(report.bounds[0])
    ax.set_ylim(report.bounds[1])
    ax.set_aspect("equal")
    ax.set_title(report.verdict, fontsize=9, color="black" if report.passed else "darkred")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, framealpha=0.9, borderaxespad=0)
    return cs


def write_verify(report: VerifyReport, out_dir, *, name="verify"):
    """Write ``<name>.json`` and ``<name>.png`` into ``out_dir`` (atomically); returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js = write_json(out / f"{name}.json", report.to_dict())
    fig = Figure(figsize=(9, 6))
    ax = fig.subplots()
    cs = plot_verify(ax, report)
    fig.colorbar(cs, ax=ax, label="log10 V", location="left", shrink=0.8)
    png = save_figure(fig, out / f"{name}.png")
    return js, png

