"""Planar geometry of closed demonstrated curves (batched NumPy).

These helpers give the training loss what the paper's loss does not see:
which side of the demonstrated loop is *inside*.  The orthogonality term
``tanh(γ cos²)`` of eq. 5 is blind to the sign of ``∇V · n``, so a level set
may fold back on itself along the demonstration; knowing the outward normal
and the interior lets the loss rule that out (see
:func:`periodic_ds.energy.energy_loss`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ._geometry_numba import winding_numbers

__all__ = [
    "signed_area",
    "area_plane",
    "area_centroid",
    "winding_number",
    "turns",
    "tangent_turns",
    "outward_normals",
    "point_to_curve_distance",
    "loop_phases",
    "angular_backtracking",
    "ray_crossings",
]


def signed_area(curve: np.ndarray) -> float:
    """Signed area enclosed by a polyline closed by its last-to-first segment.

    Parameters
    ----------
    curve : ndarray of shape (n, 2)

    Returns
    -------
    float
        Positive for a counter-clockwise curve.  A curve drawn ``k`` times
        gives ``k`` times the area of one loop.
    """
    x, y = curve[:, 0], curve[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def area_plane(curves) -> tuple[np.ndarray, np.ndarray]:
    """The plane in which closed curves in ``D ≥ 2`` dimensions enclose most area: origin ``(D,)``, basis ``(D, D)``.

    Each curve ``(n_k, D)``, closed by its last-to-first segment, has the area
    bivector ``A_k = ½ Σ_i (y_i y_{i+1}ᵀ − y_{i+1} y_iᵀ)`` (``y`` about its mean;
    in 3-D the vector area ``½ Σ y_i × y_{i+1}`` in matrix form).  The first
    two columns of the basis span the plane of the leading singular pair of
    ``Σ_k A_k``; the others complete it, orthonormal.  A straight lead-in or a
    slow drift encloses little area, so unlike the plane of largest spread
    this one stays with the loop (``datasets.loop_span`` is judged in it before
    the lead-in is known).  Origin: the mean of all samples.
    """
    curves = [np.asarray(c, float) for c in curves]
    dim = curves[0].shape[1]
    bivector = np.zeros((dim, dim))
    for c in curves:
        y = c - c.mean(axis=0)
        nxt = np.roll(y, -1, axis=0)
        bivector += 0.5 * (y.T @ nxt - nxt.T @ y)
    u = np.linalg.svd(bivector)[0]
    basis = np.linalg.qr(np.column_stack([u[:, :2], np.eye(dim)]))[0][:, :dim]
    return np.concatenate(curves).mean(axis=0), basis


def area_centroid(curve: np.ndarray) -> np.ndarray:
    """Centroid of the area enclosed by a closed polyline, shape ``(2,)``.

    Unlike the mean of the samples it does not move where the demonstration
    slowed down (dense samples).  Falls back to the sample mean when the
    enclosed area is negligible.
    """
    x, y = curve[:, 0], curve[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    scale = np.ptp(curve, axis=0).prod()
    if abs(a) < 1e-9 * max(scale, 1e-300):
        return curve.mean(axis=0)
    cx = ((x + xn) * cross).sum() / (6 * a)
    cy = ((y + yn) * cross).sum() / (6 * a)
    return np.array([cx, cy])


def winding_number(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """Winding number of a closed polyline around each point.

    Parameters
    ----------
    points : ndarray of shape (..., 2)
    curve : ndarray of shape (n, 2)
        Closed by its last-to-first segment.

    Returns
    -------
    ndarray of shape (...)
        Sum of the signed angles subtended by the segments, over ``2π``.
    """
    p = np.asarray(points, dtype=float)
    c = np.ascontiguousarray(curve, dtype=float)
    if p.shape[-1:] != (2,) or c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
        raise ValueError(f"winding_number needs points (..., 2) and a curve (n, 2), got {p.shape} and {c.shape}")
    return winding_numbers(np.ascontiguousarray(p.reshape(-1, 2)), c).reshape(p.shape[:-1])


def turns(curve: np.ndarray) -> float:
    """Number of times a closed polyline winds around its area centroid.

    ``|w(c)|`` with ``c`` = :func:`area_centroid` and ``w`` =
    :func:`winding_number`; a curve drawn ``k`` times around a convex loop
    gives ``k``.

    Parameters
    ----------
    curve : ndarray of shape (n, 2)
        Closed by its last-to-first segment.

    Returns
    -------
    float
    """
    curve = np.asarray(curve, dtype=float)
    return abs(float(winding_number(area_centroid(curve)[None], curve)[0]))


def tangent_turns(curve: np.ndarray) -> int:
    """Turning number of a closed polyline: the turns of its tangent, ``±1`` for any simple loop (any shape).

    The sum of the turning angles between consecutive segments, closing
    segment included, over ``2π``, rounded (it is an integer for a closed
    polyline).  Unlike :func:`turns` it needs no centre, so it counts the laps
    of a shape that is not star-shaped; a curve drawn ``k`` times gives
    ``±k``, positive counter-clockwise.  Repeated points are skipped.

    Parameters
    ----------
    curve : ndarray of shape (n, 2)

    Returns
    -------
    int
    """
    closed = np.vstack([curve, curve[:1]]).astype(float)
    seg = np.diff(closed, axis=0)
    seg = seg[np.linalg.norm(seg, axis=1) > 0]
    if len(seg) < 2:
        return 0
    a = np.arctan2(seg[:, 1], seg[:, 0])
    return int(np.round(np.sum(np.angle(np.exp(1j * (np.roll(a, -1) - a)))) / (2 * np.pi)))


def outward_normals(velocities: np.ndarray, orientation: float) -> np.ndarray:
    """Unit outward normals of a curve from its velocities.

    Parameters
    ----------
    velocities : ndarray of shape (n, 2)
    orientation : float
        Sign of the curve's signed area (``+1`` counter-clockwise).

    Returns
    -------
    ndarray of shape (n, 2)
        The velocity turned by −90° for a counter-clockwise curve (+90°
        otherwise), normalised.  Rows with zero velocity are zero.
    """
    v = np.asarray(velocities, dtype=float)
    n = np.stack([v[:, 1], -v[:, 0]], axis=-1) * np.sign(orientation)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def _nearest_on_polyline(flat: np.ndarray, curve: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance ``(m,)`` to an open polyline's nearest segment, that segment's index ``(m,)`` and fraction ``(m,)``.

    Candidate segments are those touching one of the 8 nearest vertices (a
    k-d tree), so the cost is ``O(m log n)`` rather than ``O(m n)``.
    """
    tree = cKDTree(curve)
    k = min(8, len(curve))
    _, idx = tree.query(flat, k=k)
    idx = np.atleast_2d(idx.T).T if k == 1 else idx
    rows = np.arange(len(flat))
    best = np.full(len(flat), np.inf)
    seg, frac = np.zeros(len(flat), dtype=int), np.zeros(len(flat))
    for shift in (0, -1):  # segment starting at the vertex, and the one ending there
        i0 = np.clip(idx + shift, 0, len(curve) - 2)
        a, b = curve[i0], curve[i0 + 1]
        ab = b - a
        t = np.clip(((flat[:, None, :] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0, 1)
        d = np.linalg.norm(flat[:, None, :] - (a + t[..., None] * ab), axis=-1)
        j = d.argmin(axis=1)
        better = d[rows, j] < best
        best = np.where(better, d[rows, j], best)
        seg, frac = np.where(better, i0[rows, j], seg), np.where(better, t[rows, j], frac)
    return best, seg, frac


def point_to_curve_distance(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest *segment* of a polyline.

    Parameters
    ----------
    points : ndarray of shape (..., d)
    curve : ndarray of shape (n, d)
        Treated as an open polyline of ``n − 1`` segments.

    Returns
    -------
    ndarray of shape (...)

    Notes
    -----
    Candidate segments are found with a k-d tree on the vertices (the nearest
    segment touches one of the few nearest vertices, for curves sampled
    evenly enough), so the cost is ``O(m log n)`` rather than ``O(m n)``.
    """
    p = np.asarray(points, dtype=float)
    return _nearest_on_polyline(p.reshape(-1, p.shape[-1]), np.asarray(curve, float))[0].reshape(p.shape[:-1])


def loop_phases(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """Phase of each point on a closed loop: ``2π`` × the arc length of its nearest point, over the loop's length.

    Parameters
    ----------
    points : ndarray of shape (m, 2)
    loop : ndarray of shape (n, 2), n ≥ 3
        One lap, closed by its last-to-first segment.

    Returns
    -------
    ndarray of shape (m,)
        Radians in ``[0, 2π)`` from ``loop[0]``, increasing counter-clockwise:
        along a clockwise loop they run from ``0`` down to ``−2π``.  The
        phases :func:`periodic_ds.energy.train_flow` starts from.
    """
    loop = np.asarray(loop, float)
    if loop.ndim != 2 or loop.shape[1] != 2 or len(loop) < 3:
        raise ValueError(f"loop_phases needs a loop of at least 3 points of shape (n, 2), got {loop.shape}")
    closed = np.vstack([loop, loop[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    _, seg, frac = _nearest_on_polyline(np.asarray(points, float).reshape(-1, 2), closed)
    s = arc[seg] + frac * (arc[seg + 1] - arc[seg])
    theta = 2 * np.pi * np.mod(s / arc[-1], 1.0)
    return theta if signed_area(loop) >= 0 else -theta


def angular_backtracking(centers: np.ndarray, curve: np.ndarray) -> np.ndarray:
    """How far a closed curve fails to be star-shaped about each candidate centre.

    Seen from a centre ``c``, a curve that every ray from ``c`` crosses once
    turns monotonically around ``c``.  This sums the polar-angle steps that go
    against the curve's overall sense of rotation:

        B(c) = Σ_i max(0, −s Δφ_i(c)) / (2π k),    s = sign(Σ_i Δφ_i(c)),

    with ``k ≥ 1`` the number of turns (a curve drawn ``k`` times counts
    once), so ``B = 0`` exactly when the curve is star-shaped about ``c``.

    Parameters
    ----------
    centers : ndarray of shape (m, 2)
    curve : ndarray of shape (n, 2)

    Returns
    -------
    ndarray of shape (m,)
    """
    a = curve[None, :, :] - centers[:, None, :]
    b = np.roll(curve, -1, axis=0)[None, :, :] - centers[:, None, :]
    dphi = np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], (a * b).sum(-1))
    total = dphi.sum(-1, keepdims=True)
    turns = np.maximum(np.abs(total) / (2 * np.pi), 1.0)
    return np.maximum(0.0, -np.sign(total) * dphi).sum(-1) / (2 * np.pi) / turns[..., 0]


def ray_crossings(center: np.ndarray, points: np.ndarray, curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of the ray from ``center`` through each point with a closed curve.

    Parameters
    ----------
    center : ndarray of shape (2,)
    points : ndarray of shape (m, 2)
    curve : ndarray of shape (n, 2)
        Closed by its last-to-first segment.

    Returns
    -------
    before, beyond : ndarrays of shape (m,) of int
        Number of crossings between ``center`` and the point, and beyond the
        point (the ray ``center + t (p − center)``, ``t ∈ (0, 1]`` and
        ``t > 1``).
    """
    a = curve
    e = np.roll(curve, -1, axis=0) - a  # (n, 2) segment vectors
    d = points - center  # (m, 2) ray directions
    w = a[None, :, :] - center  # (1, n, 2)
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    den = cross(d[:, None, :], e[None, :, :])  # (m, n)
    ok = np.abs(den) > 1e-15
    den = np.where(ok, den, 1.0)
    t = cross(w, e[None, :, :]) / den  # ray parameter
    s = cross(w, d[:, None, :]) / den  # segment parameter
    hit = ok & (s >= 0) & (s < 1) & (t > 0)
    return (hit & (t <= 1)).sum(1), (hit & (t > 1)).sum(1)

