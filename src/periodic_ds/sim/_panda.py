"""A Franka Emika Panda for MuJoCo, built offline from ``pybullet_data``.

Source
------
``pybullet_data/franka_panda/panda.urdf`` and every mesh it references
(``meshes/visual/*.obj``, ``meshes/collision/*.obj``), shipped in the
``pybullet`` wheel: nothing is downloaded (why: docs/design.md, section 2.16).

How it is loaded
----------------
MuJoCo's URDF importer reads the file once its ``package://`` mesh names are
made absolute (the URDF is edited in memory as XML, never on disk).  All mesh
files are Wavefront ``.obj``, which MuJoCo accepts, so no fallback to
primitive geoms is needed; the only complaint is about missing texture
coordinates in ``visual/link5.obj`` and ``visual/link6.obj``, which is silenced
(MuJoCo just drops the texture coordinates; the model has no textures).  A
``<mujoco><compiler .../></mujoco>`` element is injected with

* ``strippath="false"`` – the visual and collision meshes share basenames;
* ``discardvisual="false"`` – keep the visual meshes for rendering;
* ``balanceinertia="true"`` – the URDF's placeholder inertias (0.1 kg m² on
  every axis) must satisfy the triangle inequality;
* ``fusestatic="true"`` – ``panda_link0``, ``panda_link8``, the hand, the
  fingers and ``panda_grasptarget`` are welded into their parents, leaving
  the 7 arm bodies.

The two finger joints are turned into fixed joints (closed fingers): this
simulation only draws, it never grasps.  Then, through :class:`mujoco.MjSpec`:

* a velocity actuator on each arm joint (``kv`` per joint, control range the
  Panda's joint velocity limits, force range its torque limits);
* gravity compensation on every body (``gravcomp = 1``), as the real robot's
  controller does;
* joint damping and armature (rotor inertia), 1 N m s/rad and 0.1 kg m² by
  default;
* a site ``"ee"`` at the flange: ``panda_link8``, 0.107 m along ``panda_link7``'s
  z axis, oriented like ``panda_hand``;
* a 1 ms time step, the ``implicitfast`` integrator (stable with stiff
  velocity servos) and contacts disabled by default (the arm moves in free
  space; pass ``contacts=True`` to keep self-collisions).

End-effector site
-----------------
The ``"ee"`` site is the flange, the point the robot demonstrations record
(``O_T_EE`` with no hand offset); at ``Q_HOME`` it coincides with ``HOME_EE``,
where they start, to well under a millimetre, so no offset is added.
``tcp_offset=0.1034`` (the standard TCP, along the hand's z axis) places it at
the tool centre point for other data.
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

__all__ = [
    "Q_HOME",
    "HOME_EE",
    "JOINT_NAMES",
    "JOINT_VELOCITY_LIMITS",
    "JOINT_TORQUE_LIMITS",
    "JOINT_ACCELERATION_LIMITS",
    "EE_SITE",
    "panda_urdf_path",
    "panda_spec",
    "load_panda",
    "site_position",
    "check_reachable",
]

#: The Franka "ready" pose, rad (7,).
Q_HOME = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
#: Where the demonstrations put the end effector at ``Q_HOME``, m (3,).
HOME_EE = np.array([0.307, 0.0, 0.590])
JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
#: Panda joint velocity limits, rad/s (7,).
JOINT_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
#: Panda joint acceleration limits, rad/s² (7,) (Franka's datasheet; libfranka refuses faster changes).
JOINT_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
#: Panda joint torque limits, N m (7,).
JOINT_TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Name of the end-effector site.
EE_SITE = "ee"
#: Default velocity-servo gains ``kv``, N m s/rad (7,).
DEFAULT_KV = np.array([400.0, 400.0, 400.0, 400.0, 100.0, 100.0, 100.0])

_FLANGE = 0.107  # panda_link7 -> panda_link8 along z, m
_INSTALL = "pip install 'periodic-ds[sim]'"


def _require_mujoco():
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(f"periodic_ds.sim needs MuJoCo: {_INSTALL} (or pip install mujoco)") from exc
    return mujoco


def panda_urdf_path() -> Path:
    """Path of ``franka_panda/panda.urdf`` inside the installed ``pybullet_data``.

    Raises
    ------
    ImportError
        ``pybullet`` (which ships ``pybullet_data``) is not installed.
    FileNotFoundError
        The wheel does not contain the Panda.
    """
    try:
        import pybullet_data
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(f"periodic_ds.sim takes the Panda model from pybullet's data: {_INSTALL} "
                          "(or pip install pybullet)") from exc
    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: this pybullet installation has no franka_panda model")
    return path


def _urdf_text(path: Path) -> str:
    root = ET.parse(path).getroot()
    base = path.parent
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        rel = name[len("package://"):] if name.startswith("package://") else name
        full = Path(rel) if os.path.isabs(rel) else base / rel
        if not full.is_file():
            raise FileNotFoundError(f"mesh {name!r} of {path} not found at {full}")
        mesh.set("filename", str(full))
    for joint in root.iter("joint"):
        if "finger" in joint.get("name", ""):
            joint.set("type", "fixed")
            for child in list(joint):
                if child.tag in ("axis", "limit", "mimic", "safety_controller", "dynamics"):
                    joint.remove(child)
    for old in root.findall("mujoco"):
        root.remove(old)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", strippath="false", discardvisual="false", balanceinertia="true",
                  fusestatic="true")
    return ET.tostring(root, encoding="unicode")


def _find(spec, kind, name):
    """``spec.body(name)`` / ``spec.joint(name)`` (``find_body`` / ``find_joint`` in older MuJoCo)."""
    get = getattr(spec, kind, None)
    item = get(name) if callable(get) else getattr(spec, f"find_{kind}")(name)
    if item is None:
        raise ValueError(f"the Panda URDF has no {kind} {name!r}")
    return item


def panda_spec(*, kv=DEFAULT_KV, damping=1.0, armature=0.1, timestep=0.001, contacts=False,
               tcp_offset=0.0):
    """The Panda as an editable :class:`mujoco.MjSpec` (see the module docstring).

    Parameters
    ----------
    kv : float or array-like of shape (7,)
        Velocity-servo gains, N m s/rad.
    damping : float or array-like of shape (7,)
        Joint damping, N m s/rad.
    armature : float or array-like of shape (7,)
        Rotor inertia added to each joint, kg m².
    timestep : float
        Physics step, s.
    contacts : bool
        Keep contacts (self-collision of non-adjacent links); off by default.
    tcp_offset : float
        Distance of the ``"ee"`` site beyond the flange along the hand's z
        axis, m (0: the flange, which is what the demonstrations recorded).

    Returns
    -------
    mujoco.MjSpec
    """
    mujoco = _require_mujoco()
    kv, damping, armature = (np.broadcast_to(np.asarray(a, float), (7,)) for a in (kv, damping, armature))
    if np.any(kv <= 0) or np.any(damping < 0) or np.any(armature < 0) or not timestep > 0:
        raise ValueError("kv and timestep must be positive, damping and armature non-negative")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*texture coordinate.*")
        spec = mujoco.MjSpec.from_string(_urdf_text(panda_urdf_path()))
    spec.modelname = "panda"
    spec.option.timestep = float(timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if not contacts:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for body in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY):
        body.gravcomp = 1.0
    limited = getattr(getattr(mujoco, "mjtLimited", None), "mjLIMITED_TRUE", 1)
    for i, name in enumerate(JOINT_NAMES):
        joint = _find(spec, "joint", name)
        try:
            joint.damping = float(damping[i])
        except TypeError:  # MuJoCo >= 4: damping is a polynomial, (linear, quadratic, cubic)
            joint.damping = [float(damping[i]), 0.0, 0.0]
        joint.armature = float(armature[i])
        # A velocity servo, written out (what <velocity kv=...> compiles to): force = kv (ctrl - qdot).
        act = spec.add_actuator(name=f"vel{i + 1}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        gain, bias = np.zeros(len(act.gainprm)), np.zeros(len(act.biasprm))
        gain[0], bias[2] = kv[i], -kv[i]
        act.gainprm, act.biasprm = gain, bias
        act.ctrllimited = limited
        act.ctrlrange = [-JOINT_VELOCITY_LIMITS[i], JOINT_VELOCITY_LIMITS[i]]
        act.forcelimited = limited
        act.forcerange = [-JOINT_TORQUE_LIMITS[i], JOINT_TORQUE_LIMITS[i]]
    # panda_hand = panda_link8 turned by -45 deg about z; the site sits on link7 (link8 is fused away).
    half = -np.pi / 8
    _find(spec, "body", "panda_link7").add_site(name=EE_SITE, pos=[0.0, 0.0, _FLANGE + float(tcp_offset)],
                                      quat=[np.cos(half), 0.0, 0.0, np.sin(half)], size=[0.01, 0, 0],
                                      rgba=[1.0, 0.2, 0.1, 1.0])
    return spec


def load_panda(**kwargs):
    """Compile :func:`panda_spec` into a :class:`mujoco.MjModel`.

    Parameters
    ----------
    **kwargs
        Passed to :func:`panda_spec`.

    Returns
    -------
    mujoco.MjModel
        ``nq = nv = nu = 7``, site ``"ee"``, ``opt.timestep`` 1 ms by default.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*texture coordinate.*")
        return panda_spec(**kwargs).compile()


