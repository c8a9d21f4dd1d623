"""Disturbances on the simulated arm: their validation, how the arm recovers, and a clock-driven reference.

Pushes and holds
----------------
A *push* ``{"t": s, "duration": s, "force": (fx, fy, fz)}`` is an external
force in newtons, base frame, applied at the end-effector site for
``duration`` seconds from time ``t`` (``mujoco.mj_applyFT`` into
``qfrc_applied`` on the site's body, at the site's current position, each
physics step of the window).

A *hold* ``{"t": s, "duration": s}`` blocks the arm rigidly: the controller
runs on unaware (its command is computed, bounded and recorded as usual),
but after every physics step of the window the joint positions are put back
to their values at the start of the hold and the joint velocities to zero.
This is an infinitely stiff block (a weld with no compliance) and needs no
change to the model; the arm is released at rest at the same posture.

Recovery measures
-----------------
:func:`recovery_measures` works on arrays only (times, a path, a loop), so
that it can be checked on synthetic paths with a known answer;
:meth:`periodic_ds.sim.SimResult.summary` calls it once per disturbance.

Clock-driven fields
-------------------
A field that needs the time (a clock-driven primitive such as
:class:`periodic_ds.baselines.RhythmicDMP`, which has no ``velocity(x)``)
is a callable with the attribute ``time_varying = True``; :func:`simulate`
then calls it as ``field(x, t)`` with ``t`` the simulated time in seconds
since the start.  :class:`TrackedReference` is such a field.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..datasets import medoid_lap, split_laps
from ..geometry import point_to_curve_distance

__all__ = ["check_disturbances", "loop_phase", "phase_rate", "recovery_measures", "reference_loop", "TrackedReference",
           "dmp_field", "RETURN_TOL", "SKIP_TOL", "RECOVERY_WINDOW"]

#: Distance to the loop the arm must come back within, m.
RETURN_TOL = 2e-3
#: Share of a loop above which the arm is said to have skipped part of it.
SKIP_TOL = 0.02
#: How long after a disturbance's release its recovery is measured in a run's summary, s.
RECOVERY_WINDOW = 5.0

_PUSH_KEYS = {"t", "duration", "force"}
_HOLD_KEYS = {"t", "duration"}


def _number(value, what):
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return out


def _window(item, i, kind, keys, seconds):
    if not isinstance(item, dict):
        raise ValueError(f"{kind}[{i}] must be a dict with keys {sorted(keys)}, got {type(item).__name__}")
    missing, extra = keys - set(item), set(item) - keys
    if missing or extra:
        raise ValueError(f"{kind}[{i}] must have exactly the keys {sorted(keys)}"
                         + (f"; missing {sorted(missing)}" if missing else "")
                         + (f"; unknown {sorted(extra)}" if extra else ""))
    t = _number(item["t"], f"{kind}[{i}]['t']")
    duration = _number(item["duration"], f"{kind}[{i}]['duration']")
    if t < 0 or duration <= 0:
        raise ValueError(f"{kind}[{i}] needs t >= 0 and duration > 0 (seconds), got t={t}, duration={duration}")
    if t + duration > seconds + 1e-9:
        raise ValueError(f"{kind}[{i}] ends at {t + duration:g} s, after the end of the run ({seconds:g} s)")
    return t, duration


def check_disturbances(pushes, holds, seconds) -> tuple[tuple[dict, ...], tuple[dict, ...]]:
    """Validate and normalise the ``pushes`` and ``holds`` of :func:`simulate`.

    Parameters
    ----------
    pushes : sequence of dict, or None
        Each ``{"t": float, "duration": float, "force": (3,)}``: start (s,
        ``>= 0``), duration (s, ``> 0``), force (N, base frame, finite).
    holds : sequence of dict, or None
        Each ``{"t": float, "duration": float}``.
    seconds : float
        Length of the run, s: every window must end within it.

    Returns
    -------
    pushes, holds : tuple of dict
        Plain floats (``force`` a tuple of 3), sorted by start time.

    Raises
    ------
    ValueError
        A malformed entry, a window outside the run, two windows of the same
        kind that overlap, or a push during a hold (a held arm cannot be
        pushed).
    """
    out = []
    for kind, items, keys in (("pushes", pushes, _PUSH_KEYS), ("holds", holds, _HOLD_KEYS)):
        if items is None:
            items = ()
        if isinstance(items, dict) or not hasattr(items, "__iter__"):
            raise ValueError(f"{kind} must be a list of dicts (e.g. [{{'t': 5.0, 'duration': 0.2, ...}}]), "
                             f"got {type(items).__name__}")
        norm = []
        for i, item in enumerate(items):
            t, duration = _window(item, i, kind, keys, seconds)
            entry = {"t": t, "duration": duration}
            if kind == "pushes":
                force = np.asarray(item["force"], dtype=float) if _is_numeric(item["force"]) else None
                if force is None or force.shape != (3,) or not np.all(np.isfinite(force)):
                    raise ValueError(f"pushes[{i}]['force'] must be 3 finite numbers (N, base frame), "
                                     f"got {item['force']!r}")
                entry["force"] = tuple(float(f) for f in force)
            norm.append(entry)
        norm.sort(key=lambda e: e["t"])
        for a, b in zip(norm, norm[1:]):
            if b["t"] < a["t"] + a["duration"]:
                raise ValueError(f"two {kind} overlap: one from {a['t']:g} s for {a['duration']:g} s and one "
                                 f"from {b['t']:g} s")
        out.append(tuple(norm))
    for p in out[0]:
        for h in out[1]:
            if p["t"] < h["t"] + h["duration"] and h["t"] < p["t"] + p["duration"]:
                raise ValueError(f"the push at {p['t']:g} s falls in the hold at {h['t']:g} s: a held arm "
                                 "cannot be pushed")
    return out[0], out[1]


def _is_numeric(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def step_schedule(pushes, holds, n_steps, dt) -> tuple[np.ndarray, np.ndarray]:
    """Per physics step, the pushing force and whether the arm is held.

    Step ``k`` (time ``k·dt``) is in a window ``[t, t + duration)`` when
    ``round(t/dt) <= k < round((t + duration)/dt)``.

    Returns
    -------
    force : ndarray of shape (n_steps, 3)
        N, base frame (zero outside the pushes).
    held : ndarray of shape (n_steps,), bool
    """
    force = np.zeros((n_steps, 3))
    held = np.zeros(n_steps, bool)
    for p in pushes:
        force[_steps(p, n_steps, dt)] = p["force"]
    for h in holds:
        held[_steps(h, n_steps, dt)] = True
    return force, held


def _steps(window, n_steps, dt) -> slice:
    k0 = int(round(window["t"] / dt))
    k1 = max(k0 + 1, int(round((window["t"] + window["duration"]) / dt)))
    return slice(min(k0, n_steps), min(k1, n_steps))


# ---------------------------------------------------------------------------- measures
def reference_loop(demonstration) -> np.ndarray:
    """One lap of a demonstration, the loop the phase is measured along: the medoid of its whole laps.

    Parameters
    ----------
    demonstration : array-like of shape (m, d)
        Positions, m (one or several laps).

    Returns
    -------
    ndarray of shape (p, d)
        The medoid lap (:func:`periodic_ds.datasets.medoid_lap` of
        :func:`periodic_ds.datasets.split_laps`), or the whole
        demonstration when no whole lap is found.
    """
    demo = np.asarray(demonstration, float)
    try:
        laps = split_laps(demo)
    except ValueError:  # too short or not periodic (a DemonstrationError): the recording is taken as one lap
        laps = []
    if len(laps) == 0:
        return demo
    index = medoid_lap([demo[s] for s in laps])[0]
    return demo[laps[index]]


def _closed(loop):
    loop = np.asarray(loop, float)
    if loop.ndim != 2 or len(loop) < 3 or not np.all(np.isfinite(loop)):
        raise ValueError(f"loop must be finite with shape (m, d), m >= 3, got {loop.shape}")
    return loop if np.allclose(loop[0], loop[-1]) else np.vstack([loop, loop[:1]])


def loop_phase(points, loop) -> np.ndarray:
    """Where each point is along a closed loop: arc length of its nearest point on the loop, as a share of the lap.

    Parameters
    ----------
    points : array-like of shape (n, d)
    loop : array-like of shape (m, d)
        One lap; closed by the segment from its last point to its first.

    Returns
    -------
    ndarray of shape (n,)
        In ``[0, 1)``, 0 at ``loop[0]``, increasing in the loop's direction.
    """
    curve = _closed(loop)
    p = np.asarray(points, float)
    seg = np.diff(curve, axis=0)
    length = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(length)])
    total = cum[-1]
    if not total > 0:
        raise ValueError("the loop has zero length")
    flat = p.reshape(-1, curve.shape[1])
    k = min(8, len(curve) - 1)
    idx = cKDTree(curve[:-1]).query(flat, k=k)[1].reshape(len(flat), k)  # a few nearest vertices
    best_d = np.full(len(flat), np.inf)
    best_s = np.zeros(len(flat))
    n_seg = len(seg)
    for shift in (0, -1):  # the segment starting at each candidate vertex, and the one ending there
        j = np.mod(idx + shift, n_seg)
        a, ab = curve[j], seg[j]
        u = np.clip(((flat[:, None, :] - a) * ab).sum(-1) / np.maximum(length[j] ** 2, 1e-300), 0.0, 1.0)
        d = np.linalg.norm(flat[:, None, :] - (a + u[..., None] * ab), axis=-1)
        c = d.argmin(axis=1)
        rows = np.arange(len(flat))
        better = d[rows, c] < best_d
        best_d = np.where(better, d[rows, c], best_d)
        best_s = np.where(better, cum[j[rows, c]] + u[rows, c] * length[j[rows, c]], best_s)
    return np.mod(best_s / total, 1.0)


def _progress(phase):
    """Unwrapped phase (loops), continuous through the wrap from 1 to 0."""
    return np.unwrap(phase, period=1.0)


def _at(t, values, when):
    return float(np.interp(when, t, values))


def _estimate_rate(t, prog, start):
    """Loops per second before ``start``: over the last whole lap if there is one, else the time before ``start``."""
    before = t <= start
    tb, pb = t[before], prog[before]
    if len(tb) < 2 or tb[-1] <= tb[0]:
        raise ValueError("cannot estimate the undisturbed phase rate: no samples before the disturbance; "
                         "give rate=")
    behind = np.nonzero(pb <= pb[-1] - 1.0)[0]  # the phase grows along the loop's direction
    if len(behind):
        return 1.0 / (tb[-1] - tb[behind[-1]])
    half = tb >= tb[0] + 0.5 * (tb[-1] - tb[0])  # a partial lap: its settled second half
    return float((pb[-1] - pb[half][0]) / (tb[-1] - tb[half][0]))


def phase_rate(t, path, loop, until) -> float:
    """Phase rate of a path along a loop before time ``until``, loops/s.

    Over the last whole lap before ``until`` if the path made one, else over
    the second half of the time before ``until``.  ``t`` (n,) s, ``path``
    (n, d) m, ``loop`` (m, d) one lap (see :func:`loop_phase`).
    """
    t = np.asarray(t, float)
    return _estimate_rate(t, _progress(loop_phase(path, loop)), float(until))


def recovery_measures(t, path, loop, start, end, *, stop=None, tol=RETURN_TOL, rate=None, undisturbed=None,
                      held=False, reference=None, skip_tol=SKIP_TOL) -> dict:
    """How a path recovers from one disturbance acting over ``[start, end]``.

    Parameters
    ----------
    t : array-like of shape (n,)
        Increasing times, s.
    path : array-like of shape (n, d)
        Positions, m.
    loop : array-like of shape (m, d)
        One lap of the loop, m (closed from its last point to its first): the
        phase is the nearest-point arc length along it (:func:`loop_phase`).
    start, end : float
        The disturbance's window, s.
    stop : float, optional
        End of the window measured (the next disturbance, default ``t[-1]``).
    tol : float
        Distance the path must come back within, m.
    rate : float, optional
        Undisturbed phase rate, loops/s; default estimated from the path
        before ``start`` (over the last whole lap, or the second half of
        the time before ``start``).  Ignored with ``undisturbed``.
    undisturbed : array-like of shape (n, d), optional
        The same run without the disturbance, at the same times: its own
        phase progress is then the reference (exact for a loop run at
        uneven speed).
    held : bool
        The disturbance blocked the arm (a hold): the arm could only move
        along the loop after ``end``.
    reference : array-like of shape (p, d), optional
        Polyline the deviation is measured to (e.g. every lap of the
        demonstration), default the closed ``loop``.
    skip_tol : float
        Share of a lap above which ``skipped`` is True.

    Returns
    -------
    dict
        ``max_deviation`` (m, largest distance to ``reference`` over
        ``[start, stop]``); ``return_time`` (s after ``end`` at which the
        distance is back within ``tol``, first time after the largest
        deviation; 0 if it never left; None if it does not come back before
        ``stop``); ``returned_at`` (s, absolute, or None); ``phase_before``
        and ``phase_after`` (share of the lap at ``start`` and at the return,
        or at ``stop``); ``progress`` (loops advanced from ``start`` to the
        return, unwrapped); ``undisturbed_progress`` (what the undisturbed
        run covers in that time); ``phase_shift`` (``progress −
        undisturbed_progress``, loops: negative behind an undisturbed run,
        positive ahead); ``skipped_share`` (loops advanced beyond what an
        undisturbed run covers in the time the arm was free to move, i.e.
        from ``start`` for a push and from ``end`` for a hold, floored at 0:
        the part of the lap the arm did not trace); ``skipped``
        (``skipped_share > skip_tol``).
    """
    t = np.asarray(t, float)
    path = np.asarray(path, float)
    if t.ndim != 1 or path.ndim != 2 or len(path) != len(t) or len(t) < 2:
        raise ValueError(f"t must have shape (n,) and path (n, d), n >= 2, got {t.shape} and {path.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be increasing")
    stop = float(t[-1] if stop is None else stop)
    if not t[0] <= start <= end <= stop <= t[-1]:
        raise ValueError(f"need t[0] <= start <= end <= stop <= t[-1], got {t[0]:g}, {start:g}, {end:g}, "
                         f"{stop:g}, {t[-1]:g}")
    curve = _closed(loop)
    ref = curve if reference is None else np.asarray(reference, float)
    dist = point_to_curve_distance(path, ref)
    win = (t >= start) & (t <= stop)
    tw, dw = t[win], dist[win]
    i_max = int(np.argmax(dw))
    max_dev = float(dw[i_max])
    after = (tw >= max(end, tw[i_max])) & (dw <= tol)
    if max_dev <= tol:
        returned_at = float(end)
    elif after.any():
        returned_at = float(tw[np.argmax(after)])
    else:
        returned_at = None
    t_a = stop if returned_at is None else returned_at

    prog = _progress(loop_phase(path, curve))
    progress = _at(t, prog, t_a) - _at(t, prog, start)
    free_from = end if held else start
    if undisturbed is not None:
        up = _progress(loop_phase(np.asarray(undisturbed, float), curve))
        expected = _at(t, up, t_a) - _at(t, up, start)
        free = _at(t, up, start + (t_a - free_from)) - _at(t, up, start)
    else:
        r = _estimate_rate(t, prog, start) if rate is None else float(rate)
        expected, free = r * (t_a - start), r * (t_a - free_from)
    skipped = max(0.0, progress - free)
    return {
        "max_deviation": max_dev,
        "return_time": None if returned_at is None else max(0.0, returned_at - end),
        "returned_at": returned_at,
        "phase_before": float(np.mod(_at(t, prog, start), 1.0)),
        "phase_after": float(np.mod(_at(t, prog, t_a), 1.0)),
        "progress": float(progress),
        "undisturbed_progress": float(expected),
        "phase_shift": float(progress - expected),
        "skipped_share": float(skipped),
        "skipped": bool(skipped > skip_tol),
    }


# ------------------------------------------------------------------ clock-driven fields
class TrackedReference:
    """A time-indexed reference followed with proportional feedback: ``v(x, t) = ṙ(t) + k (r(t) − x)``.

    This is how a clock-driven primitive is put on a velocity-controlled
    arm: the primitive is integrated open-loop (its clock runs whatever the
    arm does) and a Cartesian tracking term pulls the arm to it.  After a
    push the feedback brings the arm back to where the clock now is; after a
    hold the arm chases a reference that moved on.

    Parameters
    ----------
    t : array-like of shape (n,)
        Increasing times, s (the simulation's, from 0).
    positions : array-like of shape (n, d)
        Reference positions ``r``, m.
    gain : float
        Feedback gain ``k``, 1/s.
    velocities : array-like of shape (n, d), optional
        ``ṙ``, m/s; default the second-order finite differences of
        ``positions`` in ``t``.

    Calling it as ``ref(x, t)`` with ``x`` of shape ``(d,)`` returns the
    command ``(d,)``, m/s, with ``r`` and ``ṙ`` linearly interpolated (held
    at the last sample after ``t[-1]``).  ``time_varying`` is True, which
    :func:`periodic_ds.sim.simulate` reads to pass the time.
    """

    time_varying = True

    def __init__(self, t, positions, *, gain=10.0, velocities=None):
        self.t = np.asarray(t, float)
        self.positions = np.asarray(positions, float)
        if self.t.ndim != 1 or self.positions.ndim != 2 or len(self.t) != len(self.positions) or len(self.t) < 3:
            raise ValueError(f"t must have shape (n,) and positions (n, d), n >= 3, got {self.t.shape} and "
                             f"{self.positions.shape}")
        if np.any(np.diff(self.t) <= 0):
            raise ValueError("t must be increasing")
        self.gain = _number(gain, "gain")
        if self.gain < 0:
            raise ValueError(f"gain must be non-negative, got {gain}")
        self.velocities = (np.gradient(self.positions, self.t, axis=0, edge_order=2) if velocities is None
                           else np.asarray(velocities, float))
        if self.velocities.shape != self.positions.shape:
            raise ValueError(f"velocities must have shape {self.positions.shape}, got {self.velocities.shape}")
        self._dt = float(self.t[1] - self.t[0])
        self._uniform = bool(np.allclose(np.diff(self.t), self._dt))

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Reference position (m) and velocity (m/s) at time ``t`` (s), each of shape (d,)."""
        if self._uniform:
            s = min(max((t - self.t[0]) / self._dt, 0.0), len(self.t) - 1.0)
            i = min(int(s), len(self.t) - 2)
            w = s - i
            return ((1 - w) * self.positions[i] + w * self.positions[i + 1],
                    (1 - w) * self.velocities[i] + w * self.velocities[i + 1])
        pos = np.array([np.interp(t, self.t, c) for c in self.positions.T])
        vel = np.array([np.interp(t, self.t, c) for c in self.velocities.T])
        return pos, vel

    def __call__(self, x, t):
        r, rdot = self.at(float(t))
        return rdot + self.gain * (r - np.asarray(x, float))


def dmp_field(dmp, x0, seconds, *, gain=10.0, dt=0.002) -> TrackedReference:
    """A fitted rhythmic DMP as a field for :func:`periodic_ds.sim.simulate`.

    The DMP is rolled out open-loop from ``x0`` for ``seconds``
    (``dmp.rollout(x0, t_max=seconds, dt=dt)``, started at the phase of the
    demonstrated sample nearest ``x0``) and followed with
    :class:`TrackedReference`: ``v(x, t) = ṙ(t) + gain (r(t) − x)``.

    Parameters
    ----------
    dmp : fitted RhythmicDMP
        Anything with ``rollout(x0, t_max=, dt=) -> (n, d)``.
    x0 : array-like of shape (d,)
        Start, m (the arm's start position).
    seconds : float
        Length of the reference, s (at least the simulation's).
    gain : float
        Feedback gain, 1/s.
    dt : float
        Step of the rollout, s.
    """
    path = np.asarray(dmp.rollout(np.asarray(x0, float), t_max=float(seconds), dt=float(dt)), float)
    return TrackedReference(np.arange(len(path)) * float(dt), path, gain=gain)
