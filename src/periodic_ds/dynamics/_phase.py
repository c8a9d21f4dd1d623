"""The phase law: where a state is along the loop, and how fast the demonstration went there.

docs/design.md, section 2.9, states the law and why.  In short:

* The *loop* is a closed polygon of ``M`` nodes ``P_j`` (normalised plane
  coordinates), numbered in the direction of travel, with segments
  ``P_j → P_{j+1}`` (``P_M = P_0``) of lengths ``len_j`` and cumulative
  lengths ``cum_j``; ``Λ = Σ len_j``.
* The *phase* of a state ``x`` is the normalised arc length of its nearest
  point on the loop: with ``j`` the nearest segment and ``f ∈ [0, 1]`` the
  fraction along it, ``φ(x) = 2π (cum_j + f len_j) / Λ ∈ [0, 2π)``.
* The *phase rate* ``ω(φ) = 1 / t'(φ)`` comes from a periodic model of the
  demonstrated time as a function of the unwrapped phase,
  ``t(φ) = κ φ + Σ_k b_k cos kφ + c_k sin kφ`` (:func:`fit_phase_rate`), so
  one lap takes ``T = 2π κ``.
* The law sets the speed along the level set to ``s(x) = (1 − f) s_j +
  f s_{j+1}``, the node speeds ``s_j = ω(φ_j) Λ / 2π`` interpolated along the
  nearest segment.  On the loop the state moves along the polygon, so
  ``φ̇ = 2π s / Λ = ω(φ)`` up to the interpolation.

NumPy for fitting and for arrays of states; :func:`loop_speed_torch` is the
torch reference of the speed that the compiled kernel evaluates.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import torch

__all__ = ["resample_loop", "LoopGeometry", "loop_geometry", "nearest_on_loop", "loop_phase", "follow_loop",
           "PhaseRate", "fit_phase_rate", "node_speeds", "loop_lap_time", "loop_speed_torch", "MIN_RATE_FRACTION",
           "loop_point", "arc_at_times", "segment_times", "nearest_segment_torch"]

#: ``t'(φ)`` is kept at least this fraction of its mean ``κ`` (``ω`` at most ``1/fraction`` times the mean rate)
MIN_RATE_FRACTION = 0.1
_CHUNK = 4096  # states per block of the (states × segments) distance arrays


def resample_loop(points, n_nodes: int) -> np.ndarray:
    """``n_nodes`` points equally spaced in arc length along the closed curve through ``points (n, 2)``.

    The curve is closed from the last point back to the first; the first
    node is ``points[0]``.  Returns ``(n_nodes, 2)``.
    """
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"a loop needs at least 3 points of shape (n, 2), got {p.shape}")
    if n_nodes < 3:
        raise ValueError(f"n_nodes must be at least 3, got {n_nodes}")
    closed = np.vstack([p, p[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    if not s[-1] > 0:
        raise ValueError("the loop has zero length")
    u = np.linspace(0.0, s[-1], n_nodes, endpoint=False)
    return np.stack([np.interp(u, s, closed[:, 0]), np.interp(u, s, closed[:, 1])], axis=1)


class LoopGeometry(NamedTuple):
    """Segments of a loop polygon: ``edges (M, 2)``, ``lengths (M,)``, ``cum (M,)`` and ``length`` ``Λ``."""

    nodes: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray
    cum: np.ndarray
    length: float


def loop_geometry(nodes) -> LoopGeometry:
    """The segments ``P_j → P_{j+1}`` of the closed polygon ``nodes (M, 2)``."""
    p = np.asarray(nodes, float)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError(f"a loop needs at least 3 nodes of shape (M, 2), got {p.shape}")
    e = np.roll(p, -1, axis=0) - p
    ln = np.linalg.norm(e, axis=1)
    if not np.all(ln > 0):
        raise ValueError("the loop has repeated consecutive nodes")
    cum = np.concatenate([[0.0], np.cumsum(ln)[:-1]])
    return LoopGeometry(p, e, ln, cum, float(ln.sum()))


def nearest_on_loop(geometry: LoopGeometry, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest point of the loop to each state: segment ``j (...)``, fraction ``f (...)``, distance ``(...)``.

    ``x`` has shape ``(..., 2)``.  Ties go to the lowest segment index (as in
    the compiled kernel).
    """
    x = np.asarray(x, float)
    lead = x.shape[:-1]
    pts = x.reshape(-1, 2)
    g = geometry
    inv = 1.0 / (g.lengths ** 2)
    j_out = np.empty(len(pts), np.int64)
    f_out = np.empty(len(pts))
    d_out = np.empty(len(pts))
    for lo in range(0, len(pts), _CHUNK):  # blocks of states, vectorised over the segments
        q = pts[lo:lo + _CHUNK]
        rel = q[:, None, :] - g.nodes[None]
        f = np.clip((rel * g.edges[None]).sum(-1) * inv[None], 0.0, 1.0)
        d2 = ((rel - f[..., None] * g.edges[None]) ** 2).sum(-1)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(q))
        j_out[lo:lo + _CHUNK] = j
        f_out[lo:lo + _CHUNK] = f[rows, j]
        d_out[lo:lo + _CHUNK] = np.sqrt(d2[rows, j])
    return j_out.reshape(lead), f_out.reshape(lead), d_out.reshape(lead)


