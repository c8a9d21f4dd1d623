"""A simulated Franka Panda (MuJoCo) that replays a learned Cartesian velocity field.

The arm comes from the URDF and meshes that ``pybullet`` ships in its wheel
(:mod:`periodic_ds.sim._panda` explains the choice and the calibration: the
end-effector site is the flange, which the robot demonstrations recorded).
:func:`simulate` runs a 1 kHz Cartesian velocity controller (damped least
squares, orientation hold, null-space posture, joint position and velocity
limits) that commands ``ẋ = f(x)`` at the measured end-effector position; a
planar model gets its height held at ``z_ref``.  ``pushes`` (an external
force on the end effector) and ``holds`` (the arm blocked) disturb the run;
the summary then reports how the arm recovered from each
(:func:`recovery_measures`), and :func:`dmp_field` drives the arm with a
clock-driven rhythmic DMP for comparison.

Needs the ``sim`` extra: ``pip install 'periodic-ds[sim]'`` (MuJoCo and
pybullet).  Importing this package works without them; the functions that
build the model raise an :class:`ImportError` naming the extra.

>>> from periodic_ds.sim import simulate, write_outputs      # doctest: +SKIP
>>> result = simulate(model, seconds=30.0)                   # doctest: +SKIP
>>> write_outputs(result, "sim-out", model.demonstrations_[0])  # doctest: +SKIP
"""

from ._controller import (
    DEFAULT_MAX_SPEED,
    POOR_TRACKING,
    PandaVelocityController,
    SimResult,
    as_velocity_function,
    simulate,
    tracking_warnings,
)
from ._disturb import (
    RECOVERY_WINDOW,
    RETURN_TOL,
    SKIP_TOL,
    TrackedReference,
    check_disturbances,
    dmp_field,
    loop_phase,
    phase_rate,
    recovery_measures,
    reference_loop,
)
from ._figures import demonstration_3d, plot_energy, plot_path3d, plot_tracking, tracking_data
from ._outputs import TRAJECTORY_KEYS, render_frames, write_outputs
from ._panda import (
    EE_SITE,
    HOME_EE,
    JOINT_ACCELERATION_LIMITS,
    JOINT_NAMES,
    JOINT_TORQUE_LIMITS,
    JOINT_VELOCITY_LIMITS,
    Q_HOME,
    check_reachable,
    load_panda,
    panda_spec,
    panda_urdf_path,
    site_position,
)

__all__ = [
    "simulate",
    "tracking_warnings",
    "POOR_TRACKING",
    "SimResult",
    "PandaVelocityController",
    "as_velocity_function",
    "check_disturbances",
    "recovery_measures",
    "loop_phase",
    "phase_rate",
    "reference_loop",
    "TrackedReference",
    "dmp_field",
    "RETURN_TOL",
    "RECOVERY_WINDOW",
    "SKIP_TOL",
    "write_outputs",
    "render_frames",
    "load_panda",
    "panda_spec",
    "panda_urdf_path",
    "site_position",
    "check_reachable",
    "plot_path3d",
    "plot_energy",
    "plot_tracking",
    "tracking_data",
    "demonstration_3d",
    "Q_HOME",
    "HOME_EE",
    "EE_SITE",
    "JOINT_NAMES",
    "JOINT_VELOCITY_LIMITS",
    "JOINT_TORQUE_LIMITS",
    "JOINT_ACCELERATION_LIMITS",
    "TRAJECTORY_KEYS",
    "DEFAULT_MAX_SPEED",
]
