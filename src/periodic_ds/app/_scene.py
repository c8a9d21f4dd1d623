"""What the page draws, as plain arrays: energy contours, the velocity field, the loop and rollouts.

Every function evaluates the (possibly moved) system on whole arrays in one
batched call; the results are JSON-ready lists.  Coordinates are the model's
own units (the page's drawing box is ``0..1`` on both axes, ``y`` up).
"""

from __future__ import annotations

import numpy as np

from ..grids import energy_grid, velocity_grid
from ..metrics import check_dt
from ..system import PeriodicSystem
from ..verify import level_set_curves

__all__ = ["CONTOUR_LEVELS", "DRAWING_BOX", "view_box", "moved", "scene", "rollouts", "rollout_timing"]

#: Contour levels as multiples of the loop's level ``c`` (1 is the learned loop ``V = c``).
CONTOUR_LEVELS = (0.05, 0.2, 0.4, 0.6, 0.8, 1.0, 1.3, 1.8, 2.6, 4.0, 6.0)
#: The drawing canvas: ``[[xmin, xmax], [ymin, ymax]]`` in canvas units.
DRAWING_BOX = ((0.0, 1.0), (0.0, 1.0))


def view_box(points, margin: float = 0.3) -> list:
    """A square box ``[[xmin, xmax], [ymin, ymax]]`` around ``points (n, 2)``, ``margin`` × extent on each side."""
    p = np.asarray(points, float)[:, :2]
    mid = 0.5 * (p.min(0) + p.max(0))
    half = 0.5 * float(np.ptp(p, axis=0).max()) * (1 + 2 * margin)
    half = half if half > 0 else 1.0
    return [[float(mid[0] - half), float(mid[0] + half)], [float(mid[1] - half), float(mid[1] + half)]]


def moved(system: PeriodicSystem, offset) -> PeriodicSystem:
    """The skill dragged by ``offset (2,)``: :meth:`PeriodicSystem.transformed` (no refit); itself for a zero offset."""
    o = np.asarray(offset, float).reshape(-1)
    if o.shape != (system.n_features,) or not np.all(np.isfinite(o)):
        raise ValueError(f"the offset must be {system.n_features} finite numbers, got {np.shape(offset)}")
    return system if not np.any(o) else system.transformed(offset=o)


def scene(system: PeriodicSystem, view, *, n_energy: int = 90, n_field: int = 21) -> dict:
    """The static figures of a planar system over the box ``view`` (2, 2).

    Returns
    -------
    dict
        ``contours``: list of ``{"level": V, "relative": V / c, "lines": [(k, 2) lists]}``
        (energy ``V`` on an ``n_energy²`` grid, levels :data:`CONTOUR_LEVELS` × c);
        ``field``: ``{"points": (m, 2), "velocity": (m, 2), "max_speed"}``
        (``m = n_field²``, units per second); ``demonstration``: (n, 2), the
        loop learned from; ``center``: (2,); ``level``; ``period`` (s).
    """
    view = np.asarray(view, float)
    X, Y, V = energy_grid(system, bounds=view, n=n_energy)
    c = float(system.level)
    contours = [{"level": c * r, "relative": r, "lines": [line.tolist() for line in level_set_curves(X, Y, V, c * r)]}
                for r in CONTOUR_LEVELS]
    Xf, Yf, U, W = velocity_grid(system, bounds=view, n=n_field)
    return {
        "contours": contours,
        "field": {"points": np.column_stack([Xf.ravel(), Yf.ravel()]).tolist(),
                  "velocity": np.column_stack([U.ravel(), W.ravel()]).tolist(),
                  "max_speed": float(system.max_speed)},
        "demonstration": np.asarray(system.demonstrations[0], float)[:, :2].tolist(),
        "center": np.asarray(system.center, float)[:2].tolist(),
        "level": c,
        "period": float(system.period),
        "view": view.tolist(),
    }


def rollout_timing(system: PeriodicSystem) -> tuple:
    """``(t_max, dt, stride)`` of the page's rollouts: four laps (6 to 30 s), integrated at the checks' step
    (:func:`periodic_ds.metrics.check_dt`: a coarser RK4 step cuts a sharp loop's corners) and sent every
    ``stride``-th step, about 60 samples per lap (5 to 50 ms apart)."""
    period = float(system.period) if np.isfinite(system.period) and system.period > 0 else 2.0
    dt = check_dt(period)
    stride = max(1, int(round(float(np.clip(period / 60, 0.005, 0.05)) / dt)))
    return float(np.clip(4 * period, 6.0, 30.0)), dt, stride


def rollouts(system: PeriodicSystem, starts) -> dict:
    """Rollouts of ``system`` from ``starts (m, 2)``, all integrated in one batched call.

    Returns
    -------
    dict
        ``paths``: (m, n_steps + 1, 2) lists; ``dt`` (s between samples);
        ``t_max`` (s); ``period`` (s).
    """
    x0 = np.asarray(starts, float)
    if x0.ndim != 2 or x0.shape[1] != 2 or not np.all(np.isfinite(x0)):
        raise ValueError(f"starts must be a list of [x, y] pairs of finite numbers, got an array of shape {x0.shape}")
    t_max, dt, stride = rollout_timing(system)
    paths = system.rollout(x0, t_max=t_max, dt=dt)[:, ::stride] if len(x0) else np.zeros((0, 1, 2))
    return {"paths": paths.tolist(), "dt": dt * stride, "t_max": t_max, "period": float(system.period)}
