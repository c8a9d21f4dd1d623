"""Perturbations in mid-lap: a blocked robot and pushes off the loop, for periodic-ds and a rhythmic DMP.

No peer measures this; it is where an autonomous system and a clock-driven
one differ.  Each scenario starts on the demonstration's first point and is
perturbed at ``t_p = 1.5 T`` (``T`` the demonstrated period, so in mid-lap
after one settled lap):

* ``hold``: the state is held still for 1 s (the robot is blocked), then
  released.  periodic-ds has no state but the position, so it resumes where
  it stopped.  The DMP's clock keeps running while it is held (its position
  stays, its velocity state is zero).
* ``normal`` / ``tangent``: the state is displaced by a fraction of the
  demonstration's bounding-box diagonal along the outward normal, or
  forward along the tangent, of the demonstrated path at that point.  The
  DMP's phase and velocity state are kept.

A periodic-ds system may also run synchronised (``reference``: a phase
reference, the demonstration's own clock): its clock runs on while it is
held, as the DMP's does, and after the release it catches up along the
loop at up to its speed bound (docs/design.md, section 2.29).

After the release, :func:`recovery` measures the time until the state is
back within 2 % of the diagonal of the demonstrated path for good, the
largest distance from the path until then, and the share of the loop that
the state skipped on its way back (the part of the path ahead of the
perturbation that it never came within 2 % of before it returned);
:func:`phase_error` the phase of a path against a clock and :func:`catch_up`
how a synchronised path gets back in step with it.  Arrays only;
``benchmarks/perturbation.py`` fits, runs and reports.
"""

from __future__ import annotations

import numpy as np

from ..datasets import split_laps
from ..dynamics import loop_geometry, nearest_on_loop, resample_loop, wrap_phase
from ..geometry import point_to_curve_distance, signed_area
from ..metrics import bounding_box_diagonal

__all__ = ["SCENARIOS", "reference_lap", "perturbation", "simulate_system", "simulate_dmp", "recovery", "phase_error",
           "catch_up"]

#: (label, kind, size): size is seconds for "hold", a fraction of the diagonal for pushes
SCENARIOS = (("hold 1 s", "hold", 1.0), ("normal 5%", "normal", 0.05), ("normal 15%", "normal", 0.15),
             ("tangent 5%", "tangent", 0.05), ("tangent 15%", "tangent", 0.15))


def reference_lap(positions: np.ndarray) -> np.ndarray:
    """The demonstrated path the measures refer to: the first whole lap ``(n, 2)`` (the whole recording if none)."""
    laps = split_laps(positions)
    return np.asarray(positions[laps[0]] if laps else positions, float)


def perturbation(lap: np.ndarray, x: np.ndarray, kind: str, size: float, diag: float) -> np.ndarray:
    """The displacement ``(2,)`` of a push of ``size · diag`` at state ``x`` (zero for "hold")."""
    if kind == "hold":
        return np.zeros(2)
    g = loop_geometry(resample_loop(lap, 512))
    j, _, _ = nearest_on_loop(g, x)
    tangent = g.edges[int(j)] / g.lengths[int(j)]
    if kind == "tangent":
        return size * diag * tangent
    # outward normal: the tangent turned clockwise for a counter-clockwise loop
    ccw = signed_area(lap) > 0
    normal = np.array([tangent[1], -tangent[0]]) if ccw else np.array([-tangent[1], tangent[0]])
    if kind != "normal":
        raise ValueError(f"kind must be 'hold', 'normal' or 'tangent', got {kind!r}")
    return size * diag * normal


def _read_from(reference, t0: float):
    """The phase reference read from ``t0`` on (``t ↦ reference(t + t0)``), keeping a clock's analytic rate."""
    if reference is None:
        return None
    if hasattr(reference, "shifted"):
        return reference.shifted(t0)
    return lambda t: reference(np.asarray(t, float) + t0)


