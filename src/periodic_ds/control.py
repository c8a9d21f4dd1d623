"""A real-time controller around a fitted system: one velocity command per control period.

:class:`Controller` is what a robot's control loop holds (libfranka or
ros2_control at 1 kHz, or a simulator): ``step(x_measured)`` returns the
commanded velocity, limited in speed by the system's bound and, optionally,
in acceleration.  The law itself is autonomous (the phase is a function of
the state), so the only state the controller keeps is its last command,
for the acceleration limit, and the modulation in force; with a phase
reference (``step(x, phase_reference=ψ)``, synchronised replay) it also keeps
the last reference, whose difference gives the reference's rate.

It takes the system by its interface (``velocity``, ``transformed``,
``speed_limit``, ``n_features``, ``tempo``, ``loop_clock``, ``max_phase_rate``), so this
module imports nothing from the package but the phase wrap of
:mod:`periodic_ds.dynamics`, and :class:`periodic_ds.system.PeriodicSystem`
can hand one out.
docs/design.md, section 2.19, says what it guarantees and why.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .dynamics import wrap_phase

__all__ = ["Controller", "PoseCommand"]


class PoseCommand(NamedTuple):
    """One command of a pose skill (:meth:`Controller.step_pose`), in the skill's (world) frame.

    Attributes
    ----------
    velocity : ndarray (D,)
        Linear velocity, user units per s (what :meth:`Controller.step` returns).
    angular_velocity : ndarray (3,)
        Angular velocity ``ω``, rad/s, world frame (``Ṙ = [ω]× R``).
    """

    velocity: np.ndarray
    angular_velocity: np.ndarray

    @property
    def twist(self) -> np.ndarray:
        """``[v; ω]`` as one ``(D + 3,)`` vector (a Cartesian velocity interface's 6-vector for ``D = 3``)."""
        return np.concatenate([self.velocity, self.angular_velocity])


class Controller:
    """Velocity commands from a fitted system for a control loop of period ``dt``.

    Parameters
    ----------
    system : PeriodicSystem
        The fitted system (``model.system_``); :meth:`PeriodicSystem.controller` makes one.
    dt : float
        Control period (s), 0.001 for a 1 kHz loop.
    max_acceleration : float, optional
        Bound on ``‖u_k − u_{k−1}‖ / dt`` (user units per s²); ``None``: no bound.
    max_angular_acceleration : float, optional
        Bound on ``‖ω_k − ω_{k−1}‖ / dt`` (rad/s²) of :meth:`step_pose`; ``None``: no bound.

    Notes
    -----
    Each :meth:`step` computes the system's velocity at the measured state,
    moves the last command towards it by at most ``max_acceleration · dt``,
    then scales it into the speed bound of the modulation in force.  The
    command is therefore always finite and ``‖u‖ ≤ speed_limit``.
    For a pose skill, :meth:`step_pose` also returns the angular velocity
    (:class:`PoseCommand`); :meth:`step` stays the velocity alone.  It also
    moves by at most ``max_acceleration · dt`` per step, except at a step
    where a new modulation has lowered the speed bound below the last
    command: there the speed bound wins.  A measured state that is not
    finite (a sensor fault) commands a stop, reached within the acceleration
    limit, and sets :attr:`last_state_ok` to ``False``.

    With ``step(x, phase_reference=ψ)`` the skill's clock is entrained to
    ``ψ`` (rad, the reference's clock phase at this tick, wrapped or
    unwrapped; docs/design.md, section 2.29): the reference's rate is the
    difference of successive references (wrapped into ``[−π, π)``) over
    ``dt``, clipped to ``±system.max_phase_rate``; on the first tick, or the
    first after one without a reference, it is the skill's own clock rate.
    The limits above hold as without it.  A reference that is not finite
    runs that tick on the autonomous law, forgets the last reference, and
    sets ``last_reference_ok`` to ``False``.
    """

    def __init__(self, system, dt: float = 0.001, max_acceleration: float | None = None,
                 max_angular_acceleration: float | None = None):
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        self._base = system
        self._system = system
        self.dt = dt
        self.max_acceleration = _bound(max_acceleration, "max_acceleration")
        self.max_angular_acceleration = _bound(max_angular_acceleration, "max_angular_acceleration")
        self._modulation = {"scale": 1.0, "rotation": None, "offset": None, "tempo": 1.0}
        self._command = np.zeros(system.n_features)
        self._angular = np.zeros(3)
        self.last_state_ok = True
        self.last_reference_ok = True
        self._reference = None  # the last finite phase reference (rad), or None
        self._clock_rates = None  # the system in force's own clock rate and max_phase_rate (rad/s)

    # ------------------------------------------------------------ state
    @property
    def system(self):
        """The system in force: the fitted one, transformed by the modulation in force."""
        return self._system

    @property
    def command(self) -> np.ndarray:
        """The last commanded velocity ``(D,)`` (a copy)."""
        return self._command.copy()

    @property
    def speed_limit(self) -> float:
        """The speed bound of the modulation in force (user units per s)."""
        return float(self._system.speed_limit)

    @property
    def modulation(self) -> dict:
        """``scale``, ``rotation``, ``offset`` and ``tempo`` in force (see :meth:`modulate`)."""
        return dict(self._modulation)

    def reset(self, command=None) -> None:
        """Forget the last command (zero, or ``command (D,)`` for a robot already moving); keeps the modulation."""
        c = np.zeros(self._base.n_features) if command is None else np.asarray(command, float).reshape(-1)
        if c.shape != (self._base.n_features,) or not np.all(np.isfinite(c)):
            raise ValueError(f"command must be a finite vector of shape ({self._base.n_features},)")
        norm = float(np.linalg.norm(c))
        self._command = c * min(1.0, self.speed_limit / norm) if norm > 0 else c
        self._angular = np.zeros(3)
        self.last_state_ok = True
        self.last_reference_ok = True
        self._reference = None

    def modulate(self, *, scale=None, rotation=None, offset=None, tempo=None) -> None:
        """Change the modulation while running: the skill becomes ``system.transformed(...)`` of these values.

        Arguments left out keep their value in force; the values are those of
        :meth:`periodic_ds.system.PeriodicSystem.transformed`, relative to the
        fitted system.  The next :meth:`step` obeys the new speed bound.
        """
        new = dict(self._modulation)
        for name, value in (("scale", scale), ("rotation", rotation), ("offset", offset), ("tempo", tempo)):
            if value is not None:
                new[name] = value
        system = self._base.transformed(**new)  # validates; the old modulation stays if it raises
        limit = float(system.speed_limit)
        if not (np.isfinite(limit) and limit * limit < np.finfo(float).max):
            raise ValueError(f"the modulation {new} gives a speed bound of {limit:.3g}: a speed must square to a "
                             "finite number (below about 1.3e154); use a smaller scale or tempo")
        self._system = system
        self._modulation = new
        self._clock_rates = None

    # ------------------------------------------------------------ step
    def step(self, x_measured, phase_reference=None) -> np.ndarray:
        """The velocity command ``(D,)`` for the measured state ``x_measured (D,)`` (user units).

        ``phase_reference``: the reference clock phase at this tick (rad;
        synchronised replay, see the class notes); ``None``: the autonomous law.
        """
        return self._step(x_measured, phase_reference)[0]

    def _phase_reference(self, phase) -> tuple[float, float] | None:
        """The reference ``(phase, rate)`` for this tick from the given phase, or None (the autonomous law)."""
        if phase is None:
            self._reference = None
            return None
        phase = float(np.asarray(phase, float).reshape(()))
        self.last_reference_ok = bool(np.isfinite(phase))
        if not self.last_reference_ok:
            self._reference = None
            return None
        if self._clock_rates is None:
            self._clock_rates = (self._system.tempo * self._system.loop_clock.omega, self._system.max_phase_rate)
        own, bound = self._clock_rates
        if self._reference is None:
            rate = own
        else:
            rate = float(np.clip(wrap_phase(phase - self._reference) / self.dt, -bound, bound))
        self._reference = phase
        return phase, rate

    def _step(self, x_measured, phase_reference=None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step`'s command ``(D,)`` and the system's velocity at the state, before the limits."""
        x = np.asarray(x_measured, float).reshape(-1)
        d = self._base.n_features
        if x.shape != (d,):
            raise ValueError(f"x_measured must have shape ({d},), got {np.shape(x_measured)}")
        self.last_state_ok = bool(np.all(np.isfinite(x)))
        reference = self._phase_reference(phase_reference)
        target = self._system.velocity(x[None], reference=reference)[0] if self.last_state_ok else np.zeros(d)
        if not np.all(np.isfinite(target)):  # the law overflowed (it should not): a stop, never a NaN command
            target = np.zeros(d)
        self._command = _limited(target, self._command, self.max_acceleration, self.dt, self.speed_limit)
        return self._command.copy(), target

    def step_pose(self, x_measured, orientation_measured, phase_reference=None) -> PoseCommand:
        """The velocity and angular velocity for a measured pose (pose skills only; docs/design.md, "Pose skills").

        ``orientation_measured``: a :class:`scipy.spatial.transform.Rotation`,
        a unit quaternion ``(4,)`` in scalar-last order ``(x, y, z, w)`` or a
        matrix ``(3, 3)``, world frame.  The velocity is :meth:`step`'s (speed
        and acceleration limits); the angular velocity is the system's
        ``ω = ω* − k R e`` (``system.angular_velocity``), finite and at most
        ``tempo · attitude.max_angular_speed`` (:attr:`angular_speed_limit`),
        and moves by at most ``max_angular_acceleration · dt`` per step (the
        speed bound wins where a new modulation lowered it).  A non-finite
        position or orientation commands ``ω = 0`` (reached within the
        angular acceleration limit) and sets :attr:`last_state_ok` to ``False``.
        """
        v, target = self._step(x_measured, phase_reference)
        ok = self.last_state_ok
        try:
            q = np.asarray(getattr(orientation_measured, "as_quat", lambda: orientation_measured)(), float)
            ok = ok and bool(np.all(np.isfinite(q)))
        except (TypeError, ValueError):
            ok = False
        limit = self.angular_speed_limit
        w = np.zeros(3)
        if ok:
            x = np.asarray(x_measured, float).reshape(1, -1)
            w = np.asarray(self._system.angular_velocity(x, orientation_measured, velocity=target[None]),
                           float).reshape(3)
        self._angular = _limited(w, self._angular, self.max_angular_acceleration, self.dt, limit)
        self.last_state_ok = ok
        return PoseCommand(v, self._angular.copy())

    @property
    def angular_speed_limit(self) -> float:
        """The bound on ``‖ω‖`` of the modulation in force (rad/s); ``ValueError`` for a skill without orientation."""
        attitude = getattr(self._system, "attitude", None)
        if attitude is None:
            raise ValueError("this skill has no orientation: step_pose needs a system fitted on "
                             "Demonstration(..., orientations=...)")
        return float(self._system.tempo * attitude.max_angular_speed)


def _bound(value, name: str) -> float | None:
    """A positive finite limit, or None."""
    if value is None:
        return None
    value = float(value)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be positive and finite or None, got {value!r}")
    return value


def _limited(target: np.ndarray, last: np.ndarray, max_rate: float | None, dt: float, limit: float) -> np.ndarray:
    """``target`` moved to from ``last`` by at most ``max_rate · dt`` (if given), then scaled into ``limit``."""
    u = target
    if max_rate is not None:
        delta = target - last
        norm = float(np.linalg.norm(delta))
        reach = max_rate * dt
        if norm > reach:
            u = last + delta * (reach / norm)
    speed = float(np.linalg.norm(u))
    if speed > limit:
        u = u * (limit / speed)
    return np.array(u, dtype=float)
