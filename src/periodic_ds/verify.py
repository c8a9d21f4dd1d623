"""Checkable guarantees of a fitted :class:`~periodic_ds.system.PeriodicSystem` (batched NumPy).

The paper argues that the learned energy ``V`` has a single minimum (the
centre ``x_c``) and that the corrected field converges onto the level set
``V = c``.  Part of that argument (Proposition 2) does not hold for shapes
that a ray from the centre crosses more than once (see ``docs/design.md``,
"Proposition 2 does not hold"), and the rest depends on how well training went.
:func:`verify` therefore *checks* the properties a user relies on, on a dense
grid over a box about twice the demonstration's extent and along rays from
the centre:

========================  ==================================================
check                     passes when
========================  ==================================================
``positive``              ``V`` is finite, ``V(x_c) ≈ 0`` and ``V > 0``
                          everywhere else on the grid and the rays
``critical_points``       no spurious critical point of ``V`` (``∇V = 0``
                          away from the centre) lies near the loop, and none
                          is a trap (a local maximum inside ``V < c`` or a
                          local minimum outside, where the flow would stop);
                          nearly flat spots are reported
``feasible``              the correction problem is feasible on the loop
                          (within ``feasible_band`` of the demonstration)
``bounded``               the velocity is finite and within ``max_speed_``
``basin_coverage``        rollouts from a grid of starts settle on the loop
``min_speed``             the settled loop keeps moving (no stall)
``direction``             the settled loop runs the way the demonstration
                          does (catches e.g. a figure eight drawn as a
                          peanut: one lobe would be traversed backwards)
``detour``                no rollout from the basin starts or from a ring
                          1.5 times the half-extent gets farther from the
                          demonstrated path than it started (or than the
                          settled loop is where it heads), by more than
                          ``detour_tol`` of the diagonal
``level_set``             ``V = c`` is one closed curve around the centre,
                          close to the demonstration
========================  ==================================================

Everything is computed by a handful of batched model calls (no Python loop
over grid points); :func:`periodic_ds.plotting.plot_verify` draws a :class:`VerifyReport`.
:func:`quick_check` runs the grid-only checks (no rollouts, well under a
second for a small grid), cheap enough to run at the end of ``fit``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._progress import Stages
from .geometry import point_to_curve_distance, winding_number
from .metrics import (
    basin_starts,
    bounding_box_diagonal,
    check_dt,
    detours,
    hausdorff,
    mean_curve_distance,
    min_speed,
    ring_starts,
    rollout_horizon,
    settled_on_loop,
    stall_limit,
)
from .system import as_system

__all__ = [
    "CHECKS",
    "QUICK_CHECKS",
    "Check",
    "VerifyReport",
    "verify",
    "quick_check",
    "PlanarView",
    "critical_points",
    "level_set_curves",
]

#: Names of all checks, in report order.
CHECKS = ("positive", "critical_points", "feasible", "bounded", "basin_coverage", "min_speed", "direction",
          "detour", "level_set")
#: The grid-only checks run by :func:`quick_check`.
QUICK_CHECKS = ("positive", "critical_points", "feasible", "bounded", "level_set")


@dataclass
class Check:
    """The outcome of one check.

    Attributes
    ----------
    name : str
        One of :data:`CHECKS`.
    passed : bool
    value : float
        The measured quantity (see ``message`` for its meaning).
    threshold : float
        The limit ``value`` is compared with.
    message : str
        One line a person can act on.
    details : dict
        Further JSON-serialisable measurements.
    """

    name: str
    passed: bool
    value: float
    threshold: float
    message: str
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict ``{name, passed, value, threshold, message, details}``."""
        return {"name": self.name, "passed": bool(self.passed), "value": _num(self.value),
                "threshold": _num(self.threshold), "message": self.message, "details": _plain(self.details)}