def loop_phase(geometry: LoopGeometry, x) -> np.ndarray:
    """The phase ``φ(x) ∈ [0, 2π)`` of states ``x (..., 2)``: normalised arc length of the nearest loop point."""
    j, f, _ = nearest_on_loop(geometry, x)
    ell = geometry.cum[j] + f * geometry.lengths[j]
    return np.mod(2.0 * np.pi * ell / geometry.length, 2.0 * np.pi)


def follow_loop(geometry: LoopGeometry, path, window: float = 0.125) -> np.ndarray:
    """Unwrapped phase ``(n,)`` along a sampled path ``(n, 2)`` that runs beside the loop.

    The first sample takes its nearest loop point; each next sample takes
    its nearest point among the segments within ``± window`` of a lap of the
    previous one, so that a path passing near another part of the loop (the
    leg of an "R" beside its bowl) does not jump there.  The result is
    continuous in ``φ`` (no wrap at ``2π``).
    """
    x = np.asarray(path, float)
    if x.ndim != 2 or x.shape[1] != 2 or len(x) < 2:
        raise ValueError(f"path must have shape (n >= 2, 2), got {x.shape}")
    g = geometry
    m = len(g.nodes)
    w = max(1, int(window * m))
    offsets = np.arange(-w, w + 1)
    inv = 1.0 / (g.lengths ** 2)
    j0, f0, _ = nearest_on_loop(g, x[0])
    j = int(j0)
    ell = np.empty(len(x))
    ell[0] = g.cum[j] + float(f0) * g.lengths[j]
    for i in range(1, len(x)):  # sequential: each search starts where the last one ended
        cand = (j + offsets) % m
        rel = x[i] - g.nodes[cand]
        f = np.clip((rel * g.edges[cand]).sum(-1) * inv[cand], 0.0, 1.0)
        d2 = ((rel - f[:, None] * g.edges[cand]) ** 2).sum(-1)
        k = int(np.argmin(d2))
        j = int(cand[k])
        ell[i] = g.cum[j] + f[k] * g.lengths[j]
    return np.unwrap(2.0 * np.pi * ell / g.length)


