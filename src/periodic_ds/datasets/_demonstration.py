"""The :class:`Demonstration` container and the periodicity helpers.

A demonstration is a sampled trajectory ``x(t_k)`` of shape ``(n, d)`` with its
velocities. The helpers in this module measure whether a trajectory returns
to its start and find the *approach* segment that robot recordings have
before their first loop; the period is estimated in :mod:`._period` and laps
are cut in :mod:`._laps`.
"""

from __future__ import annotations

import types
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..errors import DefaultDtWarning, DemonstrationError
from ._arrays import (
    _as_float_array,
    _frozen,
    _positions_2d,
    _positive_int,
    _validate_dt,
    _validate_times,
)
from ._cleaning import estimate_velocity, resolve_nan, rows_text
from ._laps import split_laps
from ._period import estimate_period

__all__ = [
    "MIN_POINTS",
    "QUATERNION_NORM_TOL",
    "Demonstration",
    "approach_length",
    "as_demonstrations",
    "bound_speeds",
    "check_orientations",
    "closure_error",
    "is_periodic",
]

#: Smallest number of samples a :class:`Demonstration` accepts.
MIN_POINTS = 20

#: Default sampling period (seconds) when neither ``dt`` nor ``times`` is given.
DEFAULT_DT = 0.02

#: How far from 1 a given quaternion's norm may be: closer ones are normalised, farther ones refused.
QUATERNION_NORM_TOL = 1e-3


def check_orientations(orientations: Any, n: int) -> np.ndarray:
    """Orientations as unit quaternions ``(n, 4)``, scalar-last ``(x, y, z, w)`` (SciPy's order), sign-continuous.

    Each row is normalised (its norm must be 1 within
    :data:`QUATERNION_NORM_TOL`; zero is refused), then its sign is flipped
    where needed so that consecutive rows have a non-negative dot product
    (``q`` and ``−q`` are the same rotation; the flips make the sequence
    continuous).  ``DemonstrationError`` naming the problem otherwise.
    """
    q = _as_float_array(orientations, "orientations")
    if q.shape != (n, 4):
        hint = " (it looks transposed: pass orientations.T)" if q.shape == (4, n) else ""
        raise DemonstrationError(f"orientations must be unit quaternions of shape ({n}, 4), one per sample, in "
                                 f"SciPy's scalar-last order (x, y, z, w), got shape {q.shape}{hint}")
    bad = np.flatnonzero(~np.all(np.isfinite(q), axis=1))
    if bad.size:
        raise DemonstrationError(f"orientations contain NaN or infinite values ({rows_text(bad)})")
    norm = np.linalg.norm(q, axis=1)
    zero = np.flatnonzero(norm < 1e-12)
    if zero.size:
        raise DemonstrationError(f"orientations contain zero quaternions ({rows_text(zero)}), which are no rotation")
    off = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOL)
    if off.size:
        raise DemonstrationError(
            f"orientations are not unit quaternions ({rows_text(off)}: norms from {norm[off].min():.6g} to "
            f"{norm[off].max():.6g}, tolerance {QUATERNION_NORM_TOL:g}); if they are rotations, pass "
            "q / np.linalg.norm(q, axis=1, keepdims=True); a rotation matrix or Euler angles can be converted with "
            "scipy.spatial.transform.Rotation(...).as_quat()")
    q = q / norm[:, None]
    flips = np.cumprod(np.where(np.einsum("ij,ij->i", q[1:], q[:-1]) < 0, -1.0, 1.0))
    q[1:] *= flips[:, None]
    return q


def _too_few_points(shape: tuple) -> str:
    """The message for an array with fewer than MIN_POINTS rows, with a hint when it looks transposed."""
    n, d = shape
    msg = f"a demonstration needs at least {MIN_POINTS} points, got {n}"
    if d > n:
        msg += (f" (the array has shape {shape}: rows must be samples and columns coordinates; it looks "
                "transposed, e.g. the (dim, n_points) layout of pydmps: pass X.T)")
    return msg


