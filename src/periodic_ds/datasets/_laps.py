"""Laps of a looping demonstration, and the most typical one (batched NumPy).

A recording of a periodic skill holds several laps, and they differ from
each other (in 3-D, e.g. in height at the same place of the curve).
:func:`split_laps` cuts a recording into whole laps and :func:`medoid_lap`
picks the lap closest to all the others, the one a model with a
single-valued reference should reproduce (see ``PeriodicDS(laps=...)``).
:meth:`Demonstration.laps <periodic_ds.datasets.Demonstration.laps>` and the
fit cut with the same default, ``anchor="consistent"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DemonstrationError
from ..geometry import point_to_curve_distance
from ._arrays import _positions_2d
from ._period import estimate_period

__all__ = ["split_laps", "medoid_lap"]


def split_laps(positions: Any, *, period: int | None = None, anchor: int | str = "consistent",
               window: float = 0.25, tol: float = 0.1) -> list[slice]:
    """Cut a looping trajectory into whole laps that each close on themselves.

    A lap runs from one return of the trajectory to the *anchor* sample to the
    next: the cut after a cut at ``t`` is the sample nearest the anchor within
    ``t + period ± window·period``, so laps of different durations each
    close on themselves (cuts at plain multiples of the period would not).
    Laps drawn side by side do not pass through the same points, so a lap
    ends a little beside its own start; ``anchor="consistent"`` (the default)
    cuts where the laps lie closest together, which makes that step
    smallest.  Samples before the first cut and a partial lap at the end are
    left out.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
    period : int, optional
        Samples per lap, roughly; estimated with
        :func:`~periodic_ds.datasets.estimate_period` when omitted.
    anchor : int or "consistent", default "consistent"
        Index of the sample the laps start at, or "consistent": the sample of
        the first period nearest to the trajectory's other laps (samples at
        least half a period away in time).
    window : float, default 0.25
        Half-width of the search for the next return, as a fraction of
        ``period``.
    tol : float, default 0.1
        A return farther than ``tol`` times the bounding-box diagonal from the
        anchor ends the cutting (the trajectory has stopped repeating).

    Returns
    -------
    list of slice
        One slice per whole lap, in order; lap ``k`` ends one sample before
        lap ``k + 1`` starts.  Empty when no period is found (the trajectory
        does not repeat, or holds less than 1.25 laps).
    """
    x = _positions_2d(positions)
    if period is None:
        period = estimate_period(x)
        if period is None:
            return []
    if isinstance(period, (bool, np.bool_)) or not isinstance(period, (int, np.integer)) or period < 2:
        raise DemonstrationError(f"period must be an integer of at least 2 samples, got {period!r}")
    period, n = int(period), len(x)
    half = max(1, int(window * period))
    if isinstance(anchor, str):
        if anchor != "consistent":
            raise DemonstrationError(f"anchor must be a sample index or 'consistent', got {anchor!r}")
        anchor = _consistent_anchor(x, period)
    if isinstance(anchor, (bool, np.bool_)) or not isinstance(anchor, (int, np.integer)) or not 0 <= anchor < n:
        raise DemonstrationError(f"anchor must be a sample index in [0, {n}), got {anchor!r}")
    first = int(anchor)
    dist = np.linalg.norm(x - x[first], axis=-1)
    limit = tol * float(np.linalg.norm(np.ptp(x[: period + 1], axis=0)))  # the first lap's size: drift inflates all
    step = float(np.median(np.linalg.norm(np.diff(x, axis=0), axis=-1))) if n > 1 else 0.0
    cuts = [first]
    while True:
        lo, hi = cuts[-1] + period - half, cuts[-1] + period + half + 1
        if lo >= n - 1:
            break
        j = lo + int(np.argmin(dist[lo:min(hi, n)]))
        if hi > n and j == n - 1:  # still approaching the anchor where the recording ends
            if dist[j] <= 1.5 * step:  # ... one step short of it: the recording ends with a whole lap
                cuts.append(n)
            break
        if dist[j] > limit:  # the trajectory no longer comes back
            break
        cuts.append(j)
    return [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


def _consistent_anchor(x: np.ndarray, period: int) -> int:
    """The sample of the first period nearest to a sample at least ``period / 2`` away in time."""
    m = min(period, len(x))
    k = min(len(x), 4 * max(1, period // 8) + 8)  # enough neighbours to get past the sample's own stroke
    dist, idx = cKDTree(x).query(x[:m], k=k)
    far = np.abs(idx - np.arange(m)[:, None]) >= period / 2
    gap = np.where(far, dist, np.inf).min(axis=1)
    return int(np.argmin(gap)) if np.isfinite(gap).any() else 0


def medoid_lap(laps: Sequence[Any], max_others: int = 40) -> tuple[int, np.ndarray]:
    """The lap closest, on average, to all the other laps.

    The distance of lap ``i`` to lap ``j`` is the mean distance of ``i``'s
    samples to the polyline of ``j``
    (:func:`~periodic_ds.geometry.point_to_curve_distance`), in all
    coordinates; lap ``i``'s cost is its mean over ``j ≠ i``.  Unlike a
    pointwise average of laps, the medoid is a demonstrated motion, and unlike
    a median it needs no alignment of the laps' phases.  With more than
    ``max_others`` laps, each lap's cost is its mean distance to
    ``max_others`` laps evenly spaced through the recording (the cost of all
    pairs grows as the square of the laps: hours for the 5000 laps of a
    10⁶-sample recording).

    Parameters
    ----------
    laps : sequence of array_like, each of shape (n_k, d)
        At least one lap; all with the same ``d``.
    max_others : int
        Most laps each lap is compared with.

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
        others = np.unique(np.linspace(0, k - 1, min(k, max(2, int(max_others)))).round().astype(int))
        dist = np.array([[point_to_curve_distance(a, arrs[j]).mean() if i != j else 0.0 for j in others]
                         for i, a in enumerate(arrs)])
        cost = dist.sum(1) / (len(others) - np.isin(np.arange(k), others))
    return int(np.argmin(cost)), cost
