"""From a drawn stroke (or an uploaded file) to the :class:`~periodic_ds.datasets.Demonstration` the page fits.

A stroke is what the pointer went through while the button (or finger) was
down: positions in time order, with time stamps.  The rule, also stated in the
page's help text and in ``docs/design.md`` ("The drawing page"):

1. the stroke must come back to where it began: a *lap* ends at each return
   within ``close_tol`` of the bounding-box diagonal to the first point, after
   having gone at least ``leave`` diagonals away from it;
2. the stroke is cut after its last complete lap (at most ``max_laps`` laps
   are kept, the first ones);
3. each lap is resampled to ``per_lap`` points evenly spaced by arc length, in
   time order, so a lap has constant speed; every lap lasts the mean drawn
   lap time, clipped to ``[min_period, max_period]`` seconds;
4. a single lap is closed (a straight segment back to the first point) and
   repeated to ``min_laps`` laps, so that the period and the timing law have
   several laps to measure.

The result then has to pass :func:`periodic_ds.datasets.loop_problems` (a
simple closed curve enclosing an area), as ``PeriodicDS.fit`` requires.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..datasets import Demonstration, load_file, loop_problems
from ..errors import DefaultDtWarning, DemonstrationError
from ..geometry import signed_area

__all__ = ["StrokeRule", "PreparedLoop", "stroke_to_demonstration", "file_to_demonstration", "find_laps"]


@dataclass(frozen=True)
class StrokeRule:
    """The tolerances of the stroke rule (module docstring); lengths are fractions of the bounding-box diagonal."""

    close_tol: float = 0.12
    leave: float = 0.3
    per_lap: int = 100
    min_laps: int = 3
    max_laps: int = 6
    min_period: float = 1.0
    max_period: float = 10.0
    min_points: int = 10


@dataclass
class PreparedLoop:
    """A stroke made ready to fit.

    Attributes
    ----------
    demonstration : Demonstration
        ``per_lap · n_laps`` samples ``(n, 2)`` at ``dt = period / per_lap``.
    drawn_laps : int
        Complete laps found in the stroke.
    n_laps : int
        Laps in the demonstration (``drawn_laps`` capped, or ``min_laps`` for a single one).
    period : float
        Seconds per lap.
    notes : list of str
        What was done to the stroke, in words, for the page.
    """

    demonstration: Demonstration
    drawn_laps: int
    n_laps: int
    period: float
    notes: list = field(default_factory=list)


def _points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DemonstrationError("the stroke must be a list of [x, y] or [x, y, t] numbers") from exc
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise DemonstrationError(f"the stroke must be a list of [x, y] or [x, y, t] points, got an array of shape "
                                 f"{p.shape}")
    if not np.all(np.isfinite(p)):
        raise DemonstrationError("the stroke contains NaN or infinite numbers")
    return p


def find_laps(positions: np.ndarray, close_tol: float, leave: float) -> np.ndarray:
    """Indices where the laps of a stroke end (the module's rule 1).

    Parameters
    ----------
    positions : ndarray of shape (n, 2)
    close_tol, leave : float
        Fractions of the bounding-box diagonal.

    Returns
    -------
    ndarray of int, shape (k,)
        Increasing sample indices: lap ``j`` runs from ``ends[j-1]`` (0 for the
        first) to ``ends[j]``; empty when the stroke never returns.
    """
    diag = float(np.linalg.norm(np.ptp(positions, axis=0)))
    if diag == 0:
        return np.zeros(0, int)
    d = np.linalg.norm(positions - positions[0], axis=1) / diag
    label = np.where(d >= leave, 1, np.where(d <= close_tol, -1, 0))
    idx = np.flatnonzero(label)
    if idx.size < 2:
        return np.zeros(0, int)
    lab = label[idx]
    arrive = idx[1:][(lab[:-1] == 1) & (lab[1:] == -1)]  # first sample back near the start after being far
    depart = idx[1:][(lab[:-1] == -1) & (lab[1:] == 1)]  # first far sample after being near
    stops = np.searchsorted(depart, arrive)  # each return's near run ends at the next departure (or the end)
    ends = [a + int(np.argmin(d[a:(depart[s] if s < depart.size else len(d))])) for a, s in zip(arrive, stops)]
    return np.asarray(ends, int)


def _resample(path: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along ``path (m, 2)``, its start first, its end left out."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.r_[True, seg > 0]  # repeated pointer samples carry no arc length
    path, s = path[keep], np.r_[0.0, np.cumsum(seg[seg > 0])]
    target = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.column_stack([np.interp(target, s, path[:, k]) for k in range(2)])


def stroke_to_demonstration(points, *, times=None, rule: StrokeRule = StrokeRule(), name: str = "drawn loop",
                            source: str = "stroke") -> PreparedLoop:
    """The Demonstration fitted for a drawn stroke (the module's rule).

    Parameters
    ----------
    points : array-like of shape (n, 2) or (n, 3)
        Positions in time order (the page sends canvas units: the drawing box
        is ``0..1`` on both axes, ``y`` up), optionally with a third column of
        time stamps in milliseconds (pointer events' ``timeStamp``).
    times : array-like of shape (n,), optional
        Time stamps in seconds (overrides a third column).
    rule : StrokeRule
    name : str
        The demonstration's name.
    source : str
        What the points are, in messages ("stroke", "file").

    Returns
    -------
    PreparedLoop

    Raises
    ------
    DemonstrationError
        Too few points, a stroke that does not move, does not close, is a
        line or crosses itself; the message names the fix.
    """
    p = _points(points)
    if times is not None:
        t = np.asarray(times, float).reshape(-1)
    elif p.shape[1] == 3:
        t = p[:, 2] / 1000.0
    else:
        t = None
    xy = p[:, :2]
    if len(xy) < rule.min_points:
        raise DemonstrationError(f"the {source} has only {len(xy)} points (at least {rule.min_points} are needed): "
                                 "draw a bigger loop, or draw it more slowly")
    if float(np.linalg.norm(np.ptp(xy, axis=0))) == 0:
        raise DemonstrationError(f"the {source} does not move (all its points are the same): draw a loop")
    ends = find_laps(xy, rule.close_tol, rule.leave)
    if ends.size == 0:
        raise DemonstrationError(
            f"the {source} does not close: it never comes back to where it began (within "
            f"{100 * rule.close_tol:g}% of its size). Fix: end the stroke where you started it, or draw a few laps")
    notes = []
    drawn = int(ends.size)
    ends = ends[: rule.max_laps]
    if drawn > rule.max_laps:
        notes.append(f"kept the first {rule.max_laps} of {drawn} laps")
    starts = np.r_[0, ends[:-1]]
    if drawn == 1:
        lap = _resample(np.vstack([xy[: ends[0] + 1], xy[:1]]), rule.per_lap)  # closed by a straight segment
        pos = np.tile(lap, (rule.min_laps, 1))
        notes.append(f"one lap drawn: repeated {rule.min_laps} times")
    else:
        pos = np.vstack([_resample(xy[a: b + 1], rule.per_lap) for a, b in zip(starts, ends)])
    n_laps = len(pos) // rule.per_lap
    turn = np.sign([signed_area(lap) for lap in pos.reshape(n_laps, rule.per_lap, 2)])
    if np.any(turn != turn[0]):
        raise DemonstrationError(
            f"the {source} goes round one way in some laps and the other way in others (a figure eight drawn "
            "from its crossing does this). Fix: draw one simple closed loop, going round the same way each lap")
    period = float("nan")
    if t is not None and t.shape == (len(xy),) and np.all(np.isfinite(t)):
        period = float(np.mean(t[ends] - t[starts]))
    if not np.isfinite(period) or period <= 0:
        period = 2.0
        notes.append("no time stamps: assumed 2 s per lap")
    elif not rule.min_period <= period <= rule.max_period:
        clipped = float(np.clip(period, rule.min_period, rule.max_period))
        notes.append(f"lap time {period:.2g} s clipped to {clipped:g} s")
        period = clipped
    notes.append(f"resampled to {rule.per_lap} points per lap, evenly by arc length; {period:.3g} s per lap")
    problems = loop_problems(pos)
    if problems:
        raise DemonstrationError(f"the {source} cannot be learned as a periodic loop: it " + "; it ".join(problems)
                                 + ". Fix: draw one simple closed loop (it may be concave, but must not cross "
                                   "itself), going round the same way each lap")
    demo = Demonstration(pos, dt=period / rule.per_lap, name=name)
    return PreparedLoop(demonstration=demo, drawn_laps=drawn, n_laps=n_laps, period=period, notes=notes)


def file_to_demonstration(path, *, rule: StrokeRule = StrokeRule(), name: str | None = None) -> PreparedLoop:
    """The Demonstration fitted for an uploaded text file (``.csv``/``.txt``, read by ``datasets.load_file``).

    The file's first demonstration is used, in its own units: its first two
    position columns, without an approach segment from a home position, are
    taken as a stroke (with the file's time stamps, or 0.02 s per row; a
    file's lap time is not clipped).

    Returns
    -------
    PreparedLoop

    Raises
    ------
    DemonstrationError
        The file cannot be parsed, or its path is not a loop.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DefaultDtWarning)  # the rule gives the time base its own note
        demo = load_file(path, name=name)
    notes = []
    if isinstance(demo, list):
        notes.append(f"the file holds {len(demo)} demonstrations: used the first")
        demo = demo[0]
    if demo.dim < 2:
        raise DemonstrationError("the file has one position column: the page needs x and y columns")
    if demo.dim > 2:
        notes.append(f"the file has {demo.dim} position columns: used the first two")
        demo = demo.select([0, 1])
    try:
        trimmed = demo.trim_approach()
        if trimmed.n_points < demo.n_points:
            notes.append(f"dropped {demo.n_points - trimmed.n_points} samples of approach")
            demo = trimmed
    except DemonstrationError:
        pass  # no period to find an approach with: the lap rule decides
    rule = replace(rule, min_period=0.0, max_period=np.inf)
    prepared = stroke_to_demonstration(demo.positions, times=demo.times, rule=rule, name=demo.name, source="file")
    prepared.notes[:0] = notes
    return prepared
