"""``PeriodicSystem``: a fitted periodic dynamical system, frozen.

The system is ``ẋ = o(x) + u(x)`` (paper eqs. 10–15) on the periodic pair
``p`` of the state, with the tracked coordinates ``z`` driven by eq. 16.  It
owns everything the control law needs — the learned frame and normalisation,
the energy ``V`` (eqs. 1–3), the GP fields, the tracker and the law's
constants — and is built once, by :class:`periodic_ds.PeriodicDS` or
:meth:`PeriodicSystem.load`.  Its compiled run-time state is made when it is
constructed; a changed constant means a new system
(:func:`dataclasses.replace`).

Coordinates
-----------
``y = (x − frame_origin) @ frame_basis``: ``y[..., :2]`` is the periodic pair
``p`` (user units), ``y[..., 2:]`` the tracked ``z``; ``p_n = (p − offset) /
scale`` are the normalised coordinates in which ``V`` and the GPs live.
Planar systems use the identity frame.

Two tiers
---------
Every method that evaluates the law takes ``backend="compiled"`` (the numba
kernel of :mod:`periodic_ds.runtime`, the default) or ``backend="torch"``
(the differentiable reference, autograd for ``∇V``).  They agree to float64
rounding.  See ``docs/design.md`` for the law and the choices behind it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from . import _torch_law, io, runtime
from . import export_c as _export_c
from ._backend import DEFAULT_BACKEND, TORCH, check_backend
from ._version import __version__
from .control import Controller
from .datasets import demonstration_period
from .dynamics import (
    GPVelocityField,
    LoopClock,
    OrientationTracker,
    PhaseClock,
    as_rotation,
    clock_phase,
    loop_clock,
    loop_geometry,
    loop_lap_time,
    loop_phase,
    reference_stages,
)
from .energy import FlowEnergy, NeumEnergy
from .errors import ModelFileError, NotFittedError

__all__ = ["PeriodicSystem", "TorchVectorField", "TANGENTIAL_MODES", "as_system"]

#: what moves the state along the level set (see docs/design.md, "stall on the loop")
TANGENTIAL_MODES = ("phase", "speed", "floor", "none")


def _frozen_array(a, shape=None) -> np.ndarray:
    out = np.array(a, dtype=float)
    if shape is not None and out.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


class _PoseSkill:
    """The pose-skill methods of :class:`PeriodicSystem` (kept apart to keep the class short)."""

    def orientation_target(self, x) -> Rotation:
        """A pose skill's target tool orientation ``R*(p) = R̄ exp(r(p_n))`` at states ``x (..., D)`` (world frame).

        A :class:`scipy.spatial.transform.Rotation` (``.as_quat()`` is
        scalar-last ``(x, y, z, w)``); ``ValueError`` without an orientation.
        """
        return _pose_tracker(self).target(self.normalised_plane(x))

    def pose_velocity(self, x, rotation, backend: str = DEFAULT_BACKEND,
                      velocity=None) -> tuple[np.ndarray, np.ndarray]:
        """Velocity ``(..., D)`` and angular velocity ``ω (..., 3)`` (world frame, rad/s) at ``x``, orientation ``R``.

        ``rotation``: a Rotation, quaternions ``(..., 4)`` (scalar-last) or
        matrices ``(..., 3, 3)``, one per state (or one for all).  ``ω = ω* −
        k·tempo·(R e)``, ``e = log(R*ᵀ R)``: ``‖e‖`` decays as ``e^{−k·tempo·t}``
        (:class:`~periodic_ds.dynamics.OrientationTracker`); ``‖ω‖ ≤
        tempo · attitude.max_angular_speed``.  ``velocity``: this system's
        :meth:`velocity` at ``x`` when the caller has it already (it is
        then not computed again).
        """
        return _pose_velocity(self, x, rotation, backend, velocity)

    def angular_velocity(self, x, rotation, backend: str = DEFAULT_BACKEND, velocity=None) -> np.ndarray:
        """``ω (..., 3)`` of :meth:`pose_velocity` (world frame, rad/s)."""
        return self.pose_velocity(x, rotation, backend, velocity)[1]

    def pose_rollout(self, x0, orientation0=None, t_max: float = 30.0, dt: float = 0.02,
                     backend: str = DEFAULT_BACKEND) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(m, n + 1, D)`` and tool orientations ``(m, n + 1, 4)`` (scalar-last) from ``m`` starts.

        The positions are :meth:`rollout`'s (RK4, ``n = round(t_max / dt)``
        steps); the orientation is integrated along them on SO(3) by the
        midpoint rule, ``R_{k+½} = exp(½ dt ω(x_k, R_k)) R_k`` and ``R_{k+1} =
        exp(dt ω(x_{k+½}, R_{k+½})) R_k``, with ``x_{k+½}`` the mean of ``x_k``
        and ``x_{k+1}`` and the path's velocity ``(x_{k+1} − x_k) / dt`` (error
        O(dt²) per unit time).  ``orientation0``: a Rotation, quaternions
        ``(m, 4)`` or one ``(4,)``, or matrices; default the target
        ``R*(x0)``.  A start ``x0`` of shape ``(D,)`` gives ``(n + 1, D)`` and
        ``(n + 1, 4)``.
        """
        return _pose_rollout(self, x0, orientation0, t_max, dt, backend)


