"""Replaying a Cartesian velocity field on the simulated Panda at 1 kHz.

Each physics step (``opt.timestep``, 1 ms):

1. ``mj_step1`` computes the kinematics at the current joint state, then
   ``mj_jacSite`` the 6 × 7 Jacobian ``J`` of the end-effector site;
2. the commanded Cartesian velocity is ``v = f(x)`` at the measured site
   position ``x`` (base frame, m/s), scaled down to ``‖v‖ ≤ max_speed``;
3. orientation: for a pose skill (a model with an orientation tracker,
   :class:`periodic_ds.dynamics.OrientationTracker`) the model's angular
   velocity ``ω(x, R)`` (base frame, rad/s) at the measured site orientation
   ``R``; otherwise a hold, ``ω = −k_rot · e`` with ``e`` the rotation vector
   of ``R Rₒ⁻¹`` (``Rₒ`` the site orientation at the start);
4. joint velocities by damped least squares with a null-space pull towards
   ``q_home``: ``q̇ = q̇ₙ + Jᵀ (J Jᵀ + λ² I)⁻¹ ([v; ω] − J q̇ₙ)``,
   ``q̇ₙ = k_null (q_home − q)``;
5. ``q̇`` is scaled uniformly into the joint speed caps ``q̇̄ᵢ − δᵢ`` (below),
   then each joint is clipped so that it only approaches its position limit
   (less ``limit_margin``) exponentially, at rate ``limit_gain``, and no
   faster than it can brake (``√(2 aᵢ d)`` at distance ``d``); the change from
   the last command is limited to ``aᵢ · dt`` (the Panda's joint acceleration
   limits ``aᵢ``, :data:`~periodic_ds.sim._panda.JOINT_ACCELERATION_LIMITS`);
6. ``q̇`` becomes the target of the joints' velocity servos and ``mj_step2``
   integrates.

Why the caps sit below the joint velocity limits ``q̇̄``: a velocity servo
``τᵢ = kvᵢ (uᵢ − q̇ᵢ)`` on joint ``i`` of the coupled arm obeys
``Mᵢᵢ q̈ᵢ + (kvᵢ + bᵢ) q̇ᵢ = kvᵢ uᵢ − Σ_{j≠i} Mᵢⱼ q̈ⱼ − cᵢ`` (``b`` the joint
damping, ``c`` the Coriolis torques), so the other joints' accelerations push
``q̇ᵢ`` past its command by up to ``δᵢ = Σ_{j≠i} |Mᵢⱼ| aⱼ / (kvᵢ + bᵢ)``.
Commanding steps (no acceleration limit) made the measured joint speeds
exceed the limits by 2.5 %; with the rate limit and the caps ``q̇̄ − δ``
(``M`` read from MuJoCo at every step) they stay within them
(``tests/test_sim.py``, ``docs/design.md`` section 2.16).

A planar field (a fitted model with ``n_features_in_ == 2``, or
``planar=True``) gives ``v_xy = f(x_xy)`` and the height is held by
``v_z = −k_z (z − z_ref)``; ``z_ref`` defaults to the start height.

A callable with ``time_varying = True`` is called as ``f(x, t)``, ``t`` the
simulated time (s) since the start.  Pushes (an external force on the end
effector) and holds (the arm blocked) are described in
:mod:`periodic_ds.sim._disturb`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm.auto import tqdm

from ..geometry import point_to_curve_distance
from ..system import PeriodicSystem
from ._disturb import (
    RECOVERY_WINDOW,
    check_disturbances,
    phase_rate,
    recovery_measures,
    reference_loop,
    step_schedule,
)
from ._panda import (
    EE_SITE,
    JOINT_ACCELERATION_LIMITS,
    JOINT_VELOCITY_LIMITS,
    Q_HOME,
    _require_mujoco,
    load_panda,
)

__all__ = ["DEFAULT_MAX_SPEED", "PROGRESS_SECONDS", "SimResult", "PandaVelocityController", "simulate",
           "as_velocity_function"]

#: Speed bound used for a plain callable when ``max_speed`` is not given, m/s.
DEFAULT_MAX_SPEED = 0.5
#: Simulated seconds from which :func:`simulate` shows a progress bar by default (about 5 s of wall time).
PROGRESS_SECONDS = 60.0


@dataclass
class SimResult:
    """What one run of :func:`simulate` recorded (every ``record_every`` steps).

    Attributes
    ----------
    t : ndarray of shape (n,)
        Time, s.
    ee_pos : ndarray of shape (n, 3)
        Measured end-effector (flange) position, base frame, m.
    ee_cmd_vel : ndarray of shape (n, 3)
        Commanded Cartesian velocity after the speed bound, m/s.
    ee_vel : ndarray of shape (n, 3)
        Measured end-effector velocity ``J_p q̇``, m/s.
    q, qdot : ndarray of shape (n, 7)
        Joint positions (rad) and velocities (rad/s).
    V : ndarray of shape (n,)
        Energy of the model along the measured path (NaN for a plain callable).
    max_cmd_speed : float
        Largest commanded speed ``‖v‖`` over every step, m/s.
    speed_bound : float
        The bound ``max_speed`` that was enforced, m/s.
    joint_limit_violation : bool
        Whether any joint left its position range at any step.
    worst_joint_margin : float
        Smallest distance of any joint to its position limit over every step,
        rad (negative: a violation).
    level : float
        The model's level ``c`` (NaN for a plain callable).
    planar : bool
        Whether the field was planar (``v_z`` from the height hold).
    z_ref : float
        Height held by a planar field, m (NaN otherwise).
    dt : float
        Physics step, s.
    n_steps : int
        Physics steps simulated.
    wall_time : float
        Wall-clock seconds of the loop.
    pushes, holds : tuple of dict
        The disturbances applied (normalised as by
        :func:`periodic_ds.sim._disturb.check_disturbances`): pushes
        ``{"t", "duration", "force"}`` (s, s, N), holds ``{"t", "duration"}``.
    qdot_cmd : ndarray of shape (n, 7)
        Joint velocity command sent to the servos at each recorded step, rad/s.
    ee_quat : ndarray of shape (n, 4)
        Measured end-effector site orientation, base frame, unit quaternion
        in SciPy's scalar-last order ``(x, y, z, w)``.
    ee_cmd_ang_vel : ndarray of shape (n, 3)
        Commanded angular velocity, base frame, rad/s.
    target_quat : ndarray of shape (n, 4) or None
        A pose skill's target orientation ``R*(p)`` at the measured
        positions (scalar-last); None otherwise.
    """

    t: np.ndarray
    ee_pos: np.ndarray
    ee_cmd_vel: np.ndarray
    ee_vel: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    V: np.ndarray
    max_cmd_speed: float
    speed_bound: float
    joint_limit_violation: bool
    worst_joint_margin: float
    level: float = float("nan")
    planar: bool = False
    z_ref: float = float("nan")
    dt: float = 0.001
    n_steps: int = 0
    wall_time: float = float("nan")
    pushes: tuple = ()
    holds: tuple = ()
    qdot_cmd: np.ndarray | None = None
    ee_quat: np.ndarray | None = None
    ee_cmd_ang_vel: np.ndarray | None = None
    target_quat: np.ndarray | None = None

    def tracking_error(self) -> np.ndarray:
        """Velocity tracking error ``‖ee_vel − ee_cmd_vel‖``, m/s, shape (n,)."""
        return np.linalg.norm(self.ee_vel - self.ee_cmd_vel, axis=1)

    def summary(self, demonstration=None, *, loop=None, orientations=None) -> dict:
        """Scalar measures of the run; the path ones over its last half.

        Parameters
        ----------
        demonstration : array-like of shape (m, 3) or (m, 2), optional
            Positions in metres, base frame.  With 3 columns the distance of
            the path to the demonstration polyline is measured in 3-D; with 2
            columns in x-y, and the height deviation ``|z − z_ref|`` is
            reported separately.
        loop : array-like of shape (p, 3) or (p, 2), optional
            One lap, m, the phase of the disturbance measures is taken along
            (default :func:`periodic_ds.sim._disturb.reference_loop` of the
            demonstration, its medoid lap).
        orientations : array-like of shape (m, 4), optional
            The demonstrated tool orientation at each row of
            ``demonstration`` (unit quaternions, scalar-last): adds
            ``orientation_to_demo_deg_mean`` / ``_max``, the angle (degrees)
            between the measured orientation and that of the nearest (in
            position) demonstrated sample.  A pose skill's run always reports
            ``orientation_error_deg_mean`` / ``_max`` against the model's
            target ``R*(p)`` at the measured position.

        Returns
        -------
        dict of str to float, int, bool, None or list
            NaN values are given as ``None`` (JSON ``null``).  With a
            demonstration and disturbances, ``"disturbances"`` is a list with
            one dict per push and hold in time order: ``kind`` ("push" or
            "hold"), ``t``, ``duration`` (s), ``force`` (N, pushes), and the
            measures of :func:`periodic_ds.sim._disturb.recovery_measures`
            against the demonstration (every lap) over the 5 s after its
            release (see :meth:`disturbance_measures`), plus
            ``max_deviation_mm``.
        """
        late = self.t >= 0.5 * self.t[-1]
        err = self.tracking_error()[late]
        cmd = np.linalg.norm(self.ee_cmd_vel[late], axis=1)
        out = {
            "seconds": float(self.n_steps * self.dt),
            "dt": float(self.dt),
            "n_steps": int(self.n_steps),
            "wall_time_s": float(self.wall_time),
            "real_time_factor": float(self.n_steps * self.dt / self.wall_time) if self.wall_time > 0 else None,
            "speed_bound": float(self.speed_bound),
            "max_cmd_speed": float(self.max_cmd_speed),
            "speed_bound_respected": bool(self.max_cmd_speed <= self.speed_bound * (1 + 1e-9)),
            "joint_limit_violation": bool(self.joint_limit_violation),
            "worst_joint_margin_rad": float(self.worst_joint_margin),
            "planar": bool(self.planar),
            "z_ref": float(self.z_ref),
            "level": float(self.level),
            "tracking_error_mean": float(err.mean()),
            "tracking_error_max": float(err.max()),
            "tracking_error_relative": float(err.mean() / cmd.mean()) if cmd.mean() > 0 else None,
            "mean_cmd_speed": float(cmd.mean()),
            "max_joint_speed_ratio": float((np.abs(self.qdot) / JOINT_VELOCITY_LIMITS).max()),
        }
        if np.isfinite(self.level) and np.all(np.isfinite(self.V[late])):
            dev = np.abs(self.V[late] - self.level) / abs(self.level)
            out["V_rel_dev_mean"] = float(dev.mean())
            out["V_rel_dev_max"] = float(dev.max())
        if self.planar:
            dz = np.abs(self.ee_pos[late, 2] - self.z_ref)
            out["z_deviation_mean"] = float(dz.mean())
            out["z_deviation_max"] = float(dz.max())
        if demonstration is not None:
            demo = np.asarray(demonstration, float)
            if demo.ndim != 2 or demo.shape[1] not in (2, 3) or len(demo) < 2:
                raise ValueError(f"demonstration must have shape (m, 2) or (m, 3) with m >= 2, got {demo.shape}")
            k = demo.shape[1]
            dist = point_to_curve_distance(self.ee_pos[late, :k], demo)
            out["path_to_demo_space"] = "xy" if k == 2 else "xyz"
            out["path_to_demo_mean"] = float(dist.mean())
            out["path_to_demo_max"] = float(dist.max())
        out.update(self._orientation_errors(late, demonstration, orientations))
        out = {key: (None if isinstance(v, float) and not np.isfinite(v) else v) for key, v in out.items()}
        if demonstration is not None and (self.pushes or self.holds):
            out["disturbances"] = self.disturbance_measures(demo, loop=loop)
        return out

    def orientation_error_deg(self, orientations=None, demonstration=None) -> np.ndarray:
        """Angle (degrees) between the measured orientation and the target, shape (n,).

        The target is the model's ``R*(p)`` (:attr:`target_quat`), or with
        ``orientations (m, 4)`` and ``demonstration (m, 3)`` the demonstrated
        orientation nearest in position.
        """
        measured = Rotation.from_quat(self.ee_quat)
        if orientations is None:
            if self.target_quat is None:
                raise ValueError("this run has no orientation target (not a pose skill): pass the demonstrated "
                                 "orientations and positions")
            return np.degrees((Rotation.from_quat(self.target_quat).inv() * measured).magnitude())
        demo = np.asarray(demonstration, float)
        quat = np.asarray(orientations, float)
        if demo.ndim != 2 or demo.shape[1] != 3 or quat.shape != (len(demo), 4):
            raise ValueError(f"orientations (m, 4) need the demonstration's positions (m, 3), got {quat.shape} and "
                             f"{demo.shape}")
        nearest = cKDTree(demo).query(self.ee_pos)[1]
        return np.degrees((Rotation.from_quat(quat[nearest]).inv() * measured).magnitude())

    def _orientation_errors(self, late, demonstration, orientations) -> dict:
        out = {}
        if self.ee_quat is None:
            return out
        if self.target_quat is not None:
            err = self.orientation_error_deg()[late]
            out.update(orientation_error_deg_mean=float(err.mean()), orientation_error_deg_max=float(err.max()))
        if orientations is not None and demonstration is not None:
            err = self.orientation_error_deg(orientations, demonstration)[late]
            out.update(orientation_to_demo_deg_mean=float(err.mean()), orientation_to_demo_deg_max=float(err.max()))
        return out

    def disturbance_measures(self, demonstration, *, loop=None) -> list[dict]:
        """The recovery from each push and hold (see :meth:`summary`), in time order.

        The deviation is measured to ``demonstration`` (m, 2 or 3 columns,
        metres; x-y only for 2), the phase along ``loop`` (default its
        medoid lap); each window runs from the disturbance's start to
        :data:`~periodic_ds.sim._disturb.RECOVERY_WINDOW` (5 s) after its
        release, or to the next one's start or the end of the run if sooner
        (so that the loop's own distance to the demonstration elsewhere is
        not taken for the disturbance's); the undisturbed phase rate is
        estimated from the path before the first disturbance
        (:func:`periodic_ds.sim._disturb.phase_rate`) and used for all.
        """
        demo = np.asarray(demonstration, float)
        k = demo.shape[1]
        lap = reference_loop(demo) if loop is None else np.asarray(loop, float)[:, :k]
        events = sorted([("push", p) for p in self.pushes] + [("hold", h) for h in self.holds],
                        key=lambda e: e[1]["t"])
        path = self.ee_pos[:, :k]
        rate = phase_rate(self.t, path, lap, events[0][1]["t"]) if events else None
        out = []
        for i, (kind, e) in enumerate(events):
            stop = min(events[i + 1][1]["t"] if i + 1 < len(events) else np.inf,
                       e["t"] + e["duration"] + RECOVERY_WINDOW, float(self.t[-1]))
            m = recovery_measures(self.t, path, lap, e["t"], e["t"] + e["duration"], stop=stop,
                                  held=kind == "hold", reference=demo, rate=rate)
            out.append({"kind": kind, **e, **m, "max_deviation_mm": 1e3 * m["max_deviation"]})
        return out


#: poor tracking: a path farther from the demonstration than this share of its diagonal on average (the core
#: check's mean limit), or a velocity tracking error above this share of the commanded speed
POOR_TRACKING = {"path_to_demo_mean": 0.02, "tracking_error_relative": 0.2}


def tracking_warnings(summary: dict, demonstration) -> list[str]:
    """What a run's summary shows went wrong, each with its likely cause and fix (``[]`` for a good run).

    ``summary`` is :meth:`SimResult.summary` with ``demonstration`` (m, 2 or 3,
    metres) given; the limits are :data:`POOR_TRACKING`.
    """
    demo = np.asarray(demonstration, float)
    diag = float(np.linalg.norm(demo.max(0) - demo.min(0)))
    out = []
    mean = summary.get("path_to_demo_mean")
    if mean is not None and diag > 0 and mean > POOR_TRACKING["path_to_demo_mean"] * diag:
        out.append(f"the arm's path stays {1e3 * mean:.1f} mm from the demonstration on average "
                   f"({100 * mean / diag:.0f}% of its {1e3 * diag:.0f} mm diagonal): the model is likely at the "
                   "wrong scale or out of reach. Fit on positions in metres in the robot's base frame (load_file "
                   "units=..., CLI --units), or move it with model.transformed(scale=..., offset=...)")
    rel = summary.get("tracking_error_relative")
    if rel is not None and rel > POOR_TRACKING["tracking_error_relative"]:
        out.append(f"the arm's velocity misses the command by {100 * rel:.0f}% on average: the command is beyond "
                   "what the arm can follow there (joint limits or speed); a lower --max-speed or a skill moved "
                   "towards the arm's workspace helps")
    return out


def is_model(field) -> bool:
    """Whether ``field`` looks like a fitted model (``velocity`` and ``n_features_in_``, or a PeriodicSystem)."""
    return isinstance(field, PeriodicSystem) or (hasattr(field, "velocity") and hasattr(field, "n_features_in_"))


def _model_constants(field) -> tuple[int, float, float]:
    """``(dimension, speed bound, level)`` of a fitted model or system."""
    if isinstance(field, PeriodicSystem):
        return field.n_features, field.speed_limit, field.level
    system = getattr(field, "system_", None)
    bound = system.speed_limit if isinstance(system, PeriodicSystem) else field.max_speed_
    return int(field.n_features_in_), float(bound), float(field.level_)


def _pose_system(model) -> PeriodicSystem | None:
    """The fitted system of ``model`` if it is a pose skill (has an orientation tracker), else None."""
    system = model if isinstance(model, PeriodicSystem) else getattr(model, "system_", None)
    return system if isinstance(system, PeriodicSystem) and system.attitude is not None else None


def as_velocity_function(field, *, planar=None, z_ref=0.0, k_z=5.0):
    """Turn a model or callable into ``x (3,) -> v (3,)``.

    Parameters
    ----------
    field : callable or fitted model
        A callable ``(3,) -> (3,)`` (or ``(2,) -> (2,)`` with ``planar=True``),
        or a model exposing ``velocity(x)`` and ``n_features_in_``.  A
        callable with the attribute ``time_varying = True`` is called as
        ``field(x, t)``, ``t`` in seconds.
    planar : bool, optional
        Default: ``n_features_in_ == 2`` for a model, False for a callable.
    z_ref, k_z : float
        Height (m) and gain (1/s) of ``v_z = −k_z (z − z_ref)`` for a planar field.

    Returns
    -------
    fn : callable
        ``fn(x, t=0.0)``: ``x (3,) -> v (3,)`` (a fresh array each call);
        ``t`` (s) reaches the field only if it is time-varying, which
        ``fn.time_varying`` tells.
    planar : bool
    """
    if is_model(field):
        dim = _model_constants(field)[0]
        if dim not in (2, 3):
            raise ValueError(f"the model must have 2 or 3 features, has {dim}")
        base = field.velocity
        planar = dim == 2 if planar is None else bool(planar)
        if planar and dim != 2:
            raise ValueError("planar=True needs a model with n_features_in_ == 2")
    elif hasattr(field, "velocity") and hasattr(field, "energy"):
        raise ValueError(f"this {type(field).__name__} has no n_features_in_: fit it first")
    elif callable(field):
        base = field
        planar = bool(planar)
    else:
        raise TypeError(f"field must be callable or a fitted model with velocity(), got {type(field).__name__}")
    k = 2 if planar else 3
    timed = bool(getattr(field, "time_varying", False)) and not is_model(field)

    def call(x, t):
        return base(x, t) if timed else base(x)

    if planar:
        def fn(x, t=0.0):
            vxy = np.asarray(call(x[:2], t), dtype=float)
            if vxy.shape != (2,):
                raise ValueError(f"the planar velocity field must return shape (2,), got {vxy.shape}")
            out = np.empty(3)
            out[:2] = vxy
            out[2] = -k_z * (x[2] - z_ref)
            return out
    else:
        def fn(x, t=0.0):
            v = np.asarray(call(x, t), dtype=float)
            if v.shape != (3,):
                raise ValueError(f"the velocity field must return shape (3,), got {v.shape}")
            return v

    fn.dim = k
    fn.time_varying = timed
    return fn, planar


class PandaVelocityController:
    """Cartesian velocity control of the simulated Panda (see the module docstring).

    Parameters
    ----------
    mj_model : mujoco.MjModel, optional
        From :func:`periodic_ds.sim.load_panda` (loaded with defaults if None).
    q_home : array-like of shape (7,)
        Null-space rest posture, rad.
    k_rot : float
        Orientation-hold gain, 1/s (skills without an orientation).
    k_null : float
        Null-space gain towards ``q_home``, 1/s.
    dls_damping : float
        ``λ`` of the damped least squares.
    limit_margin : float
        Joints stop this far (rad) inside their position limits.
    limit_gain : float
        Rate (1/s) at which a joint may approach ``limit − limit_margin``.
    """

    def __init__(self, mj_model=None, *, q_home=Q_HOME, k_rot=5.0, k_null=1.0, dls_damping=1e-2,
                 limit_margin=0.05, limit_gain=10.0):
        mujoco = _require_mujoco()
        self._mj = mujoco
        self.model = load_panda() if mj_model is None else mj_model
        if self.model.nv != 7 or self.model.nu != 7:
            raise ValueError(f"expected a 7-dof arm with 7 actuators, got nv={self.model.nv}, nu={self.model.nu}")
        self.data = mujoco.MjData(self.model)
        self.site_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
        if self.site_id < 0:
            raise ValueError(f"the model has no site {EE_SITE!r}")
        self.q_home = np.asarray(q_home, float).reshape(7)
        self.k_rot, self.k_null = float(k_rot), float(k_null)
        self.dls_damping = float(dls_damping)
        self.limit_margin, self.limit_gain = float(limit_margin), float(limit_gain)
        self.q_lo = self.model.jnt_range[:, 0].copy()
        self.q_hi = self.model.jnt_range[:, 1].copy()
        self.qdot_max = JOINT_VELOCITY_LIMITS.copy()
        self.dt = float(self.model.opt.timestep)
        self._quat0_inv = np.array([1.0, 0.0, 0.0, 0.0])
        self.qdot_acc = JOINT_ACCELERATION_LIMITS.copy()
        self._kv = self.model.actuator_gainprm[:, 0].copy()
        self._last_qd = np.zeros(7)

    # ------------------------------------------------------------------ state
    def reset(self, q0=None):
        """Put the arm at rest at ``q0`` (default ``q_home``) and take the orientation reference there.

        Parameters
        ----------
        q0 : array-like of shape (7,), optional

        Returns
        -------
        ndarray of shape (3,)
            The end-effector position at ``q0``, m.
        """
        mj = self._mj
        q0 = self.q_home if q0 is None else np.asarray(q0, float)
        if q0.shape != (7,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be 7 finite joint angles, got {q0!r}")
        if np.any(q0 < self.q_lo) or np.any(q0 > self.q_hi):
            raise ValueError(f"q0 is outside the joint limits: {q0} not in [{self.q_lo}, {self.q_hi}]")
        mj.mj_resetData(self.model, self.data)
        self._last_qd = np.zeros(7)
        self.data.qpos[:] = q0
        self.data.ctrl[:] = 0.0
        mj.mj_forward(self.model, self.data)
        quat = np.empty(4)
        mj.mju_mat2Quat(quat, self.data.site_xmat[self.site_id])
        mj.mju_negQuat(self._quat0_inv, quat)
        return self.data.site_xpos[self.site_id].copy()

    @property
    def ee_position(self) -> np.ndarray:
        """Current end-effector position (as of the last kinematics pass), m, shape (3,)."""
        return self.data.site_xpos[self.site_id].copy()

    # -------------------------------------------------------------------- run
    def run(self, fn, n_steps, *, max_speed, record_every=1, field_every=1, push_force=None, held=None,
            pose_fn=None, progress=False):
        """Step the simulation ``n_steps`` times from the current state.

        Parameters
        ----------
        fn : callable
            ``x (3,) -> v (3,)`` in m/s, base frame; called ``fn(x, t)`` (``t``
            in s since the start of this run) if ``fn.time_varying`` is True.
        n_steps : int
        max_speed : float
            Bound on ``‖v‖``, m/s.
        record_every : int
            Record one sample every this many steps.
        field_every : int
            Evaluate ``fn`` every this many steps (zero-order hold in between);
            the inverse kinematics still runs every step.
        push_force : ndarray of shape (n_steps, 3), optional
            External force on the end-effector site at each step, N, base
            frame (``mj_applyFT`` at the site's position into
            ``qfrc_applied``).
        held : ndarray of shape (n_steps,) of bool, optional
            Steps at which the arm is blocked: the controller runs as usual,
            but after the physics step the joints are put back where they
            were at the start of the hold, at rest.
        pose_fn : callable, optional
            ``(x (3,), R (3, 3)) -> (v (3,), ω (3,))`` (m/s, rad/s, base
            frame; ``R`` the site orientation): a pose skill, which then
            replaces ``fn`` and the orientation hold.
        progress : bool
            A progress bar in simulated seconds (tqdm, on stderr).

        Returns
        -------
        dict of str to ndarray or float
            The arrays and scalars of :class:`SimResult` (without ``V``).
        """
        mj, m, d = self._mj, self.model, self.data
        n_steps, record_every, field_every = int(n_steps), int(record_every), int(field_every)
        if n_steps < 1 or record_every < 1 or field_every < 1:
            raise ValueError("n_steps, record_every and field_every must be positive integers")
        if not max_speed > 0:
            raise ValueError(f"max_speed must be positive, got {max_speed}")
        push_force = None if push_force is None else np.asarray(push_force, float)
        held = None if held is None else np.asarray(held, bool)
        if push_force is not None and push_force.shape != (n_steps, 3):
            raise ValueError(f"push_force must have shape ({n_steps}, 3), got {push_force.shape}")
        if held is not None and held.shape != (n_steps,):
            raise ValueError(f"held must have shape ({n_steps},), got {held.shape}")
        pushing = np.zeros(n_steps, bool) if push_force is None else np.any(push_force != 0, axis=1)
        holding = np.zeros(n_steps, bool) if held is None else held
        timed = bool(getattr(fn, "time_varying", False))
        n_rec = (n_steps + record_every - 1) // record_every
        rec_t = np.empty(n_rec)
        rec_x, rec_v, rec_xd = np.empty((n_rec, 3)), np.empty((n_rec, 3)), np.empty((n_rec, 3))
        rec_q, rec_qd, rec_u = np.empty((n_rec, 7)), np.empty((n_rec, 7)), np.empty((n_rec, 7))
        rec_mat, rec_w = np.empty((n_rec, 9)), np.empty((n_rec, 3))

        sid = self.site_id
        xpos, xmat = d.site_xpos[sid], d.site_xmat[sid]
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        jac = np.zeros((6, m.nv))
        jacp, jacr = jac[:3], jac[3:]
        quat, qerr, rotvec = np.empty(4), np.empty(4), np.empty(3)
        twist = np.empty(6)
        lam2_eye = self.dls_damping ** 2 * np.eye(6)
        qinv = self._quat0_inv
        q_home, k_null, k_rot = self.q_home, self.k_null, self.k_rot
        hi_lim, lo_lim = self.q_hi - self.limit_margin, self.q_lo + self.limit_margin
        q_lo, q_hi, gain = self.q_lo, self.q_hi, self.limit_gain
        vmax = self.qdot_max
        acc, acc_dt = self.qdot_acc, self.qdot_acc * self.dt
        servo = self._kv + np.asarray(m.dof_damping).reshape(7, -1)[:, 0]
        mass = np.zeros((7, 7))
        full_m = mj.mj_fullM
        last = self._last_qd
        sqrt = np.sqrt
        solve, clip, norm = np.linalg.solve, np.clip, np.linalg.norm
        step1, step2, jac_site = mj.mj_step1, mj.mj_step2, mj.mj_jacSite
        mat2quat, mulquat, quat2vel = mj.mju_mat2Quat, mj.mju_mulQuat, mj.mju_quat2Vel
        t0_sim = d.time
        body = int(m.site_bodyid[sid])
        qfrc_applied, no_torque = d.qfrc_applied, np.zeros(3)
        apply_ft = mj.mj_applyFT
        q_held = None
        v, w_cmd = np.zeros(3), np.zeros(3)
        max_cmd, worst = 0.0, np.inf
        r = 0
        chunk = max(1, int(round(0.5 / self.dt)))  # the bar moves every half simulated second
        bar = tqdm(total=round(n_steps * self.dt, 3), desc="simulating", unit="s", disable=not progress,
                   leave=False, bar_format="{desc}: {n:.1f}/{total:.1f} s simulated |{bar}| {elapsed}<{remaining}")
        wall = time.perf_counter()
        for k in range(n_steps):
            if k % chunk == chunk - 1:
                bar.update(chunk * self.dt)
            step1(m, d)
            jac_site(m, d, jacp, jacr, sid)
            if k % field_every == 0:
                if pose_fn is not None:
                    v, w_cmd = pose_fn(xpos.copy(), xmat.reshape(3, 3).copy())
                    if not np.all(np.isfinite(w_cmd)):
                        raise ValueError(f"the angular velocity is {w_cmd} at x={xpos.tolist()}")
                else:
                    v = fn(xpos.copy(), d.time - t0_sim) if timed else fn(xpos.copy())
                speed = norm(v)
                if not np.isfinite(speed):
                    raise ValueError(f"the velocity field returned {v} at x={xpos.tolist()} "
                                     f"(t={d.time - t0_sim:.3f} s)")
                if speed > max_speed:
                    v = v * (max_speed / speed)
                    speed = max_speed
                if speed > max_cmd:
                    max_cmd = speed
            twist[:3] = v
            if pose_fn is not None:
                twist[3:] = w_cmd
            else:
                mat2quat(quat, xmat)
                mulquat(qerr, quat, qinv)
                if qerr[0] < 0:
                    qerr *= -1.0
                quat2vel(rotvec, qerr, 1.0)
                twist[3:] = rotvec
                twist[3:] *= -k_rot
            qn = k_null * (q_home - qpos)
            qd = qn + jac.T @ solve(jac @ jac.T + lam2_eye, twist - jac @ qn)
            full_m(m, d, mass)
            cap = vmax - (abs(mass) @ acc - abs(mass.diagonal()) * acc) / servo  # q̇̄ − δ (module docstring)
            s = (abs(qd) / cap).max()
            if s > 1.0:
                qd /= s
            room_hi, room_lo = np.maximum(hi_lim - qpos, 0.0), np.maximum(qpos - lo_lim, 0.0)
            up = np.minimum(np.minimum(gain * room_hi, sqrt(2.0 * acc * room_hi)), cap)
            down = np.minimum(np.minimum(gain * room_lo, sqrt(2.0 * acc * room_lo)), cap)
            qd = clip(clip(qd, last - acc_dt, last + acc_dt), -down, up)  # the position limits win
            last[:] = qd
            ctrl[:] = qd
            margin = min((qpos - q_lo).min(), (q_hi - qpos).min())
            if margin < worst:
                worst = margin
            if k % record_every == 0:
                rec_t[r] = d.time - t0_sim
                rec_x[r] = xpos
                rec_v[r] = v
                rec_xd[r] = jacp @ qvel
                rec_q[r] = qpos
                rec_qd[r] = qvel
                rec_u[r] = qd
                rec_mat[r] = xmat
                rec_w[r] = twist[3:]
                r += 1
            if pushing[k]:
                qfrc_applied[:] = 0.0
                apply_ft(m, d, push_force[k], no_torque, xpos.copy(), body, qfrc_applied)
            elif k and pushing[k - 1]:
                qfrc_applied[:] = 0.0
            if holding[k] and q_held is None:
                q_held = qpos.copy()  # where the hold blocks the joints
            step2(m, d)
            if holding[k]:
                qpos[:] = q_held
                qvel[:] = 0.0
            else:
                q_held = None
        qfrc_applied[:] = 0.0
        bar.close()
        wall = time.perf_counter() - wall
        margin = min((qpos - q_lo).min(), (q_hi - qpos).min())  # the final state too
        worst = min(worst, margin)
        return dict(t=rec_t, ee_pos=rec_x, ee_cmd_vel=rec_v, ee_vel=rec_xd, q=rec_q, qdot=rec_qd, qdot_cmd=rec_u,
                    ee_quat=Rotation.from_matrix(rec_mat.reshape(-1, 3, 3)).as_quat(), ee_cmd_ang_vel=rec_w,
                    max_cmd_speed=float(max_cmd), speed_bound=float(max_speed),
                    joint_limit_violation=bool(worst < 0), worst_joint_margin=float(worst),
                    dt=self.dt, n_steps=n_steps, wall_time=wall)


def simulate(field, seconds=30.0, *, max_speed=None, q0=None, record_every=1, planar=None, z_ref=None,
             k_z=5.0, field_every=1, pushes=None, holds=None, controller=None, progress=None,
             **controller_kw) -> SimResult:
    """Replay a Cartesian velocity field on the simulated Panda.

    Parameters
    ----------
    field : callable or fitted model
        A callable ``x (3,) -> ẋ (3,)`` (m, m/s, robot base frame), or a
        fitted model exposing ``velocity(x)``, ``energy(x)`` (batched
        ``(..., d) -> (...)``), ``max_speed_``, ``n_features_in_`` (2 or 3) and
        ``level_``.  A model with 2 features is planar: ``v_xy = f(x_xy)``,
        ``v_z = −k_z (z − z_ref)``.  A pose skill (a model fitted on
        orientations) also commands its angular velocity: the arm follows
        the model's orientation ``R*(p)`` (base frame) instead of holding
        the start orientation.  A callable with ``time_varying = True``
        is called as ``field(x, t)``, ``t`` the simulated time in s (e.g.
        :class:`periodic_ds.sim.TrackedReference`, :func:`periodic_ds.sim.dmp_field`).
    seconds : float
        Simulated duration, s (``round(seconds / dt)`` physics steps).
    max_speed : float, optional
        Bound on the commanded speed ``‖v‖`` (3-D, after the height hold),
        m/s; default the model's ``max_speed_``, or
        :data:`DEFAULT_MAX_SPEED` for a callable.
    q0 : array-like of shape (7,), optional
        Start joint angles, rad (default ``Q_HOME``); the arm starts at rest.
    record_every : int
        Record one sample every this many physics steps.
    planar : bool, optional
        Force a callable to be treated as planar ``(2,) -> (2,)``.
    z_ref : float, optional
        Height held by a planar field, m (default: the start height).
    k_z : float
        Gain of the height hold, 1/s.
    field_every : int
        Evaluate the field every this many physics steps (held in between);
        1 (default) evaluates it at 1 kHz.
    pushes : list of dict, optional
        External forces on the end effector, each
        ``{"t": s, "duration": s, "force": (fx, fy, fz)}`` (N, base frame),
        applied at the end-effector site over ``[t, t + duration)``.
    holds : list of dict, optional
        Times the arm is blocked, each ``{"t": s, "duration": s}``: the
        joints stay where they were at ``t``, at rest, while the controller
        runs on unaware (:mod:`periodic_ds.sim._disturb`).  Windows must lie
        within the run; pushes may not overlap each other or a hold, nor
        holds each other (``ValueError``).
    controller : PandaVelocityController, optional
        Reuse a controller (and its compiled model); else a new one is made.
    progress : bool, optional
        A progress bar in simulated seconds; default: for runs of
        :data:`PROGRESS_SECONDS` simulated seconds or more.
    **controller_kw
        Passed to :class:`PandaVelocityController` (``k_rot``, ``k_null``,
        ``dls_damping``, ``limit_margin``, ``limit_gain``, ``mj_model``).

    Returns
    -------
    SimResult
        With ``V`` the model's energy along the measured path (NaN for a
        callable).
    """
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be positive, got {seconds}")
    pushes, holds = check_disturbances(pushes, holds, float(seconds))
    if controller is None:
        controller = PandaVelocityController(**controller_kw)
    elif controller_kw:
        raise TypeError(f"give either controller or its parameters, not both: {sorted(controller_kw)}")
    x0 = controller.reset(q0)
    model = field if is_model(field) else None
    z_hold = float(x0[2] if z_ref is None else z_ref)
    fn, planar = as_velocity_function(field, planar=planar, z_ref=z_hold, k_z=k_z)
    if max_speed is None:
        max_speed = _model_constants(model)[1] if model is not None else DEFAULT_MAX_SPEED
    n_steps = max(1, int(round(seconds / controller.dt)))
    push_force, held = step_schedule(pushes, holds, n_steps, controller.dt)
    system = _pose_system(model)
    pose_fn = None
    if system is not None:
        def pose_fn(x, rot):
            v = fn(x)  # its first fn.dim components are the system's velocity at x: not computed twice
            return v, system.angular_velocity(x[None, :fn.dim], rot, velocity=v[None, :fn.dim])[0]
    out = controller.run(fn, n_steps, max_speed=float(max_speed), record_every=record_every,
                         field_every=field_every, push_force=push_force if pushes else None,
                         held=held if holds else None, pose_fn=pose_fn,
                         progress=seconds >= PROGRESS_SECONDS if progress is None else bool(progress))
    if system is not None:
        out["target_quat"] = system.orientation_target(out["ee_pos"][:, :fn.dim]).as_quat()
    if model is not None:
        V = np.asarray(model.energy(out["ee_pos"][:, : fn.dim]), float).reshape(-1)
        level = _model_constants(model)[2]
    else:
        V = np.full(len(out["t"]), np.nan)
        level = float("nan")
    return SimResult(V=V, level=level, planar=planar, z_ref=z_hold if planar else float("nan"), pushes=pushes,
                     holds=holds, **out)
