"""The period of a looping trajectory: one family of estimators.

* :func:`estimate_period` -- the core estimator: the period of a sampled
  curve in **samples** (an integer), or None when it does not repeat.
* :func:`estimate_period_seconds` -- the same period in **seconds**, refined
  to a fraction of a sample (``estimate_loop_period`` here and in
  :mod:`periodic_ds.metrics` is this function under its older name).
* :func:`demonstration_period` -- the period (s) of a demonstration set and
  whether it was measured: a given lap, else :func:`estimate_period`, else
  one turn of path length at the median speed.  The fit uses this rule.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DemonstrationError
from ..geometry import turns
from ._arrays import _positions_2d, _validate_dt

__all__ = ["estimate_period", "estimate_period_seconds", "estimate_loop_period", "demonstration_period"]


def _normalised_lag_msd(y: np.ndarray) -> np.ndarray:
    """Mean squared lag difference, normalised to about 1 for unrelated samples.

    ``r[L] = mean_t |y[t+L] - y[t]|^2 / (2 mean_t |y[t] - mean(y)|^2)`` for
    ``L = 0 .. m-1``, computed with an FFT correlation (O(m log m)).
    """
    y = y - y.mean(axis=0)
    m = y.shape[0]
    nfft = 1 << int(np.ceil(np.log2(2 * m)))
    spec = np.fft.rfft(y, nfft, axis=0)
    corr = np.fft.irfft(spec * np.conj(spec), nfft, axis=0)[:m].sum(axis=1)
    sq = np.einsum("ij,ij->i", y, y)
    csum = np.concatenate(([0.0], np.cumsum(sq)))
    lags = np.arange(m)
    head = csum[m - lags]  # sum_{t < m-L} |y_t|^2
    tail = csum[m] - csum[lags]  # sum_{t >= L} |y_t|^2
    msd = (head + tail - 2.0 * corr) / (m - lags)
    scale = 2.0 * sq.mean()
    return msd / scale if scale > 0 else np.full(m, np.inf)


def estimate_period(
    positions: Any, *, start: int = 0, max_fraction: float = 0.8
) -> int | None:
    """Estimate the period (in samples) of a looping trajectory.

    Rule: on ``y = positions[start:]`` compute the normalised mean
    squared lag difference ``r(L) = mean |y[t+L] - y[t]|^2 / (2 var(y))``,
    which is 0 for an exact repeat and about 1 for unrelated samples. After
    ``r`` first exceeds 0.5 (the motion has moved away), the lags with
    ``r < 0.3`` form runs; the period is the minimiser of the first run (the
    fundamental period, not one of its multiples, which can score lower when
    loops drift). Lags are searched up to
    ``max_fraction`` of ``len(y)``, so ``y`` must hold at least
    ``1 / max_fraction`` (default 1.25) periods.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        The trajectory.
    start : int, default 0
        First sample used; :func:`approach_length` uses ``n // 2`` to leave
        out the approach segment of robot recordings.
    max_fraction : float, default 0.8
        Largest lag searched, as a fraction of ``n - start``.

    Returns
    -------
    int or None
        The period in samples, or None when no repeating pattern is found.
    """
    x = _positions_2d(positions)
    y = x[int(start) :]
    m = y.shape[0]
    if m < 8:
        return None
    r = _normalised_lag_msd(y)
    lag_max = max(2, int(max_fraction * m))
    above = np.flatnonzero(r[:lag_max] > 0.5)
    if above.size == 0:
        return None
    low = r < 0.3
    low[: above[0]] = False
    low[lag_max:] = False
    idx = np.flatnonzero(low)
    if idx.size == 0:
        return None
    first_run = idx[: int(np.argmax(np.diff(np.append(idx, idx[-1] + 2)) > 1)) + 1]
    return int(first_run[np.argmin(r[first_run])])


def _lag_msd(y: np.ndarray, lags: Sequence[int]) -> np.ndarray:
    """``e(L) = mean_t |y[t+L] - y[t]|^2`` for each lag ``0 < L < len(y)``."""
    return np.array([np.mean(np.sum((y[L:] - y[:-L]) ** 2, axis=1)) for L in lags])


def _refine_period(y: np.ndarray, lag: int) -> float:
    """Sub-sample period: the vertex of the parabola through ``e(L-1), e(L), e(L+1)``.

    With ``e(L) = mean_t ||y[t+L] - y[t]||^2``::

        L* = L + clip( (e(L-1) - e(L+1)) / (2 (e(L-1) - 2 e(L) + e(L+1))), -1/2, 1/2 )

    ``L`` itself is returned when the parabola is not convex or ``L`` has no
    neighbour on both sides (``L < 2`` or ``L + 1 >= n``).  For a lag from
    :func:`estimate_period` (a local minimum of ``e``) the vertex lies within
    half a sample, so the clip only acts on other lags.

    ``y`` is a validated ``(n, d)`` array; returns the period in samples.
    """
    lag = int(lag)
    if lag < 2 or lag + 1 >= len(y):
        return float(lag)
    em, e0, ep = _lag_msd(y, (lag - 1, lag, lag + 1))
    curv = em - 2.0 * e0 + ep
    if not curv > 0:
        return float(lag)
    return float(lag + np.clip(0.5 * (em - ep) / curv, -0.5, 0.5))


def _autocorrelation_period(y: Any, max_fraction: float = 0.8, threshold: float = 0.5) -> int | None:
    """Fallback period (samples): the first autocorrelation peak after its first zero crossing.

    ``rho(L) = [sum_t y~_t . y~_{t+L} / (n - L)] / [sum_t |y~_t|^2 / n]`` with
    ``y~ = y - mean(y)`` (unbiased, FFT-computed, summed over coordinates).
    After ``rho`` first drops below 0, the lags up to ``max_fraction * n``
    with ``rho > threshold`` form runs; the period is the lag of the largest
    ``rho`` in the first run (the fundamental, not a multiple).  None when
    there is no such lag.
    """
    yc = _positions_2d(y)
    yc = yc - yc.mean(axis=0)
    n = yc.shape[0]
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    spec = np.fft.rfft(yc, nfft, axis=0)
    acf = np.fft.irfft(spec * np.conj(spec), nfft, axis=0)[:n].sum(axis=1)
    if not acf[0] > 0:
        return None
    rho = (acf / (n - np.arange(n))) / (acf[0] / n)
    lag_max = int(max_fraction * n)
    neg = np.flatnonzero(rho[:lag_max] < 0)
    if neg.size == 0:
        return None
    high = np.flatnonzero(rho[neg[0]:lag_max] > threshold) + neg[0]
    if high.size == 0:
        return None
    run = high[: int(np.argmax(np.diff(np.append(high, high[-1] + 2)) > 1)) + 1]
    return int(run[np.argmax(rho[run])])


def estimate_period_seconds(positions: Any, dt: float | None = None, *, start: int = 0,
                            fallback: bool = False) -> float:
    """Period in seconds of a looping trajectory, refined to a fraction of a sample.

    ``T = dt * L*`` with ``y = positions[start:]`` and ``L``
    from :func:`estimate_period`, refined to the vertex of the parabola
    through ``e(L-1), e(L), e(L+1)``, ``e(L) = mean_t ||y[t+L] - y[t]||^2``::

        L* = L + clip( (e(L-1) - e(L+1)) / (2 (e(L-1) - 2 e(L) + e(L+1))), -1/2, 1/2 )

    (``L`` itself when the parabola is not convex or ``L`` lacks a neighbour).

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        Should hold at least 1.25 periods after ``start``; for a rollout, pass
        its settled part (e.g. ``metrics.tail(rollout, 0.5)``).
    dt : float, optional
        Sample step (s); default the ``dt`` of a Demonstration.
    start : int, default 0
        First sample used.
    fallback : bool, default False
        When :func:`estimate_period` finds no repeat, try the first
        autocorrelation peak after its first zero crossing.

    Returns
    -------
    float
        The period in seconds, ``nan`` when no repeating pattern is found.
    """
    if dt is None:
        if not hasattr(positions, "dt"):
            raise DemonstrationError("dt is required unless positions is a Demonstration")
        dt = positions.dt
    dt = _validate_dt(dt)
    y = _positions_2d(positions)[int(start):]
    lag = estimate_period(y)
    if lag is None and fallback and len(y) >= 8:
        lag = _autocorrelation_period(y)
    if lag is None:
        return float("nan")
    return _refine_period(y, lag) * dt


#: The name :mod:`periodic_ds.metrics` gave :func:`estimate_period_seconds`.
estimate_loop_period = estimate_period_seconds


def demonstration_period(positions: Any, dt: float, *, lap: tuple[int, int] | None = None,
                         plane: Any = None) -> tuple[float, bool]:
    """Period (s) of a demonstration set, and whether it was measured.

    The rule, on the first demonstration ``x = positions[0]``:

    1. ``lap = (start, stop)`` given (the sample indices of one whole lap):
       ``((stop - start) * dt, True)``;
    2. else ``n = estimate_period(x)`` when it finds a repeat:
       ``(n * dt, True)``;
    3. else the duration of one turn at the median speed, ``measured=False``::

           s_k = ||x_{k+1} - x_k||,   T = sum_k s_k / max(median(s) / dt, 1e-12) / max(w, 1)

       with ``w = |winding number of the plane curve about its area centroid|``
       (:func:`periodic_ds.geometry.turns`).

    Parameters
    ----------
    positions : sequence of array_like, each of shape (n_k, D)
        The demonstrations' positions (only the first is used).  A single
        ``(n, D)`` array or Demonstration is taken as a one-element list.
    dt : float
        Sample step (s).
    lap : (int, int), optional
        ``(start, stop)``, ``stop > start``: the samples of one whole lap.
    plane : array_like, shape (n_0, 2), optional
        The first demonstration's periodic pair, for the number of turns in
        step 3; default ``positions[0][:, :2]``.

    Returns
    -------
    period : float
        Seconds.
    measured : bool
        False when the period comes from the path length (step 3).
    """
    dt = _validate_dt(dt)
    if lap is not None:
        try:
            start, stop = (int(i) for i in lap)
        except (TypeError, ValueError) as exc:
            raise DemonstrationError(f"lap must be a (start, stop) pair of sample indices, got {lap!r}") from exc
        if stop <= start:
            raise DemonstrationError(f"lap must have stop > start, got {lap!r}")
        return float((stop - start) * dt), True
    if isinstance(positions, np.ndarray) or hasattr(positions, "positions"):
        positions = [positions]
    if len(positions) == 0:
        raise DemonstrationError("demonstration_period needs at least one demonstration")
    first = _positions_2d(positions[0])
    n = estimate_period(first)
    if n is not None:
        return float(n * dt), True
    p = first[:, :2] if plane is None else _positions_2d(plane)
    if p.shape != (len(first), 2):
        raise DemonstrationError(f"plane must have shape ({len(first)}, 2), got {p.shape}")
    seg = np.linalg.norm(np.diff(first, axis=0), axis=-1)
    return float(seg.sum() / max(np.median(seg) / dt, 1e-12) / max(turns(p), 1.0)), False