def simulate_system(system, x0, *, t_p: float, kind: str, size: float, diag: float, lap, t_after: float,
                    dt: float = 0.01, reference=None) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Run a :class:`~periodic_ds.system.PeriodicSystem` through one scenario.

    ``reference``: a phase reference (``t`` in s from the start of the run ->
    rad) to run synchronised to, which keeps running while the state is
    held; ``None``: the autonomous law.  Returns ``t (n,)``, ``path (n, 2)``,
    the index of the perturbation and the index of the release (equal for a
    push).
    """
    n_p = int(round(t_p / dt))
    before = system.rollout(np.asarray(x0, float), t_max=n_p * dt, dt=dt, phase_reference=reference)
    x = before[-1]
    parts = [before]
    n_h = int(round(size / dt)) if kind == "hold" else 0
    if kind == "hold":
        parts.append(np.repeat(x[None], max(n_h - 1, 0), axis=0))  # held at t_p … t_p + size, released then
        start = x
    else:
        start = x + perturbation(lap, x, kind, size, diag)
    # the rollout after the release starts at step n_p + n_h of the run (the push replaces step n_p)
    after = system.rollout(start, t_max=t_after, dt=dt, phase_reference=_read_from(reference, (n_p + n_h) * dt))
    if kind == "hold" and n_h == 0:
        after = after[1:]  # no hold: the rollout goes on from the last sample
    elif kind != "hold":
        parts[-1] = parts[-1][:-1]  # the push replaces the state at t_p
    parts.append(after)
    path = np.vstack(parts)
    release = len(path) - len(after)
    return np.arange(len(path)) * dt, path, n_p, release


def simulate_dmp(dmp, x0, *, t_p: float, kind: str, size: float, diag: float, lap, t_after: float,
                 dt: float = 0.01) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Run a fitted :class:`~periodic_ds.baselines.RhythmicDMP` through one scenario (RK4, as its rollout).

    While held, the position stays, the velocity state is zero and the
    clock runs; a push moves the position and keeps the phase and velocity
    state.  Same returns as :func:`simulate_system`.
    """
    alpha, beta, tau, omega, goal = dmp.alpha_z, dmp.beta_z_, dmp.tau_, dmp.omega_, dmp.goal_

    def deriv(phase, y, z):
        return omega, z / tau, (alpha * (beta * (goal - y) - z) + dmp.forcing(phase)) / tau

    def step(phase, y, z):
        k1 = deriv(phase, y, z)
        k2 = deriv(phase + 0.5 * dt * k1[0], y + 0.5 * dt * k1[1], z + 0.5 * dt * k1[2])
        k3 = deriv(phase + 0.5 * dt * k2[0], y + 0.5 * dt * k2[1], z + 0.5 * dt * k2[2])
        k4 = deriv(phase + dt * k3[0], y + dt * k3[1], z + dt * k3[2])
        return tuple(s + dt / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip((phase, y, z), k1, k2, k3, k4))

    x0 = np.asarray(x0, float)
    phase, y, z = float(dmp.phase_of(x0[None])[0]), x0.copy(), np.zeros_like(x0)
    n_p = int(round(t_p / dt))
    n_h = int(round(size / dt)) if kind == "hold" else 0
    n_a = int(round(t_after / dt))
    path = [y.copy()]
    for i in range(n_p + n_h + n_a):  # one step at a time: the hold and the push act on the state in between
        if i == n_p and kind != "hold":
            y = y + perturbation(lap, y, kind, size, diag)
            path[-1] = y.copy()
        if n_p <= i < n_p + n_h:  # held: the clock runs, the robot does not move
            phase = phase + omega * dt
            z = np.zeros_like(z)
        else:
            phase, y, z = step(phase, y, z)
        path.append(y.copy())
    path = np.asarray(path)
    return np.arange(len(path)) * dt, path, n_p, n_p + n_h


def phase_error(system, clock, path: np.ndarray, dt: float) -> np.ndarray:
    """``wrap(ψ_clock(t) − ψ(x(t)))`` (rad) along a path ``(n, D)`` sampled every ``dt`` from the run's start.

    ``ψ(x)`` is ``system.clock_phase`` (the state's nearest loop point, on the
    recordings' clock), so any method's path, a DMP's too, is measured with
    the same yardstick: positive when it is behind the clock.
    """
    return wrap_phase(clock(np.arange(len(path)) * dt) - system.clock_phase(path))


