"""Missing samples and velocity estimates of a demonstration (private).

* :func:`resolve_nan` -- what to do with NaN rows: refuse them (naming the
  rows and the option that accepts them), drop them, or interpolate them in
  time.
* :func:`estimate_velocity` -- velocities from sampled positions: second-order
  finite differences, or a Savitzky-Golay derivative that survives
  measurement noise.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import savgol_filter

from ..errors import DemonstrationError

__all__ = ["NAN_MODES", "VELOCITY_METHODS", "SAVGOL_POLYORDER", "SAVGOL_SECONDS", "resolve_nan",
           "SAVGOL_MIN_WINDOW", "estimate_velocity", "rows_text"]

#: Accepted values of the ``nan=`` option.
NAN_MODES = ("raise", "drop", "interpolate")
#: Accepted values of the ``velocity=`` option.
VELOCITY_METHODS = ("gradient", "savgol")
#: Polynomial order of the Savitzky-Golay derivative.
SAVGOL_POLYORDER = 3
#: Default Savitzky-Golay window, in seconds (rounded to an odd number of samples, at least SAVGOL_MIN_WINDOW).
SAVGOL_SECONDS = 0.15
#: Smallest default window (samples): a 5-sample cubic derivative is a sharper stencil, not a smoother one.
SAVGOL_MIN_WINDOW = 7


def rows_text(rows: np.ndarray, offset: int = 0, word: str = "row", limit: int = 5) -> str:
    """``"row 3"`` / ``"rows 3, 4, 9, ... (12 in total)"`` for indices ``rows`` (plus ``offset``)."""
    shown = ", ".join(str(int(r) + offset) for r in rows[:limit])
    if rows.size == 1:
        return f"{word} {shown}"
    more = ", ..." if rows.size > limit else ""
    return f"{word}s {shown}{more} ({rows.size} in total)"


def _check_mode(nan: str) -> None:
    if nan not in NAN_MODES:
        raise DemonstrationError(f"nan must be one of {', '.join(map(repr, NAN_MODES))}, got {nan!r}")


def resolve_nan(pos: np.ndarray, vel: np.ndarray | None, times: np.ndarray | None, dt: float,
                nan: str = "raise", *, what: str = "positions") -> tuple:
    """Apply the ``nan=`` option to a demonstration's arrays.

    Parameters
    ----------
    pos : ndarray, shape (n, d)
    vel : ndarray, shape (n, d), or None
    times : ndarray, shape (n,), or None
    dt : float
        Sampling period used for the implicit time stamps ``dt * arange(n)``
        when ``times`` is None.
    nan : {"raise", "drop", "interpolate"}
        ``"raise"``: refuse NaN, naming the rows; ``"drop"``: remove every
        row holding a NaN (the time stamps of the kept rows are kept, so the
        gap stays in time); ``"interpolate"``: fill each NaN of a column by a
        cubic spline in time through that column's finite samples (rows with
        a NaN before the first or after the last complete row are dropped:
        there is nothing to interpolate between).  Infinite values are never
        accepted.

    Returns
    -------
    pos, vel, times, info
        ``times`` is None when it was None and no row was removed; ``info``
        is ``{}`` when there was no NaN, else ``{"nan": mode, "nan_rows": [...]}``
        with the original indices of the affected rows.

    Raises
    ------
    DemonstrationError
        For inf values, for NaN with ``nan="raise"`` (the message names the
        rows and the option), for an unknown mode, or when fewer than two
        complete rows remain.
    """
    _check_mode(nan)
    parts = [("positions", pos)] + ([("velocities", vel)] if vel is not None else [])
    parts += [("times", times[:, None])] if times is not None else []
    for name, arr in parts:
        inf = np.isinf(arr).any(axis=1)
        if inf.any():
            raise DemonstrationError(
                f"{what if name == 'positions' else name} contain inf values at "
                f"{rows_text(np.flatnonzero(inf))}: inf is not a missing value; fix the data (the nan= option "
                "only accepts NaN)")
    bad = np.zeros(pos.shape[0], bool)
    for _, arr in parts:
        bad |= np.isnan(arr).any(axis=1)
    if not bad.any():
        return pos, vel, times, {}
    rows = np.flatnonzero(bad)
    if nan == "raise":
        name = next(n for n, a in parts if np.isnan(a).any())
        raise DemonstrationError(
            f"{what if name == 'positions' else name} contain NaN values at {rows_text(rows)}; pass nan='drop' "
            "to remove those rows or nan='interpolate' to fill them in time")
    t = dt * np.arange(pos.shape[0], dtype=np.float64) if times is None else times
    info = {"nan": nan, "nan_rows": rows.tolist()}
    if nan == "drop":
        keep = ~bad
    else:
        good = np.flatnonzero(~bad)
        keep = np.zeros_like(bad)
        if good.size:
            keep[good[0]:good[-1] + 1] = True
        if np.isnan(t[keep]).any():  # missing time stamps: linear in the row index
            k = np.arange(t.size)
            ok = ~np.isnan(t)
            t = np.interp(k, k[ok], t[ok])
        pos, vel = _interpolate(pos, t, keep), None if vel is None else _interpolate(vel, t, keep)
    if keep.sum() < 2:
        raise DemonstrationError(f"{what}: fewer than two rows without NaN remain ({rows.size} rows hold NaN)")
    return pos[keep], None if vel is None else vel[keep], t[keep], info


def _interpolate(arr: np.ndarray, t: np.ndarray, keep: np.ndarray) -> np.ndarray:
    out = arr.copy()
    for j in range(arr.shape[1]):
        col = arr[:, j]
        miss = np.isnan(col) & keep
        if miss.any():
            ok = ~np.isnan(col)
            if ok.sum() < 2:
                raise DemonstrationError(f"column {j} has fewer than two values that are not NaN: cannot interpolate")
            spline = CubicSpline(t[ok], col[ok]) if ok.sum() >= 4 else None
            out[miss, j] = spline(t[miss]) if spline is not None else np.interp(t[miss], t[ok], col[ok])
    return out


def savgol_window(n: int, dt: float, window: int | None) -> int:
    """The Savitzky-Golay window in samples: ``window`` if given, else the smallest odd count >= 0.15 s / dt (>= 7)."""
    smallest = SAVGOL_POLYORDER + 1 if SAVGOL_POLYORDER % 2 == 0 else SAVGOL_POLYORDER + 2  # odd, above the order
    if window is None:
        w = int(np.ceil(SAVGOL_SECONDS / dt * (1 - 1e-6)))  # the tolerance: 0.15 / 0.02 is 7.4999... in floats
        w = max(w if w % 2 else w + 1, SAVGOL_MIN_WINDOW)
    else:
        if (isinstance(window, (bool, np.bool_)) or not isinstance(window, (int, np.integer))
                or window % 2 == 0 or window <= SAVGOL_POLYORDER):
            raise DemonstrationError(
                f"window must be an odd number of samples greater than the polynomial order {SAVGOL_POLYORDER} "
                f"(e.g. {smallest}, 11, 21), got {window!r}")
        w = int(window)
    if w > n:
        w = n if n % 2 else n - 1
    return w


def estimate_velocity(pos: np.ndarray, t: np.ndarray, method: str = "gradient",
                      window: int | None = None, *, spacing: float | None = None) -> tuple[np.ndarray, dict]:
    """Velocities of sampled positions.

    Parameters
    ----------
    pos : ndarray, shape (n, d)
    t : ndarray, shape (n,)
        Strictly increasing time stamps.
    method : {"gradient", "savgol"}
        ``"gradient"``: second-order finite differences
        (:func:`numpy.gradient`, one-sided second order at both ends).
        ``"savgol"``: the derivative of a local cubic least-squares fit
        (:func:`scipy.signal.savgol_filter` with ``deriv=1``) taken with
        respect to the sample index and divided by the same filter's
        derivative of the time stamps (the chain rule), so mildly uneven time
        stamps are handled.
    window : int, optional
        Savitzky-Golay window (odd number of samples); default: the smallest
        odd number of samples spanning 0.15 s at the median time step (9 at
        0.02 s, 15 at 0.01 s), at least 7.
    spacing : float, optional
        The uniform step of ``t``, when it is ``spacing * arange(n)``: the
        finite differences then use the step itself.

    Returns
    -------
    velocities : ndarray, shape (n, d)
    info : dict
        ``{"velocity": "gradient"}`` for finite differences,
        ``{"velocity": "savgol", "window": w, "polyorder": 3}`` for
        Savitzky-Golay (a demonstration keeps it in ``meta``: velocities
        given by the caller have no ``meta["velocity"]``).
    """
    if method not in VELOCITY_METHODS:
        raise DemonstrationError(
            f"velocity must be one of {', '.join(map(repr, VELOCITY_METHODS))}, got {method!r}")
    if method == "gradient":
        if window is not None:
            raise DemonstrationError("window applies to velocity='savgol' only; pass velocity='savgol' as well")
        return np.gradient(pos, t if spacing is None else spacing, axis=0, edge_order=2), {"velocity": "gradient"}
    step = float(np.median(np.diff(t))) if spacing is None else spacing
    w = savgol_window(pos.shape[0], step, window)
    dx = savgol_filter(pos, w, SAVGOL_POLYORDER, deriv=1, axis=0)
    dt = savgol_filter(t, w, SAVGOL_POLYORDER, deriv=1)
    if not np.all(dt > 0):  # a wild time stamp: fall back to the plain rate of the time stamps
        dt = np.gradient(t)
    return dx / dt[:, None], {"velocity": "savgol", "window": w, "polyorder": SAVGOL_POLYORDER}
