"""Evaluation grids and start points of a fitted system: arrays only (no drawing).

The ``*_grid`` functions evaluate a system on a whole grid in one batched
call; :mod:`periodic_ds.plotting` draws what they return.  Every function
takes a :class:`~periodic_ds.system.PeriodicSystem` or a fitted estimator.
"""

from __future__ import annotations

import numpy as np

from .system import as_system

__all__ = ["grid_bounds", "energy_grid", "velocity_grid", "default_starts", "grid_starts", "in_plane"]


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
    """Points ``(..., D)`` in the system's periodic plane ``(..., 2)`` (unchanged for planar systems)."""
    points = np.asarray(points, float)
    system = as_system(model)
    return system.to_plane(points) if system.n_features > 2 else points


def _plane_points(system, X, Y):
    P = np.stack([X, Y], axis=-1)
    return system.from_plane(P) if system.n_features > 2 else P


def energy_grid(model, bounds=None, n=200):
    """``V`` on an ``n × n`` grid (one batched call).

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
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
    system = as_system(model)
    pts = in_plane(system, np.concatenate(system.demonstrations))
    bounds = grid_bounds(pts) if bounds is None else np.asarray(bounds)
    X, Y = _mesh(bounds, n)
    return X, Y, system.energy(_plane_points(system, X, Y))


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
    system = as_system(model)
    pts = in_plane(system, np.concatenate(system.demonstrations))
    bounds = grid_bounds(pts) if bounds is None else np.asarray(bounds)
    X, Y = _mesh(bounds, n)
    v = system.velocity(_plane_points(system, X, Y))
    if system.n_features > 2:
        v = v @ system.frame_basis[:, :2]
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