@functools.lru_cache(maxsize=16)
def _lap_basis(n_harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """``cos kφ`` and ``sin kφ`` ``(1024, K)`` on 1024 phases over a lap (read-only, computed once per ``K``)."""
    grid = np.linspace(0.0, 2.0 * np.pi, 1024, endpoint=False)
    kp = np.multiply.outer(grid, np.arange(1, n_harmonics + 1))
    out = (np.cos(kp), np.sin(kp))
    for a in out:
        a.flags.writeable = False
    return out


class PhaseRate(NamedTuple):
    """``t(φ) = κ φ + Σ_k b_k cos kφ + c_k sin kφ`` (s); ``ω(φ) = 1/t'(φ)`` (rad/s), ``T = 2π κ``.

    ``cos_coef`` and ``sin_coef`` have shape ``(K,)``; ``t'`` is clipped below
    at ``min_fraction · κ`` and rescaled to keep its mean ``κ``
    (:meth:`derivative`).  ``offsets``: each demonstration's time offset
    ``a_d`` (s, ``t_i = a_d + t(φ_i)``) when the fit was not anchored at the
    first samples (:func:`fit_phase_rate` with ``anchor=False``), else empty.
    """

    kappa: float
    cos_coef: np.ndarray
    sin_coef: np.ndarray
    min_fraction: float = MIN_RATE_FRACTION
    offsets: tuple = ()

    @property
    def period(self) -> float:
        """One lap's duration ``T = 2π κ`` (s)."""
        return 2.0 * np.pi * self.kappa

    def _raw_derivative(self, phi, basis=None):
        """Unclipped ``t'(φ)``; ``basis``: ``cos kφ``, ``sin kφ`` ``(..., K)`` already computed at ``phi``."""
        k = np.arange(1, len(self.cos_coef) + 1)
        if basis is None:
            kp = np.multiply.outer(np.asarray(phi, float), k)
            basis = np.cos(kp), np.sin(kp)
        return self.kappa + (basis[0] * (k * self.sin_coef) - basis[1] * (k * self.cos_coef)).sum(-1)

    def derivative(self, phi) -> np.ndarray:
        """``t'(φ)`` (s/rad), shape of ``phi``: clipped at ``min_fraction · κ``, then scaled to a mean over a lap
        of ``κ`` where that keeps it above the clip (the clip wins: it is the speed bound)."""
        floor = self.min_fraction * self.kappa
        mean = np.maximum(self._raw_derivative(None, _lap_basis(len(self.cos_coef))), floor).mean()
        return np.maximum(np.maximum(self._raw_derivative(phi), floor) * (self.kappa / mean), floor)

    def rate(self, phi) -> np.ndarray:
        """``ω(φ) = 1/t'(φ)`` (rad/s), shape of ``phi``."""
        return 1.0 / self.derivative(phi)


def fit_phase_rate(phases, times, weights=None, *, n_harmonics: int = 10, ridge: float = 1e-6,
                   period: float | None = None, monotone: float = 0.3, max_ridge: float = 1.0,
                   anchor: bool = True) -> PhaseRate:
    """Learn ``t(φ)`` from every lap of every demonstration (linear least squares).

    Demonstration ``d`` contributes the equations, one per sample ``i``,

        t_i − t_0 = κ (φ_i − φ_0) + Σ_k b_k (cos kφ_i − cos kφ_0) + c_k (sin kφ_i − sin kφ_0),

    weighted by ``weights_i``: each demonstration's first sample is held at
    its own time (a start there starts at the demonstration's phase there),
    and every other sample pulls the shared ``κ, b, c``.  With the
    demonstrated speed as the weight, a timing error counts as the distance
    it puts between the replay and the demonstration.  A roughness penalty
    ``ridge · n · Σ k⁴ (b_k² + c_k²)`` keeps ``t`` smooth where the laps
    disagree; where it does not keep ``t`` increasing (laps whose durations
    drift, as a hand that slows down, pull the periodic part into swings
    that a phase rate cannot follow), the ridge grows tenfold until
    ``t' ≥ monotone · κ`` over the whole lap, or up to ``max_ridge``.
    ``anchor=False`` replaces the anchoring by a free time offset per
    demonstration, ``t_i = a_d + κ φ_i + Σ_k b_k cos kφ_i + c_k sin kφ_i``
    (every sample counts alike: the mean lap's timing, as a clock sees it);
    the offsets are returned in ``PhaseRate.offsets``.

    Parameters
    ----------
    phases : sequence of ndarray (n_d,)
        Unwrapped, increasing phase along each demonstration (rad).
    times : sequence of ndarray (n_d,)
        Their sample times (s).
    weights : sequence of ndarray (n_d,), optional
        Non-negative weights (default 1).
    n_harmonics : int
        ``K``.
    ridge : float
        Roughness penalty (relative, dimensionless).
    period : float, optional
        Hold one lap at this duration (s): ``κ = period / 2π`` is then not
        fitted, only the periodic part.

    Returns
    -------
    PhaseRate

    Raises
    ------
    ValueError
        Fewer than one lap of phase in total, or ``κ ≤ 0`` (the demonstrations
        do not go round the loop in its direction).
    """
    if len(phases) != len(times) or not phases:
        raise ValueError("phases and times must be non-empty sequences of the same length")
    k = np.arange(1, int(n_harmonics) + 1)
    rows, rhs, spread, total = [], [], [], 0.0
    for d, (phi, t) in enumerate(zip(phases, times)):
        phi = np.asarray(phi, float)
        t = np.asarray(t, float)
        if phi.shape != t.shape or phi.ndim != 1 or len(phi) < 2:
            raise ValueError(f"demonstration {d}: phases and times must be 1-D arrays of one length >= 2")
        w = np.ones_like(phi) if weights is None else np.asarray(weights[d], float)
        kp = np.multiply.outer(phi, k)
        if anchor:
            kp0 = k * phi[0]
            a = np.hstack([(phi - phi[0])[:, None], np.cos(kp) - np.cos(kp0), np.sin(kp) - np.sin(kp0)])
            rhs.append((t - t[0]) * w)
        else:  # a column of ones per demonstration: its offset
            ones = np.zeros((len(phi), len(phases)))
            ones[:, d] = 1.0
            a = np.hstack([phi[:, None], np.cos(kp), np.sin(kp), ones])
            rhs.append(t * w)
        rows.append(a * w[:, None])
        spread.append((phi - phi[0]) * w)
        total += phi[-1] - phi[0]
    if total < 2.0 * np.pi:
        raise ValueError(f"the demonstrations cover {total / (2 * np.pi):.2f} laps of the loop; at least one is "
                         "needed to learn the phase rate")
    a = np.vstack(rows)
    y = np.concatenate(rhs)
    pen = np.concatenate([[0.0], k.astype(float) ** 4, k.astype(float) ** 4, np.zeros(a.shape[1] - 1 - 2 * len(k))])
    scale = max(np.mean(np.concatenate(spread) ** 2), 1e-300)
    if period is not None and not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be positive, got {period}")
    n = len(k)
    lap = _lap_basis(n)
    lam = float(ridge)
    while True:
        if period is not None:  # κ given: move its column to the right-hand side
            kappa = float(period) / (2.0 * np.pi)
            b = a[:, 1:]
            normal = b.T @ b + lam * len(y) * np.diag(pen[1:]) * scale
            coef = np.concatenate([[kappa], np.linalg.solve(normal, b.T @ (y - kappa * a[:, 0]))])
        else:
            normal = a.T @ a + lam * len(y) * np.diag(pen) * scale
            coef = np.linalg.solve(normal, a.T @ y)
        kappa = float(coef[0])
        if not kappa > 0:
            raise ValueError("the demonstrations do not go round the loop in its direction of travel")
        rate = PhaseRate(kappa, coef[1:1 + n].copy(), coef[1 + n:1 + 2 * n].copy(),
                         offsets=tuple(float(v) for v in coef[1 + 2 * n:]))
        if rate._raw_derivative(None, lap).min() >= monotone * kappa or lam * 10 > max_ridge * (1 + 1e-9):
            return rate
        lam *= 10.0


def node_speeds(geometry: LoopGeometry, rate: PhaseRate) -> np.ndarray:
    """Speeds ``s_j = ω(φ_j) Λ / 2π`` at the loop's nodes ``(M,)`` (normalised length per second)."""
    phi = 2.0 * np.pi * geometry.cum / geometry.length
    return rate.rate(phi) * geometry.length / (2.0 * np.pi)


def loop_lap_time(nodes, speeds) -> float:
    """Time of one lap along the loop ``nodes (M, 2)`` at node speeds ``speeds (M,)`` (s).

    The speed is linear in the fraction ``f`` along each segment, so each
    takes ``∫₀¹ len df / ((1 − f) s_j + f s_{j+1}) = len ln(s_{j+1}/s_j) / (s_{j+1} − s_j)``
    (``2 len / (s_j + s_{j+1})`` when they are equal).
    """
    return float(segment_times(loop_geometry(nodes), speeds).sum())


def segment_times(geometry: LoopGeometry, speeds) -> np.ndarray:
    """Time to cross each segment of the loop at the law's speed ``(M,)`` (s): ``len ln(s_{j+1}/s_j) / Δs``.

    The speed is linear in the fraction ``f`` along segment ``j``, from
    ``s_j`` to ``s_{j+1}`` (``speeds (M,)``, positive), so the crossing
    takes ``∫₀¹ len df / ((1 − f) s_j + f s_{j+1})``, and its limit
    ``2 len / (s_j + s_{j+1})`` where the two agree to ``1e-12``.
    """
    g = geometry
    s0 = np.asarray(speeds, float)
    if s0.shape != (len(g.nodes),) or not np.all(s0 > 0):
        raise ValueError(f"speeds must be positive with shape ({len(g.nodes)},), got {s0.shape}")
    s1 = np.roll(s0, -1)
    ds = s1 - s0
    flat = np.abs(ds) <= 1e-12 * np.maximum(s0, s1)
    return np.where(flat, 2.0 * g.lengths / (s0 + s1), g.lengths * np.log(s1 / s0) / np.where(flat, 1.0, ds))


def loop_point(geometry: LoopGeometry, ell) -> np.ndarray:
    """The point of the loop at arc length ``ell`` (any shape, unwrapped: taken modulo ``Λ``), ``(...) -> (..., 2)``."""
    g = geometry
    e = np.mod(np.asarray(ell, float), g.length)
    j = np.clip(np.searchsorted(g.cum, e, side="right") - 1, 0, len(g.nodes) - 1)
    f = np.clip((e - g.cum[j]) / g.lengths[j], 0.0, 1.0)
    return g.nodes[j] + f[..., None] * g.edges[j]


def arc_at_times(geometry: LoopGeometry, speeds, ell0: float, times) -> np.ndarray:
    """Unwrapped arc length reached at ``times (n,)`` (s) from ``ell0`` at ``t = 0`` at the law's speed along the loop.

    The exact solution of ``dℓ/dt = s(ℓ)``, ``s`` linear in the fraction
    ``f`` along each segment between the node speeds ``speeds (M,)``
    (as :func:`loop_lap_time` and the compiled kernel): a segment is
    crossed from ``f = a`` in time ``τ`` to ``s(f) = s(a) e^{Δs τ / len}``
    (``Δs = s_{j+1} − s_j``; uniform motion when ``Δs = 0``).  This is the
    law's motion of a state that stays on the loop, without the step error
    of an integrator.
    """
    g = geometry
    seg_t = segment_times(g, speeds)
    s0 = np.asarray(speeds, float)
    ds = np.roll(s0, -1) - s0
    flat = np.abs(ds) <= 1e-12 * np.maximum(s0, np.roll(s0, -1))
    t_node = np.concatenate([[0.0], np.cumsum(seg_t)])  # time from node 0 to node j, (M + 1,)
    lap = float(t_node[-1])

    def time_to(e):  # time from node 0 to arc length e in [0, Λ)
        j = int(np.clip(np.searchsorted(g.cum, e, side="right") - 1, 0, len(g.nodes) - 1))
        f = float(np.clip((e - g.cum[j]) / g.lengths[j], 0.0, 1.0))
        sf = s0[j] + f * ds[j]
        part = 2.0 * f * g.lengths[j] / (s0[j] + sf) if flat[j] else g.lengths[j] * np.log(sf / s0[j]) / ds[j]
        return t_node[j] + part

    e0 = float(np.mod(ell0, g.length))
    target = time_to(e0) + np.asarray(times, float)
    laps = np.floor(target / lap)
    r = target - laps * lap
    j = np.clip(np.searchsorted(t_node, r, side="right") - 1, 0, len(g.nodes) - 1)
    tau = r - t_node[j]
    with np.errstate(divide="ignore", invalid="ignore"):
        f_curved = (s0[j] * np.exp(ds[j] * tau / g.lengths[j]) - s0[j]) / ds[j]
    f = np.clip(np.where(flat[j], s0[j] * tau / g.lengths[j], f_curved), 0.0, 1.0)
    return (laps * g.length + g.cum[j] + f * g.lengths[j]) - (e0 - float(ell0))


def nearest_segment_torch(nodes: torch.Tensor, x: torch.Tensor):
    """Nearest segment of the loop ``nodes (M, 2)`` to each state ``x (..., 2)``: ``j``, ``f`` and the squared distance.

    The torch form of :func:`nearest_on_loop` (and of the compiled kernel's
    search): ``j (...)`` int64, ``f (...)`` the fraction along it in ``[0, 1]``,
    ``d² (...)``; ties go to the lowest segment index.
    """
    edges = torch.roll(nodes, -1, dims=0) - nodes
    inv = 1.0 / (edges * edges).sum(-1)
    rel = x[..., None, :] - nodes
    f = torch.clamp((rel * edges).sum(-1) * inv, 0.0, 1.0)
    d2 = ((rel - f[..., None] * edges) ** 2).sum(-1)
    j = torch.argmin(d2, dim=-1, keepdim=True)
    return j[..., 0], torch.gather(f, -1, j)[..., 0], torch.gather(d2, -1, j)[..., 0]


def loop_speed_torch(nodes: torch.Tensor, speeds: torch.Tensor, x: torch.Tensor, band2: float = 0.0) -> torch.Tensor:
    """The law's speed ``s(x) = (1 − f) s_j + f s_{j+1}`` at the nearest loop segment, ``(..., 2) -> (...)``.

    ``nodes (M, 2)`` and ``speeds (M,)``; the torch reference of the compiled
    kernel (ties go to the lowest segment index in both).  ``band2 = δ² > 0``
    fades the speed with the distance ``d`` to that segment:
    ``s · δ² / (δ² + d²)`` (:attr:`periodic_ds.PeriodicSystem.tangent_band`).
    """
    j, fj, d2 = nearest_segment_torch(nodes, x)
    speed = (1.0 - fj) * speeds[j] + fj * torch.roll(speeds, -1)[j]
    if band2 > 0:
        speed = speed * (band2 / (band2 + d2))
    return speed
