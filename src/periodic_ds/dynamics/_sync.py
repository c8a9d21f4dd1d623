"""Synchronised replay: the skill's clock along its loop, the law that entrains it, and a recording's own clock.

docs/design.md, section 2.29, states the law and why.  In short:

* The *clock phase* ``ψ`` of a point of the phase law's loop is where a
  uniform clock (one lap per period, as a DMP's) is when the motion passes
  there: node ``j`` is at ``ψ_j`` (``ψ_0 = 0``, increasing to 2π), and ``ψ``
  is linear in the fraction ``f`` along a segment, ``ψ = ψ_j + f Δψ_j``.  A
  state's clock phase is that of its nearest loop point (as its arc phase
  is).  A fitted system's clock phases are its recordings' mean timing
  (:func:`fit_clock`); without them, the law's own (:func:`loop_clock`:
  ``ψ_j = 2π Σ_{i<j} τ_i / Σ_i τ_i``, ``τ_i`` the time across segment ``i``
  at the law's node speeds, so that the autonomous law advances ``ψ`` at
  the uniform rate ``Ω = 2π / lap time``).
* The *synchronised law* sets the speed along the level set to
  ``s = r_j (ψ̇_ref + K wrap(ψ_ref − ψ(x)))``, with ``r_j = len_j / Δψ_j`` the
  arc length per radian of clock on the nearest segment and
  ``wrap(e) ∈ [−π, π)``, then fades it off the loop and clips it to
  ``[0, v̄]`` as the autonomous speed is.  On the loop and inside the clip,
  ``ψ̇ = s / r_j`` makes the phase error ``e = wrap(ψ_ref − ψ)`` obey
  ``ė = −K e``.  Only the tangential part changes, so eq. 15 and the speed
  bound hold as before.
* A *clock* is ``ψ(t) = ω t + ψ₀`` (:class:`PhaseClock`); a recording's own
  clock (its period and its offset) comes with the clock phases from
  :func:`fit_clock`, so that a replay in step with it follows the recording.

NumPy for arrays of states and for fitting; :func:`sync_speed_torch` is the
torch reference of the synchronised speed that the compiled kernel evaluates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from scipy.optimize import least_squares

from ._phase import (
    LoopGeometry,
    fit_phase_rate,
    follow_loop,
    loop_point,
    nearest_on_loop,
    nearest_segment_torch,
    segment_times,
)

__all__ = ["LoopClock", "loop_clock", "clock_phase", "clock_arc", "wrap_phase", "PhaseClock", "reference_stages",
           "sync_speed_torch", "fit_clock"]

TWO_PI = 2.0 * np.pi


class LoopClock(NamedTuple):
    """The clock phase along a loop of ``M`` nodes.

    ``start (M,)``: ``ψ_j`` at node ``j`` (``ψ_0 = 0``); ``step (M,)``: ``Δψ_j``
    across segment ``j`` (summing to 2π); ``ratio (M,)``: ``r_j = len_j / Δψ_j``,
    arc length (normalised units) per radian of clock; ``omega``: the law's
    own clock rate ``Ω = 2π / lap time`` (rad/s, at tempo 1).
    """

    start: np.ndarray
    step: np.ndarray
    ratio: np.ndarray
    omega: float

    def kernel_array(self) -> np.ndarray:
        """``(M, 3)``: ``ψ_j, Δψ_j, r_j`` per row, as the compiled kernel reads them."""
        return np.ascontiguousarray(np.column_stack([self.start, self.step, self.ratio]))


def loop_clock(geometry: LoopGeometry, speeds) -> LoopClock:
    """The clock of the loop ``geometry`` under the node speeds ``speeds (M,)`` (normalised units per s)."""
    tau = segment_times(geometry, speeds)
    lap = float(tau.sum())
    step = TWO_PI * tau / lap
    start = np.concatenate([[0.0], np.cumsum(step)[:-1]])
    return LoopClock(start, step, geometry.lengths / step, TWO_PI / lap)


def clock_phase(geometry: LoopGeometry, clock: LoopClock, x) -> np.ndarray:
    """Clock phase ``ψ(x) ∈ [0, 2π)`` of states ``x (..., 2)``: ``ψ_j + f Δψ_j`` at the nearest loop point."""
    j, f, _ = nearest_on_loop(geometry, x)
    return np.mod(clock.start[j] + f * clock.step[j], TWO_PI)


def clock_arc(geometry: LoopGeometry, clock: LoopClock, psi) -> np.ndarray:
    """Unwrapped arc length ``(...)`` of the loop point at unwrapped clock phase ``psi (...)``: the inverse of ψ."""
    psi = np.asarray(psi, float)
    laps = np.floor(psi / TWO_PI)
    arc = np.interp(psi - laps * TWO_PI, np.append(clock.start, TWO_PI), np.append(geometry.cum, geometry.length))
    return laps * geometry.length + arc


def wrap_phase(e):
    """``e − 2π ⌊(e + π) / 2π⌋ ∈ [−π, π)`` (rad), the phase error's wrap in both tiers; NumPy or torch."""
    floor = torch.floor if isinstance(e, torch.Tensor) else np.floor
    return e - TWO_PI * floor((e + np.pi) / TWO_PI)


