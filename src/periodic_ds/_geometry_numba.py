"""Compiled loops of :mod:`periodic_ds.geometry` (imports nothing of the package)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def winding_numbers(points, curve):
    """``w (P,)``: the signed angles subtended at each of ``points (P, 2)`` by the segments of the closed
    polyline ``curve (N, 2)`` (last to first included), summed in segment order, over ``2π``."""
    n = curve.shape[0]
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        px, py = points[i, 0], points[i, 1]
        total = 0.0
        ax, ay = curve[n - 1, 0] - px, curve[n - 1, 1] - py
        for j in range(n):
            bx, by = curve[j, 0] - px, curve[j, 1] - py
            total += math.atan2(ax * by - ay * bx, ax * bx + ay * by)
            ax, ay = bx, by
        out[i] = total / (2.0 * math.pi)
    return out
