"""Figures of a simulated run: computation (``*_data``) apart from drawing (``plot_*``).

The ``plot_*`` functions only draw the arrays they are given on a matplotlib
``Axes`` (a 3-D one for :func:`plot_path3d`); they never create figures or
save files (:func:`periodic_ds.sim.write_outputs` does).
"""

from __future__ import annotations

import numpy as np

__all__ = ["demonstration_3d", "tracking_data", "plot_path3d", "plot_energy", "plot_tracking"]


def demonstration_3d(demonstration, z) -> np.ndarray:
    """A demonstration as 3-D points, a planar one lifted to height ``z``.

    Parameters
    ----------
    demonstration : array-like of shape (m, 2) or (m, 3)
    z : float
        Height for a planar demonstration, m.

    Returns
    -------
    ndarray of shape (m, 3)
    """
    demo = np.asarray(demonstration, float)
    if demo.ndim != 2 or demo.shape[1] not in (2, 3):
        raise ValueError(f"demonstration must have shape (m, 2) or (m, 3), got {demo.shape}")
    if demo.shape[1] == 3:
        return demo
    return np.column_stack([demo, np.full(len(demo), float(z))])


def tracking_data(result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, velocity tracking error and commanded speed of a :class:`~periodic_ds.sim.SimResult`.

    Returns
    -------
    t : ndarray of shape (n,)
        s.
    error : ndarray of shape (n,)
        ``‖ee_vel − ee_cmd_vel‖``, m/s.
    cmd_speed : ndarray of shape (n,)
        ``‖ee_cmd_vel‖``, m/s.
    """
    return result.t, result.tracking_error(), np.linalg.norm(result.ee_cmd_vel, axis=1)


def plot_path3d(ax, ee_pos, demonstration=None, *, label="simulated end effector"):
    """Draw the end-effector path (and the demonstration) on a 3-D ``ax``.

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D
    ee_pos : array-like of shape (n, 3)
        m.
    demonstration : array-like of shape (m, 3), optional
        See :func:`demonstration_3d` for a planar one.
    label : str
    """
    p = np.asarray(ee_pos, float)
    if demonstration is not None:
        d = np.asarray(demonstration, float)
        ax.plot(d[:, 0], d[:, 1], d[:, 2], color="0.55", lw=2.5, alpha=0.7, label="demonstration")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:red", lw=1.0, label=label)
    ax.scatter(*p[0], color="k", s=20, label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    pts = p if demonstration is None else np.vstack([p, d])
    lo, hi = pts.min(0), pts.max(0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.legend(loc="upper left", fontsize=7)


def plot_energy(ax, t, V, level=None):
    """Draw ``V(t)`` along the simulated path and the level ``c``.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    t : array-like of shape (n,)
    V : array-like of shape (n,)
        NaN everywhere for a plain callable (a note is drawn instead).
    level : float, optional
    """
    t, V = np.asarray(t, float), np.asarray(V, float)
    if np.all(np.isnan(V)):
        ax.text(0.5, 0.5, "no energy: the field was a plain callable", ha="center", va="center",
                transform=ax.transAxes)
    else:
        ax.plot(t, V, color="tab:blue", lw=1.2, label="V along the simulated path")
    if level is not None and np.isfinite(level):
        ax.axhline(level, color="k", ls="--", lw=1, label=f"c = {level:g}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)


def plot_tracking(ax, t, error, cmd_speed=None):
    """Draw the velocity tracking error (and the commanded speed) over time.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    t : array-like of shape (n,)
    error : array-like of shape (n,)
        m/s (drawn in mm/s).
    cmd_speed : array-like of shape (n,), optional
        m/s (drawn in mm/s).
    """
    t = np.asarray(t, float)
    ax.plot(t, 1e3 * np.asarray(error, float), color="tab:red", lw=1, label="‖actual − commanded‖")
    if cmd_speed is not None:
        ax.plot(t, 1e3 * np.asarray(cmd_speed, float), color="0.6", lw=1, label="commanded speed")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("end-effector velocity (mm/s)")
    ax.legend(fontsize=7)
