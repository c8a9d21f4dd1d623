"""Accuracy measures for periodic reproductions (batched NumPy).

For a periodic skill the reproduction need not be in phase with the
demonstration; what matters is that the settled loop lies on the demonstrated
curve, covers all of it, and keeps moving.  Phase-free measures:
:func:`loop_errors`, :func:`hausdorff`, :func:`mean_curve_distance`, and the
order-aware :func:`frechet` and :func:`dtw` (best over one period, see
:func:`period_slice`).  Time-aligned measures of the paper, which compare
samples taken at equal times: :func:`rmse`, :func:`swept_error_area`.
Timing and convergence: :func:`estimate_loop_period` (re-exported from
:mod:`periodic_ds.datasets`, where the period estimators live), :func:`period_error`,
:func:`time_to_converge`, :func:`basin_coverage`.  The rollouts of the checks:
:func:`rollout_horizon` (how long) and :func:`check_dt` (the step).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .datasets import estimate_loop_period
from .geometry import point_to_curve_distance

__all__ = [
    "loop_errors",
    "bounding_box_diagonal",
    "tail",
    "min_speed",
    "stall_limit",
    "rmse",
    "swept_error_area",
    "hausdorff",
    "mean_curve_distance",
    "frechet",
    "dtw",
    "period_slice",
    "estimate_loop_period",
    "rollout_horizon",
    "check_dt",
    "period_error",
    "time_to_converge",
    "basin_coverage",
    "basin_starts",
    "ring_starts",
    "detours",
    "settled_on_loop",
    "periodic_floor",
    "phase_aligned",
]


def bounding_box_diagonal(points) -> float:
    """Length of the diagonal of the axis-aligned bounding box of ``points (n, d)``."""
    p = np.asarray(points, float).reshape(-1, np.shape(points)[-1])
    return float(np.linalg.norm(np.ptp(p, axis=0)))


def loop_errors(loop, demonstration) -> dict:
    """Distances between a reproduced loop and the demonstrated curve, both ways.

    Parameters
    ----------
    loop : ndarray of shape (m, d)
        Samples of the reproduced (settled) trajectory.
    demonstration : ndarray of shape (n, d)
        The demonstrated positions, taken as a polyline.

    Returns
    -------
    dict
        ``mean``, ``worst``: distance from each loop point to the demonstrated
        polyline (mean and maximum); ``coverage_mean``, ``coverage_worst``:
        distance from each demonstrated point to the loop polyline (how well
        the loop covers the whole shape); ``hausdorff`` = max of the two
        worst cases.  All in the data's units.
    """
    loop = np.asarray(loop, float)
    demo = np.asarray(demonstration, float)
    to_demo = point_to_curve_distance(loop, demo)
    to_loop = point_to_curve_distance(demo, loop)
    return {
        "mean": float(to_demo.mean()),
        "worst": float(to_demo.max()),
        "coverage_mean": float(to_loop.mean()),
        "coverage_worst": float(to_loop.max()),
        "hausdorff": float(max(to_demo.max(), to_loop.max())),
    }


def tail(trajectories, fraction=0.5):
    """Last ``fraction`` of each trajectory, ``(..., n, d) -> (..., k, d)``."""
    traj = np.asarray(trajectories)
    k = max(2, int(round(traj.shape[-2] * fraction)))
    return traj[..., -k:, :]


def min_speed(trajectories, dt, window=None) -> np.ndarray:
    """Smallest average speed over windows of a trajectory.

    Parameters
    ----------
    trajectories : ndarray of shape (..., n, d)
    dt : float
    window : int, optional
        Window length in steps (default: a tenth of the trajectory).  Averaging
        over a window tells a stall from the slow corner of a loop.

    Returns
    -------
    ndarray of shape (...)
        ``min over windows of (path length in window) / (window duration)``.
    """
    traj = np.asarray(trajectories, float)
    step = np.linalg.norm(np.diff(traj, axis=-2), axis=-1)
    n = step.shape[-1]
    w = max(1, n // 10 if window is None else int(window))
    c = np.concatenate([np.zeros(step.shape[:-1] + (1,)), np.cumsum(step, axis=-1)], axis=-1)
    windowed = (c[..., w:] - c[..., :-w]) / (w * dt)
    return windowed.min(axis=-1)


def stall_limit(demonstration, dt: float, window_s: float, ratio: float = 0.3) -> tuple[float, float]:
    """The limit of the ``min_speed`` checks, and the demonstration's own slowest stretch.

    A settled loop stalls when its slowest stretch (:func:`min_speed` over
    windows of ``window_s`` seconds) runs far below the demonstrated median
    speed.  The limit is ``ratio`` of that median, or half the
    demonstration's own slowest stretch over windows of the same duration,
    whichever is lower: a system that replays the demonstrated timing
    (``tangential="phase"``) is as slow as the demonstration where the
    demonstration was slow, and that is not a stall (docs/design.md,
    section 2.18).  A stall, a stretch that tends to zero speed, fails both.

    Parameters
    ----------
    demonstration : ndarray (n, d)
    dt : float
        Its sample time (s).
    window_s : float
        Window duration (s) of the rollout's ``min_speed``.
    ratio : float
        The limit for a demonstration that is never slow.

    Returns
    -------
    (limit, demo_ratio) : tuple of float
        Both relative to the demonstrated median speed.
    """
    x = np.asarray(demonstration, float)
    median = float(np.median(np.linalg.norm(np.diff(x, axis=0), axis=-1))) / dt
    if not median > 0:
        return float(ratio), float("nan")
    w = int(np.clip(round(window_s / dt), 1, len(x) - 1))
    own = float(min_speed(x, dt, window=w)) / median
    return float(min(ratio, max(0.5 * own, 0.25 * ratio))), own


# --------------------------------------------------------------------------
# Time-aligned, shape, timing and convergence measures
# --------------------------------------------------------------------------


def _positions(x) -> np.ndarray:
    """Positions of a :class:`~periodic_ds.datasets.Demonstration` or an array, as floats."""
    return np.asarray(getattr(x, "positions", x), float)


def _common_length(reproduction, demonstration):
    """Both arrays truncated along axis ``-2`` to their common number of samples."""
    r = _positions(reproduction)
    d = _positions(demonstration)
    if r.ndim < 2 or d.ndim < 2:
        raise ValueError(f"expected arrays of shape (..., n, d), got {r.shape} and {d.shape}")
    if r.shape[-1] != d.shape[-1]:
        raise ValueError(f"dimension mismatch: {r.shape[-1]} vs {d.shape[-1]}")
    k = min(r.shape[-2], d.shape[-2])
    if k < 1:
        raise ValueError("empty trajectory")
    return r[..., :k, :], d[..., :k, :]


def rmse(reproduction, demonstration, *, per_coordinate: bool = False) -> np.ndarray | float:
    """Time-aligned root-mean-square error (the paper's RMSE).

    Sample ``i`` of the reproduction is compared with sample ``i`` of the
    demonstration, both taken at the same times ``t_i = i dt``::

        RMSE = sqrt( (1/k) Σ_{i<k} ||r_i − d_i||² ),    k = min(n_r, n_d)

    Both trajectories are **truncated to their common length** ``k`` (the
    first ``k`` samples are kept).  ``per_coordinate=True`` averages the
    squared error over the ``d`` coordinates as well, as the paper's code
    does (``RMSE / √d``).  Being phase-sensitive, it is large for a
    reproduction on the right loop but out of phase; see :func:`hausdorff`,
    :func:`frechet` or :func:`loop_errors` for phase-free measures.

    Parameters
    ----------
    reproduction : ndarray of shape (..., n_r, d)
        One or a batch of trajectories (leading axes are batch axes).
    demonstration : ndarray of shape (n_d, d) or (..., n_d, d)
        Broadcast against the batch axes of ``reproduction``.

    Returns
    -------
    float or ndarray of shape (...)
        A float for a single (2-D) reproduction.
    """
    r, d = _common_length(reproduction, demonstration)
    sq = np.sum((r - d) ** 2, axis=-1)
    out = np.sqrt(np.mean(sq, axis=-1) / (r.shape[-1] if per_coordinate else 1))
    return float(out) if np.ndim(out) == 0 else out


def _cross2(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _triangle_area_2d(a, b, c):
    return 0.5 * np.abs(_cross2(b - a, c - a))


def _segment_crossing(p0, p1, q0, q1):
    """Proper crossing of segments p0p1 and q0q1 (2-D, batched): ``(mask, point)``."""
    r, s = p1 - p0, q1 - q0
    den = _cross2(r, s)
    ok = np.abs(den) > 1e-300
    safe = np.where(ok, den, 1.0)
    w = q0 - p0
    t = _cross2(w, s) / safe
    u = _cross2(w, r) / safe
    hit = ok & (t > 0) & (t < 1) & (u > 0) & (u < 1)
    return hit, p0 + t[..., None] * r


def _quad_area_2d(a, b, c, d):
    """Unsigned area of the quadrilateral a→b→c→d, crossed ones split at the crossing."""
    shoelace = 0.5 * np.abs(_cross2(a, b) + _cross2(b, c) + _cross2(c, d) + _cross2(d, a))
    hit_ab_cd, x = _segment_crossing(a, b, c, d)  # demonstrated and reproduced segments cross
    hit_bc_da, y = _segment_crossing(b, c, d, a)  # the two connecting "rungs" cross
    area_x = _triangle_area_2d(a, x, d) + _triangle_area_2d(x, b, c)
    area_y = _triangle_area_2d(a, b, y) + _triangle_area_2d(y, c, d)
    return np.where(hit_ab_cd, area_x, np.where(hit_bc_da, area_y, shoelace))


def swept_error_area(reproduction, demonstration, *, split_crossed: bool = True) -> np.ndarray | float:
    """Swept error area (SEA) between time-aligned reproduction and demonstration.

    After Khansari-Zadeh & Billard (SEDS): the area swept by the segment
    joining the demonstration to the reproduction at equal times, i.e. the sum
    of the areas of the quadrilaterals with vertices ``d_i, d_{i+1}, r_{i+1},
    r_i``::

        SEA = Σ_{i=0}^{k-2} A(d_i, d_{i+1}, r_{i+1}, r_i),   k = min(n_r, n_d)

    Both trajectories are truncated to their common length ``k`` as in
    :func:`rmse`.

    Definition of ``A``:

    * ``d = 2``: a simple (convex or concave) quadrilateral gets its exact
      area by the shoelace formula ``½ |Σ_j x_j y_{j+1} − x_{j+1} y_j|``.  A
      *crossed* (self-intersecting) quadrilateral — the demonstrated and
      reproduced segments cross, or the two connecting segments ``d_i r_i``
      and ``d_{i+1} r_{i+1}`` cross — is split at the crossing point into its
      two triangles and the (unsigned) triangle areas are added, so that
      opposite lobes never cancel.
    * ``d = 3``: the quadrilateral is in general not planar; ``A`` is the area
      of the two 3-D triangles ``(d_i, d_{i+1}, r_{i+1})`` and
      ``(d_i, r_{i+1}, r_i)`` (``½ ||(b − a) × (c − a)||`` each), a
      triangulated approximation of the swept ruled surface.
    * other ``d``: :class:`ValueError`.

    ``split_crossed=False`` gives the paper code's convention in 2-D: the
    shoelace formula for every quadrilateral, so that the two lobes of a
    crossed one partly cancel.

    Parameters
    ----------
    reproduction : ndarray of shape (..., n_r, d)
    demonstration : ndarray of shape (n_d, d) or (..., n_d, d)

    Returns
    -------
    float or ndarray of shape (...)
        In squared data units.  For two concentric circles of radii ``1`` and
        ``1.2`` traversed in phase over one loop, this tends to the annulus
        area ``π (1.2² − 1)``.
    """
    r, d = _common_length(reproduction, demonstration)
    r, d = np.broadcast_arrays(r, d)
    dim = r.shape[-1]
    a, b = d[..., :-1, :], d[..., 1:, :]
    c, e = r[..., 1:, :], r[..., :-1, :]
    if dim == 2 and not split_crossed:  # the paper's code: the shoelace formula throughout
        area = 0.5 * np.abs(_cross2(a, b) + _cross2(b, c) + _cross2(c, e) + _cross2(e, a))
    elif dim == 2:
        area = _quad_area_2d(a, b, c, e)
    elif dim == 3:
        area = 0.5 * (np.linalg.norm(np.cross(b - a, c - a), axis=-1)
                      + np.linalg.norm(np.cross(c - a, e - a), axis=-1))
    else:
        raise ValueError(f"swept_error_area needs 2-D or 3-D positions, got d={dim}")
    out = area.sum(axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def hausdorff(a, b) -> float:
    """Hausdorff distance between two curves taken as polylines.

    ::

        H(A, B) = max( max_{p ∈ a} dist(p, B),  max_{q ∈ b} dist(q, A) )

    where ``dist(p, B)`` is the distance from a sample to the nearest segment
    of the other polyline (:func:`periodic_ds.geometry.point_to_curve_distance`).
    Phase-free: a time-shifted copy of a loop has ``H ≈ 0``.

    Parameters
    ----------
    a : ndarray of shape (n, d)
    b : ndarray of shape (m, d)

    Returns
    -------
    float
    """
    a, b = _positions(a), _positions(b)
    return float(max(point_to_curve_distance(a, b).max(), point_to_curve_distance(b, a).max()))


def mean_curve_distance(a, b) -> float:
    """Symmetric mean distance between two curves taken as polylines.

    ::

        D(A, B) = ½ ( mean_{p ∈ a} dist(p, B) + mean_{q ∈ b} dist(q, A) )

    with ``dist`` the point-to-polyline distance of
    :func:`periodic_ds.geometry.point_to_curve_distance`.  The mean is over
    samples, so densely sampled stretches weigh more.

    Parameters
    ----------
    a : ndarray of shape (n, d)
    b : ndarray of shape (m, d)

    Returns
    -------
    float
    """
    a, b = _positions(a), _positions(b)
    return 0.5 * float(point_to_curve_distance(a, b).mean() + point_to_curve_distance(b, a).mean())


def _cyclic_start(a, b):
    """``b`` (one closed period) rotated to start at its sample nearest ``a[0]``, re-closed."""
    if len(b) > 1 and np.allclose(b[0], b[-1]):
        b = b[:-1]  # drop the closing duplicate before rotating
    k = int(np.argmin(np.sum((b - a[0]) ** 2, axis=-1)))
    b = np.roll(b, -k, axis=0)
    return np.vstack([b, b[:1]])


def _pairwise(a, b):
    return np.sqrt(np.maximum(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1), 0.0))


def _prepare_pair(a, b, cyclic):
    a, b = _positions(a), _positions(b)
    if a.ndim != 2 or b.ndim != 2 or a.shape[-1] != b.shape[-1] or len(a) == 0 or len(b) == 0:
        raise ValueError(f"expected two non-empty arrays (n, d) and (m, d), got {a.shape} and {b.shape}")
    if cyclic:
        b = _cyclic_start(a, b)
    return a, b


def _antidiagonal_dp(dist, combine):
    """Sweep the (n, m) grid by anti-diagonals ``k = i + j`` (vectorised within each).

    ``combine(d_k, up, left, diag)`` returns the value on diagonal ``k`` from
    the local distances and the three predecessors, all indexed by row ``i``
    (``up = F[i-1, j]``, ``left = F[i, j-1]``, ``diag = F[i-1, j-1]``);
    missing predecessors are ``inf``.  Returns the value at ``(n-1, m-1)``
    and, as a second array per diagonal, whatever ``combine`` carries.
    """
    n, m = dist.shape
    inf = np.full(n, np.inf)
    prev1, prev2 = inf.copy(), inf.copy()
    aux1, aux2 = np.zeros(n), np.zeros(n)
    for k in range(n + m - 1):
        i = np.arange(max(0, k - m + 1), min(n - 1, k) + 1)
        dk = dist[i, k - i]
        if k == 0:
            cur, aux = inf.copy(), np.zeros(n)
            cur[0], aux[0] = combine(dk, None, None, None, None, None, None)
        else:
            up = np.where(i > 0, prev1[i - 1], np.inf)
            up_aux = np.where(i > 0, aux1[i - 1], 0.0)
            left, left_aux = prev1[i], aux1[i]
            dg = np.where(i > 0, prev2[i - 1], np.inf)
            dg_aux = np.where(i > 0, aux2[i - 1], 0.0)
            cur, aux = inf.copy(), np.zeros(n)
            cur[i], aux[i] = combine(dk, up, left, dg, up_aux, left_aux, dg_aux)
        prev2, prev1 = prev1, cur
        aux2, aux1 = aux1, aux
    return prev1[n - 1], aux1[n - 1]


def frechet(a, b, *, cyclic: bool = False) -> float:
    """Discrete Fréchet distance between two sampled curves.

    The coupling distance of Eiter & Mannila: with ``D_ij = ||a_i − b_j||``,
    ::

        F_ij = max( D_ij, min(F_{i-1,j}, F_{i,j-1}, F_{i-1,j-1}) ),  F_00 = D_00

    and the distance is ``F_{n-1,m-1}``: the smallest leash length that lets
    both walkers go from start to end without moving backwards.  It respects
    the order of the samples but not their timing, so a reproduction that is
    slower or faster along the right curve scores ``≈ 0``; it does see where
    each curve starts and ends — compute it over one period
    (:func:`period_slice`) and, for loops, with ``cyclic=True``.

    Parameters
    ----------
    a : ndarray of shape (n, d)
    b : ndarray of shape (m, d)
    cyclic : bool, default False
        Treat ``b`` as one closed period of a loop: rotate its samples so that
        it starts at the sample nearest ``a[0]`` and close it (a closing
        duplicate ``b[-1] == b[0]`` is handled).  A cheap alignment (nearest
        start, not a minimum over all rotations); ``a`` should then also be
        one period.

    Returns
    -------
    float

    Notes
    -----
    Exact ``O(nm)`` dynamic programme, swept by anti-diagonals so each of the
    ``n + m − 1`` Python iterations is a vectorised NumPy step; memory
    ``O(nm)`` for the distance matrix.
    """
    a, b = _prepare_pair(a, b, cyclic)

    def combine(dk, up, left, dg, *_):
        if up is None:
            return dk[0], 0.0
        return np.maximum(dk, np.minimum(np.minimum(up, left), dg)), 0.0

    value, _ = _antidiagonal_dp(_pairwise(a, b), combine)
    return float(value)


def dtw(a, b, *, normalize: str | None = "path", cyclic: bool = False) -> float:
    """Dynamic time warping distance with Euclidean local cost.

    With ``D_ij = ||a_i − b_j||`` and the symmetric step pattern
    (steps ``(1,0)``, ``(0,1)``, ``(1,1)``, all of weight 1)::

        C_ij = D_ij + min(C_{i-1,j}, C_{i,j-1}, C_{i-1,j-1}),   C_00 = D_00

    ``C_{n-1,m-1}`` is the smallest *sum* of matched distances over monotone
    warping paths from ``(0, 0)`` to ``(n−1, m−1)``.

    Parameters
    ----------
    a : ndarray of shape (n, d)
    b : ndarray of shape (m, d)
    normalize : {"path", None}, default "path"
        ``"path"``: the sum divided by the number ``L`` of matched pairs on
        that optimal path (``max(n, m) ≤ L ≤ n + m − 1``), i.e. the mean
        matched distance — in data units, comparable across lengths; two
        concentric circles of radii 1 and 1.2 sampled alike give 0.2.
        ``None``: the raw sum ``C_{n-1,m-1}``.  (The path is optimal for the
        sum, not for the mean; on ties the diagonal step is preferred.)
    cyclic : bool, default False
        As in :func:`frechet`: rotate the closed loop ``b`` to start nearest
        ``a[0]``.

    Returns
    -------
    float

    Notes
    -----
    Same anti-diagonal ``O(nm)`` sweep as :func:`frechet`, carrying the path
    length along with the cost.
    """
    if normalize not in ("path", None):
        raise ValueError(f"normalize must be 'path' or None, got {normalize!r}")
    a, b = _prepare_pair(a, b, cyclic)

    def combine(dk, up, left, dg, up_len, left_len, dg_len):
        if up is None:
            return dk[0], 1.0
        cand = np.stack([dg, up, left])  # diagonal first: preferred on ties
        pick = np.argmin(cand, axis=0)
        cols = np.arange(len(dk))
        length = np.stack([dg_len, up_len, left_len])[pick, cols] + 1.0
        return dk + cand[pick, cols], length

    total, length = _antidiagonal_dp(_pairwise(a, b), combine)
    return float(total / length) if normalize == "path" else float(total)


def period_slice(trajectory, dt: float, period: float, *, start: float | None = None) -> np.ndarray:
    """One period of a (batch of) trajectories, as a closed sample run.

    Parameters
    ----------
    trajectory : ndarray of shape (..., n, d)
    dt : float
        Sample step (s).
    period : float
        Period (s); ``p = round(period / dt)`` samples.
    start : float, optional
        Start time (s) of the slice, rounded to the nearest sample.  Default:
        the **last** full period of the trajectory (the settled part of a
        rollout).

    Returns
    -------
    ndarray of shape (..., p + 1, d)
        Samples ``s .. s + p``; both ends included, so a periodic trajectory
        gives a closed curve (last sample ≈ first).
    """
    traj = _positions(trajectory)
    n = traj.shape[-2]
    p = int(round(period / dt))
    if p < 1:
        raise ValueError(f"period {period} shorter than one step dt={dt}")
    s = n - 1 - p if start is None else int(round(start / dt))
    if s < 0 or s + p > n - 1:
        raise ValueError(f"trajectory of {n} samples holds no period of {p} steps starting at sample {s}")
    return traj[..., s : s + p + 1, :]


def _check_period(period) -> float:
    p = float(period)
    if not (np.isfinite(p) and p > 0):
        raise ValueError(f"period must be a positive finite number of seconds, got {period!r}")
    return p


def rollout_horizon(period: float, periods: float = 4.0, minimum: float = 10.0) -> float:
    """Duration (s) of a check's rollout that must settle and then show several periods.

    ::

        t_max = max(minimum, periods · period)

    Parameters
    ----------
    period : float
        The demonstrated period (s), positive.
    periods : float, default 4.0
        Number of periods the rollout covers at least.
    minimum : float, default 10.0
        Shortest rollout (s), so that a fast loop still has time to settle.

    Returns
    -------
    float
    """
    return float(max(float(minimum), float(periods) * _check_period(period)))


def check_dt(period: float) -> float:
    """Integration step (s) of a check's rollout: ``min(0.02, period / 100)``.

    At least 100 steps per period, and never coarser than 0.02 s.

    Parameters
    ----------
    period : float
        The demonstrated period (s), positive.

    Returns
    -------
    float
    """
    return float(min(0.02, _check_period(period) / 100.0))


def period_error(reproduction, demonstration, dt_rep: float, dt_demo: float, *,
                 settle: float = 0.0, signed: bool = False) -> float:
    """Relative error of the reproduced period against the demonstrated one.

    ::

        e = |T_rep − T_demo| / T_demo     (or without |·| if ``signed``)

    with both periods from :func:`estimate_loop_period`.

    Parameters
    ----------
    reproduction : ndarray of shape (n_r, d)
    demonstration : ndarray of shape (n_d, d)
    dt_rep, dt_demo : float
        Their sample steps (s).
    settle : float, default 0.0
        Fraction of the reproduction to skip first (its transient), e.g. 0.5
        for a rollout from a far start.
    signed : bool, default False
        Return ``(T_rep − T_demo) / T_demo`` (positive: reproduction slower).

    Returns
    -------
    float
        ``nan`` if either period cannot be estimated.
    """
    rep = _positions(reproduction)
    t_rep = estimate_loop_period(rep, dt_rep, start=int(settle * rep.shape[-2]))
    t_demo = estimate_loop_period(demonstration, dt_demo)
    err = (t_rep - t_demo) / t_demo
    return float(err if signed else abs(err))


def time_to_converge(trajectory, demonstration, dt: float, tol: float) -> np.ndarray | float:
    """First time after which a trajectory stays within ``tol`` of the demonstrated curve.

    With ``e_i = dist(x_i, demonstration)`` the distance from sample ``i`` to
    the demonstrated polyline
    (:func:`periodic_ds.geometry.point_to_curve_distance`)::

        T = dt · min{ k : e_i ≤ tol for all i ≥ k }

    i.e. one step after the last sample farther than ``tol``; ``0`` if the
    trajectory is always within ``tol``, ``inf`` if its last sample is not
    (never settles within the recorded time).  The result is a sample time, so
    it is at most one step after the continuous-time answer.

    Parameters
    ----------
    trajectory : ndarray of shape (..., n, d)
    demonstration : ndarray of shape (m, d)
    dt : float
    tol : float
        Absolute distance, in data units.

    Returns
    -------
    float or ndarray of shape (...)
    """
    traj = _positions(trajectory)
    err = point_to_curve_distance(traj, _positions(demonstration))  # (..., n)
    bad = ~(err <= tol)  # NaN counts as outside
    n = err.shape[-1]
    last_bad = np.where(bad.any(axis=-1), n - 1 - np.argmax(bad[..., ::-1], axis=-1), -1)
    out = np.where(last_bad == n - 1, np.inf, (last_bad + 1) * dt)
    return float(out) if np.ndim(out) == 0 else out


def basin_coverage(model, demonstration, n: int = 15, margin: float = 0.25, t_max: float = 20.0,
                   dt: float = 0.02, tol: float | None = None) -> dict:
    """Share of a grid of start points whose rollouts settle on the demonstrated loop.

    Start points: an ``n`` per axis grid (``n^d`` points) over the
    demonstration's bounding box enlarged by ``margin × extent`` on each side.
    Each start is rolled out with ``model.rollout(starts, t_max=t_max, dt=dt)``;
    a rollout is *ok* when, over its last 20 % of samples, its distance
    ``e`` to the demonstrated polyline satisfies::

        mean(e) ≤ tol   and   max(e) ≤ 3 tol

    (non-finite rollouts are not ok), and ``coverage = mean(ok)``.

    Parameters
    ----------
    model : object
        Anything with ``rollout(x0, t_max, dt)`` taking ``(m, d)`` starts and
        returning ``(m, steps + 1, d)`` trajectories (e.g.
        :class:`periodic_ds.PeriodicDS`).
    demonstration : ndarray of shape (k, d) or Demonstration
    n : int, default 15
        Grid points per axis.
    margin : float, default 0.25
        Enlargement of the box on each side, as a fraction of its extent.
    t_max, dt : float
        Rollout duration and step (s).
    tol : float, optional
        Absolute tolerance; default 2 % of the demonstration's bounding-box
        diagonal.

    Returns
    -------
    dict
        ``coverage`` (float in [0, 1]), ``starts`` (m, d), ``ok`` (m,) bool,
        plus ``tol`` (float), ``mean_error`` and ``worst_error`` (m,) over the
        last 20 % of each rollout.
    """
    demo = _positions(demonstration)
    starts = basin_starts(demo, n, margin)
    paths = np.asarray(model.rollout(starts, t_max=t_max, dt=dt), float)
    if paths.ndim == 2:  # a single start may come back without its batch axis
        paths = paths[None]
    return {"starts": starts, **settled_on_loop(paths, demo, tol)}


def basin_starts(demonstration, n: int = 15, margin: float = 0.25) -> np.ndarray:
    """The ``n``-per-axis grid of start points of :func:`basin_coverage`, ``(n^d, d)``."""
    demo = _positions(demonstration)
    lo, hi = demo.min(axis=0), demo.max(axis=0)
    pad = margin * (hi - lo)
    axes = [np.linspace(l, h, int(n)) for l, h in zip(lo - pad, hi + pad)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, demo.shape[-1])


def ring_starts(demonstration, n: int = 16, scale: float = 1.5) -> np.ndarray:
    """``n`` starts ``(n, 2)`` on the ellipse ``scale`` times the half-extent of the demonstration's box, about
    its middle (the far field of the detour check, :func:`detours`)."""
    demo = _positions(demonstration)[..., :2]
    lo, hi = demo.min(axis=0), demo.max(axis=0)
    a = 2 * np.pi * np.arange(int(n)) / int(n)
    return (lo + hi) / 2 + scale * (hi - lo) / 2 * np.stack([np.cos(a), np.sin(a)], axis=-1)


def detours(paths, demonstrations, loop=None, resolution: float = 1e-3) -> dict:
    """How much farther than where it started each rollout gets from the demonstrated path.

    ``paths (m, steps, d)``; ``demonstrations``: one ``(n, d)`` array or a
    list of them (each a polyline).  For each path, ``growth = max_t
    d(x(t)) − a(t)`` with ``d`` the distance to the nearest demonstration and
    the allowance ``a(t) = d(x(0))``, as a fraction of the demonstrations'
    bounding-box diagonal.  With ``loop (k, d)`` (the settled loop's samples)
    the allowance is ``max(d(x(0)), d(q(t)))``, ``q(t)`` the loop sample
    nearest to ``x(t)``: a rollout may come as far from the demonstration as
    the loop it settles on is there (where laps drawn apart leave the loop
    between them), but no farther.  The polylines are resampled every
    ``resolution`` × the diagonal and searched with a k-d tree, so ``d`` is
    within half that of the exact distance.  Returns ``growth (m,)``,
    ``worst`` and ``worst_index``.
    """
    demos = [_positions(d) for d in ([demonstrations] if np.ndim(demonstrations) == 2 else demonstrations)]
    diag = bounding_box_diagonal(np.concatenate(demos))
    step = float(resolution) * diag
    dense = []
    for d in demos:
        seg = np.linalg.norm(np.diff(d, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.linspace(0.0, arc[-1], max(2, int(np.ceil(arc[-1] / step)) + 1))
        dense.append(np.stack([np.interp(s, arc, d[:, k]) for k in range(d.shape[1])], axis=1))
    tree = cKDTree(np.concatenate(dense))
    paths = np.asarray(paths, float)
    flat = paths.reshape(-1, paths.shape[-1])
    finite = np.isfinite(flat).all(axis=1)
    dist = np.full(len(flat), np.inf)
    dist[finite] = tree.query(flat[finite])[0]
    dist = dist.reshape(paths.shape[:2])
    allowance = np.repeat(dist[:, :1], dist.shape[1], axis=1)
    if loop is not None and len(loop):
        loop = np.asarray(loop, float)
        loop_dist = tree.query(loop)[0]
        near = np.zeros(len(flat), int)
        near[finite] = cKDTree(loop).query(flat[finite])[1]
        allowance = np.maximum(allowance, loop_dist[near].reshape(dist.shape))
    growth = np.where(np.isfinite(dist).all(axis=1), (dist - allowance).max(axis=1), np.inf) / diag
    k = int(np.argmax(growth)) if len(growth) else 0
    return {"growth": growth, "worst": float(growth[k]) if len(growth) else 0.0, "worst_index": k}


def settled_on_loop(paths, demonstration, tol: float | None = None) -> dict:
    """Which rollouts ``(m, steps, d)`` settle on the demonstration (criterion of :func:`basin_coverage`).

    Returns
    -------
    dict
        ``coverage``, ``ok`` (m,), ``tol``, ``mean_error`` and ``worst_error`` (m,).
    """
    demo = _positions(demonstration)
    if tol is None:
        tol = 0.02 * bounding_box_diagonal(demo)
    settled = tail(np.asarray(paths, float), 0.2)
    finite = np.isfinite(settled).all(axis=(-2, -1))
    err = point_to_curve_distance(np.nan_to_num(settled, nan=0.0, posinf=0.0, neginf=0.0), demo)
    mean_err = np.where(finite, err.mean(axis=-1), np.inf)
    worst_err = np.where(finite, err.max(axis=-1), np.inf)
    ok = finite & (mean_err <= tol) & (worst_err <= 3 * tol)
    return {
        "coverage": float(ok.mean()),
        "ok": ok,
        "tol": float(tol),
        "mean_error": mean_err,
        "worst_error": worst_err,
    }


def phase_aligned(reproduction, demonstration, max_shift: int) -> dict:
    """Time-aligned RMSE and SEA of a reproduction at its own best constant time shift (phase-aligned Table II).

    A reproduction from the demonstration's first point is compared with the
    demonstration sample by sample after dropping its first ``k`` samples,
    ``RMSE_k = rmse(r[k : k + n], d)``, for every ``k ≤ max_shift``; the
    ``k`` of the smallest RMSE is kept (one constant phase offset per
    method: a time shift of ``k`` samples), and the SEA is taken at that
    same shift.  ``max_shift`` should cover a period, so that every
    constant phase is tried on a settled, periodic reproduction.  How
    autonomous replay is judged: docs/design.md, section 2.29.

    Parameters
    ----------
    reproduction : ndarray (n_r, d)
        At least ``n + max_shift`` samples (``n`` the demonstration's).
    demonstration : ndarray (n, d)
    max_shift : int
        Largest shift tried, in samples (``>= 0``).

    Returns
    -------
    dict
        ``rmse``, ``sea`` (this module's conventions) and ``shift`` (samples).
    """
    r = np.asarray(_positions(reproduction), float)
    d = np.asarray(_positions(demonstration), float)
    n, k_max = len(d), int(max_shift)
    if k_max < 0 or len(r) < n + k_max:
        raise ValueError(f"phase_aligned needs a reproduction of at least {n} + max_shift = {n + max(k_max, 0)} "
                         f"samples and max_shift >= 0, got {len(r)} samples and max_shift={max_shift}")
    sq = np.array([np.mean(np.sum((r[k:k + n] - d) ** 2, axis=-1)) for k in range(k_max + 1)])
    k = int(np.argmin(sq))
    return {"rmse": float(np.sqrt(sq[k])), "sea": swept_error_area(r[k:k + n], d), "shift": k}


def periodic_floor(demonstration, dt: float, *, n_harmonics: int | None = None, period: float | None = None) -> dict:
    """The best strictly periodic replay of a demonstration: its lap-to-lap variation on Table II's measures.

    The replay is the demonstration's mean lap at its period: the
    least-squares fit ``F(t) = c + Σ_{k≤K} a_k cos(2πkt/T) + b_k sin(2πkt/T)``
    to every sample (each coordinate), which at each phase is the mean of
    the laps there, smoothed to ``K`` harmonics.  ``T`` minimises the fit's
    error within ±10 % of ``period`` (default: the estimated period).  The
    phase coefficients are fitted too, so the replay's constant phase is the
    best one.  ``F`` is compared with the demonstration sample by sample, as
    in Table II.  A system whose replay is strictly periodic cannot do
    better; one that starts on the demonstration's first point and
    converges to its loop differs from strictly periodic in that first
    transient only.

    Parameters
    ----------
    demonstration : ndarray (n, d)
    dt : float
        Sample time (s).
    n_harmonics : int, optional
        ``K``; default ``min(20, max(3, samples per lap // 8))``.
    period : float, optional
        Rough period (s).

    Returns
    -------
    dict
        ``period`` (s), ``n_harmonics``, ``rmse``, ``sea`` (this module's
        conventions), ``rmse_paper``, ``sea_paper`` (``per_coordinate=True``,
        and in 2-D ``split_crossed=False``) and ``replay`` ``(n, d)``.

    Raises
    ------
    ValueError
        No ``period`` given and none can be estimated.
    """
    x = np.asarray(_positions(demonstration), float)
    n = len(x)
    t = np.arange(n) * float(dt)
    if period is None:
        period = float(estimate_loop_period(x, dt))
        if not (np.isfinite(period) and period > 0):
            raise ValueError("the demonstration shows no period (it does not repeat): a periodic floor needs one; "
                             "pass period=<seconds> if you know it")
    per_lap = max(2, int(round(period / dt)))
    k_max = int(n_harmonics) if n_harmonics is not None else min(20, max(3, per_lap // 8))
    k = np.arange(1, k_max + 1)

    def design(T):
        kt = np.multiply.outer(t, 2 * np.pi * k / T)
        return np.hstack([np.ones((n, 1)), np.cos(kt), np.sin(kt)])

    def error(T):
        a = design(T)
        coef, *_ = np.linalg.lstsq(a, x, rcond=None)
        return float(np.sum((a @ coef - x) ** 2))

    grid = period * np.linspace(0.9, 1.1, 201)
    i = int(np.argmin([error(v) for v in grid]))
    fine = np.linspace(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)], 41)
    T = float(fine[int(np.argmin([error(v) for v in fine]))])
    a = design(T)
    rep = a @ np.linalg.lstsq(a, x, rcond=None)[0]
    return {"period": T, "n_harmonics": k_max, "rmse": rmse(rep, x), "sea": swept_error_area(rep, x),
            "rmse_paper": rmse(rep, x, per_coordinate=True),
            "sea_paper": swept_error_area(rep, x, split_crossed=x.shape[1] != 2), "replay": rep}