def warn_default_dt(what: str, fix: str, stacklevel: int = 3) -> None:
    """Warn that the default sampling period was assumed (:class:`~periodic_ds.errors.DefaultDtWarning`)."""
    warnings.warn(
        f"{what}: assumed dt = {DEFAULT_DT} s ({1 / DEFAULT_DT:g} Hz), which sets every speed and the period; "
        f"if the samples are not {DEFAULT_DT} s apart, {fix}", DefaultDtWarning, stacklevel=stacklevel)


# --------------------------------------------------------------------------
# the container
# --------------------------------------------------------------------------


class Demonstration:
    """One demonstrated trajectory: positions, velocities and time stamps.

    All arrays are validated, copied and stored read-only as float64; the
    transformation methods (:meth:`select`, :meth:`subsample`, :meth:`drop`,
    :meth:`trim_approach`, ...) return new objects.

    Parameters
    ----------
    positions : array_like, shape (n, d)
        Sampled positions, one row per time step, ``n >= 20`` and ``d >= 1``.
    velocities : array_like, shape (n, d), optional
        Velocities at the same samples. When omitted they are computed from
        the positions by the ``velocity`` method, using ``times`` when given,
        else the uniform step ``dt``.
    dt : float, optional
        Sampling period in seconds. Defaults to the median step of ``times``
        when it is given (an explicit value is then kept as the nominal step;
        ``times`` still drives the velocities). With neither ``dt`` nor
        ``times``, 0.02 is assumed and a
        :class:`~periodic_ds.errors.DefaultDtWarning` says so.
    name : str, default "demo"
        Label used in messages and ``repr``.
    times : array_like, shape (n,), optional
        Strictly increasing time stamps. Default ``dt * arange(n)``, so that
        ``times[0] == 0``.
    meta : mapping, optional
        Free-form provenance information (source file, dropped rows, ...),
        stored as a read-only mapping. The ``nan`` and ``velocity`` options
        add what they did (``nan``, ``nan_rows``; ``velocity``, ``window``,
        ``polyorder``).
    nan : {"raise", "drop", "interpolate"}, default "raise"
        Rows holding NaN (in positions, velocities or times): refused with
        the rows named (``"raise"``), removed with their time stamps, so the
        gap stays in time (``"drop"``), or filled by a cubic spline in time
        through each column's other samples (``"interpolate"``; NaN rows
        before the first or after the last complete row are dropped).
        Infinite values are always refused.
    orientations : array_like, shape (n, 4), optional
        The tool orientation at each sample, for a pose skill: unit
        quaternions in SciPy's scalar-last order ``(x, y, z, w)``
        (``scipy.spatial.transform.Rotation.as_quat()``), in the frame of the
        positions.  Normalised (norms must be 1 within
        :data:`QUATERNION_NORM_TOL`), and their signs made continuous (see
        :func:`check_orientations`).  Rows dropped for NaN positions are
        dropped here too; the orientations themselves must be finite.
    velocity : {"gradient", "savgol"}, default "gradient"
        How velocities are computed when not given: second-order finite
        differences (:func:`numpy.gradient`, one-sided second order at both
        ends), or a Savitzky-Golay derivative
        (:func:`scipy.signal.savgol_filter`, cubic, ``deriv=1``), which
        survives measurement noise.  Whichever is used for the velocities,
        a fit's speed bound comes from a Savitzky-Golay derivative of the
        positions (:func:`bound_speeds`), so that jitter cannot inflate it;
        given velocities are used as they are.
    window : int, optional
        Savitzky-Golay window in samples (odd, greater than 3); default
        about 0.15 s, at least 7 samples. Only with ``velocity="savgol"``.

    Attributes
    ----------
    positions : ndarray, shape (n, d)
    velocities : ndarray, shape (n, d)
    times : ndarray, shape (n,)
    orientations : ndarray, shape (n, 4), or None
    dt : float
    name : str
    n_points : int
    dim : int
    meta : mapping

    Raises
    ------
    DemonstrationError
        If positions are not a 2-D real array, have fewer than 20 rows (with
        a hint when the array looks transposed) or no column, contain inf or
        (with ``nan="raise"``) NaN (the rows are named), are all identical; if the
        velocities have another shape, contain NaN/inf or are all zero; if
        ``dt`` is not a positive finite number; if ``times`` has the wrong
        shape or is not strictly increasing (the row is named).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 100)
    >>> demo = Demonstration(np.c_[np.cos(t), np.sin(t)], dt=t[1])
    >>> demo.n_points, demo.dim
    (100, 2)
    """

    __slots__ = ("_positions", "_velocities", "_times", "_dt", "_name", "_meta", "_orientations")

    def __init__(
        self,
        positions: Any,
        velocities: Any = None,
        dt: float | None = None,
        name: str = "demo",
        times: Any = None,
        meta: Mapping[str, Any] | None = None,
        *,
        nan: str = "raise",
        velocity: str = "gradient",
        window: int | None = None,
        orientations: Any = None,
    ) -> None:
        pos = _as_float_array(positions, "positions")
        if pos.ndim != 2:
            hint = " (use positions[:, None] for a single coordinate)" if pos.ndim == 1 else ""
            raise DemonstrationError(
                f"positions must be a 2-D array of shape (n_points, dim), got a "
                f"{pos.ndim}-D array of shape {pos.shape}{hint}"
            )
        n, d = pos.shape
        if d < 1:
            raise DemonstrationError(f"positions need at least one column, got shape {pos.shape}")
        if n < MIN_POINTS:
            raise DemonstrationError(_too_few_points(pos.shape))
        vel = None if velocities is None else _as_float_array(velocities, "velocities")
        if vel is not None and vel.shape != pos.shape:
            raise DemonstrationError(
                f"velocities must have the same shape as positions {pos.shape}, got {vel.shape}")
        t = None if times is None else _as_float_array(times, "times")
        if t is not None and (t.ndim != 1 or t.shape[0] != n):
            raise DemonstrationError(f"times must have shape ({n},) to match positions, got shape {t.shape}")
        if dt is None and t is None:
            warn_default_dt("Demonstration(positions) got neither dt nor times",
                            "pass Demonstration(positions, dt=<seconds>) or times=<time stamps>")
        dt_given = None if dt is None else _validate_dt(dt)
        quat = None if orientations is None else check_orientations(orientations, n)
        t_in = None if t is None else t.copy()
        pos, vel, t, nan_info = resolve_nan(pos, vel, t, DEFAULT_DT if dt_given is None else dt_given, nan)
        if pos.shape[0] < MIN_POINTS:
            raise DemonstrationError(
                f"a demonstration needs at least {MIN_POINTS} points, {pos.shape[0]} remain after dropping "
                f"the {len(nan_info['nan_rows'])} rows with NaN")
        if quat is not None and pos.shape[0] != n:  # rows dropped for NaN: the same rows, found by their time
            stamps = (DEFAULT_DT if dt_given is None else dt_given) * np.arange(n) if t_in is None else t_in
            quat = check_orientations(quat[np.searchsorted(stamps, t)], pos.shape[0])
        n = pos.shape[0]
        extent = np.ptp(pos, axis=0)
        if not np.any(extent > 1e-12 * max(1.0, float(np.abs(pos).max()))):
            raise DemonstrationError(
                "positions are constant (all points identical, zero extent): "
                "the demonstration does not move"
            )

        uniform = t is None  # implicit time stamps dt * arange(n): finite differences use the step itself
        t = None if uniform else _validate_times(t, n)
        if dt_given is not None:
            dt_value = dt_given
        else:
            dt_value = DEFAULT_DT if times is None else float(np.median(np.diff(t)))
        if uniform:
            t = dt_value * np.arange(n, dtype=np.float64)

        extra = dict(nan_info)
        if vel is None:
            vel, info = estimate_velocity(pos, t, velocity, window, spacing=dt_value if uniform else None)
            extra.update(info)
        elif velocity != "gradient" or window is not None:
            raise DemonstrationError(
                "velocity= and window= say how to compute velocities from positions, but velocities were given; "
                "omit them or leave velocities out")
        if not np.any(vel):
            raise DemonstrationError("velocities are all zero: the demonstration does not move")

        self._positions = _frozen(pos)
        self._velocities = _frozen(vel)
        self._times = _frozen(t)
        self._dt = dt_value
        self._name = str(name)
        self._meta = types.MappingProxyType({**dict(meta or {}), **extra})
        self._orientations = None if quat is None else _frozen(quat)

    # -- read-only attributes -------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """ndarray, shape (n, d): sampled positions (read-only)."""
        return self._positions

    @property
    def velocities(self) -> np.ndarray:
        """ndarray, shape (n, d): velocities at the samples (read-only)."""
        return self._velocities

    @property
    def times(self) -> np.ndarray:
        """ndarray, shape (n,): strictly increasing time stamps (read-only)."""
        return self._times

    @property
    def orientations(self) -> np.ndarray | None:
        """ndarray, shape (n, 4), or None: unit quaternions ``(x, y, z, w)``, sign-continuous (read-only)."""
        return self._orientations

    @property
    def dt(self) -> float:
        """float: nominal sampling period in seconds."""
        return self._dt

    @property
    def name(self) -> str:
        """str: label of the demonstration."""
        return self._name

    @property
    def meta(self) -> Mapping[str, Any]:
        """mapping: read-only provenance information."""
        return self._meta

    @property
    def n_points(self) -> int:
        """int: number of samples ``n``."""
        return int(self._positions.shape[0])

    @property
    def dim(self) -> int:
        """int: number of position coordinates ``d``."""
        return int(self._positions.shape[1])

    @property
    def speed(self) -> np.ndarray:
        """ndarray, shape (n,): Euclidean norm of the velocities."""
        return np.linalg.norm(self._velocities, axis=1)

    @property
    def duration(self) -> float:
        """float: ``times[-1] - times[0]`` in seconds."""
        return float(self._times[-1] - self._times[0])

    @property
    def extent(self) -> np.ndarray:
        """ndarray, shape (d,): peak-to-peak range of each coordinate."""
        return np.ptp(self._positions, axis=0)

    def __len__(self) -> int:
        return self.n_points

    def __repr__(self) -> str:
        return (
            f"Demonstration(name={self._name!r}, n_points={self.n_points}, dim={self.dim}, "
            f"dt={self._dt:.6g}, duration={self.duration:.4g} s)"
        )

    # -- derived demonstrations ---------------------------------------------
    def _derive(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        times: np.ndarray,
        dt: float,
        name: str | None = None,
        rows: Any = slice(None),
        **meta: Any,
    ) -> Demonstration:
        new_meta = dict(self._meta)
        new_meta.update(meta)
        return Demonstration(
            positions,
            velocities,
            dt=dt,
            name=self._name if name is None else name,
            times=times,
            meta=new_meta,
            orientations=None if self._orientations is None else self._orientations[rows],
        )

    def with_name(self, name: str) -> Demonstration:
        """Return a copy with another ``name``."""
        return self._derive(self._positions, self._velocities, self._times, self._dt, name=name)

    def select(self, columns: int | Sequence[int]) -> Demonstration:
        """Keep only some coordinates.

        Parameters
        ----------
        columns : int or sequence of int
            Column indices into ``positions`` (negative indices allowed), e.g.
            ``[0, 1]`` to keep x and y.

        Returns
        -------
        Demonstration
            Positions and velocities of shape ``(n, len(columns))``.
        """
        cols = np.atleast_1d(np.asarray(columns))
        if cols.ndim != 1 or cols.size == 0 or cols.dtype.kind not in "iu":
            raise DemonstrationError(
                f"columns must be a non-empty sequence of integers, got {columns!r}"
            )
        if np.any(cols >= self.dim) or np.any(cols < -self.dim):
            raise DemonstrationError(
                f"columns {cols.tolist()} out of range for a {self.dim}-D demonstration"
            )
        return self._derive(
            self._positions[:, cols], self._velocities[:, cols], self._times, self._dt
        )

    def xy(self) -> Demonstration:
        """Keep the first two coordinates (x, y). Same as ``select([0, 1])``."""
        if self.dim < 2:
            raise DemonstrationError(f"xy() needs at least 2 columns, got {self.dim}")
        return self.select([0, 1])

    def subsample(self, step: int) -> Demonstration:
        """Keep every ``step``-th sample (rows ``0, step, 2*step, ...``).

        Velocities are the original ones at the kept rows (not recomputed);
        ``dt`` is multiplied by ``step``.

        Parameters
        ----------
        step : int
            Positive integer; ``1`` returns an equal copy.

        Returns
        -------
        Demonstration
            ``ceil(n / step)`` samples.
        """
        step = _positive_int(step, "subsample step")
        sl = slice(None, None, step)
        total = int(self._meta.get("subsample", 1)) * step
        return self._derive(
            self._positions[sl], self._velocities[sl], self._times[sl], self._dt * step, rows=sl,
            subsample=total,
        )

    def drop(self, n_first: int) -> Demonstration:
        """Drop the first ``n_first`` samples.

        Time stamps are kept as they are (``times[0]`` of the result is the
        original time of row ``n_first``).

        Parameters
        ----------
        n_first : int
            Number of leading rows to remove, ``0 <= n_first <= n - 20``.

        Returns
        -------
        Demonstration
            ``n - n_first`` samples.
        """
        if isinstance(n_first, (bool, np.bool_)) or not isinstance(n_first, (int, np.integer)):
            raise DemonstrationError(f"number of rows to drop must be an integer, got {n_first!r}")
        if n_first < 0:
            raise DemonstrationError(f"number of rows to drop must be >= 0, got {n_first}")
        if self.n_points - n_first < MIN_POINTS:
            raise DemonstrationError(f"dropping {n_first} of {self.n_points} rows would leave fewer than {MIN_POINTS} "
                                     "points")
        return self.crop(int(n_first)) if n_first else self._derive(self._positions, self._velocities, self._times,
                                                                     self._dt)

    def crop(self, start: int, stop: int | None = None) -> Demonstration:
        """The samples ``start … stop − 1`` with their time stamps; ``meta["dropped_rows"]`` grows by ``start`` and
        ``meta["dropped_tail"]`` by the rows after ``stop``.  ``DemonstrationError`` for bad indices or < 20 left."""
        n = self.n_points
        stop = n if stop is None else stop
        for v in (start, stop):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise DemonstrationError(f"crop needs integer sample indices, got {start!r}, {stop!r}")
        start, stop = int(start), int(stop)
        if not 0 <= start < stop <= n:
            raise DemonstrationError(f"crop needs 0 <= start < stop <= {n}, got start={start}, stop={stop}")
        if stop - start < MIN_POINTS:
            raise DemonstrationError(f"cropping to samples {start}-{stop - 1} would leave fewer than {MIN_POINTS}")
        sl = slice(start, stop)
        return self._derive(self._positions[sl], self._velocities[sl], self._times[sl], self._dt, rows=sl,
                            dropped_rows=int(self._meta.get("dropped_rows", 0)) + start,
                            dropped_tail=int(self._meta.get("dropped_tail", 0)) + n - stop)

    def laps(self, period: int | None = None, anchor: int | str = "consistent") -> list[Demonstration]:
        """Whole laps, cut by :func:`~periodic_ds.datasets.split_laps`.

        The default cut is the one the fit uses: each lap starts where the
        laps lie closest together (``anchor="consistent"``), so consecutive
        laps meet at one phase of the motion.

        Parameters
        ----------
        period : int, optional
            Samples per lap, roughly; estimated with
            :func:`~periodic_ds.datasets.estimate_period` when omitted.
        anchor : int or "consistent", default "consistent"
            Sample index the laps start at, or "consistent" (see
            :func:`~periodic_ds.datasets.split_laps`).

        Returns
        -------
        list of Demonstration
            Consecutive laps, named ``"<name>[lap k]"``, with their time
            stamps; empty when the demonstration does not repeat.
        """
        return [self._derive(self._positions[s], self._velocities[s], self._times[s], self._dt,
                             name=f"{self._name}[lap {k}]", rows=s, lap=k)
                for k, s in enumerate(split_laps(self._positions, period=period, anchor=anchor))]

    def approach_length(self, tol: float = 0.03, period: int | None = None) -> int:
        """Number of leading samples before the first loop (see :func:`approach_length`)."""
        return approach_length(self._positions, tol=tol, period=period, name=self._name)

    def trim_approach(self, tol: float = 0.03, period: int | None = None) -> Demonstration:
        """Drop the approach segment before the first loop.

        See :func:`approach_length` for the detection rule.

        Parameters
        ----------
        tol : float, default 0.03
            Distance tolerance as a fraction of the loops' bounding-box diagonal.
        period : int, optional
            Period in samples; estimated with :func:`estimate_period` if omitted.

        Returns
        -------
        Demonstration
            The demonstration from the first loop point on.

        Raises
        ------
        DemonstrationError
            If the motion is not periodic (no repeating pattern is found).
        """
        return self.drop(self.approach_length(tol=tol, period=period))

    def scaled(self, factor: float | Sequence[float]) -> Demonstration:
        """Multiply positions and velocities by ``factor`` (scalar or shape (d,))."""
        f = _as_float_array(factor, "scale factor")
        if f.ndim > 1 or (f.ndim == 1 and f.shape[0] != self.dim):
            raise DemonstrationError(
                f"scale factor must be a scalar or have shape ({self.dim},), got {f.shape}"
            )
        return self._derive(self._positions * f, self._velocities * f, self._times, self._dt)

    def shifted(self, offset: float | Sequence[float]) -> Demonstration:
        """Add ``offset`` (scalar or shape (d,)) to the positions; velocities unchanged."""
        o = _as_float_array(offset, "offset")
        if o.ndim > 1 or (o.ndim == 1 and o.shape[0] != self.dim):
            raise DemonstrationError(
                f"offset must be a scalar or have shape ({self.dim},), got {o.shape}"
            )
        return self._derive(self._positions + o, self._velocities, self._times, self._dt)