@dataclass(frozen=True)
class PhaseClock:
    """A uniform clock ``ψ(t) = omega · t + offset`` (rad; ``t`` in s): a phase reference for synchronised replay.

    Call it with times ``(...)`` to get phases ``(...)`` (unwrapped);
    :meth:`rate` is its derivative, which synchronised rollouts use instead
    of differencing.  ``omega`` (rad/s) and ``offset`` (rad).
    """

    omega: float
    offset: float = 0.0

    def __post_init__(self):
        for name in ("omega", "offset"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    def __call__(self, t) -> np.ndarray:
        return self.omega * np.asarray(t, float) + self.offset

    def rate(self, t) -> np.ndarray:
        """``dψ/dt`` at times ``t (...)``: ``omega`` everywhere (rad/s)."""
        return np.full(np.shape(t), self.omega)

    @property
    def period(self) -> float:
        """One lap of the clock, ``2π / |omega|`` (s; ``inf`` for a stopped clock)."""
        return TWO_PI / abs(self.omega) if self.omega else float("inf")

    def shifted(self, seconds: float) -> PhaseClock:
        """The same clock read from ``seconds`` later: ``t ↦ ψ(t + seconds)`` (to resume a rollout mid-way)."""
        return PhaseClock(self.omega, self.offset + self.omega * float(seconds))


def reference_stages(reference, dt: float, n_steps: int, max_rate: float) -> np.ndarray:
    """A phase reference on the stage times of a fixed-step rollout: ``(2 n_steps + 1, 2)`` rows ``(ψ_ref, ψ̇_ref)``.

    Row ``k`` is time ``k dt / 2`` (s from the rollout's start): RK4's step
    ``i`` reads rows ``2i`` (first stage), ``2i + 1`` (the two middle ones)
    and ``2i + 2`` (last), Euler's row ``2i``.  ``reference(t)`` maps an array
    of times to phases (rad), wrapped or unwrapped; the rate is
    ``reference.rate(t)`` when it has one (:class:`PhaseClock`), else the
    difference of the unwrapped phases over one step (central; one-sided at
    the ends), which needs the reference to move less than π per half step.
    The rate is clipped to ``±max_rate``: a jump shows as a rate spike,
    bounded here, and as a phase error, which the law closes at its bounded
    speed.

    Raises
    ------
    ValueError
        ``reference`` is not callable, or does not return one finite phase per time.
    """
    if not callable(reference):
        raise ValueError(f"phase_reference must be a callable t -> phase (rad), got {type(reference).__name__}; "
                         "for a fixed phase use lambda t: np.full_like(t, phase)")
    t = np.arange(2 * int(n_steps) + 1) * (0.5 * float(dt))
    phase = _finite_column(reference(t), len(t), "phase_reference(t)")
    rate_of = getattr(reference, "rate", None)
    if callable(rate_of):
        rate = _finite_column(rate_of(t), len(t), "phase_reference.rate(t)")
    elif len(t) > 1:
        rate = np.gradient(np.unwrap(phase), t)
    else:
        rate = np.zeros(1)
    return np.ascontiguousarray(np.column_stack([phase, np.clip(rate, -max_rate, max_rate)]))


def _finite_column(values, n: int, what: str) -> np.ndarray:
    out = np.asarray(values, float)
    if out.ndim == 0:  # a constant
        out = np.full(n, float(out))
    if out.shape != (n,):
        raise ValueError(f"{what} must return one phase per time, shape ({n},), got {np.shape(values)}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what} returned NaN or infinite values")
    return np.array(out, dtype=float)


def sync_speed_torch(nodes: torch.Tensor, clock: torch.Tensor, x: torch.Tensor, phase: torch.Tensor,
                     rate: torch.Tensor, gain: float, band2: float = 0.0) -> torch.Tensor:
    """The synchronised speed ``r_j (ψ̇_ref + K wrap(ψ_ref − ψ(x)))`` at states ``x (..., 2)``, faded; ``(...)``.

    ``nodes (M, 2)`` the loop, ``clock (M, 3)`` its :meth:`LoopClock.kernel_array`,
    ``phase`` and ``rate`` the reference's ``ψ_ref`` (rad) and ``ψ̇_ref``
    (rad/s) broadcast against ``x[..., 0]``, ``gain`` ``K`` (1/s); ``band2``
    fades it as :func:`~periodic_ds.dynamics.loop_speed_torch` does.  The
    torch reference of the compiled kernel; the clip to ``[0, v̄]`` is the
    caller's, as for the autonomous speed.
    """
    j, f, d2 = nearest_segment_torch(nodes, x)
    psi = clock[j, 0] + f * clock[j, 1]
    speed = clock[j, 2] * (rate + gain * wrap_phase(phase - psi))
    if band2 > 0:
        speed = speed * (band2 / (band2 + d2))
    return speed


def fit_clock(geometry: LoopGeometry, recordings, dt, speed_bound: float, *, n_harmonics: int = 10,
              ridge: float = 1e-6, refine: bool = True, max_nfev: int = 20) -> tuple[LoopClock, list, dict]:
    """The recordings' own clock: the loop's clock phases, one rate ``ω`` for every lap and an offset per recording.

    Each recording ``(n_d, 2)`` (normalised plane; ``dt`` one sample time
    for all, or one per recording) is followed along the loop
    (:func:`~periodic_ds.dynamics.follow_loop`), which gives its unwrapped arc
    phase ``φ_i`` at ``t_i = i dt``.  The mean lap's timing is then fitted as
    a clock sees it, ``t_i = a_d + t(φ_i)`` with
    ``t(φ) = κ φ + Σ_{k≤K} b_k cos kφ + c_k sin kφ`` and a free offset ``a_d``
    per recording (:func:`~periodic_ds.dynamics.fit_phase_rate` with
    ``anchor=False``, weighted by the demonstrated speed, so that a timing
    error counts as the distance it puts between replay and recording).  The
    clock phase of a loop point is ``ψ(φ) = (t(φ) − t(0)) / κ``, so a
    recording's clock is ``ψ(t) = t / κ − (a_d + t(0)) / κ``: one lap per
    ``T = 2πκ``, the least-squares period of all laps, and each recording's
    best constant phase.  Each segment's clock step ``Δψ_j`` is kept at
    least ``len_j ω / v̄`` (``speed_bound``), so that the clock's own rate
    never asks for more than the bound, and the steps are rescaled above
    that floor to sum to 2π.

    Returns
    -------
    clock : LoopClock
        ``omega = 1/κ`` (rad/s).
    offsets : list of float
        ``ψ₀`` of each recording (rad): its clock is ``ψ(t) = ω t + ψ₀``.
    record : dict
        ``clock_rmse``: RMS distance (normalised units) of the samples to the
        loop points the clock puts at their times (a synchronised replay's
        settled distance), ``clock_laps`` the laps fitted.

    Raises
    ------
    ValueError
        Less than a lap in all, or recordings that do not go round the loop in its direction.
    """
    xs = [np.asarray(r, float) for r in recordings]
    dts = np.broadcast_to(np.asarray(dt, float), (len(xs),))
    phases, times, weights = [], [], []
    for x, step in zip(xs, dts):
        phases.append(follow_loop(geometry, x))
        times.append(np.arange(len(x)) * float(step))
        speed = np.linalg.norm(np.gradient(x, float(step), axis=0), axis=1)
        weights.append(speed + 1e-3 * max(float(np.median(speed)), 1e-300))
    rate = fit_phase_rate(phases, times, weights, n_harmonics=n_harmonics, ridge=ridge, anchor=False)
    k = np.arange(1, len(rate.cos_coef) + 1)
    phi_nodes = TWO_PI * geometry.cum / geometry.length
    kp = np.multiply.outer(phi_nodes, k)
    floor_per_omega = geometry.lengths / float(speed_bound)

    def clock_of(q):  # (log κ, b (K,), c (K,), a (D,)) -> the clock and the offsets ψ₀
        kappa, b, c = float(np.exp(q[0])), q[1:1 + len(k)], q[1 + len(k):1 + 2 * len(k)]
        omega = 1.0 / kappa
        t0 = float(b.sum())  # t(0)
        psi = (kappa * phi_nodes + np.cos(kp) @ b + np.sin(kp) @ c - t0) * omega
        floor = floor_per_omega * omega
        step = np.maximum(np.diff(np.append(psi, TWO_PI)), floor)
        room, excess = TWO_PI - floor.sum(), (step - floor).sum()
        step = floor + (step - floor) * (room / excess) if room > 0 and excess > 0 else step * (TWO_PI / step.sum())
        clock = LoopClock(np.concatenate([[0.0], np.cumsum(step)[:-1]]), step, geometry.lengths / step, omega)
        return clock, [-(a + t0) * omega for a in q[1 + 2 * len(k):]]

    def residual(q):
        clock, offsets = clock_of(q)
        return np.concatenate([(loop_point(geometry, clock_arc(geometry, clock, clock.omega * t + c)) - x).ravel()
                               for x, t, c in zip(xs, times, offsets)])

    q0 = np.concatenate([[np.log(rate.kappa)], rate.cos_coef, rate.sin_coef, rate.offsets])
    r0 = residual(q0)
    q = q0
    if refine:
        fit = least_squares(residual, q0, x_scale="jac", max_nfev=max_nfev)
        q = fit.x if 2 * fit.cost < float(r0 @ r0) else q0
    clock, offsets = clock_of(q)
    settled = residual(q).reshape(-1, 2)
    laps = float(sum(p[-1] - p[0] for p in phases) / TWO_PI)
    return clock, offsets, {"clock_rmse": float(np.sqrt(np.mean((settled ** 2).sum(-1)))),
                            "clock_rmse_timing": float(np.sqrt(np.mean((r0.reshape(-1, 2) ** 2).sum(-1)))),
                            "clock_laps": laps}