class _LoopSkill:
    """The phase law's loop, its clock, and rollouts with or without a phase reference (methods of
    :class:`PeriodicSystem`, kept apart to keep the class short; docs/design.md, sections 2.9 and 2.29)."""

    @property
    def lap_time(self) -> float:
        """Duration of one lap of the settled loop under the phase law (s): ``∮ dℓ / s(ℓ) / tempo``.

        NaN unless ``tangential="phase"``.
        """
        if self.phase_loop is None:
            return float("nan")
        return loop_lap_time(self.phase_loop, self.phase_speed) / self.tempo

    def phase(self, x) -> np.ndarray:
        """Phase ``φ(x) ∈ [0, 2π)`` of states ``(..., D) -> (...)``: where the nearest loop point is along the loop.

        Needs ``tangential="phase"`` (``ValueError`` otherwise).
        """
        return loop_phase(loop_geometry(_phase_loop(self, "phase()")), self.normalised_plane(x))

    @property
    def loop_clock(self) -> LoopClock:
        """The clock along the phase law's loop (:class:`periodic_ds.dynamics.LoopClock`; ``omega`` at tempo 1).

        The recordings' own timing when the system has it
        (:attr:`recording_clock`), else the law's own
        (:func:`periodic_ds.dynamics.loop_clock`).
        """
        geometry = loop_geometry(_phase_loop(self, "loop_clock"))
        if self.recording_clock is None:
            return loop_clock(geometry, self.phase_speed)
        start = np.asarray(self.recording_clock["phases"], float)
        step = np.diff(np.append(start, 2 * np.pi))
        return LoopClock(start, step, geometry.lengths / step, float(self.recording_clock["omega"]))

    def clock_phase(self, x) -> np.ndarray:
        """Clock phase ``ψ(x) ∈ [0, 2π)`` of states ``(..., D) -> (...)``: the phase a synchronised reference is
        compared with.

        The share of a lap's time, times 2π, that the phase law takes from the
        loop's node 0 to the state's nearest loop point; under the autonomous law
        it advances at the uniform rate ``2π / lap_time``, as a DMP's clock does
        (docs/design.md, section 2.29).  ``phase_reference=lambda t: ω t +
        clock_phase(x_star)`` puts the point ``x_star`` at the clock's zeros.
        """
        geometry = loop_geometry(_phase_loop(self, "clock_phase()"))
        return clock_phase(geometry, self.loop_clock, self.normalised_plane(x))

    @property
    def max_phase_rate(self) -> float:
        """The fastest clock rate the speed bound allows anywhere on the loop (rad/s, tempo included).

        A reference's rate is clipped to ``±max_phase_rate`` (beyond it every
        segment of the loop would move at the bound anyway).
        """
        _phase_loop(self, "max_phase_rate")
        return float(self.tempo * (self.max_speed / self.scale) / self.kernel_state.clock[:, 2].min())

    @property
    def demonstration_clock(self) -> PhaseClock:
        """The first recording's own clock: ``t`` (s from its first sample) -> clock phase (rad).

        ``ψ(t) = ω t + ψ₀``, with ``ω`` (times ``tempo``) fitted over every lap
        of every recording given to ``fit`` and ``ψ₀`` this recording's offset
        (docs/design.md, section 2.29).  ``rollout(recording[0], ...,
        phase_reference=system.demonstration_clock)`` replays the recording
        in step with its own rhythm, as a DMP's clock does.  ``ValueError``
        for a system without one (not the phase law, or a model file written
        before this clock existed: refit it).
        """
        return self.demonstration_clocks[0]

    @property
    def demonstration_clocks(self) -> tuple[PhaseClock, ...]:
        """The clock of each recording given to ``fit``, in order (see :attr:`demonstration_clock`)."""
        clock = self.recording_clock
        if clock is None:
            raise ValueError("this system has no demonstration clock: it needs the phase law (tangential='phase'), "
                             "and model files written before periodic-ds recorded it have none; refit the model "
                             "(PeriodicDS().fit(demo)) to get one")
        return tuple(PhaseClock(self.tempo * float(clock["omega"]), float(c)) for c in clock["offsets"])

    def rollout(self, x0, t_max: float = 30.0, dt: float = 0.02, method: str = "rk4", progress=None,
                phase_reference=None) -> np.ndarray:
        """Integrate the system from starts ``x0 (m, D)`` or ``(D,)`` at once (compiled kernel).

        ``t_max`` and the fixed step ``dt`` in seconds; ``method`` "rk4" or
        "euler"; ``progress``: a progress bar (default: for long rollouts,
        :data:`periodic_ds.runtime.PROGRESS_MIN_WORK`).  Returns
        ``(m, n_steps + 1, D)``, or ``(n_steps + 1, D)`` for a single start of
        shape ``(D,)``; ``n_steps = round(t_max / dt)``.

        ``phase_reference``: synchronised replay (phase law only; docs/design.md,
        section 2.29).  A callable from times ``t (k,)`` (s from the rollout's
        start) to clock phases ``(k,)`` in radians, wrapped or unwrapped
        (:attr:`demonstration_clock`, a :class:`~periodic_ds.dynamics.PhaseClock`,
        or any function), evaluated on the RK4 stage times; its rate is
        ``phase_reference.rate(t)`` if it has one, else a difference over the
        step.  Only the speed along the level set follows it: the state moves
        along the loop, never backwards and never above the speed bound, so
        eq. 15 holds as without it.  ``None`` (the default): the autonomous law.
        """
        x0 = np.asarray(x0, float)
        single = x0.ndim == 1
        xs = self.check_states(np.atleast_2d(x0), "x0")
        if not (np.isfinite(dt) and np.isfinite(t_max) and dt > 0 and t_max > 0):
            raise ValueError(f"t_max and dt must be positive and finite, got t_max={t_max}, dt={dt}")
        if method not in ("rk4", "euler"):
            raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
        n_steps = int(round(t_max / dt))
        stages = None
        if phase_reference is not None:
            _phase_loop(self, "phase_reference")
            stages = reference_stages(phase_reference, dt, n_steps, self.max_phase_rate)
        traj = runtime.rollout(self._kernel, self.frame_coords(xs), dt, n_steps, method=method, progress=progress,
                               reference=stages)
        traj = self.from_frame(traj)
        return traj[0] if single else traj


def _phase_loop(system, what: str) -> np.ndarray:
    """The system's phase loop, or ``ValueError`` saying that ``what`` needs the phase law."""
    if system.phase_loop is None:
        raise ValueError(f'{what} needs a system with tangential="phase", this one has {system.tangential!r}')
    return system.phase_loop


