"""Can a demonstration be encoded as a loop?  Checks before fitting (batched NumPy).

:class:`~periodic_ds.PeriodicDS` encodes a skill as the level set ``V = c``
of a radial energy: a *simple closed* planar curve around a centre.  A
:class:`~periodic_ds.datasets.Demonstration` can be valid data and still not
be such a curve:

* it does not come back to its start (an open stroke, or a recording that
  begins with an approach from a home pose);
* it is (nearly) a straight line, drawn once or back and forth: it encloses no
  area;
* it crosses itself (a figure eight): a level set of a continuous function
  cannot, so the fit would silently draw another shape (e.g. one lobe run
  backwards).

:func:`loop_problems` lists what is wrong (empty list: fine);
:func:`check_loop` raises :class:`DemonstrationError` with all of it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import DemonstrationError
from ._arrays import _positions_2d
from ._demonstration import closure_error
from ._period import estimate_period

__all__ = ["loop_problems", "check_loop", "self_intersections"]


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def self_intersections(curve: Any, *, closed: bool = True, min_lobe_area: float = 0.005,
                       max_points: int = 600) -> np.ndarray:
    """Points where a planar polyline crosses (or touches) itself, enclosing a real lobe.

    All pairs of segments are tested at once (``O(m²)`` memory with ``m ≤
    max_points`` after even subsampling).  A crossing splits the curve into
    two loops; it counts only when both enclose at least ``min_lobe_area``
    times the squared bounding-box diagonal.  So the thin sliver where a
    hand-drawn loop overshoots its start, or a jitter in the stroke, does not
    count, while both lobes of a figure eight do.

    Parameters
    ----------
    curve : array_like, shape (n, 2)
    closed : bool, default True
        Add the segment from the last point back to the first.
    min_lobe_area : float, default 0.005
    max_points : int, default 600
        Longer curves are subsampled evenly first.

    Returns
    -------
    ndarray of shape (k, 2)
        The crossing points.
    """
    x = _positions_2d(curve)
    if x.shape[1] != 2:
        raise DemonstrationError(f"self_intersections needs planar points (n, 2), got shape {x.shape}")
    if len(x) > max_points:
        x = x[np.linspace(0, len(x) - 1, max_points).round().astype(int)]
    a = x if closed else x[:-1]
    b = np.roll(x, -1, axis=0) if closed else x[1:]
    m = len(a)
    diag2 = float(np.sum(np.ptp(x, axis=0) ** 2))
    if m < 4 or diag2 == 0:
        return np.zeros((0, 2))
    i, j = np.triu_indices(m, k=2)
    r, s = b[i] - a[i], b[j] - a[j]
    den = _cross(r, s)
    ok = np.abs(den) > 1e-300
    den = np.where(ok, den, 1.0)
    w = a[j] - a[i]
    t = _cross(w, s) / den
    u = _cross(w, r) / den
    e = 1e-9  # a crossing exactly at a sample counts once (segment starting there), whatever the rounding
    hit = ok & (t >= -e) & (t < 1 - e) & (u >= -e) & (u < 1 - e)
    i, j, t = i[hit], j[hit], t[hit]
    X = a[i] + t[:, None] * r[hit]
    # twice the signed area of the lobe X -> a[i+1] -> ... -> a[j] -> X, by cumulative shoelace sums
    c = np.concatenate([[0.0], np.cumsum(_cross(a, b))])
    lobe = _cross(X, a[(i + 1) % m]) + (c[j] - c[i + 1]) + _cross(a[j], X)
    rest = c[m] - lobe if closed else lobe  # open curves: only the lobe between the two segments
    real = np.minimum(np.abs(lobe), np.abs(rest)) >= 2 * min_lobe_area * diag2
    X = X[real]
    if len(X) > 1:  # the same crossing seen by the segments on both sides of a sample
        key = np.round(X / (1e-6 * np.sqrt(diag2))).astype(np.int64)
        X = X[np.sort(np.unique(key, axis=0, return_index=True)[1])]
    return X


def _one_turn(p: np.ndarray) -> np.ndarray:
    """One lap of a looping trajectory: a period if one is found, else one turn about the mean."""
    period = estimate_period(p)
    if period is not None and period >= 8:
        return p[:period]
    d = p - p.mean(0)
    ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    done = np.flatnonzero(np.abs(ang - ang[0]) >= 2 * np.pi)
    return p[: done[0]] if done.size and done[0] >= 8 else p


def loop_problems(positions: Any, *, closure_tol: float = 0.05, flat_tol: float = 0.02,
                  min_lobe_area: float = 0.005) -> list:
    """Why a demonstration cannot be encoded as a simple closed loop (empty list: it can).

    Rules (``diag`` is the bounding-box diagonal):

    1. *closes*: :func:`~periodic_ds.datasets.closure_error` ``≤ closure_tol``
       (after leaving its start, the motion comes back within
       ``closure_tol · diag``);
    2. *encloses an area*: the smaller principal standard deviation of the
       positions is at least ``flat_tol`` times the larger (a straight line,
       drawn once or back and forth, has 0);
    3. *simple* (tested only when 1-2 hold): one lap (a period from
       :func:`~periodic_ds.datasets.estimate_period`, else one turn about the
       mean), closed, does not cross itself into two lobes of at least
       ``min_lobe_area · diag²`` each (:func:`self_intersections`).

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        Rules 2-3 apply to the first two coordinates.
    closure_tol, flat_tol, min_lobe_area : float

    Returns
    -------
    list of str
        One sentence per problem.
    """
    x = _positions_2d(positions)
    problems = []
    close = closure_error(x)
    if not close <= closure_tol:
        problems.append(
            f"does not close into a loop: after leaving its start it comes back no nearer than "
            f"{100 * close:.0f}% of its size (limit {100 * closure_tol:g}%); if the recording begins with "
            "an approach from a home position, drop it first (Demonstration.trim_approach())")
    if x.shape[1] < 2:
        return problems
    p = x[:, :2]
    c = p - p.mean(0)
    sv = np.linalg.svd(c[:: max(1, len(c) // 20000)], compute_uv=False) if len(c) > 1 else np.zeros(2)
    ratio = float(sv[1] / sv[0]) if sv[0] > 0 else 0.0
    if ratio < flat_tol:
        problems.append(
            f"is (nearly) a straight line: its width across its main direction is {100 * ratio:.2g}% of its "
            f"length along it (limit {100 * flat_tol:g}%), so it encloses no area to turn around")
        return problems  # a line's crossings are meaningless
    if problems:
        return problems  # an open stroke has no lap to test for crossings
    hits = self_intersections(_one_turn(p), closed=True, min_lobe_area=min_lobe_area)
    if len(hits):
        where = ", ".join(f"({h[0]:.3g}, {h[1]:.3g})" for h in hits[:3])
        problems.append(
            f"crosses itself ({len(hits)} crossing{'s' if len(hits) > 1 else ''} in one lap, at {where}), "
            "e.g. a figure eight: the loop must be a simple closed curve (the level set V = c of the energy "
            "cannot cross itself)")
    return problems


def check_loop(positions: Any, *, name: str | None = None, **kwargs) -> None:
    """Raise :class:`DemonstrationError` if a demonstration is not a simple closed loop.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
    name : str, optional
        Used in the message (default: the Demonstration's name).
    **kwargs
        Tolerances of :func:`loop_problems`.

    Raises
    ------
    DemonstrationError
        Listing every problem found by :func:`loop_problems`.
    """
    problems = loop_problems(positions, **kwargs)
    if problems:
        label = name or getattr(positions, "name", None)
        label = f"demonstration {label!r}" if label else "the demonstration"
        raise DemonstrationError(f"{label} cannot be encoded as a periodic loop: it " + "; it ".join(problems))