def site_position(model, q, site=EE_SITE) -> np.ndarray:
    """Forward kinematics: position of ``site`` at joint positions ``q``.

    Parameters
    ----------
    model : mujoco.MjModel
    q : array-like of shape (7,)
    site : str

    Returns
    -------
    ndarray of shape (3,)
        In the base frame, m.
    """
    mujoco = _require_mujoco()
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(q, float)
    mujoco.mj_kinematics(model, data)
    return data.site(site).xpos.copy()


#: Reach of the Panda's wrist centre from its shoulder (joint 2), m, with some room for the wrist.
_REACH = 0.80
_SHOULDER = np.array([0.0, 0.0, 0.333])


def check_reachable(points, z=HOME_EE[2]):
    """Raise if positions cannot be drawn by the Panda (wrong units or frame, most likely).

    Parameters
    ----------
    points : array-like of shape (m, 2) or (m, 3)
        Positions in metres, robot base frame; planar ones are put at height ``z``.
    z : float
        Height of planar points, m.

    Raises
    ------
    ValueError
        A point is farther than 0.80 m from the shoulder, closer than 0.15 m
        to the base's vertical axis, or non-finite.
    """
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or not np.all(np.isfinite(p)):
        raise ValueError(f"positions must be finite with shape (m, 2) or (m, 3), got {p.shape}")
    if p.shape[1] == 2:
        p = np.column_stack([p, np.full(len(p), float(z))])
    far = np.linalg.norm(p - _SHOULDER, axis=1).max()
    near = np.linalg.norm(p[:, :2], axis=1).min()
    if far > _REACH or near < 0.15:
        lo, hi = p.min(0).round(3).tolist(), p.max(0).round(3).tolist()
        raise ValueError(f"the demonstration (box {lo} to {hi}) is outside the Panda's workspace "
                         f"(farthest {far:.3f} m from the shoulder, reach {_REACH} m; nearest {near:.3f} m to "
                         "the base axis, minimum 0.15 m): the simulation needs a model fitted on positions in "
                         "metres in the robot base frame")
