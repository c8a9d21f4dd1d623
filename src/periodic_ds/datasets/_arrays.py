"""Validation of the arrays the :mod:`periodic_ds.datasets` functions take (private).

Every failure raises :class:`~periodic_ds.errors.DemonstrationError` naming
the problem and, where it applies, the offending row.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import DemonstrationError


def _as_float_array(value: Any, what: str) -> np.ndarray:
    """Convert ``value`` to a float64 array or raise :class:`DemonstrationError`."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # ragged nested lists, exotic objects
        raise DemonstrationError(f"{what} could not be converted to an array: {exc}") from exc
    if arr.dtype.kind not in "iuf":
        raise DemonstrationError(
            f"{what} must be a real numeric array, got dtype {arr.dtype!s}"
        )
    return np.array(arr, dtype=np.float64, copy=True)


def _check_finite_rows(arr: np.ndarray, what: str) -> None:
    """Raise if a row of a 2-D array holds NaN or inf, naming the first bad row."""
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1)) if arr.ndim == 2 else np.flatnonzero(bad)
        kind = "NaN" if np.isnan(arr[bad]).any() else "inf"
        raise DemonstrationError(
            f"{what} contain {kind} values at row {rows[0]} "
            f"({rows.size} bad row{'s' if rows.size > 1 else ''} in total)"
        )


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


def _validate_times(times: Any, n: int) -> np.ndarray:
    t = _as_float_array(times, "times")
    if t.ndim != 1 or t.shape[0] != n:
        raise DemonstrationError(
            f"times must have shape ({n},) to match positions, got shape {t.shape}"
        )
    _check_finite_rows(t, "times")
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        reason = "duplicated timestamp" if steps[bad[0]] == 0 else "time goes backwards"
        raise DemonstrationError(
            f"times must be strictly increasing: times[{k}] = {t[k]!r} is not greater "
            f"than times[{k - 1}] = {t[k - 1]!r} ({reason} at row {k})"
        )
    return t


def _validate_dt(dt: Any) -> float:
    try:
        value = float(dt)
    except (TypeError, ValueError) as exc:
        raise DemonstrationError(f"dt must be a positive finite number, got {dt!r}") from exc
    if not np.isfinite(value) or value <= 0:
        raise DemonstrationError(f"dt must be a positive finite number, got {dt!r}")
    return value


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DemonstrationError(f"{what} must be a positive integer, got {value!r}")
    if value < 1:
        raise DemonstrationError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def _positions_2d(positions: Any) -> np.ndarray:
    """Positions as a finite float64 array of shape ``(n, d)``.

    ``positions`` is an array (a 1-D array is one coordinate, ``(n, 1)``) or
    an object with a ``positions`` attribute such as a
    :class:`~periodic_ds.datasets.Demonstration`.
    """
    if not isinstance(positions, np.ndarray) and hasattr(positions, "positions"):
        positions = positions.positions
    x = _as_float_array(positions, "positions")
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise DemonstrationError(f"positions must be a 2-D array, got shape {x.shape}")
    _check_finite_rows(x, "positions")
    return x
