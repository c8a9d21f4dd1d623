"""The tool orientation of a pose skill, tracked as a function of the periodic pair (eq. 16 on SO(3)).

Orientations are :class:`scipy.spatial.transform.Rotation` objects or unit
quaternions in SciPy's scalar-last order ``(x, y, z, w)``; every rotation
product, inverse, log and exp map below is SciPy's.  The law and why it
converges are in ``docs/design.md`` ("Pose skills").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..datasets import QUATERNION_NORM_TOL
from ._gp import GPVelocityField

__all__ = ["OrientationTracker", "as_rotation", "QUATERNION_NORM_TOL"]

#: step of the central difference on the group, as a rotation angle (rad): truncation ~1e-10, rounding ~1e-11
_FD_ANGLE = 1e-5


def as_rotation(rotation, name: str = "rotation") -> Rotation:
    """``rotation`` as a :class:`~scipy.spatial.transform.Rotation`: a Rotation, quaternions ``(..., 4)``
    (scalar-last ``(x, y, z, w)``) or matrices ``(..., 3, 3)``; ``ValueError`` naming the problem otherwise."""
    if isinstance(rotation, Rotation):
        return rotation
    a = np.asarray(rotation, float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    if a.shape[-2:] == (3, 3):
        return Rotation.from_matrix(a)
    if a.ndim < 1 or a.shape[-1] != 4:
        raise ValueError(f"{name} must be a scipy Rotation, quaternions (..., 4) in scalar-last (x, y, z, w) order "
                         f"or matrices (..., 3, 3), got shape {a.shape}")
    norm = np.linalg.norm(a, axis=-1)
    if np.any(norm < 1e-12):
        raise ValueError(f"{name} contains a zero quaternion, which is no rotation")
    if np.any(np.abs(norm - 1.0) > QUATERNION_NORM_TOL):
        raise ValueError(f"{name}: quaternion norms range from {norm.min():.6g} to {norm.max():.6g}, not 1 within "
                         f"{QUATERNION_NORM_TOL:g}; pass q / np.linalg.norm(q, axis=-1, keepdims=True) if they are "
                         "meant to be rotations")
    return Rotation.from_quat(a)


@dataclass(frozen=True, eq=False)
class OrientationTracker:
    """Orientation target ``R*(p) = R̄ · exp(r(p_n))`` and the angular velocity that tracks it.

    Parameters
    ----------
    mean : array-like (4,)
        ``R̄``, the demonstration's mean orientation (world frame), unit
        quaternion ``(x, y, z, w)``.
    gp : GPVelocityField
        ``r(p_n)`` with 3 outputs: the rotation vector (log map) of
        ``R̄ᵀ R`` of each demonstrated orientation ``R``, regressed on the
        normalised periodic pair ``p_n (..., 2)`` (rad).
    gain : float
        ``k`` (1/s): the orientation error ``‖e‖`` decays as ``e^{−k t}``.
    max_angular_speed : float
        Bound on ``‖ω‖`` (rad/s); :meth:`angular_velocity` scales into it.

    Notes
    -----
    With ``E = R*ᵀ R`` and ``e = log(E)`` (rotation vector, ``‖e‖ ≤ π``), the
    command in the world frame is ``ω = ω* − k R e`` with ``ω*`` the world
    angular velocity of ``R*(p(t))``, ``ω* = d/dt R*`` from ``ṙ = ∇r(p_n) ṗ_n``.
    Then ``Ė Eᵀ = −k [e]×``, whose solution keeps ``e``'s axis and gives
    ``e(t) = e(0) e^{−k t}`` exactly (docs/design.md, "Pose skills").
    """

    mean: np.ndarray
    gp: GPVelocityField
    gain: float
    max_angular_speed: float
    _mean_rot: Rotation = field(init=False, repr=False)

    def __post_init__(self):
        q = np.array(self.mean, float).reshape(-1)
        if q.shape != (4,):
            raise ValueError(f"mean must be one quaternion of shape (4,), got {np.shape(self.mean)}")
        rot = as_rotation(q, "mean")
        q = rot.as_quat()
        q.setflags(write=False)
        object.__setattr__(self, "mean", q)
        object.__setattr__(self, "_mean_rot", rot)
        for name in ("gain", "max_angular_speed"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v}")
            object.__setattr__(self, name, v)
        if np.shape(self.gp.alpha_)[1] != 3 or np.shape(self.gp.X_)[1] != 2:
            raise ValueError("the orientation GP must map the plane (2 inputs) to a rotation vector (3 outputs)")

    # ------------------------------------------------------------ fit
    @classmethod
    def fit(cls, npos, rotations, *, gain: float, max_angular_speed: float, max_points: int = 1500,
            random_state=None, band_points=None) -> OrientationTracker:
        """Fit ``r(p_n)`` on normalised plane points ``npos (n, 2)`` and orientations ``rotations`` (n of them).

        ``R̄`` is :meth:`scipy.spatial.transform.Rotation.mean` of the
        orientations; ``band_points`` (a function ``(p, r) -> (p', r')``, e.g.
        :func:`periodic_ds.fit.band_samples`) adds training copies.
        """
        rots = as_rotation(rotations, "orientations")
        mean = rots.mean()
        r = (mean.inv() * rots).as_rotvec()
        p = np.asarray(npos, float)
        if band_points is not None:
            p, r = band_points(p, r)
        gp = GPVelocityField(max_points=max_points, random_state=random_state).fit(p, r, center_y=[True] * 3)
        return cls(mean=mean.as_quat(), gp=gp, gain=gain, max_angular_speed=max_angular_speed)

    # ----------------------------------------------------------- state
    @property
    def mean_rotation(self) -> Rotation:
        """``R̄`` as a Rotation."""
        return self._mean_rot

    def rotated(self, rotation: Rotation) -> OrientationTracker:
        """The tracker of the skill turned by ``rotation`` (world frame): ``R*'(p) = rotation · R*(p)``."""
        return OrientationTracker(mean=(rotation * self._mean_rot).as_quat(), gp=self.gp, gain=self.gain,
                                  max_angular_speed=self.max_angular_speed)

    def get_state(self) -> dict:
        """Named float arrays for a model file (the GP's and ``mean``, ``constants = [gain, max_angular_speed]``)."""
        return {**{f"gp.{k}": np.asarray(v, float) for k, v in self.gp.get_state().items()},
                "mean": np.asarray(self.mean, float), "constants": np.array([self.gain, self.max_angular_speed])}

    @classmethod
    def from_state(cls, state) -> OrientationTracker:
        """Inverse of :meth:`get_state`."""
        gp = GPVelocityField.from_state({k[3:]: v for k, v in state.items() if k.startswith("gp.")})
        gain, bound = (float(v) for v in np.asarray(state["constants"], float))
        return cls(mean=state["mean"], gp=gp, gain=gain, max_angular_speed=bound)

    # ------------------------------------------------------- the law
    def log_offset(self, p_n) -> np.ndarray:
        """``r(p_n)``, ``(..., 2) -> (..., 3)`` (rad, in ``R̄``'s frame)."""
        return self.gp.predict(p_n)

    def target(self, p_n) -> Rotation:
        """``R*(p_n) = R̄ · exp(r(p_n))`` for normalised plane points ``(..., 2)`` (a Rotation of shape ``(...)``)."""
        r = self.log_offset(p_n)
        lead = r.shape[:-1]
        out = self._mean_rot * Rotation.from_rotvec(r.reshape(-1, 3))
        return out if lead else out[0]

    def target_rate(self, p_n, pdot_n) -> np.ndarray:
        """``ω*``: the world-frame angular velocity of ``R*(p_n(t))`` moving at ``ṗ_n``, ``(..., 2) -> (..., 3)``.

        ``ṙ = ∇r(p_n) ṗ_n`` (the GP's Jacobian); ``ω* = R̄ log(exp(r + h ṙ) exp(r − h ṙ)ᵀ) / (2h)``,
        a central difference on the group (SciPy's exp and log) with ``h ‖ṙ‖``
        = 1e-5 rad, accurate to about 1e-9 relative.
        """
        p = np.asarray(p_n, float)
        lead = p.shape[:-1]
        p2 = p.reshape(-1, 2)
        r = self.gp.predict(p2)
        rdot = np.einsum("nkd,nd->nk", self.gp.jacobian(p2), np.asarray(pdot_n, float).reshape(-1, 2))
        size = np.linalg.norm(rdot, axis=-1)
        h = np.where(size > 0, _FD_ANGLE / np.where(size > 0, size, 1.0), 0.0)[:, None]
        ahead, behind = Rotation.from_rotvec(r + h * rdot), Rotation.from_rotvec(r - h * rdot)
        step = (ahead * behind.inv()).as_rotvec()
        body = np.divide(step, 2 * h, out=np.zeros_like(step), where=h > 0)
        return self._mean_rot.apply(body).reshape(lead + (3,))

    def error(self, p_n, rotation) -> np.ndarray:
        """``e = log(R*(p_n)ᵀ R)``, ``(..., 3)`` (rad; ``‖e‖`` is the angle between target and ``R``)."""
        p = np.asarray(p_n, float)
        rot = as_rotation(rotation)
        e = (self.target(p.reshape(-1, 2)).inv() * _flat(rot, len(p.reshape(-1, 2)))).as_rotvec()
        return e.reshape(p.shape[:-1] + (3,))

    def angular_velocity(self, p_n, pdot_n, rotation, rate: float = 1.0) -> np.ndarray:
        """``ω = ω* − k·rate·(R e)`` (world frame, rad/s), ``(..., 3)``, scaled into ``rate · max_angular_speed``.

        Parameters
        ----------
        p_n, pdot_n : array-like (..., 2)
            Normalised plane point and its rate (normalised units per s).
        rotation : Rotation or quaternions (..., 4) (scalar-last) or matrices (..., 3, 3)
            The measured orientation ``R`` (world frame), one per point.
        rate : float
            The system's tempo: the gain and the bound are multiplied by it.
        """
        p = np.asarray(p_n, float)
        lead = p.shape[:-1]
        p2 = p.reshape(-1, 2)
        rot = _flat(as_rotation(rotation), len(p2))
        e = self.error(p2, rot)
        w = self.target_rate(p2, pdot_n) - (self.gain * rate) * rot.apply(e)
        speed = np.linalg.norm(w, axis=-1, keepdims=True)
        bound = self.max_angular_speed * rate
        w = np.where(speed > bound, w * (bound / np.where(speed > 0, speed, 1.0)), w)
        return w.reshape(lead + (3,))


def _flat(rot: Rotation, n: int) -> Rotation:
    """``rot`` as ``n`` rotations (one broadcast to ``n``)."""
    if rot.single or len(rot) == 1:
        return Rotation.from_quat(np.broadcast_to(rot.as_quat().reshape(1, 4), (n, 4)))
    if len(rot) != n:
        raise ValueError(f"expected {n} orientations (one per state), got {len(rot)}")
    return rot
