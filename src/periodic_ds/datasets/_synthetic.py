"""Procedural periodic demonstrations (no data files needed)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import DemonstrationError
from ._arrays import _positive_int, _validate_dt
from ._demonstration import Demonstration

__all__ = ["HOME", "SYNTHETIC_KINDS", "synthetic", "synthetic_recordings", "synthetic_wiping"]

# Each curve maps phase theta (any shape) to (points, derivative) of shape
# theta.shape + (d,): c(theta) and dc/dtheta, both analytic.
_Curve = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def _polar(theta, r, dr):
    """Points and derivative of the polar curve ``r(theta)`` given ``r`` and ``dr/dtheta``."""
    c, s = np.cos(theta), np.sin(theta)
    pts = np.stack([r * c, r * s], axis=-1)
    der = np.stack([dr * c - r * s, dr * s + r * c], axis=-1)
    return pts, der


def _rose(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Three-petalled rose r = 1 + 0.3 cos(3 theta): a rhodonea cos(3 theta)
    # lifted off the origin, so the curve is simple and star-shaped about 0.
    # Non-convex (an inward dent between petals, as 0.3 (1 + 3^2) > 1);
    # curvature radius >= ~0.1 of its size, at the dents.
    k, a = 3, 0.3
    return _polar(theta, 1.0 + a * np.cos(k * theta), -a * k * np.sin(k * theta))


def _bean(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Bean r = 1 + 0.35 cos(theta) + 0.3 cos(2 theta): smooth, closed, simple
    # and non-convex (two inward dents, one lobe larger than the other);
    # curvature radius >= ~0.19 of its size.
    a, b = 0.35, 0.3
    return _polar(theta, 1.0 + a * np.cos(theta) + b * np.cos(2 * theta),
                  -a * np.sin(theta) - 2 * b * np.sin(2 * theta))


def _ellipse(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = 1.0, 0.6
    pts = np.stack([a * np.cos(theta), b * np.sin(theta)], axis=-1)
    der = np.stack([-a * np.sin(theta), b * np.cos(theta)], axis=-1)
    return pts, der


def _rectangle(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Rounded rectangle: x = a tanh(k cos) / tanh(k), y = b tanh(k sin) / tanh(k).
    k, a, b = 2.0, 1.0, 0.6
    norm = np.tanh(k)
    tc, ts = np.tanh(k * np.cos(theta)), np.tanh(k * np.sin(theta))
    pts = np.stack([a * tc / norm, b * ts / norm], axis=-1)
    der = np.stack(
        [
            -a * k * np.sin(theta) * (1.0 - tc**2) / norm,
            b * k * np.cos(theta) * (1.0 - ts**2) / norm,
        ],
        axis=-1,
    )
    return pts, der


def _saddle(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # 3-D closed curve: an ellipse in x-y whose height z oscillates twice per loop.
    a, b, h = 1.0, 0.6, 0.2
    pts = np.stack([a * np.cos(theta), b * np.sin(theta), h * np.sin(2 * theta)], axis=-1)
    der = np.stack(
        [-a * np.sin(theta), b * np.cos(theta), 2 * h * np.cos(2 * theta)], axis=-1
    )
    return pts, der


_CURVES: dict[str, _Curve] = {
    "rose": _rose,
    "bean": _bean,
    "ellipse": _ellipse,
    "rectangle": _rectangle,
    "saddle": _saddle,
}

#: Kinds accepted by :func:`synthetic`.
SYNTHETIC_KINDS: tuple[str, ...] = tuple(_CURVES)


def synthetic(
    kind: str = "rose",
    n_loops: int = 3,
    points_per_loop: int = 200,
    noise: float = 0.005,
    dt: float = 0.02,
    random_state: int | np.random.Generator | None = 0,
) -> Demonstration:
    """A noisy closed curve traced several times at constant speed.

    The curve is traversed by arc length, so the speed is constant; its
    largest extent is scaled to 1 (centred on its bounding-box centre).
    Positions get i.i.d. Gaussian noise of standard deviation ``noise`` (in
    units of that size, i.e. absolute); velocities are the exact (noise-free)
    derivative ``c'(theta) * dtheta/dt``.

    Parameters
    ----------
    kind : {"rose", "bean", "ellipse", "rectangle", "saddle"}, default "rose"
        ``"rose"``: the three-petalled polar rose ``r = 1 + 0.3 cos(3 theta)``,
        smooth, simple and non-convex (a dent between petals); ``"bean"``:
        the polar bean ``r = 1 + 0.35 cos(theta) + 0.3 cos(2 theta)`` (two
        dents, unequal lobes); ``"ellipse"``: axes ratio 0.6;
        ``"rectangle"``: a rounded rectangle; ``"saddle"``: a 3-D ellipse
        whose z goes up and down twice per loop. All but ``"saddle"`` are 2-D.
    n_loops : int, default 3
        Number of times the curve is traced.
    points_per_loop : int, default 200
        Samples per loop; the period is ``points_per_loop * dt`` seconds.
    noise : float, default 0.005
        Standard deviation of the position noise, >= 0.
    dt : float, default 0.02
        Sampling period in seconds.
    random_state : int, numpy.random.Generator or None, default 0
        Seed or generator for the noise.

    Returns
    -------
    Demonstration
        ``n_loops * points_per_loop`` samples, shape ``(n, 2)`` (``(n, 3)``
        for ``"saddle"``), named ``"synthetic-<kind>"``.

    Raises
    ------
    DemonstrationError
        For an unknown ``kind`` or invalid numbers.
    """
    key = str(kind).lower()
    if key not in _CURVES:
        raise DemonstrationError(
            f"unknown synthetic kind {kind!r}; choose one of {', '.join(SYNTHETIC_KINDS)}"
        )
    curve = _CURVES[key]
    n_loops = _positive_int(n_loops, "n_loops")
    points_per_loop = _positive_int(points_per_loop, "points_per_loop")
    dt = _validate_dt(dt)
    if not (np.isfinite(noise) and noise >= 0):
        raise DemonstrationError(f"noise must be a non-negative number, got {noise!r}")
    n = n_loops * points_per_loop
    if n < 20:
        raise DemonstrationError(
            f"a demonstration needs at least 20 points, got n_loops * points_per_loop = {n}"
        )
    rng = np.random.default_rng(random_state)

    # Arc-length table of one loop, inverted by interpolation: theta(s).
    dense = np.linspace(0.0, 2 * np.pi, 20001)
    _, der = curve(dense)
    seg = np.linalg.norm(der, axis=1)
    arc = np.concatenate(([0.0], np.cumsum(0.5 * (seg[1:] + seg[:-1]) * np.diff(dense))))
    length = arc[-1]
    period = points_per_loop * dt
    speed = length / period  # in curve units per second

    t = dt * np.arange(n)
    s = (speed * t) % length
    loops = np.floor(speed * t / length)
    theta = np.interp(s, arc, dense) + 2 * np.pi * loops
    pts, der = curve(theta)
    dtheta_dt = speed / np.linalg.norm(der, axis=1)
    vel = der * dtheta_dt[:, None]

    # Normalise: bounding-box centre at 0, largest extent 1.
    ref, _ = curve(dense)
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    size = float((hi - lo).max())
    centre = 0.5 * (lo + hi)
    pts = (pts - centre) / size
    vel = vel / size
    if noise > 0:
        pts = pts + rng.normal(scale=noise, size=pts.shape)
    return Demonstration(
        pts,
        vel,
        dt=dt,
        name=f"synthetic-{key}",
        meta={"source": "synthetic", "kind": key, "n_loops": n_loops,
              "points_per_loop": points_per_loop, "noise": float(noise)},
    )


#: A tool pointing straight down (the Panda's flange at ``Q_HOME``): 180° about x, scalar-last quaternion.
DOWN = (1.0, 0.0, 0.0, 0.0)


def synthetic_wiping(n_laps: int = 3, n_per_lap: int = 200, period: float = 4.0, *,
                     center=(0.42, 0.0, 0.45), axes=(0.10, 0.06), lift: float = 0.01, tilt_deg: float = 15.0,
                     tilt_axis=(1.0, 0.0, 0.0), base_orientation=DOWN, plane_tilt_deg: float = 0.0,
                     name: str = "wiping") -> Demonstration:
    """A wiping motion whose tool tilts along the loop: a pose-skill demonstration (m, s, no data file).

    Positions ``c + (a cos θ, b sin θ, lift · sin 2θ)`` (metres, a horizontal
    ellipse with a small height wave; the defaults are within the Panda's
    reach), ``θ = 2π t / period``; orientations ``Rot(tilt_axis, tilt_deg ·
    sin θ) · base_orientation`` (the tool tilts ±``tilt_deg`` about a world
    axis, smoothly in the phase), as unit quaternions ``(x, y, z, w)``.
    ``plane_tilt_deg`` then turns the whole motion, tool included, about the
    world x axis through ``center`` (a tilted 3-D loop).  Velocities are the
    analytic derivatives.
    """
    n = _positive_int(n_laps, "n_laps") * _positive_int(n_per_lap, "n_per_lap")
    dt = _validate_dt(float(period) / int(n_per_lap))
    t = dt * np.arange(n)
    w = 2 * np.pi / float(period)
    th = w * t
    a, b = (float(v) for v in axes)
    c = np.asarray(center, float)
    pos = c + np.column_stack([a * np.cos(th), b * np.sin(th), lift * np.sin(2 * th)])
    vel = w * np.column_stack([-a * np.sin(th), b * np.cos(th), 2 * lift * np.cos(2 * th)])
    axis = np.asarray(tilt_axis, float)
    axis = axis / np.linalg.norm(axis)
    tilt = Rotation.from_rotvec(np.radians(float(tilt_deg)) * np.sin(th)[:, None] * axis)
    turn = Rotation.from_rotvec([np.radians(float(plane_tilt_deg)), 0.0, 0.0])
    pos, vel = c + turn.apply(pos - c), turn.apply(vel)
    quat = (turn * tilt * Rotation.from_quat(np.asarray(base_orientation, float))).as_quat()
    return Demonstration(pos, vel, dt=dt, name=name, orientations=quat,
                         meta={"kind": "wiping", "tilt_deg": float(tilt_deg), "period": float(period),
                               "plane_tilt_deg": float(plane_tilt_deg)})


#: The Franka Panda's home flange position (m, base frame), where :func:`synthetic_recordings` starts and ends.
HOME = (0.31, 0.0, 0.49)


def _min_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """``n`` points from ``a`` to ``b`` (rows) along a minimum-jerk profile, ``b`` excluded."""
    s = np.arange(n) / n
    return a + (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None] * (b - a)


def synthetic_recordings(n_demos: int = 6, *, rate: float = 100.0, period: float = 4.0, laps: float = 2.0,
                         faults: bool = True, seed: int = 0) -> list[Demonstration]:
    """Pose recordings with the faults of real ones: a multi-demonstration test set (m, s; no data file).

    Each demonstration traces ``laps ± 0.2`` laps of a 0.21 × 0.12 m rounded
    loop in a horizontal plane about (0.45, 0, 0.30) m at ``rate`` Hz, one lap
    in ``period · (1 ± 4 %)`` s with the speed varying ±20 % along it; the
    laps differ by a few millimetres, positions carry 0.3 mm of noise and
    the angles 0.2°.  The tool points down and tilts with the phase ``θ``:
    roll ``π + 10° sin θ`` (wrapping at ±π), pitch ``8° cos θ``, yaw
    ``20° + 6° sin 2θ`` (ROS's roll-pitch-yaw, ``euler="xyz"``), stored as
    quaternions.  With ``faults`` (as in the recordings of issue 26):

    * demonstrations 0, 2, 4, … start at the home pose ``HOME`` (0.31, 0, 0.49) m, wait
      0.3 s and approach the loop in 1.5 s;
    * 1, 4, 7, … end with a 1 s move up and back, away from the loop;
    * the height (a tracked coordinate) drifts by 0, +1.2, −0.8, +1.5, 0,
      +1.0 cm per lap (repeating);
    * demonstration 5 (of six or more) does not close: its second lap is
      drawn 6 cm beside the first (in x and in y).

    ``meta["truth"]`` records each one's ``period`` (s), ``lead_in_s``,
    ``tail_s``, ``drift_per_lap`` (m) and ``closes``.
    """
    n_demos = _positive_int(n_demos, "n_demos")
    dt = _validate_dt(1.0 / float(rate))
    rng = np.random.default_rng(seed)
    home = np.asarray(HOME, float)
    home_rpy = np.array([np.pi, 0.0, 0.0])
    drifts = (0.0, 0.012, -0.008, 0.015, 0.0, 0.010)
    out = []
    for k in range(n_demos):
        period_k = float(period) * (1 + 0.04 * rng.uniform(-1, 1))
        laps_k = float(laps) + 0.2 * rng.uniform(-1, 1)
        w = 2 * np.pi / period_k
        t = dt * np.arange(int(round(laps_k * period_k / dt)))
        th = w * t + 0.2 * np.sin(w * t)  # dθ/dt = w (1 + 0.2 cos w t) > 0
        phase = rng.uniform(0, 2 * np.pi, 3)
        scale = 1 + 0.015 * np.sin(0.5 * w * t + phase[0])
        moves = faults and k == 5
        shift = 0.06 * np.clip((t / period_k - 0.6) / 0.5, 0, 1) ** 2 if moves else 0.0
        drift = drifts[k % len(drifts)] if faults else 0.0
        pos = np.column_stack([
            0.45 + scale * (0.095 * np.cos(th) + 0.012 * np.cos(2 * th)) + 0.003 * np.sin(0.37 * w * t + phase[1])
            + shift,
            scale * (0.060 * np.sin(th) - 0.008 * np.sin(2 * th)) + 0.003 * np.sin(0.41 * w * t + phase[2])
            + shift,
            0.30 + 0.010 * np.sin(th + 0.7) + drift * t / period_k])
        rpy = np.column_stack([np.pi + np.radians(10) * np.sin(th), np.radians(8) * np.cos(th),
                               np.radians(20) + np.radians(6) * np.sin(2 * th)])
        lead = faults and k % 2 == 0
        tail = faults and k % 3 == 1
        if lead:
            wait, move = int(round(0.3 / dt)), int(round(1.5 / dt))
            pos = np.vstack([np.repeat(home[None], wait, axis=0), _min_jerk(home, pos[0], move), pos])
            rpy = np.vstack([np.repeat(home_rpy[None], wait, axis=0), _min_jerk(home_rpy, rpy[0], move), rpy])
        if tail:
            move = int(round(1.0 / dt))
            away = _min_jerk(pos[-1], pos[-1] + [-0.06, 0.0, 0.08], move + 1)[1:]
            pos = np.vstack([pos, away])
            rpy = np.vstack([rpy, np.repeat(rpy[-1:], move, axis=0)])
        pos = pos + rng.normal(scale=3e-4, size=pos.shape)
        rpy = rpy + rng.normal(scale=np.radians(0.2), size=rpy.shape)
        truth = {"period": period_k, "lead_in_s": 1.8 if lead else 0.0, "tail_s": 1.0 if tail else 0.0,
                 "drift_per_lap": drift, "closes": not moves, "laps": laps_k}
        out.append(Demonstration(pos, dt=dt, name=f"recording[{k}]",
                                 orientations=Rotation.from_euler("xyz", rpy).as_quat(),
                                 meta={"kind": "recording", "truth": truth, "units": "m"}))
    return out