# --------------------------------------------------------------------------
# periodicity helpers
# --------------------------------------------------------------------------


def bound_speeds(demo: Demonstration) -> np.ndarray:
    """The speeds ``(n,)`` a speed bound is taken from: noise-robust where the velocities were estimated.

    Where ``demo``'s velocities were computed from its positions
    (``meta["velocity"]`` is ``"gradient"`` or ``"savgol"``), the norms of a
    Savitzky-Golay derivative of the positions (:func:`estimate_velocity`,
    default window): finite differences of jittered positions overshoot the
    true peak speed (docs/design.md, section 2.23).  Velocities given by the
    caller are used as they are.
    """
    if demo.meta.get("velocity") == "gradient":
        vel, _ = estimate_velocity(np.asarray(demo.positions), np.asarray(demo.times), "savgol")
    else:
        vel = demo.velocities
    return np.linalg.norm(vel, axis=1)


def _diagonal(x: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(x, axis=0)))


def closure_error(positions: Any, *, leave: float = 0.5) -> float:
    """How close the trajectory comes back to its own first point.

    The trajectory must first *leave* its start: the return is searched from
    the first sample whose distance to ``positions[0]`` reaches ``leave``
    times the largest distance to it. The closure error is the smallest
    distance from the first point to the samples from there on, divided by
    the bounding-box diagonal. It is small (a few percent) for a motion that
    returns to its start (one or several loops of a closed curve) and at
    least about ``leave * max distance / diagonal`` for one that does not (an
    approach from a home position, an open stroke).

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        The trajectory.
    leave : float, default 0.5
        Fraction of the largest distance from the start the motion must reach
        before a return counts.

    Returns
    -------
    float
        Relative closure error; ``inf`` when the trajectory does not move.
    """
    x = _positions_2d(positions)
    diag = _diagonal(x)
    if diag == 0:
        return float("inf")
    dist = np.linalg.norm(x - x[0], axis=1)
    gone = int(np.argmax(dist >= leave * dist.max()))
    return float(dist[gone:].min() / diag)