@dataclass(frozen=True, eq=False, repr=False)
class PeriodicSystem(_LoopSkill, _PoseSkill):
    """A fitted system ``ẋ = o(x) + u(x)`` (eqs. 10–15) with tracked coordinates (eq. 16).

    Parameters
    ----------
    energy_model : NeumEnergy or FlowEnergy
        ``V`` on the normalised periodic pair (eqs. 1–3), float64.
    gp : GPVelocityField
        GP of ``[o_x, o_y, speed]`` on ``p_n`` (normalised units).
    tracker : GPVelocityField or None
        ``f``: the tracked coordinates (user units) as a function of ``p_n``
        (eq. 16); ``None`` for a planar system.
    offset : ndarray (2,), scale : float
        ``p_n = (p − offset) / scale``.
    frame_origin : ndarray (D,), frame_basis : ndarray (D, D)
        The frame ``y = (x − frame_origin) @ frame_basis`` (orthonormal).
    level : float
        ``c``, the level of the loop.
    rate : float
        ``d`` of eq. 11 (``d/c`` is the convergence rate of ``V``, 1/s).
    max_speed : float
        Speed bound ``v̄`` of the whole velocity, user units per second.
    orientation : float
        ``±1``: direction of travel relative to ``∇V`` turned by +90°.
    speed_gain : float
        Scale of the demonstrated speed along the loop (``tangential="speed"``).
    tangential : {"phase", "speed", "floor", "none"}
        What moves the state along the level set: the learned phase rate
        (``"phase"``), the GP of the demonstrated speed (``"speed"``,
        ``"floor"``), or nothing (``"none"``, the paper's system).
    track_gain : float
        ``k`` of eq. 16 (1/s).
    demonstrations : tuple of ndarray (n_k, D)
        The demonstrated positions the system was learned from (user units).
    dt : float
        Their sample time (s).
    period : float
        The demonstrated period (s), and ``period_measured`` whether it was
        measured from a repeat (else estimated from one turn's length).
    laps : mapping
        Which laps were learned from (``mode``, ``n_laps`` and, for "medoid",
        ``demonstration``, ``start``, ``stop``, ``cost``).
    phase_loop : ndarray (M, 2) or None
        The loop of the phase law, in normalised plane coordinates, numbered in
        the direction of travel (``tangential="phase"``).
    phase_speed : ndarray (M,) or None
        The demonstrated speed at its nodes, normalised units per second.
    tempo : float
        Every rate of the law times ``tempo`` (``ẋ ← tempo · ẋ``): the same
        paths, one lap in ``period / tempo``, speed bound ``tempo · max_speed``
        (:attr:`speed_limit`).  See :meth:`with_tempo`.
    tangent_band : float
        The phase law's speed fades as ``δ² / (δ² + d²)`` at distance ``d``
        from its loop, ``δ`` = ``tangent_band`` × the demonstration's
        diagonal (docs/design.md, section 2.9; ``0``: no fade; eq. 15 holds).
    attitude : OrientationTracker or None
        A pose skill's tool orientation ``R*(p) = R̄ exp(r(p_n))`` and the
        angular velocity tracking it (:meth:`pose_velocity`; docs/design.md,
        "Pose skills"); ``None`` for a skill of positions only.
    sync_gain : float
        Synchronised replay's gain per radian of the skill's clock: the phase
        error shrinks by ``e`` while the clock advances ``1/sync_gain`` rad
        (``K = sync_gain · 2π / lap time``; docs/design.md, section 2.29).
    recording_clock : mapping or None
        The recordings' own clock (:func:`periodic_ds.dynamics.fit_clock`):
        ``omega`` (rad/s), ``offsets`` (rad, one per recording given to
        ``fit``: :attr:`demonstration_clocks`) and ``phases``, the clock phase
        of each node of ``phase_loop`` (``(M,)``, from 0, increasing).
    """

    energy_model: NeumEnergy | FlowEnergy
    gp: GPVelocityField
    tracker: GPVelocityField | None
    offset: np.ndarray
    scale: float
    frame_origin: np.ndarray
    frame_basis: np.ndarray
    level: float
    rate: float
    max_speed: float
    orientation: float
    speed_gain: float
    tangential: str
    track_gain: float
    demonstrations: tuple
    dt: float
    period: float
    period_measured: bool = True
    laps: Mapping = field(default_factory=lambda: {"mode": "all", "n_laps": None})
    phase_loop: np.ndarray | None = None
    phase_speed: np.ndarray | None = None
    tempo: float = 1.0
    attitude: OrientationTracker | None = None
    tangent_band: float = 0.0
    sync_gain: float = 4.0
    recording_clock: Mapping | None = None
    _kernel: runtime.RuntimeState = field(init=False)
    _identity_frame: bool = field(init=False)
    center: np.ndarray = field(init=False)

    def __post_init__(self):
        set_ = object.__setattr__
        dim = int(np.shape(self.frame_origin)[0])
        set_(self, "offset", _frozen_array(self.offset, (2,)))
        set_(self, "frame_origin", _frozen_array(self.frame_origin, (dim,)))
        set_(self, "frame_basis", _frozen_array(self.frame_basis, (dim, dim)))
        for name in ("scale", "level", "rate", "max_speed", "orientation", "speed_gain", "track_gain", "dt",
                     "period", "tempo", "tangent_band", "sync_gain"):
            set_(self, name, float(getattr(self, name)))
        set_(self, "period_measured", bool(self.period_measured))
        set_(self, "demonstrations", tuple(_frozen_array(d) for d in self.demonstrations))
        set_(self, "laps", dict(self.laps))
        if dim < 2:
            raise ValueError(f"a system needs at least 2 dimensions, got {dim}")
        if not np.allclose(self.frame_basis.T @ self.frame_basis, np.eye(dim), atol=1e-9):
            raise ValueError("frame basis is not orthonormal")
        set_(self, "_identity_frame", bool(dim == 2 and not self.frame_origin.any()
                                          and np.array_equal(self.frame_basis, np.eye(2))))
        if self.tangential not in TANGENTIAL_MODES:
            raise ValueError(f"tangential must be one of {TANGENTIAL_MODES}, got {self.tangential!r}")
        if self.tangential == "phase":
            if self.phase_loop is None or self.phase_speed is None:
                raise ValueError('tangential="phase" needs phase_loop and phase_speed')
            set_(self, "phase_loop", _frozen_array(self.phase_loop))
            set_(self, "phase_speed", _frozen_array(self.phase_speed, (len(self.phase_loop),)))
            if not np.all(self.phase_speed > 0):
                raise ValueError("phase_speed must be positive")
        else:
            set_(self, "phase_loop", None)
            set_(self, "phase_speed", None)
        for name in ("scale", "level", "rate", "max_speed", "dt", "period", "tempo"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")
        set_(self, "recording_clock", _checked_clock(self.recording_clock, self.phase_loop))
        clock = None if self.phase_loop is None else self.loop_clock
        if (self.tracker is None) != (dim == 2):
            raise ValueError(f"a {dim}-D system needs {'a' if dim > 2 else 'no'} tracker")
        if self.tracker is not None and np.shape(self.tracker.alpha_)[1] != dim - 2:
            raise ValueError(f"tracker has {np.shape(self.tracker.alpha_)[1]} outputs for {dim - 2} tracked "
                             "coordinates")
        if any(d.ndim != 2 or d.shape[1] != dim for d in self.demonstrations):
            raise ValueError(f"demonstrations must be (n, {dim}) arrays")
        energy = self.energy_model.double()
        energy.requires_grad_(False)
        energy.eval()
        set_(self, "energy_model", energy)
        set_(self, "_kernel", runtime.export_runtime(
            energy, self.gp, orientation=self.orientation, speed_gain=self.speed_gain, rate=self.rate,
            level=self.level, vmax_n=self.max_speed / self.scale, tangential=self.tangential,
            track_gp=self.tracker, k_track=self.track_gain, offset=self.offset, scale=self.scale,
            vmax=self.max_speed, phase_loop=self.phase_loop, phase_speed=self.phase_speed, tempo=self.tempo,
            tangent_band=self.tangent_band_normalised, sync_gain=self.sync_gain, clock=clock))
        c = energy.center.detach().numpy().astype(float) * self.scale + self.offset
        set_(self, "center", _frozen_array(self.from_plane(c)))

    # ----------------------------------------------------------- basics
    def __repr__(self) -> str:
        return (f"PeriodicSystem(dim={self.n_features}, level={self.level:g}, rate={self.rate:g}, "
                f"max_speed={self.max_speed:.4g}, period={self.period:.4g} s, tangential={self.tangential!r}"
                + (f", tempo={self.tempo:g}" if self.tempo != 1.0 else "")
                + (", pose)" if self.attitude is not None else ")"))

    @property
    def n_features(self) -> int:
        """Dimension ``D`` of the state."""
        return int(self.frame_origin.shape[0])

    @property
    def kernel_state(self) -> runtime.RuntimeState:
        """The compiled kernel's copy of this system (:class:`periodic_ds.runtime.RuntimeState`)."""
        return self._kernel

    @property
    def tangent_band_normalised(self) -> float:
        """``δ`` of the phase law's fade (:attr:`tangent_band`) in normalised units."""
        return _band_normalised(self)

    @property
    def speed_limit(self) -> float:
        """The bound on ``‖ẋ‖`` (user units per second): ``tempo · max_speed``."""
        return self.tempo * self.max_speed

    def with_tempo(self, tempo: float) -> PeriodicSystem:
        """The same system ``tempo`` times as fast: identical paths, laps of ``period / tempo`` (the DMP's ``1/τ``)."""
        return self.replace(tempo=float(tempo))

    def transformed(self, scale: float = 1.0, rotation=None, offset=None, tempo: float = 1.0) -> PeriodicSystem:
        """The skill moved, rescaled, rotated and sped up, without refitting: ``x'(t) = s R x(k t) + o``.

        Every trajectory of the new system is the image of one of this
        system's, ``x'(t) = s·R·x(k·t) + o``, and its velocity field is
        ``v'(x') = k s R v(Rᵀ(x' − o)/s)``: the frame becomes
        ``origin' = s R origin + o``, ``basis' = R basis``, the
        normalisation ``offset' = s·offset``, ``scale' = s·scale``, the
        speed bound ``s·max_speed`` (``speed_limit`` is then
        ``k s`` times this one's), the tracked coordinates' target ``s·f``
        and the tempo ``k·tempo``.  ``V``, the GP fields and the phase law
        live in normalised coordinates and do not change, so every
        guarantee carries over (the DMP's goal, amplitude and ``τ``).

        Parameters
        ----------
        scale : float
            ``s > 0``.
        rotation : array-like (D, D), optional
            An orthogonal matrix ``R`` (default the identity).
        offset : array-like (D,), optional
            ``o`` (user units; default zero).
        tempo : float
            ``k > 0``.

        Returns
        -------
        PeriodicSystem
        """
        return _transformed(self, scale, rotation, offset, tempo)

    def export_c(self, path, *, prefix: str = "periodic_ds"):
        """Write the whole law as one C99 file (:func:`periodic_ds.export_c.export_c`); returns the path."""
        return _export_c.export_c(self, path, prefix=prefix)

    def controller(self, dt: float = 0.001, max_acceleration=None, max_angular_acceleration=None) -> Controller:
        """A :class:`periodic_ds.control.Controller` for a control loop of period ``dt`` (s): ``step(x) -> u``."""
        return Controller(self, dt=dt, max_acceleration=max_acceleration,
                          max_angular_acceleration=max_angular_acceleration)

    def replace(self, **changes) -> PeriodicSystem:
        """A new system with some constants changed (``speed_gain=...``, say); this one is untouched."""
        return dataclasses.replace(self, **changes)

    def check_states(self, x, name: str = "x") -> np.ndarray:
        """``x`` as a float array of shape ``(..., D)``; ``ValueError`` naming the problem otherwise."""
        arr = np.asarray(x, dtype=float)
        d = self.n_features
        if arr.ndim < 1 or arr.shape[-1] != d:
            hint = ""
            if arr.ndim == 2 and arr.shape[0] == d and arr.shape[1] != d:
                hint = f" (it looks transposed: pass x.T, of shape {arr.shape[::-1]})"
            raise ValueError(f"{name} must have shape (..., {d}), got {arr.shape}{hint}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or infinite values")
        return arr

    # ------------------------------------------------------ coordinates
    def frame_coords(self, x: np.ndarray) -> np.ndarray:
        """``y = (x − frame_origin) @ frame_basis``, ``(..., D) -> (..., D)`` (identity for a plain planar frame)."""
        if self._identity_frame:
            return x
        with np.errstate(over="ignore", invalid="ignore"):
            return (x - self.frame_origin) @ self.frame_basis

    def from_frame(self, y: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`frame_coords`, ``(..., D) -> (..., D)``."""
        if self._identity_frame:
            return y
        return y @ self.frame_basis.T + self.frame_origin

    def normalised_plane(self, x) -> np.ndarray:
        """Normalised periodic pair ``p_n`` of states ``x``, ``(..., D) -> (..., 2)``."""
        y = self.frame_coords(self.check_states(x))
        return (y[..., :2] - self.offset) / self.scale

    def to_plane(self, x) -> np.ndarray:
        """The periodic pair ``p`` of states ``x``, ``(..., D) -> (..., 2)`` (user units, frame axes)."""
        return np.array(self.frame_coords(self.check_states(x))[..., :2], dtype=float)

    def from_plane(self, p, offset=0.0) -> np.ndarray:
        """States on the tracked surface above plane points, ``(..., 2) -> (..., D)``.

        ``z = f(p) + offset`` (eq. 16's target plus an optional offset in user
        units, broadcast against ``(..., D − 2)``); the identity for planar systems.
        """
        p = np.asarray(p, float)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ValueError(f"p must have shape (..., 2), got {p.shape}")
        if self.n_features == 2:
            return self.from_frame(p.copy())
        z = self.tracker.predict((p - self.offset) / self.scale) + np.asarray(offset, float)
        return self.from_frame(np.concatenate([p, z], axis=-1))

    def embed_plane(self, v2: np.ndarray) -> np.ndarray:
        """A planar vector ``(..., 2)`` (frame axes) as a state-space vector ``(..., D)``."""
        return v2 @ self.frame_basis[:, :2].T

    # ---------------------------------------------------------- energy
    def energy(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """Energy ``V(x)``, ``(..., D) -> (...)`` (dimensionless; a function of ``p`` only, eqs. 1–3)."""
        xn = self.normalised_plane(x)
        if check_backend(backend) == TORCH:
            with torch.no_grad():
                v = self.energy_model(torch.as_tensor(xn, dtype=torch.float64)).numpy().astype(float)
        else:
            v = runtime.energy_and_gradient(self._kernel, xn)[0]
        return np.where(np.isnan(v), np.inf, v)  # the input is finite: NaN here is an overflow

    def energy_gradient(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """``∇V(x)`` in user units (1/length), ``(..., D) -> (..., D)``."""
        xn = self.normalised_plane(x)
        if check_backend(backend) == TORCH:
            _, g = self.energy_model.energy_and_gradient(torch.as_tensor(xn, dtype=torch.float64))
            g = g.numpy().astype(float)
        else:
            g = runtime.energy_and_gradient(self._kernel, xn)[1]
        return self.embed_plane(g / self.scale)

    def nominal_velocity(self, x) -> np.ndarray:
        """The original system ``o(x)`` (GP mean) in user units, ``(..., D) -> (..., D)``.

        For more than two dimensions, the periodic pair's ``o(p)`` with zero
        tracked components (eq. 16 is the tracked coordinates' whole dynamics).
        """
        return self.embed_plane(self.gp.predict(self.normalised_plane(x))[..., :2] * self.scale)

    # -------------------------------------------------------- velocity
    def velocity_and_feasible(self, x, backend: str = DEFAULT_BACKEND,
                              reference=None) -> tuple[np.ndarray, np.ndarray]:
        """Corrected velocity ``(..., D)`` (user units) and whether eq. 11 was feasible ``(...)`` at ``x (..., D)``.

        ``reference``: ``(phase, rate)``, the synchronised law's reference clock
        phase (rad) and its rate (rad/s), each broadcast against ``x[..., 0]``.
        """
        y = self.frame_coords(self.check_states(x))
        ref = None if reference is None else np.stack(np.broadcast_arrays(*map(np.asarray, reference)), -1)
        if check_backend(backend) == TORCH:
            v, ok = self.torch_field(torch.tensor(y, dtype=torch.float64),
                                     reference=None if ref is None else torch.as_tensor(ref).unbind(-1))
            v, ok = v.detach().numpy().astype(float), ok.numpy()
        elif self.n_features == 2:  # field() has the multi-threaded kernel for large batches
            w, ok = runtime.field(self._kernel, (y - self.offset) / self.scale, reference=ref)
            v = w * self.scale
        else:
            v, ok = runtime.field_full(self._kernel, y, reference=ref)
        return (v if self._identity_frame else v @ self.frame_basis.T), ok

    def velocity(self, x, backend: str = DEFAULT_BACKEND, reference=None) -> np.ndarray:
        """Corrected velocity ``o(x) + u(x)`` (eqs. 10–15, eq. 16 for tracked coordinates), ``(..., D) -> (..., D)``.

        Finite and within ``speed_limit`` for every finite ``x``; NaN or
        infinite input raises ``ValueError``.  ``reference``: the synchronised
        law's ``(phase, rate)`` (:meth:`velocity_and_feasible`).
        """
        return self.velocity_and_feasible(x, backend, reference)[0]

    def feasible(self, x, backend: str = DEFAULT_BACKEND) -> np.ndarray:
        """Whether the correction problem (eq. 11) is feasible at ``x``, ``(..., D) -> (...)``."""
        return self.velocity_and_feasible(x, backend)[1]

    # ------------------------------------------------- torch reference
    def plane_field_torch(self, xn: torch.Tensor, create_graph: bool = False):
        """The planar law in torch: corrected velocity ``(..., 2)`` and feasibility ``(...)`` at ``p_n (..., 2)``.

        Normalised units; the reference of the compiled kernel
        (:func:`periodic_ds._torch_law.plane_field`).
        """
        return _torch_law.plane_field(self, xn, create_graph)

    def torch_field(self, y: torch.Tensor, create_graph: bool = False, reference=None):
        """Velocity in frame coordinates ``(..., D)`` (user units) at ``y (..., D)``: eq. 16 on the planar law.

        Where ``‖(ṗ, ż)‖`` exceeds :attr:`speed_limit` the whole velocity is
        scaled by one factor (:func:`periodic_ds._torch_law.frame_field`);
        ``reference``: the synchronised law's ``(phase, rate)`` tensors.
        """
        return _torch_law.frame_field(self, y, create_graph, reference)

    def forward(self, t, x: torch.Tensor) -> torch.Tensor:
        """Vector field for torch ODE solvers: ``(t, x (..., D)) -> ẋ (..., D)`` in user units.

        Differentiable in ``x`` when ``x.requires_grad``.
        """
        x64 = x.to(torch.float64)
        basis = torch.tensor(self.frame_basis, dtype=torch.float64)
        y = (x64 - torch.tensor(self.frame_origin, dtype=torch.float64)) @ basis
        v, _ = self.torch_field(y, create_graph=x.requires_grad)
        return (v @ basis.T).to(x.dtype)

    __call__ = forward

    def as_module(self) -> TorchVectorField:
        """The law as a ``torch.nn.Module`` with ``forward(t, x)`` (torchdiffeq's ``odeint_adjoint`` wants one)."""
        return TorchVectorField(self)

    # -------------------------------------------------------- file data
    def to_arrays(self) -> tuple[dict, dict]:
        """The system as named float arrays and a JSON-able record of its constants (no I/O)."""
        return _to_arrays(self)

    @classmethod
    def from_arrays(cls, arrays: Mapping, fitted: Mapping) -> PeriodicSystem:
        """Inverse of :meth:`to_arrays`; ``KeyError``/``ValueError`` on inconsistent data."""
        return _from_arrays(cls, arrays, fitted)

    def save(self, path, *, params: Mapping | None = None, training: Mapping | None = None):
        """Write the system to ``path`` (safetensors + JSON header, atomic; see :mod:`periodic_ds.io`).

        ``params`` (the estimator's hyperparameters) and ``training`` (its
        diagnostics) are stored in the header for the record.  Returns the path.
        """
        arrays, fitted = self.to_arrays()
        header = {"library_version": __version__, "class": "PeriodicSystem", "fitted": fitted,
                  "params": dict(params or {}), "training": dict(training or {})}
        return io.save_arrays(path, arrays, header)

    @classmethod
    def read(cls, path) -> tuple[PeriodicSystem, dict]:
        """Read a file written by :meth:`save`: the system and the file's header.

        Raises
        ------
        periodic_ds.ModelFileError
            Missing, truncated, edited, foreign or newer-version file.
        """
        arrays, header = io.load_arrays(path)
        try:
            _check_arrays(arrays)
            arrays, fitted = _upgrade(arrays, header)
            _check_record(arrays, fitted)
            system = cls.from_arrays(arrays, fitted)
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, RuntimeError, ArithmeticError, IndexError) as exc:
            raise ModelFileError(f"{path}: inconsistent model file ({type(exc).__name__}: {exc})") from exc
        return system, header

    @classmethod
    def load(cls, path) -> PeriodicSystem:
        """The system stored in ``path`` (see :meth:`read`)."""
        return cls.read(path)[0]


def _upgrade(arrays: Mapping, header: Mapping) -> tuple[dict, dict]:
    """A model file's arrays and constants, with what files of earlier versions lack filled in."""
    arrays = dict(arrays)
    fitted = dict(header["fitted"])
    params = dict(header.get("params") or {})
    for key in ("rate", "tangential", "track_gain", "width", "eta"):
        if key not in fitted:  # files written before the system kept its own constants
            fitted[key] = params[key]
    if fitted.get("energy") == "flow" and "flow_bound" not in fitted:
        raise ModelFileError(
            f"this model file was written by periodic-ds {header.get('library_version', '?')} with the flow energy "
            f"of neural-network couplings, which periodic-ds {__version__} replaced by spline couplings "
            "(docs/design.md, section 2.17); refit the model from its demonstration (periodic-ds fit DATA -o MODEL, or "
            "PeriodicDS().fit(demo))")
    fitted.setdefault("n_features", 2)
    fitted.setdefault("speed_gain", 1.0)
    if "frame.origin" not in arrays:  # planar files before 3-D support
        arrays.update({"frame.origin": np.zeros(2), "frame.basis": np.eye(2)})
    if "period" not in fitted:  # files written before the period was part of the system: the same rule
        demos = [arrays[f"demo.{i}"] for i in range(int(fitted["n_demonstrations"]))]
        laps = fitted.get("laps") or {}
        lap = (int(laps["start"]), int(laps["stop"])) if laps.get("mode") == "medoid" else None
        basis = np.asarray(arrays["frame.basis"], float)
        origin = np.asarray(arrays["frame.origin"], float)
        plane = ((demos[0] - origin) @ basis)[:, :2]
        fitted["period"], fitted["period_measured"] = demonstration_period(demos, float(fitted["dt"]), lap=lap,
                                                                           plane=plane)
    return arrays, fitted


_MAX_SPEED_RECORD = 1e150  # a speed is squared (its norm): 1e150² = 1e300 stays below the largest double
_RECORD_NUMBERS = ("scale", "orientation", "max_speed", "speed_gain", "level", "rate", "track_gain", "dt", "period",
                   "eta", "tempo", "flow_bound", "tangent_band", "sync_gain")


def _check_arrays(arrays: Mapping) -> None:
    """``ValueError`` for a non-numeric or non-finite array: a saved model is finite."""
    bad = [k for k, a in arrays.items() if a.dtype.kind not in "fiu" or not np.all(np.isfinite(a))]
    if bad:
        raise ValueError(f"non-finite or non-numeric values in {', '.join(sorted(bad)[:5])}; a saved model is "
                         "finite (file damaged or written by another program): fit and save it again")


def _check_record(arrays: Mapping, fitted: Mapping) -> None:
    """``ValueError`` unless a file's constants have the types and sizes its arrays allow.

    Sizes are checked before anything is built from them: a record that
    claims a width of 10⁹ would otherwise allocate that network first; a
    width or a number of layers above the number of weights the file holds
    cannot be.
    """
    if not isinstance(fitted, Mapping):
        raise TypeError(f"the 'fitted' record is a {type(fitted).__name__}, not a mapping")
    n_weights = sum(int(np.size(a)) for k, a in arrays.items() if k.startswith("energy."))
    limits = {"width": n_weights, "n_layers": n_weights,  # each unit and each layer has weights of its own
              "n_demonstrations": sum(k.startswith("demo.") for k in arrays), "n_features": 64}
    for key, most in limits.items():
        value = fitted.get(key, 0 if key == "n_layers" else None)
        least = 0 if key in ("n_layers", "n_demonstrations") else (2 if key == "n_features" else 1)
        if isinstance(value, bool) or not isinstance(value, int) or not least <= value <= most:
            raise ValueError(f"{key} = {value!r} in the record, but the file's arrays allow an integer from "
                             f"{least} to {most}")
    for key in _RECORD_NUMBERS:
        value = fitted.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ValueError(f"{key} = {value!r} in the record: a finite number was expected")
    top = abs(fitted.get("max_speed", 1.0)) * abs(fitted.get("tempo", 1.0))
    if not top <= _MAX_SPEED_RECORD:
        raise ValueError(f"max_speed · tempo = {top:.3g} in the record: above {_MAX_SPEED_RECORD:g}, where the "
                         "square of a speed overflows")


def _checked_clock(clock, phase_loop) -> dict | None:
    """A recording clock as ``{"omega": ω > 0, "offsets": [ψ₀, ...], "phases": (M,)}``, or None; ValueError if bad."""
    if clock is None or phase_loop is None:  # a clock lives on the phase law's loop: dropped with it
        return None
    omega, offsets = float(clock["omega"]), [float(c) for c in clock["offsets"]]
    phases = _frozen_array(clock["phases"], (len(phase_loop),))
    steps = np.diff(np.append(phases, 2 * np.pi))
    if not (np.isfinite(omega) and omega > 0 and offsets and np.all(np.isfinite(offsets))):
        raise ValueError(f"invalid recording clock: omega {omega!r} must be positive, offsets {offsets!r} finite")
    if not (phases[0] == 0.0 and np.all(steps > 0)):
        raise ValueError("invalid recording clock: its phases must start at 0 and increase below 2π")
    return {"omega": omega, "offsets": offsets, "phases": phases}


def _band_normalised(system: PeriodicSystem) -> float:
    """:attr:`PeriodicSystem.tangent_band` times the demonstrations' diagonal, in normalised units."""
    if not system.tangent_band > 0:
        return 0.0
    plane = np.concatenate([system.normalised_plane(d) for d in system.demonstrations])
    return float(system.tangent_band * np.linalg.norm(plane.max(0) - plane.min(0)))


def _transformed(system: PeriodicSystem, scale, rotation, offset, tempo) -> PeriodicSystem:
    """:meth:`PeriodicSystem.transformed` (kept outside the class to keep it short)."""
    d = system.n_features
    s, k = float(scale), float(tempo)
    if not (np.isfinite(s) and s > 0 and np.isfinite(k) and k > 0):
        raise ValueError(f"scale and tempo must be positive and finite, got scale={scale!r}, tempo={tempo!r}")
    rot = np.eye(d) if rotation is None else np.asarray(rotation, float)
    if rot.shape != (d, d) or not np.all(np.isfinite(rot)):
        raise ValueError(f"rotation must be a finite ({d}, {d}) matrix, got shape {rot.shape}")
    if not np.allclose(rot.T @ rot, np.eye(d), atol=1e-9):
        raise ValueError("rotation must be orthogonal (Rᵀ R = I); for a rotation from angles or a quaternion, "
                         "use scipy.spatial.transform.Rotation(...).as_matrix()")
    o = np.zeros(d) if offset is None else np.asarray(offset, float)
    if o.shape != (d,) or not np.all(np.isfinite(o)):
        raise ValueError(f"offset must be a finite vector of shape ({d},), got {np.shape(offset)}")
    attitude = system.attitude
    if attitude is not None and not np.allclose(rot, np.eye(d), atol=1e-12):
        attitude = attitude.rotated(_tool_rotation(rot))
    tracker = None
    if system.tracker is not None:
        state = dict(system.tracker.get_state())
        state["alpha"], state["y_mean"] = s * state["alpha"], s * state["y_mean"]
        tracker = GPVelocityField.from_state(state)
    return system.replace(
        frame_origin=s * (rot @ system.frame_origin) + o, frame_basis=rot @ system.frame_basis,
        offset=s * system.offset, scale=s * system.scale, max_speed=s * system.max_speed, tracker=tracker,
        tempo=k * system.tempo, demonstrations=[s * (dm @ rot.T) + o for dm in system.demonstrations],
        attitude=attitude)


def _tool_rotation(rot: np.ndarray) -> Rotation:
    """The turn of the tool for a skill rotated by ``rot``: itself in 3-D, about the vertical axis in 2-D."""
    if np.linalg.det(rot) < 0:
        raise ValueError("a pose skill cannot be mirrored (det(rotation) = -1): a mirrored tool orientation is no "
                         "rotation; pass a proper rotation (det = +1)")
    if rot.shape == (3, 3):
        return Rotation.from_matrix(rot)
    if rot.shape == (2, 2):
        m = np.eye(3)
        m[:2, :2] = rot
        return Rotation.from_matrix(m)
    raise ValueError(f"rotating a {rot.shape[0]}-D pose skill is not defined: the tool orientation turns with a 2-D "
                     "or 3-D skill only")


def _pose_tracker(system: PeriodicSystem) -> OrientationTracker:
    if system.attitude is None:
        raise ValueError("this system has no orientation: fit it on Demonstration(positions, orientations=...) "
                         "(unit quaternions, scalar-last (x, y, z, w)) to make a pose skill")
    return system.attitude


def _pose_velocity(system: PeriodicSystem, x, rotation, backend, velocity=None) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`PeriodicSystem.pose_velocity`."""
    tracker = _pose_tracker(system)
    x = system.check_states(x)
    rot = as_rotation(rotation)
    v = system.velocity(x, backend) if velocity is None else np.asarray(velocity, float).reshape(x.shape)
    pdot_n = (v @ system.frame_basis)[..., :2] / system.scale
    w = tracker.angular_velocity(system.normalised_plane(x), pdot_n, rot, rate=system.tempo)
    return v, w


def _pose_rollout(system: PeriodicSystem, x0, orientation0, t_max, dt, backend) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`PeriodicSystem.pose_rollout`."""
    _pose_tracker(system)
    x0 = np.asarray(x0, float)
    single = x0.ndim == 1
    paths = system.rollout(np.atleast_2d(x0), t_max=t_max, dt=dt)
    m, steps = paths.shape[0], paths.shape[1] - 1
    rot = system.orientation_target(paths[:, 0]) if orientation0 is None else as_rotation(orientation0, "orientation0")
    if len(rot.as_quat().reshape(-1, 4)) == 1 and m > 1:
        rot = Rotation.from_quat(np.repeat(rot.as_quat().reshape(1, 4), m, axis=0))
    if len(rot) != m if not rot.single else m != 1:
        raise ValueError(f"orientation0 must be one rotation or one per start ({m}), got {len(rot)}")
    quats = np.empty((m, steps + 1, 4))
    quats[:, 0] = rot.as_quat().reshape(m, 4)
    for k in range(steps):  # sequential in time; batched over the starts
        a, b = paths[:, k], paths[:, k + 1]
        v = (b - a) / dt
        r = Rotation.from_quat(quats[:, k])
        w1 = system.angular_velocity(a, r, backend, velocity=v)
        half = Rotation.from_rotvec(0.5 * dt * w1) * r
        w2 = system.angular_velocity(0.5 * (a + b), half, backend, velocity=v)
        quats[:, k + 1] = (Rotation.from_rotvec(dt * w2) * r).as_quat()
    return (paths[0], quats[0]) if single else (paths, quats)


def _to_arrays(system: PeriodicSystem) -> tuple[dict, dict]:
    """:meth:`PeriodicSystem.to_arrays`."""
    arrays = {f"energy.{k}": v.detach().cpu().numpy() for k, v in system.energy_model.state_dict().items()}
    arrays.update({f"gp.{k}": np.asarray(v, float) for k, v in system.gp.get_state().items()})
    arrays["offset"] = np.asarray(system.offset, float)
    arrays["frame.origin"] = np.asarray(system.frame_origin, float)
    arrays["frame.basis"] = np.asarray(system.frame_basis, float)
    if system.tracker is not None:
        arrays.update({f"track.{k}": np.asarray(v, float) for k, v in system.tracker.get_state().items()})
    arrays.update({f"demo.{i}": np.asarray(p, float) for i, p in enumerate(system.demonstrations)})
    if system.attitude is not None:
        arrays.update({f"attitude.{k}": v for k, v in system.attitude.get_state().items()})
    if system.phase_loop is not None:
        arrays["phase.loop"] = np.asarray(system.phase_loop, float)
        arrays["phase.speed"] = np.asarray(system.phase_speed, float)
    fitted = {"scale": system.scale, "orientation": system.orientation, "max_speed": system.max_speed,
              "speed_gain": system.speed_gain, "level": system.level, "rate": system.rate,
              "tangential": system.tangential, "track_gain": system.track_gain, "dt": system.dt,
              "period": system.period, "period_measured": system.period_measured,
              "width": int(system.energy_model.width), "eta": float(getattr(system.energy_model, "eta", 0.0)),
              "energy": getattr(system.energy_model, "kind", "neum"),
              "flow_bound": float(getattr(system.energy_model, "bound", 0.0)),
              "n_layers": int(getattr(system.energy_model, "n_layers", 0)),
              "n_demonstrations": len(system.demonstrations), "n_features": system.n_features,
              "laps": dict(system.laps), "tempo": system.tempo, "tangent_band": system.tangent_band,
              "sync_gain": system.sync_gain, "recording_clock": None if system.recording_clock is None else {
                  "omega": system.recording_clock["omega"], "offsets": system.recording_clock["offsets"]}}
    if system.recording_clock is not None:
        arrays["clock.phases"] = np.asarray(system.recording_clock["phases"], float)
    return arrays, fitted


def _from_arrays(cls, arrays: Mapping, fitted: Mapping) -> PeriodicSystem:
    """:meth:`PeriodicSystem.from_arrays`."""
    dim = int(fitted["n_features"])
    if fitted.get("energy", "neum") == "flow":
        energy = FlowEnergy(knots=int(fitted["width"]), n_layers=int(fitted["n_layers"]),
                            bound=float(fitted["flow_bound"])).double()
    else:
        energy = NeumEnergy(2, width=int(fitted["width"]), eta=float(fitted["eta"])).double()
    state = {k[len("energy."):]: torch.as_tensor(np.asarray(v), dtype=torch.float64)
             for k, v in arrays.items() if k.startswith("energy.")}
    energy.load_state_dict(state, strict=True)
    gp = GPVelocityField.from_state({k[len("gp."):]: v for k, v in arrays.items() if k.startswith("gp.")})
    track = {k[len("track."):]: v for k, v in arrays.items() if k.startswith("track.")}
    tracker = GPVelocityField.from_state(track) if dim > 2 else None
    pose = {k[len("attitude."):]: v for k, v in arrays.items() if k.startswith("attitude.")}
    laps = dict(fitted.get("laps") or {"mode": "all", "n_laps": None})
    if laps.get("mode") not in ("all", "medoid") or (
            laps["mode"] == "medoid" and not int(laps["stop"]) > int(laps["start"])):
        raise ValueError(f"invalid laps record {laps!r}")
    return cls(energy_model=energy, gp=gp, tracker=tracker, offset=arrays["offset"],
               scale=float(fitted["scale"]), frame_origin=arrays["frame.origin"],
               frame_basis=arrays["frame.basis"], level=float(fitted["level"]), rate=float(fitted["rate"]),
               max_speed=float(fitted["max_speed"]), orientation=float(fitted["orientation"]),
               speed_gain=float(fitted["speed_gain"]), tangential=str(fitted["tangential"]),
               track_gain=float(fitted["track_gain"]),
               demonstrations=[arrays[f"demo.{i}"] for i in range(int(fitted["n_demonstrations"]))],
               dt=float(fitted["dt"]), period=float(fitted["period"]),
               period_measured=bool(fitted["period_measured"]), laps=laps,
               phase_loop=arrays.get("phase.loop"), phase_speed=arrays.get("phase.speed"),
               tempo=float(fitted.get("tempo", 1.0)), tangent_band=float(fitted.get("tangent_band", 0.0)),
               sync_gain=float(fitted.get("sync_gain", PeriodicSystem.sync_gain)),
               recording_clock=None if fitted.get("recording_clock") is None else {
                   **fitted["recording_clock"], "phases": arrays["clock.phases"]},
               attitude=OrientationTracker.from_state(pose) if pose else None)


class TorchVectorField(torch.nn.Module):
    """A :class:`PeriodicSystem`'s :meth:`~PeriodicSystem.forward` as a module (the energy is its submodule)."""

    def __init__(self, system: PeriodicSystem):
        super().__init__()
        self.energy = system.energy_model
        self._system = system

    def forward(self, t, x: torch.Tensor) -> torch.Tensor:
        """``(t, x (..., D)) -> ẋ (..., D)`` in user units."""
        return self._system.forward(t, x)


def as_system(obj) -> PeriodicSystem:
    """The fitted system of ``obj``: a :class:`PeriodicSystem`, an estimator's ``system_``, or ``obj`` itself.

    Anything with the system's evaluation API (``energy``, ``energy_gradient``,
    ``velocity``, ``feasible``, ``rollout``, ``demonstrations``, ``center``,
    ``level``, ``max_speed``, ``dt``, ``period``, ``n_features``) is taken as it
    is, so the checks also run on analytic stand-ins.  Raises
    :class:`periodic_ds.NotFittedError` for an estimator that is not fitted,
    ``TypeError`` for anything else.
    """
    if isinstance(obj, PeriodicSystem):
        return obj
    if callable(getattr(type(obj), "fit", None)):  # an estimator: its fitted system
        try:
            return obj.system_
        except NotFittedError:
            raise
        except AttributeError:
            raise TypeError(f"a {type(obj).__name__} has no PeriodicSystem (system_) to check") from None
    if all(hasattr(obj, name) for name in ("energy", "velocity", "demonstrations", "center", "level", "n_features")):
        return obj
    raise TypeError(f"expected a PeriodicSystem or a fitted estimator with system_, got {type(obj).__name__}")
