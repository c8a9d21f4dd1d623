"""Fixed-step integration of autonomous vector fields, batched over start points."""

from __future__ import annotations

import numpy as np

__all__ = ["rk4"]


def rk4(field, x0, dt, n_steps, method="rk4"):
    """Integrate ``ẋ = field(x)`` with a fixed step.

    Parameters
    ----------
    field : callable
        ``(m, d) -> (m, d)``, evaluated on all states at once.
    x0 : ndarray of shape (m, d)
    dt : float
    n_steps : int
    method : {"rk4", "euler"}
        Classical fourth-order Runge-Kutta, or explicit Euler (one evaluation
        per step, as a 1 kHz controller would apply it).

    Returns
    -------
    ndarray of shape (m, n_steps + 1, d)
    """
    if method not in ("rk4", "euler"):
        raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
    x = np.array(x0, dtype=float)
    out = np.empty((x.shape[0], n_steps + 1, x.shape[1]))
    out[:, 0] = x
    for i in range(n_steps):  # time steps are sequential; states are batched
        if method == "euler":
            x = x + dt * field(x)
        else:
            k1 = field(x)
            k2 = field(x + 0.5 * dt * k1)
            k3 = field(x + 0.5 * dt * k2)
            k4 = field(x + dt * k3)
            x = x + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, i + 1] = x
    return out
