"""The steps of :meth:`periodic_ds.PeriodicDS.fit`, each a function of arrays (paper eqs. 1–16).

laps → frame → normalisation → GP fields → energy trainings → rhythm
calibration → checks.  Each step is separately testable; the estimator only
chains them.  The reasoning behind each choice is in ``docs/design.md``.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..datasets import estimate_period as _estimate_period
from ..datasets import medoid_lap, split_laps, winding_laps
from ..dynamics import (
    GPVelocityField,
    OrientationTracker,
    PhaseRate,
    arc_at_times,
    fit_clock,
    fit_phase_rate,
    follow_loop,
    loop_geometry,
    loop_point,
    nearest_on_loop,
    node_speeds,
    resample_loop,
    tangent_directions,
)
from ..evaluation import CORE_LIMITS, reproduce
from ..geometry import angular_backtracking, area_centroid, loop_phases, tangent_turns, winding_number
from ..metrics import bounding_box_diagonal, check_dt, estimate_loop_period, rollout_horizon, stall_limit

__all__ = ["energy_schedule", "frame", "select_laps", "normalise", "fit_fields", "fit_attitude", "band_samples",
           "inner_point", "geodesic_center", "initial_center", "reference_lap", "flow_phases", "validation_score",
           "travel_orientation", "calibrate_rhythm", "settled_loop", "learn_phase", "calibrate_phase", "bounded_rate",
           "recording_clock", "rollout_check", "CHECK_LIMITS", "PHASE_DEFAULTS"]

#: the phase law's loop resolution, harmonics of t(φ) and roughness penalty (docs/design.md, section 2.9)
PHASE_DEFAULTS = {"n_nodes": 256, "n_harmonics": 10, "ridge": 1e-6,
                  "calibration_rounds": 2}

#: a calibrated phase law keeps every node speed at least this many times the stall check's limit
STALL_MARGIN = 1.2
#: limits of the rollout check (fractions of the diagonal; speed: of the demonstrated median)
CHECK_LIMITS = {"mean": 0.015, "worst": 0.05, "coverage": 0.05, "min_speed": 0.3}


def energy_schedule(energy_type: str, k: int) -> str:
    """The energy of restart ``k``: ``energy_type``, or for ``"auto"`` the flow first, then alternating.

    A shape the flow fits is certified by construction; one it does not fit
    (a thin, deeply concave loop) gets the paper's energy every other
    restart (docs/design.md, section 2.17, with the schedules measured).
    """
    if energy_type != "auto":
        return energy_type
    return "flow" if k % 2 == 0 else "neum"


def frame(positions: np.ndarray, plane) -> tuple[np.ndarray, np.ndarray]:
    """Origin ``(D,)`` and orthonormal basis ``(D, D)`` whose first two columns span the periodic plane.

    Planar data keeps the identity.  ``plane="pca"``: principal axes of the
    positions ``(n, D)`` by decreasing spread, the first axis' largest
    component made positive and the basis right-handed.  A pair of indices:
    those axes, then the others in order (a permutation).
    """
    dim = positions.shape[1]
    if dim == 2:
        return np.zeros(2), np.eye(2)
    if isinstance(plane, str):
        origin = positions.mean(0)
        _, _, vt = np.linalg.svd(positions - origin, full_matrices=True)
        basis = vt.T.copy()
        for k in range(dim):  # a deterministic sign per axis
            if basis[np.argmax(np.abs(basis[:, k])), k] < 0:
                basis[:, k] *= -1
        if np.linalg.det(basis) < 0:
            basis[:, -1] *= -1
        return origin, basis
    pair = [int(i) for i in plane]
    if not all(0 <= i < dim for i in pair):
        raise ValueError(f"plane indices {pair} out of range for {dim}-D data")
    order = pair + [i for i in range(dim) if i not in pair]
    return np.zeros(dim), np.eye(dim)[:, order]


def _whole_laps(y: np.ndarray) -> list:
    """Slices of the whole laps of ``y (n, D)``: period on the periodic pair ``y[:, :2]``, cut where the laps agree
    best in all coordinates (:func:`~periodic_ds.datasets.split_laps`, ``anchor="consistent"``); without a period
    (or a cut), where the angle about the pair's area centroid completes each turn
    (:func:`~periodic_ds.datasets.winding_laps`: a two-lap recording of uneven laps)."""
    period = _estimate_period(y[:, :2])
    return (split_laps(y, period=period, anchor="consistent") if period is not None else []) or winding_laps(y)


def select_laps(ys: list, mode: str) -> tuple[list, dict]:
    """The samples to learn from, as ``(demonstration index, slice)`` pairs, and what was done.

    ``ys[k] (n_k, D)`` are the demonstrations in frame coordinates.  ``mode``
    "all" keeps every sample; "medoid" cuts each demonstration into whole laps
    (period measured on the periodic pair ``ys[k][:, :2]``, cut where its laps
    agree best in all coordinates: :func:`~periodic_ds.datasets.split_laps`
    with ``anchor="consistent"``) and keeps the lap closest to all the others
    (:func:`~periodic_ds.datasets.medoid_lap`).  With fewer than two laps it
    keeps everything.
    """
    cands = []
    for j, y in enumerate(ys):
        sl = _whole_laps(y)
        cands += [(j, s) for s in sl] if sl else [(j, slice(0, len(y)))]
    info = {"mode": "all", "n_laps": len(cands)}
    if mode == "all" or len(cands) < 2:
        return [(j, slice(None)) for j in range(len(ys))], info
    k, cost = medoid_lap([ys[j][s] for j, s in cands])
    j, s = cands[k]
    info.update(mode="medoid", demonstration=int(j), start=int(s.start), stop=int(s.stop),
                cost=[float(c) for c in cost])
    return [(j, s)], info


def normalise(ys: list, yvel: list) -> tuple[np.ndarray, float, list, list]:
    """``offset (2,)``, ``scale`` and the normalised periodic pair's positions and velocities.

    ``p_n = (p − offset) / scale`` with ``offset`` the mean of the planar
    samples and ``scale`` their RMS radius about it.
    """
    plane = np.concatenate([y[:, :2] for y in ys])
    offset = plane.mean(0)
    scale = float(np.sqrt(((plane - offset) ** 2).sum(-1).mean()))
    return offset, scale, [(y[:, :2] - offset) / scale for y in ys], [v[:, :2] / scale for v in yvel]


def fit_fields(npos: list, nvel: list, zs: list, *, gp_max_points: int, track_max_points: int, track_band: float,
               random_state=None) -> tuple[GPVelocityField, GPVelocityField | None]:
    """The GP of ``[o_x, o_y, speed]`` on ``p_n`` (``o(x)``, the original system) and the tracker ``f`` (eq. 16).

    ``zs[k] (n_k, D − 2)`` are the tracked coordinates; the tracker is
    ``None`` when they are empty.  The speed output's prior mean is the mean
    speed, so it does not fade away from the data.
    """
    speed = np.linalg.norm(np.concatenate(nvel), axis=-1)
    targets = np.column_stack([np.concatenate(nvel), speed])
    gp = GPVelocityField(max_points=gp_max_points, random_state=random_state).fit(
        np.concatenate(npos), targets, center_y=[False, False, True])
    q = zs[0].shape[1]
    if q == 0:
        return gp, None
    tp, tz = band_samples(npos, zs, float(track_band))
    tracker = GPVelocityField(max_points=track_max_points, random_state=random_state).fit(
        tp, tz, center_y=[True] * q)
    return gp, tracker


def fit_attitude(npos: list, orientations: list, dt: float, *, gain: float, speed_factor: float, max_points: int,
                 band: float, random_state=None) -> OrientationTracker:
    """The orientation tracker of a pose skill (docs/design.md, "Pose skills").

    ``orientations[k] (n_k, 4)`` are unit quaternions (scalar-last) at the
    normalised plane points ``npos[k] (n_k, 2)``; ``r(p_n)`` is fitted like
    the tracker ``f`` (same band copies, :func:`band_samples`), about
    ``R̄ = Rotation.mean``.  The angular speed bound is ``speed_factor`` × the
    largest demonstrated angular speed (consecutive samples ``dt`` apart) plus
    ``gain · π``, the largest feedback term.
    """
    rates = [(Rotation.from_quat(q[1:]) * Rotation.from_quat(q[:-1]).inv()).magnitude() / dt
             for q in orientations if len(q) > 1]
    bound = float(speed_factor) * float(max(np.concatenate(rates).max(), 0.0)) + float(gain) * np.pi
    rots = Rotation.from_quat(np.concatenate(orientations))
    per_demo = [len(p) for p in npos]

    def with_band(p, r):
        parts = np.split(r, np.cumsum(per_demo)[:-1])
        return band_samples(npos, parts, float(band))

    return OrientationTracker.fit(np.concatenate(npos), rots, gain=float(gain), max_angular_speed=bound,
                                  max_points=max_points, random_state=random_state, band_points=with_band)


def band_samples(npos: list, zs: list, band: float) -> tuple[np.ndarray, np.ndarray]:
    """Training samples of the tracker ``f``: each ``(p, z)`` and, when ``band > 0``, ``z`` again at ``p ± band·n``.

    ``n`` is the planar unit normal of the path at the sample; the side
    alternates from one sample to the next (``+`` first); samples where the
    path does not move get no copy.

    Parameters
    ----------
    npos : list of ndarray (n_k, 2)
        Normalised periodic pair of each demonstration.
    zs : list of ndarray (n_k, m)
        Tracked coordinates.
    band : float
        Offset in normalised units (the RMS radius is 1).

    Returns
    -------
    p : ndarray (N, 2)
    z : ndarray (N, m)
    """
    ps, out = [np.concatenate(npos)], [np.concatenate(zs)]
    if band > 0:
        for p, z in zip(npos, zs):
            t = np.gradient(p, axis=0) if len(p) > 1 else np.zeros_like(p)
            norm = np.linalg.norm(t, axis=-1)
            keep = norm > 1e-12 * max(1.0, float(np.abs(p).max()))
            side = np.where(np.arange(int(keep.sum())) % 2 == 0, 1.0, -1.0)[:, None]
            nrm = np.column_stack([-t[keep, 1], t[keep, 0]]) / norm[keep, None]
            ps.append(p[keep] + band * side * nrm)
            out.append(z[keep])
    return np.concatenate(ps), np.concatenate(out)


def _interior_grid(npos: list, n: int, max_curve: int, indexing: str):
    """The samples ``x``, the first loop ``curve`` (at most about ``max_curve`` points), an ``n × n`` grid
    ``(n, n, 2)`` over the samples' box (``np.meshgrid`` ``indexing``) and its interior ``(n, n)`` by winding number.

    Warns when nothing is inside; the centre then starts at the mean of the samples (the callers return zeros).
    """
    x = np.concatenate(npos)
    lo, hi = x.min(0), x.max(0)
    grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n), indexing=indexing), -1)
    curve = npos[0][:: max(1, len(npos[0]) // max_curve)]
    inside = np.abs(winding_number(grid.reshape(-1, 2), curve)).reshape(n, n) >= 0.5
    if not inside.any():  # stacklevel: this helper, its caller, initial_center, then the fit
        warnings.warn("no interior point found: the centre starts at the mean of the samples", stacklevel=4)
    return x, curve, grid, inside


def inner_point(npos: list, n: int = 48, max_curve: int = 400) -> np.ndarray:
    """The interior point ``(2,)`` about which the first loop is most star-shaped (normalised units).

    Among interior points of an ``n × n`` grid, minimise
    :func:`~periodic_ds.geometry.angular_backtracking` (0 where every ray
    crosses the loop once) plus ``0.3 × (1 − clearance / max clearance)``.
    """
    x, curve, grid, inside = _interior_grid(npos, n, max_curve, "xy")
    if not inside.any():
        return np.zeros(2)
    cand = grid[inside]
    dist = cKDTree(x).query(cand)[0]
    score = angular_backtracking(cand, curve) + 0.3 * (1.0 - dist / dist.max())
    return cand[np.argmin(score)]


def _interior_graph(grid, inside):
    """The interior points ``pts (m, 2)`` of an ``n × n`` grid ``(n, n, 2)``, the sparse graph joining each to its
    8 neighbours inside (edge weights: their distances) and the indices ``part`` of its largest connected part."""
    n = grid.shape[0]
    index = np.full((n, n), -1)
    index[inside] = np.arange(int(inside.sum()))
    pts = grid[inside]
    pairs = []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):  # each neighbour pair once
        i0, i1, j0, j1 = max(0, -di), n - max(0, di), max(0, -dj), n - max(0, dj)
        a, b = index[i0:i1, j0:j1], index[i0 + di:i1 + di, j0 + dj:j1 + dj]
        ok = (a >= 0) & (b >= 0)
        pairs.append(np.stack([a[ok], b[ok]], axis=1))
    ij = np.concatenate(pairs)
    weight = np.linalg.norm(pts[ij[:, 0]] - pts[ij[:, 1]], axis=1)
    graph = coo_matrix((weight, (ij[:, 0], ij[:, 1])), shape=(len(pts), len(pts))).tocsr()
    _, label = connected_components(graph, directed=False)
    return pts, graph, np.flatnonzero(label == np.bincount(label).argmax())


def geodesic_center(npos: list, n: int = 48, max_curve: int = 400) -> np.ndarray:
    """The interior point ``(2,)`` from which the first loop's interior is least far to walk (normalised units).

    The interior points of an ``n × n`` grid (by winding number) are joined
    to their 8 neighbours inside; SciPy's Dijkstra gives the shortest paths
    within the interior.  Returns the point of the largest connected part
    that minimises its eccentricity (the longest shortest path to another
    interior point) minus its clearance (distance to the samples): the middle
    of a thin bent band, where :func:`inner_point` may sit at one end of it.
    docs/design.md, section 2.6, says why the flow energy starts there.
    """
    x, _, grid, inside = _interior_grid(npos, n, max_curve, "ij")
    if not inside.any():
        return np.zeros(2)
    lo, hi = x.min(0), x.max(0)
    pts, graph, part = _interior_graph(grid, inside)
    clearance = cKDTree(x).query(pts[part])[0]
    unit = 1e-9 * np.linalg.norm(hi - lo)

    def best(eccentricity):  # ties (a symmetric loop has several middles) go to the first in grid order
        score = np.round((eccentricity - clearance) / unit)
        return int(np.argmin(score)), score

    # The paths to the nodes on the interior's rim (fewer than 8 neighbours inside) give each node a lower bound
    # of its eccentricity.  If the node that minimises the bounded score has its bound as its true eccentricity
    # (one more Dijkstra), no other node can score lower: the exact answer at a fraction of all pairs' cost.
    degree = np.diff((graph + graph.T).indptr)
    rim = part[degree[part] < 8]
    k, score = best(dijkstra(graph, directed=False, indices=rim)[:, part].max(axis=0))
    exact = dijkstra(graph, directed=False, indices=part[k])[part].max()
    if np.round((exact - clearance[k]) / unit) != score[k]:
        k, _ = best(dijkstra(graph, directed=False, indices=part)[:, part].max(axis=1))
    return pts[part][k]


def initial_center(center_init, npos: list, to_normalised, kind: str = "neum") -> np.ndarray:
    """The initial centre ``(2,)`` (normalised units) of ``center_init`` for an energy of ``kind``.

    "auto" (:func:`geodesic_center` for the flow energy, :func:`inner_point`
    for the paper's: docs/design.md, section 2.6), "inner", "geodesic",
    "centroid" (of the enclosed area), "mean" (the origin of the normalised
    coordinates) or a point in user units, mapped by ``to_normalised``.
    """
    if isinstance(center_init, str):
        if center_init == "auto":
            center_init = "geodesic" if kind == "flow" else "inner"
        if center_init == "mean":
            return np.zeros(2)
        if center_init == "centroid":
            return area_centroid(npos[0])
        if center_init == "inner":
            return inner_point(npos)
        if center_init == "geodesic":
            return geodesic_center(npos)
        raise ValueError("center_init must be 'auto', 'inner', 'geodesic', 'centroid', 'mean' or a point, "
                         f"got {center_init!r}")
    return to_normalised(center_init)


def reference_lap(npos: list) -> np.ndarray:
    """The lap ``(n, 2)`` that the flow's phases are measured on: the medoid of the demonstrations' whole laps.

    Each demonstration ``npos[k] (n_k, 2)`` is cut into whole laps as in
    :func:`select_laps`, and a cut is kept only if its tangent turns once
    (:func:`~periodic_ds.geometry.tangent_turns`: a period estimated from
    laps of very different durations can span two laps).  With none, the
    laps are cut where the angle about the area centroid completes each
    turn.  With still none, the first demonstration, cut into as many
    pieces of equal arc length as its tangent turns, gives its first piece.
    """
    laps = []
    for y in npos:
        y = np.asarray(y, float)
        laps += [lap for lap in (y[s] for s in _whole_laps(y)) if abs(tangent_turns(lap)) == 1]
    if laps:
        return laps[medoid_lap(laps)[0]]
    y = np.asarray(npos[0], float)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(y, axis=0), axis=1))])
    return y[arc <= arc[-1] / max(1, abs(tangent_turns(y)))]


def flow_phases(npos: list, x) -> np.ndarray:
    """Initial phases ``(N,)`` of the training positions ``x (N, 2)`` for :func:`periodic_ds.energy.train_flow`.

    The arc-length phase of each position's nearest point on
    :func:`reference_lap` (:func:`periodic_ds.geometry.loop_phases`).
    """
    return loop_phases(np.asarray(x, float), reference_lap(npos))


def validation_score(energy, data, level: float) -> dict:
    """Geometric validation of a trained energy (lower is better): level error, grid sides, inward gradients."""
    with torch.no_grad():
        dev = float((energy(data.x) - level).abs().mean() / level)
        wrong = (data.grid_sign * (energy(data.grid) - level) <= 0).double()
        inside = data.grid_sign < 0
        wrong_in = float(wrong[inside].mean()) if inside.any() else 0.0
        wrong_out = float(wrong[~inside].mean()) if (~inside).any() else 0.0
    _, g = energy.energy_and_gradient(data.x)
    inward = float(((g * data.normals).sum(-1) < 0).double().mean())
    return {"level_error": dev, "grid_wrong_inside": wrong_in, "grid_wrong_outside": wrong_out,
            "inward_gradient": inward, "score": dev + wrong_in + wrong_out + inward}


def travel_orientation(energy, data) -> float:
    """``±1``: the demonstrated direction of travel relative to ``∇V`` turned by +90°."""
    _, g = energy.energy_and_gradient(data.x.double())
    t = tangent_directions(g, 1.0)
    return 1.0 if float((t * data.xdot.double()).sum()) >= 0 else -1.0


def calibrate_rhythm(system, max_gain: float = 2.0) -> float:
    """Speed gain that gives the settled loop the demonstrated period.

    One rollout from the demonstration's first point over
    :func:`~periodic_ds.metrics.rollout_horizon` measures the settled period
    ``T_rep`` (:func:`~periodic_ds.datasets.estimate_loop_period` on its last
    two thirds); the gain is ``speed_gain · T_rep / T_demo``, clipped to
    ``[1/max_gain, max_gain]``.  Only the motion along the level set changes,
    never the convergence of ``V`` (eq. 15).  ``1`` when the demonstrated
    period was not measured.
    """
    if not system.period_measured:
        return 1.0
    period = system.period
    dt = check_dt(period)
    path = system.rollout(system.demonstrations[0][0], t_max=rollout_horizon(period), dt=dt)
    rep = estimate_loop_period(path[len(path) // 3:], dt)
    if not np.isfinite(rep) or rep <= 0:
        return 1.0
    return float(np.clip(system.speed_gain * rep / period, 1 / max_gain, max_gain))


def settled_loop(system, n_nodes: int = PHASE_DEFAULTS["n_nodes"]) -> tuple[np.ndarray | None, str]:
    """The loop the system settles on, as ``n_nodes`` nodes in the normalised plane, in the direction of travel.

    One rollout from the demonstration's first point over
    :func:`~periodic_ds.metrics.rollout_horizon` (step
    :func:`~periodic_ds.metrics.check_dt`); its last lap runs from the final
    sample back to its closest return between 0.7 and 1.3 settled periods
    earlier.  Returns ``(nodes, "")``, or ``(None, reason)`` when the
    rollout does not settle on a closed loop (no period, or a last lap that
    does not close within 1 % of the demonstration's diagonal plus one step).
    """
    period = system.period
    dt = check_dt(period)
    path = system.rollout(system.demonstrations[0][0], t_max=rollout_horizon(period), dt=dt)
    plane = system.normalised_plane(path)
    rep = estimate_loop_period(path[len(path) // 3:], dt)
    if not (np.isfinite(rep) and rep > 0):
        return None, "the rollout from the demonstration's first point shows no period"
    steps_ = rep / dt
    n = len(plane)
    lo, hi = n - 1 - int(1.3 * steps_), n - 1 - int(0.7 * steps_)
    if lo < 0 or hi <= lo:
        return None, "the rollout is shorter than 1.3 settled periods"
    gap = np.linalg.norm(plane[lo:hi] - plane[-1], axis=1)
    j = lo + int(np.argmin(gap))
    diag = bounding_box_diagonal(system.normalised_plane(np.concatenate(system.demonstrations)))
    step = float(np.linalg.norm(np.diff(plane[j:], axis=0), axis=1).max())  # the closest return is within a step
    if gap[j - lo] > 0.01 * diag + step:
        return None, f"the settled rollout does not close (gap {100 * gap[j - lo] / diag:.1f}% of the diagonal)"
    return resample_loop(plane[j:-1], n_nodes), ""


def learn_phase(system, *, n_nodes: int = PHASE_DEFAULTS["n_nodes"],
                n_harmonics: int = PHASE_DEFAULTS["n_harmonics"], ridge: float = PHASE_DEFAULTS["ridge"],
                hold_period: bool = False, demonstrations=None,
                calibration_rounds: int = PHASE_DEFAULTS["calibration_rounds"]):
    """The phase law of ``system`` (docs/design.md, section 2.9): its system, or ``None``, and a record.

    The loop is :func:`settled_loop`; each demonstration is followed along
    it (:func:`periodic_ds.dynamics.follow_loop`) and ``t(φ)`` is learned
    from all of them by :func:`periodic_ds.dynamics.fit_phase_rate`, weighted
    by the demonstrated speed and held at each demonstration's first sample;
    ``t'`` is kept above ``(Λ/2π) / v̄`` (``v̄`` the speed bound), so that
    the law never asks for more than the bound allows and the period stays
    ``2πκ``.  The rate is then refined against the reproductions themselves
    (:func:`calibrate_phase`, ``calibration_rounds`` rounds; 0 skips it).
    Only the speed along the level set changes, so eq. 15 holds as before.
    ``demonstrations`` (user coordinates, default the system's own) are the
    recordings the timing is learned from: all laps, even where the shape
    was learned from one (``laps="medoid"``).  ``hold_period=True`` keeps
    one lap at the demonstrated period
    (``system.period``) instead of the least-squares one.  ``None`` (with
    the reason in the record) when the loop does not settle
    or the demonstrations do not go round it.
    """
    nodes, reason = settled_loop(system, n_nodes)
    if nodes is None:
        return None, {"phase_law": False, "phase_reason": reason}
    geometry = loop_geometry(nodes)
    recordings = system.demonstrations if demonstrations is None else demonstrations
    phases, times, weights = [], [], []
    for d in recordings:
        xn = system.normalised_plane(d)
        phases.append(follow_loop(geometry, xn))
        times.append(np.arange(len(xn)) * system.dt)
        speed = np.linalg.norm(np.gradient(xn, system.dt, axis=0), axis=1)
        weights.append(speed + 1e-3 * max(float(np.median(speed)), 1e-300))
    period = system.period if hold_period and system.period_measured else None
    try:
        rate = fit_phase_rate(phases, times, weights, n_harmonics=n_harmonics, ridge=ridge, period=period)
    except ValueError as exc:
        return None, {"phase_law": False, "phase_reason": str(exc)}
    rate = bounded_rate(system, geometry, rate)
    law = system.replace(tangential="phase", phase_loop=nodes, phase_speed=node_speeds(geometry, rate),
                         speed_gain=1.0)
    laps = float(sum(p[-1] - p[0] for p in phases) / (2 * np.pi))
    record = {"phase_law": True, "phase_reason": "", "phase_laps": laps}
    if calibration_rounds > 0:
        first = system.normalised_plane(recordings[0])
        median = float(np.median(np.linalg.norm(np.diff(first, axis=0), axis=-1))) / system.dt
        stall = stall_limit(first, system.dt, max(system.dt, system.period / 10))[0]
        law, rate, calib = calibrate_phase(law, rate, recordings, rounds=calibration_rounds,
                                           hold_period=period is not None, min_speed=STALL_MARGIN * stall * median)
        record.update(calib)
    record["phase_period_s"] = rate.period
    return law, record


def bounded_rate(system, geometry, rate: PhaseRate) -> PhaseRate:
    """``rate`` with ``t'(φ) ≥ (Λ/2π) / v̄`` (normalised units): never faster along the loop than the speed bound."""
    v_bound = system.max_speed / system.scale
    return rate._replace(min_fraction=float(min(1.0, geometry.length / (2 * np.pi * v_bound * rate.kappa))))


def _reproduction_error(system, recordings) -> tuple[float, list[np.ndarray]]:
    """Mean squared plane distance (normalised units) of the reproductions from each recording's first sample.

    Also returns the reproductions' normalised planes, one ``(n_d, 2)`` per recording.
    """
    planes, total, count = [], 0.0, 0
    for d in recordings:
        path = system.rollout(d[0], t_max=(len(d) - 1) * system.dt, dt=system.dt)
        planes.append(system.normalised_plane(path))
        total += float(((planes[-1] - system.normalised_plane(d)) ** 2).sum())
        count += len(d)
    return total / count, planes


def calibrate_phase(law, rate: PhaseRate, recordings, *, rounds: int = PHASE_DEFAULTS["calibration_rounds"],
                    hold_period: bool = False, max_nfev: int = 30, min_speed: float = 0.0):
    """Refine the phase rate so that the reproductions keep the demonstrated time (docs/design.md, section 2.9).

    :func:`~periodic_ds.dynamics.fit_phase_rate` fits the time of each
    phase; what Table II measures is the distance at each time between the
    reproduction from a recording's first sample and the recording.  Each
    round rolls the current law out from every recording's first sample
    (the real system, eq. 15 and all) and splits each reproduction into its
    arc length along the loop and its offset from it.  The rate
    coefficients ``(log κ, b, c)`` are then fitted by
    :func:`scipy.optimize.least_squares` to the recordings, with the
    reproduction's motion along the loop given exactly by
    :func:`~periodic_ds.dynamics.arc_at_times` and the measured transient
    (the gap between the rolled-out and the exact arc length, and the
    offset) held fixed.  A round's law is kept only if its real
    reproductions are closer, so calibration never makes them worse, and
    only if no node speed falls below ``min_speed`` (normalised units per
    second: :func:`learn_phase` passes the stall check's limit with a
    margin), so that it never makes the law stall.  ``hold_period`` keeps ``κ``.  Returns ``(law, rate, record)``; the
    record holds the reproductions' RMS plane distance to the recordings
    (user units) before and after, and the number of rounds kept.
    """
    geometry = loop_geometry(law.phase_loop)
    nodes_arc = []
    targets = [law.normalised_plane(d) for d in recordings]
    times = [np.arange(len(d)) * law.dt for d in recordings]
    for x in targets:
        j, f, _ = nearest_on_loop(geometry, x[0])
        nodes_arc.append(float(geometry.cum[j] + f * geometry.lengths[j]))
    n_h = len(rate.cos_coef)

    def rate_of(p):
        kappa = rate.kappa if hold_period else float(np.exp(p[0]))
        return bounded_rate(law, geometry, PhaseRate(kappa, p[1:1 + n_h].copy(), p[1 + n_h:].copy()))

    best_err, planes = _reproduction_error(law, recordings)
    start_err = best_err
    kept = 0
    p = np.concatenate([[np.log(rate.kappa)], rate.cos_coef, rate.sin_coef])
    current = law
    for _ in range(int(rounds)):
        shifts, offsets = [], []
        for t, ell0, plane in zip(times, nodes_arc, planes):
            real = follow_loop(geometry, plane) * geometry.length / (2 * np.pi)
            real = real - real[0] + ell0
            shifts.append(real - arc_at_times(geometry, current.phase_speed, ell0, t))
            offsets.append(plane - loop_point(geometry, real))

        def residual(q, shifts=shifts, offsets=offsets):
            speeds = node_speeds(geometry, rate_of(q))
            return np.concatenate([
                (loop_point(geometry, arc_at_times(geometry, speeds, ell0, t) + sh) + off - x).ravel()
                for x, t, ell0, sh, off in zip(targets, times, nodes_arc, shifts, offsets)])

        q = least_squares(residual, p, x_scale="jac", max_nfev=max_nfev).x
        candidate_rate = rate_of(q)
        speeds = node_speeds(geometry, candidate_rate)
        if speeds.min() < min_speed:  # closer in time, but it would stall on part of the loop
            break
        candidate = law.replace(phase_speed=speeds)
        err, cand_planes = _reproduction_error(candidate, recordings)
        if not err < best_err:
            break
        best_err, planes, p, current, rate = err, cand_planes, q, candidate, candidate_rate
        kept += 1
    return current, rate, {"phase_calibration_rounds": kept,
                           "phase_rmse_before": float(np.sqrt(start_err) * law.scale),
                           "phase_rmse_after": float(np.sqrt(best_err) * law.scale)}


def recording_clock(system, recordings, dts) -> tuple:
    """``system`` with the recordings' own clock (``recording_clock``; docs/design.md, section 2.29) and a record.

    ``recordings``: every recording given to ``fit`` (user coordinates, all
    laps), ``dts`` their sample times.  A system without the phase law, or
    recordings that do not go round its loop, keep no clock (the record says
    why).
    """
    if system.phase_loop is None:
        return system, {"clock_reason": "no phase law"}
    planes = [system.normalised_plane(r) for r in recordings]
    try:
        clock, offsets, record = fit_clock(loop_geometry(system.phase_loop), planes, dts,
                                           system.max_speed / system.scale)
    except ValueError as exc:
        return system, {"clock_reason": str(exc)}
    record["clock_rmse"] = float(record["clock_rmse"] * system.scale)  # user units
    record["clock_period_s"] = float(2 * np.pi / clock.omega)
    return system.replace(recording_clock={"omega": clock.omega, "offsets": offsets, "phases": clock.start}), record


def rollout_check(system) -> dict:
    """Validation of a candidate system by rollouts (ranks the restarts).

    Rolls out from the demonstration's first point, 8 points on the border of
    a box 1.5× the demonstration's extent and a 4 × 4 grid inside it
    (:func:`~periodic_ds.evaluation.reproduce`) over
    :func:`~periodic_ds.metrics.rollout_horizon`, and checks the last 1.5
    periods in the periodic plane against :data:`CHECK_LIMITS`.  ``score``
    adds the relative excesses; ``quality`` is the larger of the mean and
    worst distances relative to their limits (``≤ 1`` when they pass).
    ``within_core``: the same figures are within the core check's limits
    (:data:`~periodic_ds.evaluation.CORE_LIMITS`, looser than these, which
    pick among restarts): a kept candidate that fails this check but not
    those is not worth a warning (docs/design.md, section 2.7).
    """
    period = system.period
    t_max = rollout_horizon(period)
    summary, *_ = reproduce(system, t_max=t_max, dt=check_dt(period), n_starts=8, n_grid=4,
                            settle_fraction=min(0.5, 1.5 * period / t_max), in_plane=True)
    w = summary["worst_over_starts"]
    mean, worst, cover, speed = w["mean"], w["worst"], w["coverage_worst"], w["min_speed"]
    lim = CHECK_LIMITS
    rel = (mean / lim["mean"], worst / lim["worst"], cover / lim["coverage"])
    speed_lim = min(lim["min_speed"], w["min_speed_limit"])  # stall_limit: as slow as the demonstration may be
    excess = sum(max(0.0, r - 1) for r in rel) + max(0.0, 1 - speed / speed_lim)
    core = (mean <= CORE_LIMITS["loop_mean_rel"] and worst <= CORE_LIMITS["loop_worst_rel"]
            and cover <= CORE_LIMITS["loop_coverage_worst_rel"] and speed >= speed_lim)
    return {"check_mean": mean, "check_worst": worst, "check_coverage": cover, "check_min_speed": speed,
            "check_min_speed_limit": float(speed_lim), "passed": bool(excess == 0), "score": float(excess),
            "quality": float(max(rel[:2])), "within_core": bool(core)}
