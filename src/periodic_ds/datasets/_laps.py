"""Laps of a looping demonstration, and the most typical one (batched NumPy).

A recording of a periodic skill holds several laps, and they differ: on the
robot's "U" and "T" the height of one lap differs from another's by up to
35 mm at the same place of the letter.  :func:`split_laps` cuts a recording
into whole periods and :func:`medoid_lap` picks the lap closest to all the
others, the one a model with a single-valued reference should reproduce (see
``PeriodicDS(laps=...)``).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..geometry import point_to_curve_distance
from ._demonstration import DemonstrationError, _positions_2d, estimate_period

__all__ = ["split_laps", "medoid_lap"]


def split_laps(positions: Any, *, period: int | None = None) -> list[slice]:
    """Cut a looping trajectory into whole laps of one period each.

    Lap ``k`` is ``positions[k * period:(k + 1) * period]``; a partial lap at
    the end is left out.  A lap starts wherever the recording does (not at a
    particular point of the shape), which is all a closed loop needs.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
    period : int, optional
        Samples per lap; estimated with
        :func:`~periodic_ds.datasets.estimate_period` when omitted.

    Returns
    -------
    list of slice
        One slice per whole lap, in order; empty when no period is found (the
        trajectory does not repeat, or holds less than 1.25 laps).
    """
    x = _positions_2d(positions)
    if period is None:
        period = estimate_period(x)
        if period is None:
            return []
    if isinstance(period, (bool, np.bool_)) or not isinstance(period, (int, np.integer)) or period < 2:
        raise DemonstrationError(f"period must be an integer of at least 2 samples, got {period!r}")
    period = int(period)
    return [slice(k, k + period) for k in range(0, len(x) - period + 1, period)]


def medoid_lap(laps: Sequence[Any]) -> tuple[int, np.ndarray]:
    """The lap closest, on average, to all the other laps.

    The distance of lap ``i`` to lap ``j`` is the mean distance of ``i``'s
    samples to the polyline of ``j``
    (:func:`~periodic_ds.geometry.point_to_curve_distance`), in all
    coordinates; lap ``i``'s cost is its mean over ``j ≠ i``.  Unlike a
    pointwise average of laps, the medoid is a demonstrated motion, and unlike
    a median it needs no alignment of the laps' phases.

    Parameters
    ----------
    laps : sequence of array_like, each of shape (n_k, d)
        At least one lap; all with the same ``d``.

    Returns
    -------
    index : int
        Position of the medoid in ``laps`` (the first one on ties).
    cost : ndarray of shape (len(laps),)
        Each lap's mean distance to the others (zeros for a single lap).
    """
    arrs = [_positions_2d(lap) for lap in laps]
    if not arrs:
        raise DemonstrationError("medoid_lap needs at least one lap")
    if len({a.shape[1] for a in arrs}) != 1:
        raise DemonstrationError(f"laps have different dimensions: {sorted({a.shape[1] for a in arrs})}")
    k = len(arrs)
    cost = np.zeros(k)
    if k > 1:
        dist = np.array([[point_to_curve_distance(a, b).mean() if a is not b else 0.0 for b in arrs]
                         for a in arrs])
        cost = dist.sum(1) / (k - 1)
    return int(np.argmin(cost)), cost