def recovery(path: np.ndarray, perturbed: int, release: int, demonstration: np.ndarray, own_loop: np.ndarray,
             dt: float, *, tol: float = 0.02) -> dict:
    """Recovery measures of one perturbed path ``(n, 2)``.

    Parameters
    ----------
    path : ndarray (n, 2)
    perturbed, release : int
        Indices of the perturbation and of the release.
    demonstration : ndarray (m, 2)
        The demonstrated path (all samples, as a polyline); distances are
        fractions of its bounding-box diagonal.
    own_loop : ndarray (k, 2)
        The method's own settled loop without the perturbation (one period
        of its unperturbed run): "back" means back on it, so that a method's
        accuracy on the loop is not counted as a slow recovery.
    dt : float
        The path's step (s).
    tol : float
        Fraction of the diagonal.

    Returns
    -------
    dict
        ``return_time``: seconds after the release until the state is within
        ``tol`` of ``own_loop`` for the rest of the path (``inf`` if never);
        ``return_index``; ``max_distance``: the largest distance from the
        demonstrated path between the release and the return; ``skipped``:
        the share of the loop's length (measured along the demonstration's
        first whole lap) ahead of the perturbation that the state did not come
        within ``tol`` of the demonstration on before its return (0 if it
        returned behind where it was perturbed).
    """
    demo = np.asarray(demonstration, float)
    diag = bounding_box_diagonal(demo)
    own = point_to_curve_distance(path, np.vstack([own_loop, own_loop[:1]])) / diag
    dist = point_to_curve_distance(path, demo) / diag
    far_idx = np.flatnonzero(own[release:] > tol)
    if len(far_idx) == 0:
        ret = release
    elif far_idx[-1] == len(path) - release - 1:
        ret = None
    else:
        ret = release + int(far_idx[-1]) + 1
    end = len(path) - 1 if ret is None else ret
    max_d = float(dist[release:end + 1].max())
    g = loop_geometry(resample_loop(reference_lap(demo), 512))
    j, f, _ = nearest_on_loop(g, path[perturbed - 1:end + 1])
    ell = g.cum[j] + f * g.lengths[j]
    ell_p = float(ell[0])
    ahead = float(np.mod(ell[-1] - ell_p, g.length))
    skipped = 0.0
    if ahead <= 0.5 * g.length:
        n_bins = max(1, int(np.ceil(400 * ahead / g.length)))
        visited = np.mod(ell[dist[perturbed - 1:end + 1] <= tol] - ell_p, g.length)
        hit = np.zeros(n_bins, bool)
        idx = np.floor(visited / max(ahead, 1e-300) * n_bins).astype(int)
        hit[idx[(idx >= 0) & (idx < n_bins)]] = True
        skipped = float((~hit).sum() / n_bins * ahead / g.length)
    return {"return_index": None if ret is None else int(ret),
            "return_time": float("inf") if ret is None else (ret - release) * float(dt),
            "max_distance": max_d, "skipped": skipped}


def catch_up(path: np.ndarray, release: int, error: np.ndarray, demonstration: np.ndarray, dt: float, *,
             locked: float = 0.02) -> dict:
    """How a path gets back in step with a clock after its release.

    Parameters
    ----------
    path : ndarray (n, 2)
    release : int
        Index of the release (of the push).
    error : ndarray (n,)
        The phase error along ``path`` (rad, :func:`phase_error`).
    demonstration : ndarray (m, 2)
        The demonstrated path; distances are fractions of its bounding-box diagonal.
    dt : float
        The path's step (s).
    locked : float
        The phase error (rad) under which the path counts as in step (0.02 rad: 1/300 of a lap).

    Returns
    -------
    dict
        ``catch_up_time``: seconds after the release until ``|error| ≤ locked``
        for the rest of the path (``inf`` if the last sample is not in step);
        ``catch_up_distance``: the largest distance from the demonstrated path
        from the release until then (to the end of the path if never).
    """
    err = np.abs(np.asarray(error, float)[release:])
    bad = np.flatnonzero(err > locked)
    if len(bad) == 0:
        k = 0
    elif bad[-1] == len(err) - 1:
        k = None
    else:
        k = int(bad[-1]) + 1
    end = len(path) - 1 if k is None else release + k
    demo = np.asarray(demonstration, float)
    dist = point_to_curve_distance(np.asarray(path, float)[release:end + 1], demo) / bounding_box_diagonal(demo)
    return {"catch_up_time": float("inf") if k is None else k * float(dt), "catch_up_distance": float(dist.max())}
