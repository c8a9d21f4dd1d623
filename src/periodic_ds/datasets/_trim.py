"""The part of a recording that runs round the loop: :func:`loop_span` (batched NumPy and a k-d tree).

Real recordings start with an approach from a home pose, may end with the
tool moved away, and their tracked coordinates (height, say) drift from one
lap to the next.  Judged in the periodic plane, the pair of coordinates that
carries the loop, a sample is *on the loop* when the path comes back to it
about a lap earlier or later: some sample at least half a lap of path length
away lies within a tolerance of it in the plane, and within :data:`DRIFT_TOL`
of it in every tracked coordinate.  The lead-in is what comes before the
first sample from which the path stays on the loop; the tail, symmetrically,
what comes after the last.  docs/design.md, section 2.27, has the rule and
its thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DemonstrationError
from ..geometry import area_centroid
from ._arrays import _positions_2d
from ._laps import winding_turns

__all__ = ["CLOSURE_TOL", "DRIFT_TOL", "LoopSpan", "loop_span"]

#: A loop closes when it comes back within this fraction of the periodic pair's diagonal (the loop check's limit).
CLOSURE_TOL = 0.05

#: Tracked coordinates may differ by up to this fraction of the periodic pair's diagonal from one lap to the next.
DRIFT_TOL = 0.15

#: A lead-in ends (a tail starts) where at least this fraction of the next quarter lap is on the loop.
STAY_FRACTION = 0.7

#: The span's ends come back to the loop after a lap time within this fraction of the median one (or within three
#: robust standard deviations of the recording's lap times, if they vary more).
TIME_TOL = 0.05

#: A lead-in or tail shorter than this fraction of a lap is kept (it is the loop's own ragged end).
MIN_TRIM = 0.05


@dataclass(frozen=True)
class LoopSpan:
    """The on-loop part ``start … stop − 1`` of a recording, and why there is none.

    Attributes
    ----------
    start, stop : int
        Sample indices (``stop`` exclusive); ``0, 0`` when the recording has no loop.
    n : int
        Samples of the recording.
    closes : bool
        Whether a part that runs round the loop was found.
    reason : str
        Why not, as a predicate to follow the recording's name (``"does not …"``); empty when it closes.
    laps : float
        Laps the recording holds (before trimming), as estimated for the rule.
    spread : float
        Median lap-to-lap distance in the plane, fraction of the plane's diagonal.
    turns : float
        Turns of the path about the area centroid of its middle half
        (:func:`~periodic_ds.datasets.winding_turns`): a second count of its
        laps, which needs no return.
    drift : float
        95th percentile over the span of the lap-to-lap change of the tracked
        coordinates (largest coordinate), fraction of the plane's diagonal (0 without any);
        over the whole recording when that is what stops the span (then above ``drift_tol``).
    """

    start: int
    stop: int
    n: int
    closes: bool
    reason: str
    laps: float
    spread: float
    drift: float
    turns: float = float("nan")

    @property
    def lead_in(self) -> int:
        """Samples dropped before the loop."""
        return self.start if self.closes else 0

    @property
    def tail(self) -> int:
        """Samples dropped after the loop."""
        return self.n - self.stop if self.closes else 0


def _stay(ok: np.ndarray, window: int) -> np.ndarray:
    """``frac[i]``: the fraction of ``ok[i : i + window]`` that is True (clipped at the end)."""
    csum = np.concatenate(([0.0], np.cumsum(ok)))
    i = np.arange(ok.size)
    j = np.minimum(i + window, ok.size)
    return (csum[j] - csum[i]) / np.maximum(j - i, 1)


def _lap_length(p: np.ndarray, arc: np.ndarray, radius: float) -> float:
    """The path length of one lap: the median, over the samples that return, of the path length to the first return.

    A return of sample ``i`` is a sample within ``radius`` in the plane and at
    least ``9 radius`` of path length away (past its own stroke); 0 when none
    returns.  Needs no period or centre, so a lead-in does not bias it.
    """
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray").reshape(-1, 2)
    sep = np.abs(arc[pairs[:, 0]] - arc[pairs[:, 1]])
    far = sep >= 9 * radius
    first = np.full(len(p), np.inf)
    for u in (pairs[far, 0], pairs[far, 1]):
        np.minimum.at(first, u, sep[far])
    first = first[np.isfinite(first)]
    return float(np.median(first)) if first.size else 0.0


def loop_span(positions: Any, *, tol: float = CLOSURE_TOL, drift_tol: float = DRIFT_TOL,
              max_points: int = 2000) -> LoopSpan:
    """Where a recording runs round its loop: the part without its off-loop lead-in and tail.

    Parameters
    ----------
    positions : array_like (n, D) or Demonstration
        In a frame whose first two coordinates are the periodic pair; the
        others are tracked coordinates.
    tol : float, default 0.05
        The closure tolerance, a fraction of the plane's diagonal (see Notes).
    drift_tol : float, default 0.15
        A return counts only where every tracked coordinate is within
        ``drift_tol`` times the plane's diagonal of the sample's.
    max_points : int, default 2000
        Longer recordings are subsampled evenly for the search.

    Returns
    -------
    LoopSpan

    Notes
    -----
    Rule (``diag``: the plane diagonal of the span, found in two passes):

    1. the path length ``Λ`` of a lap: the median over the samples of the path
       length to their first return (a sample within ``tol · diag`` in the plane
       and ``9 tol · diag`` or more along the path), so that neither a period
       nor a centre is needed; the recording holds ``L = (path length) / Λ`` laps;
    2. ``e_i``: the plane distance from sample ``i`` to the nearest sample at
       least ``Λ / 2`` of path length away whose tracked coordinates are within
       ``drift_tol · diag`` (searched within ``3 tol · diag``);
    3. the spread ``m`` is the median of ``e``; a sample is on the loop when
       ``e_i ≤ θ = clip(4 m, tol, 3 tol) · diag``;
    4. the span starts at the first sample with ``e_i ≤ tol · diag`` from
       which at least 70 % of the next quarter lap is on the loop, and ends at
       the last such sample counted backwards;
    5. where that leaves a lead-in (or a tail), the span's end moves on to the
       first such sample whose next-lap return (within ``tol · diag``, least far
       along the path) comes after the median lap time, within 5 % of it or,
       where the laps are that uneven, three robust standard deviations
       (1.4826 MAD) of the return times: a slow arrival at the loop comes back
       later than a lap;
    6. a lead-in or tail shorter than 5 % of a lap is kept;
    7. it closes when it holds at least 0.8 laps and at least 70 % of it has
       ``e_i ≤ 2 tol · diag`` (its laps meet).
    """
    x = _positions_2d(positions)
    n = len(x)
    if x.shape[1] < 2:
        raise DemonstrationError(f"loop_span needs at least 2 coordinates, got {x.shape[1]}")
    if not (0 < tol < 1 and drift_tol > 0):
        raise DemonstrationError(f"tol must be in (0, 1) and drift_tol positive, got {tol!r}, {drift_tol!r}")
    stride = max(1, int(np.ceil(n / int(max_points))))
    idx = np.arange(0, n, stride)
    p, z = x[idx, :2], x[idx, 2:]
    m = len(p)
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))))
    diag = float(np.linalg.norm(np.ptp(p, axis=0)))
    lap_arc = _lap_length(p, arc, tol * diag)
    laps = arc[-1] / lap_arc if lap_arc else 0.0

    middle = p[m // 4: m - m // 4]  # inside the loop, where a lead-in may pull the whole path's centroid out of it
    turns = winding_turns(p, area_centroid(middle)) if len(middle) > 2 else 0.0

    def none(reason, spread=float("nan"), drift=0.0):
        return LoopSpan(0, 0, n, False, reason, float(laps), float(spread), float(drift), float(turns))

    if not lap_arc:
        return none(f"does not come back to itself in its periodic plane: no sample returns within {100 * tol:g}% of "
                    f"its size after moving {900 * tol:g}% of it along its path")
    window = max(1, int(round(m / laps / 4)))

    def returns(diag):
        """For a plane diagonal ``diag``: ``e`` (returns within the drift bound), ``e_plane`` (any return), each
        sample's smallest tracked change to a return within ``tol · diag``, and the samples to its next-lap return
        (the one within ``tol · diag`` and the drift bound that is least far along the path)."""
        pairs = cKDTree(p).query_pairs(3 * tol * diag, output_type="ndarray").reshape(-1, 2)
        sep = np.abs(arc[pairs[:, 0]] - arc[pairs[:, 1]])
        far = sep >= 0.5 * lap_arc
        i, j, sep = pairs[far, 0], pairs[far, 1], sep[far]
        d = np.linalg.norm(p[i] - p[j], axis=1)
        dz = np.abs(z[i] - z[j]).max(axis=1) if z.shape[1] else np.zeros(len(i))
        near, close = dz <= drift_tol * diag, d <= tol * diag
        e, e_plane, change = np.full(m, np.inf), np.full(m, np.inf), np.full(m, np.inf)
        lag = np.full(m, np.nan)
        both = near & close
        for u in (i, j):
            np.minimum.at(e, u[near], d[near])
            np.minimum.at(e_plane, u, d)
            np.minimum.at(change, u[close], dz[close])
        u, v, s_ = np.r_[i[both], j[both]], np.r_[j[both], i[both]], np.r_[sep[both], sep[both]]
        order = np.lexsort((s_, u))  # by sample, then by path length: the first of each sample is its next lap
        first = order[np.r_[True, np.diff(u[order]) != 0]] if order.size else order
        lag[u[first]] = np.abs(u[first] - v[first])
        return e, e_plane, change, lag

    def find(e, diag, lag=None):
        """The span ``(a, b)`` (inclusive, subsample indices) the rule gives for returns ``e``, and the spread."""
        spread = float(np.median(e)) / diag
        theta = float(np.clip(4 * spread, tol, 3 * tol)) * diag if np.isfinite(spread) else tol * diag
        on = e <= theta
        ends = e <= tol * diag
        start = ends & (_stay(on, window) >= STAY_FRACTION)
        end = ends & (_stay(on[::-1], window)[::-1] >= STAY_FRACTION)
        if not start.any() or not end.any():
            return None, spread
        a, b = int(np.argmax(start)), int(m - 1 - np.argmax(end[::-1]))
        short = MIN_TRIM * m / laps  # fewer samples than this are no lead-in or tail, but the loop's own ends
        timely = np.ones(m, bool)
        if lag is not None and np.isfinite(lag).any():  # a lead-in's slow arrival comes back after more than a lap
            lap = np.nanmedian(lag)
            spread_t = 3 * 1.4826 * np.nanmedian(np.abs(lag - lap))  # the laps' own unevenness (3 robust sigmas)
            timely = np.abs(lag - lap) <= max(TIME_TOL * lap, spread_t)
        if a >= short and (start & timely)[a:].any():
            a += int(np.argmax((start & timely)[a:]))
        if m - 1 - b >= short and (end & timely)[:b + 1].any():
            b = int(np.flatnonzero((end & timely)[:b + 1])[-1])
        a, b = (0 if a < short else a), (m - 1 if m - 1 - b < short else b)
        return ((a, b) if b > a else None), spread

    e, e_plane, change, lag = returns(diag)
    found, spread = find(e, diag, lag)
    if found is not None:  # again, against the span's own diagonal (a lead-in widens the first)
        diag = float(np.linalg.norm(np.ptp(p[found[0]:found[1] + 1], axis=0)))
        e, e_plane, change, lag = returns(diag)
        found, spread = find(e, diag, lag)
    if found is not None:
        a, b = found
        changes = change[a:b + 1][np.isfinite(change[a:b + 1])]
        drift = float(np.percentile(changes, 95)) / diag if changes.size else 0.0
        meet = float(np.mean(e[a:b + 1] <= 2 * tol * diag))
        if meet < STAY_FRACTION:
            return none(f"has laps that do not meet: in its periodic plane only {100 * meet:.0f}% of it comes back "
                        f"within {200 * tol:g}% of its size of itself a lap later (at least {100 * STAY_FRACTION:g}% "
                        "must)", spread, drift)
        if arc[b] - arc[a] < 0.8 * lap_arc:
            return none(f"repeats itself for only {(arc[b] - arc[a]) / lap_arc:.2f} laps, less than one", spread, drift)
        stop = n if b == m - 1 else int(idx[b]) + 1  # the last subsample stands for the samples after it
        return LoopSpan(int(idx[a]), stop, n, True, "", float(laps), spread, drift, float(turns))
    if z.shape[1] and find(e_plane, diag)[0] is not None:
        worst = change[np.isfinite(change)]
        drift = float(np.percentile(worst, 95)) / diag if worst.size else float("inf")
        amount = f"up to {100 * drift:.0f}%" if worst.size else "more"
        return none(f"has tracked coordinates that change by {amount} of the loop's size from one lap to the next, "
                    f"more than the {100 * drift_tol:g}% they may drift (laps drawn at different heights?)", spread,
                    drift)
    typical = float(np.median(e_plane)) / diag
    how = f"{100 * typical:.0f}%" if np.isfinite(typical) else f"more than {300 * tol:.0f}%"
    return none(f"does not come back to itself a lap later: in its periodic plane a lap passes {how} of its size "
                f"from the next (median; limit {100 * tol:g}%)", spread)