def is_periodic(positions: Any, tol: float = 0.05) -> bool:
    """Whether a trajectory returns to its start: ``closure_error(positions) <= tol``.

    This asks for a closed path (one or several loops), not for regular
    timing: hand-drawn loops of varying duration count as periodic.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        The trajectory.
    tol : float, default 0.05
        Largest accepted :func:`closure_error` (fraction of the diagonal).

    Returns
    -------
    bool
    """
    return closure_error(positions) <= tol


def approach_length(
    positions: Any,
    tol: float = 0.03,
    period: int | None = None,
    *,
    name: str | None = None,
) -> int:
    """Number of leading samples that precede the first loop (the approach).

    Robot recordings start at a home pose, move to the shape (the approach)
    and then draw loops. Detection rule:

    1. the period ``T`` is estimated with :func:`estimate_period` on the
       second half (unless given);
    2. the second half of the trajectory (which holds more than one loop and
       no approach) is the *loop region* ``R``; ``diag`` is its bounding-box
       diagonal and ``d_i`` the distance of sample ``i`` to the nearest point
       of ``R`` (a :class:`scipy.spatial.cKDTree` query);
    3. ``e_i`` is the distance of sample ``i`` to the path one period later
       (the nearest of the samples ``i + T - w ... i + T + w``, ``w = T/5``,
       which allows for laps of uneven duration), relative to ``diag``: small
       where the motion repeats itself, large on the approach even where it
       crosses the loops;
    4. the loops' own lap-to-lap spread is the median ``m`` of ``e`` on the
       second half, and the *periodic* threshold is ``θ = 4 m``, kept within
       ``[tol, 5 tol]``;
    5. the approach ends at the first ``i`` with ``d_i <= tol`` and
       ``e_i <= θ`` from which the motion *stays* periodic: at least 70 % of
       the next ``T/4`` samples have ``e <= θ``.

    Hand-guided loops differ from each other by a few percent of their size,
    which is why the threshold is measured on the loops themselves. Use all
    recorded coordinates (e.g. x, y and z) for the detection: a vertical
    approach is invisible in the x-y projection.

    Parameters
    ----------
    positions : array_like, shape (n, d) or Demonstration
        The trajectory.
    tol : float, default 0.03
        Distance tolerance as a fraction of the loop region's diagonal.
    period : int, optional
        Period in samples, estimated when omitted.
    name : str, optional
        Used in error messages.

    Returns
    -------
    int
        Index of the first loop sample (0 when there is no approach).

    Raises
    ------
    DemonstrationError
        If no repeating pattern is found ("... does not return to its start:
        not periodic ...") or if no sample of the first half reaches the loops.
    """
    x = _positions_2d(positions)
    label = f"demonstration {name!r}" if name else "the demonstration"
    if not (np.isfinite(tol) and tol > 0):
        raise DemonstrationError(f"tol must be a positive number, got {tol!r}")
    n = x.shape[0]
    if period is None:
        period = estimate_period(x, start=n // 2)
        if period is None:
            raise DemonstrationError(
                f"{label} does not return to its start: not periodic (no repeating "
                f"pattern found in its second half; closure error "
                f"{closure_error(x):.3g} of its size), so it has no approach segment "
                "to trim"
            )
    else:
        period = _positive_int(period, "period")
    half = n // 2
    region = x[half:]
    diag = _diagonal(region)
    if diag == 0:
        raise DemonstrationError(f"{label} does not move in its second half")
    d = cKDTree(region).query(x[:half])[0] / diag
    e = _next_lap_distance(x, period) / diag
    spread = e[half:]
    theta = float(np.clip(4.0 * np.median(spread), tol, 5.0 * tol)) if spread.size >= 5 else 5.0 * tol
    e = e[:half]
    window = max(1, period // 4)
    close = (e <= theta).astype(np.float64)
    # fraction of periodic samples in [i, i + window), clipped at the half's end
    csum = np.concatenate(([0.0], np.cumsum(close)))
    starts = np.arange(half)
    ends = np.minimum(starts + window, half)
    frac = (csum[ends] - csum[starts]) / np.maximum(ends - starts, 1)
    ok = np.flatnonzero((d <= tol) & (e <= theta) & (frac >= 0.7))
    if ok.size == 0:
        raise DemonstrationError(
            f"{label}: no sample of its first half comes within {tol:g} x size of its "
            "later loops and repeats one period later; cannot locate the first loop"
        )
    return int(ok[0])


def _next_lap_distance(x: np.ndarray, period: int, shift: float = 0.2, block: int = 512) -> np.ndarray:
    """Distance of each sample ``i`` to the nearest of ``x[i + T - w : i + T + w + 1]``, ``w = shift * T``.

    Returns an array of shape ``(m,)`` for the samples ``i < m = n - T - w``
    (at least the first half when ``T`` is a period found by
    :func:`estimate_period` on the second half), in blocks of rows to bound memory.
    """
    n = x.shape[0]
    w = max(1, int(round(shift * period)))
    m = max(n // 2, n - period - w)
    offsets = np.arange(period - w, period + w + 1)
    out = np.empty(m)
    for a in range(0, m, block):
        i = np.arange(a, min(a + block, m))
        idx = np.minimum(i[:, None] + offsets[None, :], n - 1)
        out[i] = np.linalg.norm(x[idx] - x[i, None, :], axis=2).min(axis=1)
    return out


def as_demonstrations(demonstrations, owner: str, dim: int | None = None) -> list[Demonstration]:
    """Normalise ``fit``'s argument to a non-empty list of :class:`Demonstration`.

    Accepts a :class:`Demonstration`, an ``(n, d)`` array of positions (sampled
    at the default ``dt = 0.02``, with a
    :class:`~periodic_ds.errors.DefaultDtWarning` naming the fix), or a
    non-empty list/tuple of either.  All demonstrations must have the same
    dimension (``dim`` when given).

    Raises
    ------
    DemonstrationError (a ValueError)
        Bad container, too few points, NaN, mixed or wrong dimension.
    """
    if isinstance(demonstrations, Demonstration):
        items = [demonstrations]
    elif isinstance(demonstrations, np.ndarray):
        items = [demonstrations]
    elif isinstance(demonstrations, (list, tuple)) and len(demonstrations) > 0:
        items = list(demonstrations)
    else:
        raise DemonstrationError(
            f"{owner}.fit expects a Demonstration, a list of them, or an (n, d) array of "
            f"positions; got {type(demonstrations).__name__}"
            + (" (empty)" if isinstance(demonstrations, (list, tuple)) else "")
        )
    raw = [k for k, d in enumerate(items) if not isinstance(d, Demonstration)]
    if raw:
        warn_default_dt(f"{owner}.fit got a raw array of positions without a sampling period",
                        f"wrap it as {owner}().fit(Demonstration(X, dt=<seconds>)) (or times=<time stamps>), "
                        "or read it with datasets.load_file(path, dt=...)", stacklevel=4)
    demos = [d if isinstance(d, Demonstration) else Demonstration(np.asarray(d), dt=DEFAULT_DT) for d in items]
    dims = sorted({d.dim for d in demos})
    if len(dims) > 1:
        raise DemonstrationError(f"{owner}: demonstrations have mixed dimensions {dims}")
    if dim is not None and dims[0] != dim:
        raise DemonstrationError(
            f"{owner} needs {dim}-D demonstrations, got {dims[0]}-D "
            "(select coordinates first, e.g. Demonstration.select([0, 1]))"
        )
    return demos
