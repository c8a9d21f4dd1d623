"""Figures: computation (``*_grid``, returning arrays) apart from drawing (``plot_*``).

The ``*_grid`` functions evaluate a fitted model on a whole grid in one
batched call and return arrays; the ``plot_*`` functions only draw what they
are given on a matplotlib ``Axes``.
"""

from __future__ import annotations

import numpy as np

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
]


def grid_bounds(points, margin=0.25):
    """Box around ``points (n, 2)`` enlarged by ``margin`` × extent on each side.

    Returns
    -------
    ndarray of shape (2, 2)
        ``[[xmin, xmax], [ymin, ymax]]``.
    """
    p = np.asarray(points, float).reshape(-1, 2)
    lo, hi = p.min(0), p.max(0)
    ext = np.maximum(hi - lo, 1e-12)
    return np.stack([lo - margin * ext, hi + margin * ext], axis=1)


def _mesh(bounds, n):
    xs = np.linspace(bounds[0][0], bounds[0][1], n)
    ys = np.linspace(bounds[1][0], bounds[1][1], n)
    return np.meshgrid(xs, ys)


def in_plane(model, points):
    """Points ``(..., D)`` in the model's periodic plane ``(..., 2)`` (unchanged for planar models)."""
    points = np.asarray(points, float)
    return model.to_plane(points) if getattr(model, "n_features_in_", 2) > 2 else points


def _plane_points(model, X, Y):
    P = np.stack([X, Y], axis=-1)
    return model.from_plane(P) if getattr(model, "n_features_in_", 2) > 2 else P


def energy_grid(model, bounds=None, n=200):
    """``V`` on an ``n × n`` grid (one batched call).

    Parameters
    ----------
    model : fitted PeriodicDS
    bounds : array-like (2, 2), optional
        Default: the demonstrations' box, enlarged by a quarter on each side.
        For a model of more than two dimensions the grid lies in its periodic
        plane (coordinates of ``model.to_plane``), lifted onto the tracked
        surface (``model.from_plane``).
    n : int

    Returns
    -------
    X, Y, V : ndarrays of shape (n, n)
    """
    pts = in_plane(model, np.concatenate(model.demonstrations_))
    bounds = grid_bounds(pts) if bounds is None else np.asarray(bounds)
    X, Y = _mesh(bounds, n)
    return X, Y, model.energy(_plane_points(model, X, Y))


def velocity_grid(model, bounds=None, n=40):
    """Corrected velocity on an ``n × n`` grid (one batched call).

    For a model of more than two dimensions, the grid is in its periodic
    plane as in :func:`energy_grid` and ``U, W`` are the velocity's
    components along the plane's axes.

    Returns
    -------
    X, Y, U, W : ndarrays of shape (n, n)
        Grid coordinates and the two velocity components.
    """
    pts = in_plane(model, np.concatenate(model.demonstrations_))
    bounds = grid_bounds(pts) if bounds is None else np.asarray(bounds)
    X, Y = _mesh(bounds, n)
    v = model.velocity(_plane_points(model, X, Y))
    if getattr(model, "n_features_in_", 2) > 2:
        v = v @ model.frame_basis_[:, :2]
    return X, Y, v[..., 0], v[..., 1]


def default_starts(points, n=8, margin=0.25):
    """``n`` start points evenly spaced on the border of :func:`grid_bounds` (``(n, 2)``)."""
    b = grid_bounds(points, margin)
    s = np.linspace(0, 4, n, endpoint=False)
    side, f = np.floor(s).astype(int), s - np.floor(s)
    x0, x1, y0, y1 = b[0, 0], b[0, 1], b[1, 0], b[1, 1]
    xs = np.select([side == 0, side == 1, side == 2], [x0 + f * (x1 - x0), x1, x1 - f * (x1 - x0)], x0)
    ys = np.select([side == 0, side == 1, side == 2], [y0, y0 + f * (y1 - y0), y1], y1 - f * (y1 - y0))
    return np.column_stack([xs, ys])


def grid_starts(points, n=4, margin=0.25):
    """``n × n`` start points spread over the inside of :func:`grid_bounds` (``(n², 2)``).

    The grid is inset by half a cell, so no point lies on the border (where
    :func:`default_starts` already puts its points).
    """
    b = grid_bounds(points, margin)
    f = (np.arange(n) + 0.5) / n
    xs, ys = np.meshgrid(b[0, 0] + f * (b[0, 1] - b[0, 0]), b[1, 0] + f * (b[1, 1] - b[1, 0]))
    return np.column_stack([xs.ravel(), ys.ravel()])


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
