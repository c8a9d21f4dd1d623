"""Phase-free accuracy measures for periodic reproductions (batched NumPy).

For a periodic skill the reproduction need not be in phase with the
demonstration; what matters is that the settled loop lies on the demonstrated
curve, covers all of it, and keeps moving.
"""

from __future__ import annotations

import numpy as np

from .geometry import point_to_curve_distance

__all__ = ["loop_errors", "bounding_box_diagonal", "tail", "min_speed"]


def bounding_box_diagonal(points) -> float:
    """Length of the diagonal of the axis-aligned bounding box of ``points (n, d)``."""
    p = np.asarray(points, float).reshape(-1, np.shape(points)[-1])
    return float(np.linalg.norm(np.ptp(p, axis=0)))


def loop_errors(loop, demonstration) -> dict:
    """Distances between a reproduced loop and the demonstrated curve, both ways.

    Parameters
    ----------
    loop : ndarray of shape (m, d)
        Samples of the reproduced (settled) trajectory.
    demonstration : ndarray of shape (n, d)
        The demonstrated positions, taken as a polyline.

    Returns
    -------
    dict
        ``mean``, ``worst``: distance from each loop point to the demonstrated
        polyline (mean and maximum); ``coverage_mean``, ``coverage_worst``:
        distance from each demonstrated point to the loop polyline (how well
        the loop covers the whole shape); ``hausdorff`` = max of the two
        worst cases.  All in the data's units.
    """
    loop = np.asarray(loop, float)
    demo = np.asarray(demonstration, float)
    to_demo = point_to_curve_distance(loop, demo)
    to_loop = point_to_curve_distance(demo, loop)
    return {
        "mean": float(to_demo.mean()),
        "worst": float(to_demo.max()),
        "coverage_mean": float(to_loop.mean()),
        "coverage_worst": float(to_loop.max()),
        "hausdorff": float(max(to_demo.max(), to_loop.max())),
    }


def tail(trajectories, fraction=0.5):
    """Last ``fraction`` of each trajectory, ``(..., n, d) -> (..., k, d)``."""
    traj = np.asarray(trajectories)
    k = max(2, int(round(traj.shape[-2] * fraction)))
    return traj[..., -k:, :]


def min_speed(trajectories, dt, window=None) -> np.ndarray:
    """Smallest average speed over windows of a trajectory.

    Parameters
    ----------
    trajectories : ndarray of shape (..., n, d)
    dt : float
    window : int, optional
        Window length in steps (default: a tenth of the trajectory).  Averaging
        over a window tells a stall from the slow corner of a loop.

    Returns
    -------
    ndarray of shape (...)
        ``min over windows of (path length in window) / (window duration)``.
    """
    traj = np.asarray(trajectories, float)
    step = np.linalg.norm(np.diff(traj, axis=-2), axis=-1)
    n = step.shape[-1]
    w = max(1, n // 10 if window is None else int(window))
    c = np.concatenate([np.zeros(step.shape[:-1] + (1,)), np.cumsum(step, axis=-1)], axis=-1)
    windowed = (c[..., w:] - c[..., :-w]) / (w * dt)
    return windowed.min(axis=-1)