@dataclass
class VerifyReport:
    """Result of :func:`verify` / :func:`quick_check`: the checks plus what the figure needs.

    Attributes
    ----------
    checks : list of Check
    bounds : ndarray of shape (2, 2)
        ``[[xmin, xmax], [ymin, ymax]]`` of the grid.
    X, Y : ndarray of shape (n, n)
        Grid coordinates (``np.meshgrid`` "xy" layout: rows are ``y``).
    V : ndarray of shape (n, n)
        Energy on the grid.
    grad_norm : ndarray of shape (n, n)
        ``‖∇V‖`` on the grid (1/length).
    infeasible : ndarray of shape (n, n) of bool
        Where the correction problem has no solution within the speed bound.
    nonpositive : ndarray of shape (n, n) of bool
        Where ``V ≤ 0`` or ``V`` is not finite, away from the centre.
    unbounded : ndarray of shape (n, n) of bool
        Where the velocity is not finite or exceeds ``max_speed_``.
    center : ndarray of shape (2,)
    level : float
    demonstrations : list of ndarray (n_k, 2)
    critical : dict
        Spurious critical points (see :func:`critical_points`): ``points``
        (k, 2), ``kind`` (k,) in {"min", "max", "saddle", "flat"}, ``energy``,
        ``grad_rel`` (‖∇V‖ over its median on the demonstration),
        ``loop_distance_rel`` (distance to the demonstration over the
        bounding-box diagonal), ``near_loop`` and ``trap`` (k,) bool.
    level_curves : list of ndarray (k_i, 2)
        The contour ``V = c`` on the grid (closed curves end where they start).
    rays : ndarray of shape (n_rays, n_points, 2)
        Sample points of the rays from the centre.
    ray_crossings : ndarray of shape (n_rays,) of int
        How often ``V − c`` changes sign along each ray.
    basin_starts : ndarray of shape (m, 2) or None
    basin_ok : ndarray of shape (m,) of bool or None
    settled : ndarray of shape (k, 2) or None
        The settled part of the rollout from the demonstration's first point.
    settings : dict
        The arguments used.
    """

    checks: list
    bounds: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    V: np.ndarray
    grad_norm: np.ndarray
    infeasible: np.ndarray
    nonpositive: np.ndarray
    unbounded: np.ndarray
    center: np.ndarray
    level: float
    demonstrations: list
    critical: dict
    level_curves: list
    rays: np.ndarray
    ray_crossings: np.ndarray
    basin_starts: np.ndarray | None = None
    basin_ok: np.ndarray | None = None
    settled: np.ndarray | None = None
    settings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """Whether every check passed."""
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list:
        """Names of the checks that failed."""
        return [c.name for c in self.checks if not c.passed]

    @property
    def verdict(self) -> str:
        """``"PASSED (7/7 checks)"`` or ``"FAILED: name, name (5/7 checks passed)"``."""
        n, k = len(self.checks), sum(c.passed for c in self.checks)
        if self.passed:
            return f"PASSED ({n}/{n} checks)"
        return f"FAILED: {', '.join(self.failed)} ({k}/{n} checks passed)"

    def __getitem__(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no check {name!r} in this report (it has {[c.name for c in self.checks]})")

    def summary(self) -> dict:
        """Compact JSON-ready summary: ``passed``, ``failed`` and each check's ``value``."""
        return {"passed": self.passed, "failed": self.failed,
                "values": {c.name: _num(c.value) for c in self.checks}}

    def to_dict(self, arrays: bool = False) -> dict:
        """JSON-ready dict of the verdict, every check and the critical points.

        Parameters
        ----------
        arrays : bool, default False
            Also include the grids, masks and curves (large).
        """
        crit = self.critical
        out = {
            "passed": self.passed,
            "verdict": self.verdict,
            "failed": self.failed,
            "checks": [c.to_dict() for c in self.checks],
            "critical_points": [
                {"point": crit["points"][i].tolist(), "kind": str(crit["kind"][i]),
                 "energy": _num(crit["energy"][i]), "grad_rel": _num(crit["grad_rel"][i]),
                 "loop_distance_rel": _num(crit["loop_distance_rel"][i]),
                 "near_loop": bool(crit["near_loop"][i]), "trap": bool(crit["trap"][i])}
                for i in range(len(crit["points"]))],
            "center": self.center.tolist(),
            "level": self.level,
            "bounds": self.bounds.tolist(),
            "settings": _plain(self.settings),
        }
        if arrays:
            out["arrays"] = _plain({
                "X": self.X, "Y": self.Y, "V": self.V, "grad_norm": self.grad_norm,
                "infeasible": self.infeasible, "nonpositive": self.nonpositive, "unbounded": self.unbounded,
                "level_curves": self.level_curves, "ray_crossings": self.ray_crossings,
                "basin_starts": self.basin_starts, "basin_ok": self.basin_ok, "settled": self.settled})
        return out

    def table(self) -> str:
        """The checks as a fixed-width text table, verdict last."""
        rows = [("check", "result", "value", "threshold", "message")]
        for c in self.checks:
            rows.append((c.name, "ok" if c.passed else "FAIL", f"{c.value:.4g}", f"{c.threshold:.4g}", c.message))
        widths = [max(len(r[k]) for r in rows) for k in range(4)]
        lines = ["  ".join(r[k].ljust(widths[k]) for k in range(4)) + "  " + r[4] for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 7)
        lines.append("")
        lines.append(f"verdict: {self.verdict}")
        return "\n".join(lines)


# --------------------------------------------------------------------------
# computation
# --------------------------------------------------------------------------


class PlanarView:
    """The periodic pair of a model with tracked coordinates, as a planar model.

    The planar subsystem of eq. 16 is autonomous (``ṗ`` depends on ``p``
    only), so its energy, gradient, feasibility, velocity and rollouts are
    those of the full model at states lifted onto the tracked surface
    (``model.from_plane``), projected back onto the plane.  :func:`verify`
    checks such models through this view; the tracked coordinates converge
    at the rate ``track_gain`` by construction (tested separately).
    """

    n_features = 2

    def __init__(self, system):
        self.system = system
        self.demonstrations = [system.to_plane(d) for d in system.demonstrations]
        self.center = system.to_plane(system.center)
        self.level = system.level
        self.max_speed = float(getattr(system, "speed_limit", system.max_speed))  # the bound at its tempo
        self.dt = system.dt
        self.period = system.period
        self.rate = system.rate

    def _lift(self, p):
        return self.system.from_plane(np.asarray(p, float))

    def energy(self, p):
        return self.system.energy(self._lift(p))

    def energy_gradient(self, p):
        return self.system.energy_gradient(self._lift(p)) @ self.system.frame_basis[:, :2]

    def feasible(self, p):
        return self.system.feasible(self._lift(p))

    def velocity(self, p):
        return self.system.velocity(self._lift(p)) @ self.system.frame_basis[:, :2]

    def rollout(self, x0, t_max=30.0, dt=0.02, method="rk4"):
        return self.system.to_plane(self.system.rollout(self._lift(x0), t_max=t_max, dt=dt, method=method))


_SETTINGS = ("grid", "margin", "n_rays", "ray_points", "basin", "basin_margin", "near_loop", "critical_tol",
             "feasible_band", "infeasible_tol", "coverage_threshold", "min_speed_ratio", "direction_threshold",
             "level_tol", "detour_tol")


def verify(model, *, grid: int = 160, margin: float = 0.5, n_rays: int = 72, ray_points: int = 300,
           basin: int = 8, basin_margin: float = 0.25, t_max: float | None = None, dt: float | None = None,
           near_loop: float = 0.1, critical_tol: float = 0.05, feasible_band: float = 0.03,
           infeasible_tol: float = 0.01,
           coverage_threshold: float = 0.9, min_speed_ratio: float = 0.3, direction_threshold: float = 0.9,
           level_tol: float = 0.02, detour_tol: float = 0.02,
           checks=None, progress: bool = False) -> VerifyReport:
    """Check a fitted model's guarantees on a grid, along rays and by rollouts.

    A model with tracked coordinates is checked in its periodic plane
    (:class:`PlanarView`).

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
        Any object with the fitted-model API (``energy``, ``energy_gradient``,
        ``velocity``, ``feasible``, ``rollout``, ``center_``, ``level_``,
        ``max_speed_``, ``demonstrations_``, ``dt_``) on 2-D states.
    grid : int, default 160
        Grid points per axis (``grid²`` states, evaluated in one batch).
    margin : float, default 0.5
        The box is the demonstrations' bounding box enlarged by ``margin``
        times its extent on each side (0.5: twice the extent).
    n_rays, ray_points : int
        Rays from the centre to the farthest box corner, and samples on each.
    basin : int, default 8
        Basin starts per axis (``basin²`` rollouts, plus one from the
        demonstration's first point); 0 skips the rollout checks
        (``basin_coverage``, ``min_speed``, ``direction``).
    basin_margin : float, default 0.25
        Margin of the basin-start box (0.25: 1.5 times the extent).
    t_max, dt : float, optional
        Rollout duration and step (s); default ``max(10 s, 4 periods)`` and
        :func:`periodic_ds.metrics.check_dt` (``min(0.02 s, period / 100)``,
        the fit's own checks' step: a coarser RK4 step cuts the corners of a
        sharp loop by more than the basin tolerance; docs/design.md, section 2.18).
    near_loop : float, default 0.1
        "Near the loop" means within this fraction of the demonstrations'
        bounding-box diagonal.
    critical_tol : float, default 0.05
        A point where ``‖∇V‖`` is below this fraction of its typical value
        (scale-free, see :func:`critical_points`) counts as nearly critical;
        exact zeros of ``∇V`` always count.
    feasible_band : float, default 0.03
        Band around the demonstration (fraction of the diagonal) where the
        correction must be feasible.  Elsewhere infeasibility is reported
        only: the field then moves at full speed along ``∓∇V``, so ``V``
        still converges, more slowly (always so around the centre, where
        ``∇V → 0``).
    infeasible_tol : float, default 0.01
        Largest share of infeasible grid points in that band.
    coverage_threshold : float, default 0.9
        Smallest share of basin starts that must settle on the loop
        (criterion of :func:`periodic_ds.metrics.settled_on_loop`).
    min_speed_ratio : float, default 0.3
        Smallest windowed speed on the settled loops, relative to the
        demonstrated median speed, lowered to half the demonstration's own
        slowest stretch where that is slower
        (:func:`periodic_ds.metrics.stall_limit`).
    direction_threshold : float, default 0.9
        Smallest share of settled-loop samples whose velocity points within
        90° of the velocity of the nearest demonstrated sample.
    level_tol : float, default 0.02
        Largest mean distance between ``V = c`` and the demonstration
        (fraction of the diagonal); the Hausdorff distance may be 3 times it.
    detour_tol : float, default 0.02
        Largest growth of a rollout's distance from the demonstrated path
        beyond its start's own distance, or the settled loop's own distance
        at its nearest point (fraction of the diagonal), over the basin
        starts and 16 starts on a ring 1.5 times the half-extent
        (:func:`periodic_ds.metrics.detours`).  ``V`` decreases along every
        rollout, so this is not about convergence: a state carried along a
        distant level set before it comes in takes a path no robot should.
    checks : iterable of str, optional
        Subset of :data:`CHECKS` to run (default all).
    progress : bool, default False
        A progress bar over the stages (grid and rays, critical points,
        feasibility, speed bound, rollouts, level set), on stderr.

    Returns
    -------
    VerifyReport

    Raises
    ------
    ValueError
        For a model that is not planar or an unknown check name.
    """
    names = tuple(CHECKS if checks is None else checks)
    unknown = sorted(set(names) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown checks {unknown}; choose from {list(CHECKS)}")
    if int(grid) < 8:
        raise ValueError(f"grid must be at least 8 points per axis, got {grid}")
    model = as_system(model)  # NotFittedError for an estimator that is not fitted
    if model.n_features > 2:
        model = PlanarView(model)
    settings = dict(grid=int(grid), margin=margin, n_rays=int(n_rays), ray_points=int(ray_points),
                    basin=int(basin), basin_margin=basin_margin, near_loop=near_loop, critical_tol=critical_tol,
                    feasible_band=feasible_band,
                    infeasible_tol=infeasible_tol, coverage_threshold=coverage_threshold,
                    min_speed_ratio=min_speed_ratio, direction_threshold=direction_threshold, level_tol=level_tol,
                    detour_tol=detour_tol, checks=list(names))

    rollouts = bool(basin) and bool({"basin_coverage", "min_speed", "direction", "detour"} & set(names))
    plan = [stage for stage, run in (("grid and rays", True),
                                     ("critical points", bool({"positive", "critical_points"} & set(names))),
                                     ("feasibility", "feasible" in names), ("speed bound", "bounded" in names),
                                     ("rollouts", rollouts), ("level set", "level_set" in names)) if run]
    with Stages("verify", plan, enabled=progress) as stages:
        return _verify(model, names, settings, stages, rollouts, t_max, dt)


def _verify(model, names, settings, stages, rollouts, t_max, dt) -> VerifyReport:
    """:func:`verify`'s body, with its arguments checked and its settings gathered."""
    (grid, margin, n_rays, ray_points, basin, basin_margin, near_loop, critical_tol, feasible_band, infeasible_tol,
     coverage_threshold, min_speed_ratio, direction_threshold, level_tol, detour_tol) = (settings[k] for k in _SETTINGS)
    stages.start("grid and rays")
    demos = [np.asarray(d, float) for d in model.demonstrations]
    demo = np.concatenate(demos)
    diag = bounding_box_diagonal(demo)
    center = np.asarray(model.center, float)
    level = float(model.level)
    lo, hi = demo.min(0), demo.max(0)
    ext = np.maximum(hi - lo, 1e-12 * max(diag, 1e-300))
    bounds = np.stack([lo - margin * ext, hi + margin * ext], axis=1)
    xs = np.linspace(bounds[0, 0], bounds[0, 1], int(grid))
    ys = np.linspace(bounds[1, 0], bounds[1, 1], int(grid))
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X, Y], axis=-1)

    # --- batched evaluations on the grid and the rays
    V = np.asarray(model.energy(pts), float)
    G = np.asarray(model.energy_gradient(pts), float)
    gnorm = np.linalg.norm(G, axis=-1)
    dist = point_to_curve_distance(pts, demo) / diag
    r_grid = np.linalg.norm(pts - center, axis=-1)
    r_ex = 1e-3 * diag
    corners = np.array([[bounds[0, a], bounds[1, b]] for a in (0, 1) for b in (0, 1)])
    r_max = float(np.linalg.norm(corners - center, axis=-1).max())
    ang = 2 * np.pi * np.arange(int(n_rays)) / int(n_rays)
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    radii = np.geomspace(r_ex, r_max, int(ray_points))
    rays = center + radii[None, :, None] * dirs[:, None, :]
    V_ray = np.asarray(model.energy(rays), float)
    s = np.sign(V_ray - level)
    crossings = (s[:, 1:] * s[:, :-1] < 0).sum(-1) + ((s[:, 1:-1] == 0) & (s[:, :-2] * s[:, 2:] < 0)).sum(-1)

    out = []
    nonpositive = np.zeros_like(V, bool)
    unbounded = np.zeros_like(V, bool)
    infeasible = np.zeros_like(V, bool)
    crit = _empty_critical()

    if {"positive", "critical_points"} & set(names):
        stages.start("critical points")
        crit = critical_points(model, X, Y, G, V=V, center=center, level=level, demonstration=demo,
                               tol=critical_tol, near_loop=near_loop)
    if "positive" in names:
        check, nonpositive = _check_positive(model, V, V_ray, pts, r_grid, r_ex, center, level, rays, crit)
        out.append(check)
    if "critical_points" in names:
        out.append(_check_critical(crit, crossings, V_ray, level, diag))
    if "feasible" in names:
        stages.start("feasibility")
        infeasible = ~np.asarray(model.feasible(pts), bool)
        out.append(_check_feasible(infeasible, dist, r_grid, feasible_band, infeasible_tol))
    if "bounded" in names:
        stages.start("speed bound")
        vel = np.asarray(model.velocity(pts), float)
        vr = np.asarray(model.velocity(rays), float)
        bound = float(model.max_speed) * (1 + 1e-9)
        sp, sp_ray = np.linalg.norm(vel, axis=-1), np.linalg.norm(vr, axis=-1)
        unbounded = ~(np.isfinite(vel).all(-1) & (sp <= bound))
        bad_ray = ~(np.isfinite(vr).all(-1) & (sp_ray <= bound))
        worst = float(np.nanmax(np.concatenate([sp.ravel(), sp_ray.ravel()]), initial=0.0)) / model.max_speed
        n_bad = int(unbounded.sum() + bad_ray.sum())
        out.append(Check("bounded", n_bad == 0, worst, 1.0,
                         f"largest speed {worst:.4f} x max_speed_ on grid and rays"
                         + ("" if n_bad == 0 else f"; {n_bad} states not finite or above the bound"),
                         {"n_bad": n_bad}))

    basin_xy = basin_ok = settled = None
    if rollouts:
        stages.start("rollouts")
        period = model.period
        t_max = rollout_horizon(period) if t_max is None else float(t_max)
        dt = check_dt(period) if dt is None else float(dt)
        basin_xy = basin_starts(demo, int(basin), basin_margin)
        ring = ring_starts(demo) if "detour" in names else np.zeros((0, 2))
        starts = np.vstack([demos[0][:1], basin_xy, ring])
        every = np.asarray(model.rollout(starts, t_max=t_max, dt=dt), float)
        paths, ring_paths = every[:1 + len(basin_xy)], every[1 + len(basin_xy):]
        res = settled_on_loop(paths[1:], demo)
        basin_ok = res["ok"]
        first = settled_on_loop(paths[:1], demo)["ok"][0]
        n_tail = max(2, int(round(min(0.5, 1.5 * period / t_max) * paths.shape[1])))
        settled = paths[0, -n_tail:]
        settings.update(t_max=t_max, dt=dt, period=period)
        if "basin_coverage" in names:
            cov = res["coverage"]
            out.append(Check("basin_coverage", cov >= coverage_threshold, cov, coverage_threshold,
                             f"{100 * cov:.0f}% of {len(basin_xy)} starts settle on the loop "
                             f"({1 + 2 * basin_margin:g}x box, {t_max:g} s); from the demonstration's start: "
                             f"{'settles' if first else 'does NOT settle'}",
                             {"n_starts": len(basin_xy), "failed_starts": basin_xy[~basin_ok].tolist(),
                              "demo_start_settles": bool(first), "tol": res["tol"]}))
        if "min_speed" in names:
            demo_speed = float(np.median(np.linalg.norm(np.diff(demos[0], axis=0), axis=-1)) / model.dt)
            limit, own = stall_limit(demos[0], model.dt, max(1, n_tail // 10) * dt, min_speed_ratio)
            use = np.concatenate([[bool(first)], basin_ok])
            if use.any():
                ratio = float(min_speed(paths[use, -n_tail:], dt).min()) / demo_speed
                msg = (f"slowest stretch of the settled loops runs at {ratio:.2f}x the demonstrated median "
                       f"speed ({int(use.sum())} settled rollouts); limit {limit:.2f}x: {min_speed_ratio:g}x, "
                       f"or half the demonstration's own slowest stretch ({own:.2f}x), whichever is lower")
            else:
                ratio = float("nan")
                msg = "no rollout settled on the loop, so its speed cannot be measured"
            out.append(Check("min_speed", bool(ratio >= limit), ratio, limit, msg,
                             {"demo_median_speed": demo_speed, "demo_min_speed": own}))
        if "direction" in names:
            use = np.concatenate([[bool(first)], basin_ok])
            if use.any():
                agree = _direction_agreement(paths[use, -n_tail:], demos, model.dt)
                msg = (f"{100 * agree:.0f}% of the settled loops' samples move the way the nearest "
                       "demonstrated sample does")
            else:
                agree, msg = float("nan"), "no rollout settled on the loop, so its direction cannot be measured"
            out.append(Check("direction", bool(agree >= direction_threshold), agree, direction_threshold, msg))
        if "detour" in names:
            from_xy = np.vstack([basin_xy, ring])
            det = detours(np.concatenate([paths[1:], ring_paths]), demos, loop=settled if first else None)
            worst, k = det["worst"], det["worst_index"]
            where = ", ".join(f"{v:.4g}" for v in from_xy[k])
            out.append(Check("detour", bool(worst <= detour_tol), worst, detour_tol,
                             f"the largest detour is {100 * worst:.1f}% of the diagonal (from ({where}); limit "
                             f"{100 * detour_tol:g}%): how much farther from the demonstrated path a rollout gets "
                             f"than where it started, over {len(from_xy)} starts",
                             {"worst_start": from_xy[k].tolist(),
                              "n_over": int((det["growth"] > detour_tol).sum())}))

    curves = []
    if "level_set" in names:
        stages.start("level set")
        curves = level_set_curves(X, Y, V, level)
        out.append(_check_level_set(curves, center, demo, diag, level_tol))

    order = {n: i for i, n in enumerate(CHECKS)}
    out.sort(key=lambda c: order[c.name])
    return VerifyReport(checks=out, bounds=bounds, X=X, Y=Y, V=V, grad_norm=gnorm, infeasible=infeasible,
                        nonpositive=nonpositive, unbounded=unbounded, center=center, level=level,
                        demonstrations=demos, critical=crit, level_curves=curves, rays=rays,
                        ray_crossings=crossings, basin_starts=basin_xy, basin_ok=basin_ok, settled=settled,
                        settings=settings)


def quick_check(model, *, grid: int = 80, **kwargs) -> VerifyReport:
    """The grid-only checks of :func:`verify` (:data:`QUICK_CHECKS`, no rollouts).

    Cheap enough (a few batched evaluations of ``grid²`` states) to run at
    the end of ``fit`` and warn when the learned energy is unsafe.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
    grid : int, default 80
    **kwargs
        Other arguments of :func:`verify` (``margin``, ``near_loop``, ...).

    Returns
    -------
    VerifyReport
    """
    kwargs.setdefault("n_rays", 36)
    kwargs.setdefault("ray_points", 150)
    return verify(model, grid=grid, basin=0, checks=QUICK_CHECKS, **kwargs)


def critical_points(model, X, Y, G, *, V, center, level, demonstration, tol=0.05, near_loop=0.1) -> dict:
    """Spurious critical points of ``V`` from its gradient on a grid (batched).

    Flatness is measured scale-free by the logarithmic radial slope
    ``s(x) = ‖∇V(x)‖ ‖x − x_c‖ / V(x)`` divided by its median on the
    demonstration (``grad_rel``): it is about 1 wherever ``V`` grows like a
    power of the distance to the centre (on the loop it is ``‖∇V‖`` relative
    to its typical value there), and 0 at a critical point.  Plain ``‖∇V‖``
    would flag the whole neighbourhood of the centre, where ``V ∝ r⁴`` is flat.

    Candidates are (i) grid cells where both components of ``∇V`` change sign
    among the four corners, and (ii) local minima of ``s`` over their 8
    neighbours with ``grad_rel < tol``.  From each, a few Newton steps on the
    model's gradient (finite-difference Hessian) look for an exact zero within
    two cells.  A candidate is kept if it converged to a zero (kind from the
    Hessian: "saddle", "min" or "max") or, for (ii), if ``grad_rel < tol``
    where it is (kind "flat": nearly critical).  Candidates closer than two
    cells are merged; those within three cells of the centre (the minimum
    ``V(x_c) = 0``) are dropped.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
        Used to evaluate ``V`` and ``∇V`` at the candidate points.
    X, Y : ndarray of shape (n, n)
        Grid ("xy" layout).
    G : ndarray of shape (n, n, 2)
        ``∇V`` on the grid.
    V : ndarray of shape (n, n)
        ``V`` on the grid.
    center : ndarray of shape (2,)
    level : float
        ``c``; traps are local maxima with ``V < c`` and local minima with ``V > c``.
    demonstration : ndarray of shape (m, 2)
    tol : float, default 0.05
    near_loop : float, default 0.1
        Fraction of the diagonal within which a point is "near the loop".

    Returns
    -------
    dict
        ``points`` (k, 2), ``kind`` (k,), ``energy`` (k,), ``grad_rel`` (k,),
        ``loop_distance_rel`` (k,), ``near_loop`` (k,) bool, ``trap`` (k,)
        bool, sorted by distance to the loop.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    demo = np.asarray(demonstration, float)
    center = np.asarray(center, float)
    xs, ys = X[0], Y[:, 0]
    h = max(xs[1] - xs[0], ys[1] - ys[0])
    eps = 1e-3 * h

    def slope(g, p, v):
        r = np.linalg.norm(p - center, axis=-1)
        return np.linalg.norm(g, axis=-1) * r / np.maximum(v, 1e-300)

    g_demo = np.asarray(model.energy_gradient(demo), float)
    g_ref = float(np.median(np.linalg.norm(g_demo, axis=-1)))
    ref = float(np.median(slope(g_demo, demo, np.asarray(model.energy(demo), float))))
    ref = ref if np.isfinite(ref) and ref > 0 else 1.0
    pts = np.stack([X, Y], axis=-1)
    rel_grid = slope(G, pts, np.asarray(V, float)) / ref
    gx, gy = G[..., 0], G[..., 1]

    # (i) cells where both components change sign
    def corners(a):
        return np.stack([a[:-1, :-1], a[:-1, 1:], a[1:, :-1], a[1:, 1:]])

    cx, cy = corners(gx), corners(gy)
    cell = (cx.min(0) <= 0) & (cx.max(0) >= 0) & (cy.min(0) <= 0) & (cy.max(0) >= 0)
    i, j = np.nonzero(cell)
    p1 = np.column_stack([0.5 * (xs[j] + xs[j + 1]), 0.5 * (ys[i] + ys[i + 1])])
    # (ii) local minima of the relative slope (interior grid points)
    core = rel_grid[1:-1, 1:-1]
    n0, n1 = rel_grid.shape
    neigh = np.stack([rel_grid[1 + di:n0 - 1 + di, 1 + dj:n1 - 1 + dj]
                      for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)])
    a, b = np.nonzero((core <= neigh.min(0)) & (core < tol))
    p2 = np.column_stack([xs[b + 1], ys[a + 1]])

    start = np.concatenate([p1, p2]).reshape(-1, 2)
    from_min = np.r_[np.zeros(len(p1), bool), np.ones(len(p2), bool)]
    if len(start) == 0:
        return _empty_critical()
    P = start.copy()
    for _ in range(6):  # Newton on grad V = 0, steps at most one cell
        g, J = _gradient_and_jacobian(model, P, eps)
        step = -(np.linalg.pinv(J) @ g[..., None])[..., 0]
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        P = P + step * np.minimum(1.0, h / np.maximum(norm, 1e-300))
    g, J = _gradient_and_jacobian(model, P, eps)
    v = np.asarray(model.energy(P), float)
    exact = (slope(g, P, v) / ref <= 1e-6) | (np.linalg.norm(g, axis=-1) <= 1e-9 * g_ref)  # 2nd: at a zero of V
    converged = exact & (np.linalg.norm(P - start, axis=-1) <= 2 * h)
    P = np.where(converged[:, None], P, start)
    g, J = _gradient_and_jacobian(model, P, eps)
    v = np.asarray(model.energy(P), float)
    rel = np.where(converged, 0.0, slope(g, P, v) / ref)
    keep = (converged | (from_min & (rel < tol))) & (np.linalg.norm(P - center, axis=-1) > 3 * h)
    P, J, v, rel, converged = P[keep], J[keep], v[keep], rel[keep], converged[keep]
    if len(P) == 0:
        return _empty_critical()
    # merge candidates closer than two cells: keep the flattest of each cluster
    pairs = cKDTree(P).query_pairs(2 * h, output_type="ndarray")
    adj = (coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(P), len(P)))
           if len(pairs) else coo_matrix((len(P), len(P))))
    _, comp = connected_components(adj, directed=False)
    order = np.lexsort((rel, comp))
    first = order[np.unique(comp[order], return_index=True)[1]]
    P, J, v, rel, converged = P[first], J[first], v[first], rel[first], converged[first]

    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    tr = J[:, 0, 0] + J[:, 1, 1]
    kind = np.where(~converged, "flat", np.where(det < 0, "saddle", np.where(tr > 0, "min", "max")))
    dl = point_to_curve_distance(P, demo) / bounding_box_diagonal(demo)
    trap = converged & (((kind == "max") & (v < level)) | ((kind == "min") & (v > level)))
    o = np.argsort(dl)
    return {"points": P[o], "kind": kind[o], "energy": v[o], "grad_rel": rel[o],
            "loop_distance_rel": dl[o], "near_loop": (dl <= near_loop)[o], "trap": trap[o]}


def _gradient_and_jacobian(model, P, eps):
    """``∇V`` at ``P (k, 2)`` and its Jacobian (the Hessian of ``V``) by central differences, ``(k, 2, 2)``."""
    offs = np.array([[0.0, 0.0], [eps, 0.0], [-eps, 0.0], [0.0, eps], [0.0, -eps]])
    G = np.asarray(model.energy_gradient(P[:, None, :] + offs), float)  # (k, 5, 2)
    J = np.stack([(G[:, 1] - G[:, 2]) / (2 * eps), (G[:, 3] - G[:, 4]) / (2 * eps)], axis=-1)
    return G[:, 0], J


def level_set_curves(X, Y, V, level) -> list:
    """The contour lines ``V = level`` of a grid, with :mod:`contourpy`.

    Parameters
    ----------
    X, Y : ndarray of shape (n, n)
        Grid ("xy" layout).
    V : ndarray of shape (n, n)
    level : float

    Returns
    -------
    list of ndarray (k_i, 2)
        One polyline per component; a closed one ends at its first point,
        an open one ends on the grid's border (the level set leaves the box).
    """
    import contourpy

    Z = np.nan_to_num(np.asarray(V, float), nan=np.finfo(float).max, posinf=np.finfo(float).max)
    gen = contourpy.contour_generator(X[0], Y[:, 0], Z, line_type=contourpy.LineType.Separate)
    return [np.asarray(line, float) for line in gen.lines(float(level)) if len(line) >= 2]


def _check_positive(model, V, V_ray, pts, r_grid, r_ex, center, level, rays, crit):
    v_c = float(np.asarray(model.energy(center[None]), float)[0])
    away = r_grid > r_ex
    bad_grid = away & ~(np.isfinite(V) & (V > 0))
    bad_ray = ~(np.isfinite(V_ray) & (V_ray > 0))
    # a second zero of V is a local minimum between grid points: check the minima found
    minima = crit["kind"] == "min"
    v_min = crit["energy"][minima]
    bad_min = ~(v_min > 1e-9 * level)
    finite = bool(np.isfinite(V).all() and np.isfinite(V_ray).all())
    cand_v = np.concatenate([np.where(away, V, np.inf).ravel(), V_ray.ravel(), v_min])
    cand_x = np.concatenate([pts.reshape(-1, 2), rays.reshape(-1, 2), crit["points"][minima]])
    cand_v = np.where(np.isfinite(cand_v), cand_v, np.inf)
    k = int(np.argmin(cand_v))
    vmin = float(cand_v[k])
    where = cand_x[k]
    centre_ok = abs(v_c) <= 1e-9 * level
    n_bad = int(bad_grid.sum() + bad_ray.sum() + bad_min.sum())
    passed = n_bad == 0 and finite and centre_ok
    msg = (f"min V away from the centre = {vmin:.3g} ({vmin / level:.3g} c); V(x_c) = {v_c:.3g}"
           + ("" if finite else "; V is not finite somewhere")
           + ("" if n_bad == 0 else f"; {n_bad} states with V <= 0 or not finite")
           + (f" (including {int(bad_min.sum())} local minimum/minima with V = 0: a second zero of V)"
              if bad_min.any() else "")
           + ("" if centre_ok else "; V(x_c) is not 0"))
    details = {"v_center": v_c, "n_bad": n_bad, "exclusion_radius": r_ex, "argmin": where.tolist(),
               "second_zeros": crit["points"][minima][bad_min].tolist()}
    return Check("positive", passed, vmin / level, 0.0, msg, details), bad_grid


def _check_critical(crit, crossings, V_ray, level, diag):
    k = len(crit["points"])
    exact = crit["kind"] != "flat"
    near = int((crit["near_loop"] & exact).sum())
    traps = int(crit["trap"].sum())
    flat_near = int((crit["near_loop"] & ~exact).sum())
    multi = float((crossings > 1).mean())
    nonmono = float((np.diff(V_ray, axis=-1) < -1e-12 * level).any(-1).mean())
    bad = near + traps
    if k == 0:
        msg = "no spurious critical point of V"
    else:
        kinds = ", ".join(f"{int((crit['kind'] == t).sum())} {t}" for t in ("saddle", "min", "max", "flat")
                          if (crit["kind"] == t).any())
        msg = (f"{k} spurious critical point(s) ({kinds}); nearest to the loop at "
               f"{100 * crit['loop_distance_rel'][0]:.1f}% of the diagonal"
               + (f"; {near} near the loop" if near else "")
               + (f"; {traps} trap(s) where the flow stops" if traps else "")
               + (f"; {flat_near} nearly flat spot(s) near the loop" if flat_near else ""))
    msg += f"; {100 * multi:.0f}% of rays cross V=c more than once, V non-monotone on {100 * nonmono:.0f}%"
    details = {"n_critical": int(exact.sum()), "n_flat": int((~exact).sum()), "n_near_loop": near,
               "n_traps": traps, "n_flat_near_loop": flat_near, "rays_multiple_crossings": multi,
               "rays_non_monotone": nonmono,
               "note": "fails for an exact critical point near the loop or a trap anywhere; nearly flat "
                       "spots are reported only (their effect shows in the feasible check). Rays crossing "
                       "V=c more than once (shapes not star-shaped about the centre) force critical points "
                       "(the paper's Proposition 2 misses them); they are harmless away from the loop "
                       "unless they are traps"}
    return Check("critical_points", bad == 0, float(bad), 0.0, msg, details)


def _check_feasible(infeasible, dist, r_grid, band, tol):
    from scipy import ndimage

    near = dist <= band
    frac = float(infeasible.mean())
    frac_near = float(infeasible[near].mean()) if near.any() else 0.0
    labels, n = ndimage.label(infeasible)
    regions = []
    if n:
        objs = ndimage.find_objects(labels)
        sizes = np.bincount(labels.ravel())[1:]
        ci = np.unravel_index(np.argmin(r_grid), r_grid.shape)
        for lab in np.argsort(-sizes)[:10]:  # at most ten regions, largest first
            sl = objs[lab]
            regions.append({"cells": int(sizes[lab]), "rows": [sl[0].start, sl[0].stop],
                            "cols": [sl[1].start, sl[1].stop], "contains_center": bool(labels[ci] == lab + 1)})
    msg = (f"{100 * frac_near:.1f}% of the states within {100 * band:g}% of the loop are infeasible "
           f"({100 * frac:.1f}% of the grid, {n} region(s)"
           + (", one around the centre (expected: V grows too slowly there)" if any(
               r["contains_center"] for r in regions) else "") + ")")
    return Check("feasible", frac_near <= tol, frac_near, tol, msg,
                 {"fraction_grid": frac, "n_regions": int(n), "regions": regions})


def _check_level_set(curves, center, demo, diag, level_tol):
    closed = [np.allclose(c[0], c[-1], atol=1e-9 * diag) and len(c) > 3 for c in curves]
    n, n_closed = len(curves), int(sum(closed))
    enclosing = [i for i, c in enumerate(curves) if closed[i]
                 and abs(float(winding_number(center[None], c)[0])) >= 0.5]
    details = {"n_components": n, "n_closed": n_closed, "n_enclosing_center": len(enclosing)}
    if enclosing:
        c = curves[enclosing[0]]
        mean = mean_curve_distance(c, demo) / diag
        haus = hausdorff(c, demo) / diag
        details.update(mean_distance_rel=mean, hausdorff_rel=haus)
    else:
        mean = haus = float("inf")
    passed = n == 1 and n_closed == 1 and len(enclosing) == 1 and mean <= level_tol and haus <= 3 * level_tol
    if n == 0:
        msg = "V = c does not appear on the grid"
    else:
        msg = (f"{n} component(s), {n_closed} closed, {len(enclosing)} around the centre"
               + (f"; distance to the demonstration mean {100 * mean:.2f}% / Hausdorff {100 * haus:.2f}% "
                  f"of the diagonal" if enclosing else "")
               + ("; an open component leaves the box" if n_closed < n else ""))
    return Check("level_set", passed, mean, level_tol, msg, details)


def _direction_agreement(paths, demos, dt_demo) -> float:
    """Share of samples of ``paths (m, k, 2)`` moving within 90° of the nearest demonstrated velocity."""
    from scipy.spatial import cKDTree

    pts = np.concatenate(demos)
    vel = np.concatenate([np.gradient(d, dt_demo, axis=0) for d in demos])
    mid = 0.5 * (paths[:, 1:] + paths[:, :-1]).reshape(-1, 2)
    step = np.diff(paths, axis=1).reshape(-1, 2)
    _, idx = cKDTree(pts).query(mid)
    return float(((step * vel[idx]).sum(-1) > 0).mean())


def _empty_critical() -> dict:
    return {"points": np.zeros((0, 2)), "kind": np.zeros(0, "<U6"), "energy": np.zeros(0),
            "grad_rel": np.zeros(0), "loop_distance_rel": np.zeros(0), "near_loop": np.zeros(0, bool),
            "trap": np.zeros(0, bool)}


def _num(x):
    x = float(x)
    return x if np.isfinite(x) else (None if np.isnan(x) else ("inf" if x > 0 else "-inf"))


def _plain(o):
    """Numpy-free copy of nested dicts/lists for JSON."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (np.bool_, bool)):
        return bool(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return _num(o)
    return o
