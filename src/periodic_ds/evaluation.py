"""Checking a fitted system: reproductions from many starts (arrays; periodic_ds.plotting draws them)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from . import metrics
from ._progress import Stages
from .datasets import estimate_period, estimate_period_seconds, split_laps, winding_laps
from .dynamics import follow_loop, loop_geometry, loop_point
from .errors import NotFittedError
from .geometry import point_to_curve_distance
from .grids import default_starts, grid_starts
from .metrics import bounding_box_diagonal, loop_errors, min_speed, stall_limit, tail
from .system import as_system

__all__ = ["reproduce", "evaluate", "timing_oracle", "describe", "settling_time", "time_course", "recording_check",
           "lap_durations", "orientation_errors", "CORE_LIMITS"]

#: the core check's phase-free limits (``benchmarks/core_check.py`` reads them here): fractions of the
#: diagonal, basin coverage at least this share of the starts
CORE_LIMITS = {"loop_mean_rel": 0.02, "loop_worst_rel": 0.06, "loop_coverage_mean_rel": 0.02,
               "loop_coverage_worst_rel": 0.06, "basin_coverage": 0.9}

#: measure -> (unit, "length"/"area"/"time"/"share"/"ratio" kind, one-line definition)
_MEASURES = {
    "rmse": ("length", "time-aligned RMSE: root mean squared distance between the reproduction from the "
                       "demonstration's first point and the demonstration, sample by sample (Table II)"),
    "sea": ("area", "swept error area between the reproduction and the demonstration, sample by sample (Table II)"),
    "rmse_phase": ("length", "phase-aligned RMSE: the same reproduction at its own best constant time shift"),
    "sea_phase": ("area", "phase-aligned SEA: the swept error area at that shift"),
    "rmse_sync": ("length", "synchronised RMSE: the reproduction from the first point in step with the "
                            "demonstration's own clock (phase_reference=demonstration_clock), sample by sample"),
    "sea_sync": ("area", "synchronised SEA: the swept error area of that reproduction"),
    "loop_mean_rel": ("share", "mean distance of the settled loop to the demonstration, of its diagonal"),
    "loop_worst_rel": ("share", "largest distance of the settled loop to the demonstration, of its diagonal"),
    "loop_coverage_mean_rel": ("share", "mean distance of the demonstration to the settled loop, of its diagonal"),
    "loop_coverage_worst_rel": ("share", "largest distance of the demonstration to the settled loop, of its "
                                         "diagonal"),
    "frechet": ("length", "Fréchet distance of one settled lap to one demonstrated lap (cyclically aligned)"),
    "dtw": ("length", "dynamic-time-warping mean matched distance of one settled lap to one demonstrated lap"),
    "period_demo": ("time", "demonstrated period"),
    "period_reproduction": ("time", "period of the settled reproduction"),
    "period_error": ("share", "relative error of the reproduced period"),
    "time_to_converge": ("time", "time after which the reproduction stays within 6% of the diagonal of the "
                                 "demonstration"),
    "basin_coverage": ("share", "share of a grid of starts (box 1.5x the demonstration) that settle on the loop"),
    "diagonal": ("length", "diagonal of the demonstration's bounding box"),
}


def describe(result: dict, units: str = "data units") -> list[dict]:
    """The rows of :func:`evaluate`'s result for a reader: value, unit, definition and verdict.

    ``units`` names the demonstration's length unit (``"m"``, say).  Each
    row is a dict with ``measure``, ``value``, ``unit``, ``definition`` and
    ``verdict`` (``"pass"``/``"fail"`` against :data:`CORE_LIMITS` where the
    core check has a limit, else ``""``).  Raw distances (``loop_mean`` …)
    are left out: their ``*_rel`` forms are listed.
    """
    unit_of = {"length": units, "area": f"{units}²", "time": "s", "share": "%"}
    rows = []
    for name, (kind, text) in _MEASURES.items():
        if name not in result:
            continue
        value = float(result[name])
        limit = CORE_LIMITS.get(name)
        verdict = ""
        if limit is not None:
            ok = value >= limit if name == "basin_coverage" else value <= limit
            verdict = ("pass" if ok else "fail") + f" ({'≥' if name == 'basin_coverage' else '≤'} "\
                      f"{100 * limit:g}%)"
        shown = 100 * value if kind == "share" else value
        rows.append({"measure": name, "value": shown, "unit": unit_of[kind], "definition": text,
                     "verdict": verdict})
    return rows



def reproduce(model, t_max=30.0, dt=0.02, n_starts=8, n_grid=4, settle_fraction=0.3, in_plane=False):
    """Roll out from the demonstration's first point and from starts spread over a box.

    The box is the demonstration's bounding box enlarged to 1.5× its extent:
    ``n_starts`` starts on its border and an ``n_grid × n_grid`` grid inside
    it.  For a model of more than two dimensions the box lies in the
    periodic plane (``model.to_plane``) and each start is lifted off the
    tracked surface by ±10 % of the diagonal, alternately, so that the
    tracking of eq. 16 is exercised too; ``in_plane=True`` then measures the
    distances between the projections onto the periodic plane (what the
    energy alone decides), else in the full space.  Each rollout's last part is taken as its settled loop and
    compared with the demonstration (distances relative to the
    demonstration's bounding-box diagonal): the last ``settle_fraction`` of
    the rollout, lengthened to 1.5 demonstrated periods (at most half the
    rollout) so that the coverage check sees a whole loop.

    Returns
    -------
    summary : dict
        Per start and aggregated: ``mean``/``worst`` distance of the settled
        loop to the demonstration, ``coverage_*`` distances of the
        demonstration to the loop, ``min_speed`` (relative to the
        demonstration's median speed; aggregated with its limit
        ``min_speed_limit`` and the demonstration's own ``demo_min_speed``,
        :func:`periodic_ds.metrics.stall_limit`), final ``|V − c| / c``, and
        ``period_ratio``: the settled rollout's period over the demonstrated
        one (``system.period``; the rollouts' by :func:`periodic_ds.datasets.estimate_period`).
    t : ndarray (n_steps + 1,)
    paths : ndarray (m, n_steps + 1, 2)
    energies : ndarray (m, n_steps + 1)
    """
    model = as_system(model)
    demo = np.concatenate(model.demonstrations)
    diag = bounding_box_diagonal(demo)
    starts = _spread_starts(model, demo, n_starts, n_grid, diag)
    paths = model.rollout(starts, t_max=t_max, dt=dt)
    t = np.arange(paths.shape[1]) * dt
    energies = model.energy(paths)
    demo_speed = np.median(np.linalg.norm(np.diff(model.demonstrations[0], axis=0), axis=-1)) / model.dt
    period = model.period  # seconds
    frac = max(settle_fraction, 1.5 * period / t_max)
    settled = tail(paths, min(frac, 0.5))
    first_demo = model.demonstrations[0]
    if in_plane and demo.shape[-1] > 2:
        settled, demo = model.to_plane(settled), model.to_plane(demo)
        diag = bounding_box_diagonal(demo)
        first_demo = model.to_plane(model.demonstrations[0])
        demo_speed = np.median(np.linalg.norm(np.diff(first_demo, axis=0), axis=-1)) / model.dt
    # the period of each settled rollout, from its last half (at least 1.25 periods needed)
    periods = [estimate_period(p) for p in tail(paths, 0.5)]
    speed_limit, demo_slowest = stall_limit(first_demo, model.dt, max(1, settled.shape[1] // 10) * dt)
    per = []
    for k, loop in enumerate(settled):  # a handful of starts; each is vectorised
        e = loop_errors(loop, demo)
        per.append({
            "start": starts[k].tolist(),
            **{key: val / diag for key, val in e.items()},
            "min_speed": float(min_speed(loop, dt)) / demo_speed,
            "final_level_error": float(abs(energies[k, -1] - model.level) / model.level),
            "period_ratio": None if periods[k] is None else periods[k] * dt / period,
        })
    agg = {key: float(max(p[key] for p in per)) for key in ("mean", "worst", "coverage_mean", "coverage_worst",
                                                             "final_level_error")}
    agg["min_speed"] = float(min(p["min_speed"] for p in per))
    agg["min_speed_limit"], agg["demo_min_speed"] = speed_limit, demo_slowest
    ratios = [p["period_ratio"] for p in per if p["period_ratio"] is not None]
    agg["period_ratio_range"] = [float(min(ratios)), float(max(ratios))] if ratios else None
    summary = {"diagonal": diag, "t_max": t_max, "dt": dt, "settled_fraction": min(frac, 0.5),
               "demo_period": period,
               "worst_over_starts": agg, "per_start": per,
               "note": "distances relative to the demonstration's bounding-box diagonal; "
                       "min_speed relative to the demonstration's median speed"}
    return summary, t, paths, energies


def _spread_starts(model, demo, n_starts, n_grid, diag):
    """The demonstration's first point, then starts on a box border and a grid inside it."""
    first = model.demonstrations[0][:1]
    if demo.shape[-1] == 2:
        return np.vstack([first, default_starts(demo, n_starts), grid_starts(demo, n_grid)])
    plane = model.to_plane(demo)
    s2 = np.vstack([default_starts(plane, n_starts), grid_starts(plane, n_grid)])
    lift = 0.1 * diag * (-1.0) ** np.arange(len(s2))
    return np.vstack([first, model.from_plane(s2, offset=lift[:, None])])


def evaluate(method, demonstration, dt, *, settle_periods=1.5, min_duration=30.0, basin_n=8, return_aligned=False,
             progress=False):
    """All accuracy measures of a method on one demonstration, in one harness.

    Works for any object with ``rollout(x0, t_max, dt)`` (``PeriodicDS`` and
    the baselines), so every method is measured the same way.

    * Time-aligned (the paper's Table II): one rollout from the
      demonstration's first point with the demonstration's own step ``dt``
      and as many samples as the demonstration; RMSE and SEA against it.
    * Phase-aligned: the same rollout, continued, at its own best constant
      time shift within 1.1 periods (:func:`~periodic_ds.metrics.phase_aligned`):
      ``rmse_phase``, ``sea_phase`` and ``phase_shift`` (s).  An autonomous
      system started on the first point starts at that point's phase; this
      measures its replay without that constraint, and a clock-driven
      method's the same way (docs/design.md, section 2.29).
    * Synchronised (methods with a ``demonstration_clock``, the phase law):
      a rollout from the first point with
      ``phase_reference=method.demonstration_clock``, time-aligned:
      ``rmse_sync``, ``sea_sync``.
    * Phase-free: a rollout from the same point for ``max(min_duration,
      (settle_periods + 3) T)`` seconds (``T`` the demonstrated period); on its
      last ``settle_periods`` periods, :func:`~periodic_ds.metrics.loop_errors`
      (both ways, mean and worst, Hausdorff), Fréchet and DTW over one period
      (cyclically aligned), the period error, and the time after which the
      rollout stays within 6% of the bounding-box diagonal of the
      demonstration (the worst-case limit of the core check).
    * Basin coverage on a ``basin_n × basin_n`` grid of starts (1.5x box),
      rolled out in the same batch for the same duration.

    Parameters
    ----------
    method : object with ``rollout``
    demonstration : ndarray (n, 2)
    dt : float
        The demonstration's sampling step (s).

    return_aligned : bool
        Also return the time-aligned rollout ``(n, 2)`` as ``"aligned"`` (and
        the synchronised one as ``"synced"``).
    progress : bool, default False
        A progress bar over the stages (rollouts, measures, basin), on stderr.

    Returns
    -------
    dict
        Distances in the data's units; ``*_rel`` entries divided by the
        bounding-box diagonal.
    """
    plan = ["rollouts", "measures"] + (["basin coverage"] if basin_n else [])
    with Stages("evaluate", plan, enabled=progress) as stages:
        return _evaluate(method, np.asarray(demonstration, float), dt, settle_periods, min_duration, basin_n,
                         return_aligned, stages)


def _evaluate(method, demo, dt, settle_periods, min_duration, basin_n, return_aligned, stages) -> dict:
    """:func:`evaluate`'s body."""
    stages.start("rollouts")
    n = len(demo)
    diag = bounding_box_diagonal(demo)
    p = estimate_period(demo)
    period = (n - 1) * dt if p is None else p * dt
    max_shift = int(np.ceil(1.1 * period / dt))
    duration = max(min_duration, (settle_periods + 3) * period, (n - 1 + max_shift) * dt)
    # one batched rollout: the demonstration's first point, then the basin grid
    starts = demo[:1] if not basin_n else np.vstack([demo[:1], metrics.basin_starts(demo, basin_n)])
    paths = np.asarray(method.rollout(starts, t_max=duration, dt=dt)).reshape(len(starts), -1, demo.shape[1])
    stages.start("measures")
    long = paths[0]
    aligned = long[:n]
    out = {"diagonal": diag, "rmse": float(metrics.rmse(aligned, demo)),
           "sea": float(metrics.swept_error_area(aligned, demo))}
    shifted = metrics.phase_aligned(long, demo, min(max_shift, len(long) - n))
    out.update(rmse_phase=shifted["rmse"], sea_phase=shifted["sea"], phase_shift=shifted["shift"] * dt)
    clock = _clock_of(method)
    if clock is not None:
        synced = np.asarray(method.rollout(demo[0], t_max=(n - 1) * dt, dt=dt, phase_reference=clock))[:n]
        out.update(rmse_sync=float(metrics.rmse(synced, demo)), sea_sync=float(metrics.swept_error_area(synced, demo)))
    settled = long[-int(round(settle_periods * period / dt)) - 1:]
    loop = loop_errors(settled, demo)
    one = metrics.period_slice(settled, dt, period)
    demo_one = demo[: int(round(period / dt)) + 1] if p is not None else demo
    rep_period = metrics.estimate_loop_period(long[len(long) // 2:], dt)
    out.update({
        **{f"loop_{k}": v for k, v in loop.items()},
        **{f"loop_{k}_rel": v / diag for k, v in loop.items()},
        "frechet": float(metrics.frechet(one, demo_one, cyclic=True)),
        "dtw": float(metrics.dtw(one, demo_one, cyclic=True)),
        "period_demo": period, "period_reproduction": float(rep_period),
        "period_error": float(abs(rep_period - period) / period) if np.isfinite(rep_period) else float("inf"),
        "time_to_converge": float(metrics.time_to_converge(long, demo, dt, 0.06 * diag)),
    })
    if basin_n:
        stages.start("basin coverage")
        out["basin_coverage"] = metrics.settled_on_loop(paths[1:], demo)["coverage"]
    if return_aligned:
        out["aligned"] = aligned
        if clock is not None:
            out["synced"] = synced
    return out


def _clock_of(method):
    """``method.demonstration_clock``, or None for a method without one (no phase law, a baseline, an old file)."""
    try:
        return getattr(method, "demonstration_clock", None)
    except (ValueError, NotFittedError):
        return None


def timing_oracle(model, demonstration, dt: float) -> dict:
    """The system's own loop replayed at the demonstration's best periodic timing: what its shape allows on Table II.

    Each sample of the periodic floor's replay
    (:func:`periodic_ds.metrics.periodic_floor`: the mean lap at its best
    period and constant phase) is followed along the system's phase loop
    (:func:`periodic_ds.dynamics.follow_loop`) and replaced by that loop
    point.  No timing law on this loop does better than this replay by much:
    it has the best periodic timing, free of the autonomous system's
    constraint that a start on the demonstration's first point starts at
    that point's phase.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
        With the phase law (``tangential="phase"``).
    demonstration : ndarray (n, D)
    dt : float
        Sample time (s).

    Returns
    -------
    dict
        ``rmse``, ``sea`` (this library's conventions) and ``replay (n, D)``.

    Raises
    ------
    ValueError
        The system has no phase loop, or the demonstration has no period.
    """
    system = as_system(model)
    if system.phase_loop is None:
        raise ValueError("timing_oracle needs a system with the phase law (tangential='phase')")
    x = np.asarray(demonstration, float)
    floor = metrics.periodic_floor(x, dt)
    geometry = loop_geometry(system.phase_loop)
    ell = follow_loop(geometry, system.normalised_plane(floor["replay"])) * geometry.length / (2 * np.pi)
    replay = system.from_plane(loop_point(geometry, ell) * system.scale + system.offset)
    return {"rmse": metrics.rmse(replay, x), "sea": metrics.swept_error_area(replay, x), "replay": replay}


def settling_time(t, energies, level: float, tol: float = 0.02) -> float:
    """The first time after which every rollout's energy stays within ``tol · c`` of the level ``c``.

    Parameters
    ----------
    t : ndarray (n,)
        Times (s).
    energies : ndarray (m, n)
        ``V`` along ``m`` rollouts (:func:`reproduce`'s ``energies``).
    level : float
        ``c``.
    tol : float, default 0.02
        Relative band ``|V − c| ≤ tol · c``.

    Returns
    -------
    float
        In seconds: ``t[0]`` if every rollout starts and stays in the band,
        ``inf`` if one has not settled by ``t[-1]`` (it ends outside the band).
        Along eq. 15's ``V(t) = c + (V_0 − c) e^{−(d/c) t}`` it is the largest
        ``(c/d) ln(|V_0 − c| / (tol c))`` over the starts, to within one step.
    """
    t = np.asarray(t, float)
    V = np.atleast_2d(np.asarray(energies, float))
    outside = ~(np.abs(V - level) <= tol * level)  # NaN counts as outside
    if outside[:, -1].any():
        return float("inf")
    if not outside.any():
        return float(t[0])
    last = np.flatnonzero(outside.any(axis=0))[-1]  # the last step at which a rollout was outside
    return float(t[last + 1])


def time_course(model, demonstration=None, dt: float | None = None) -> dict:
    """The reproduction from the demonstration's first sample, sample by sample beside it, with both phases.

    The time-aligned comparison of the paper's Table II: one rollout from
    the first demonstrated sample, with the demonstration's step and as
    many samples.  With the phase law (``tangential="phase"``) the phase
    ``φ ∈ [0, 2π)`` of both (:meth:`~periodic_ds.system.PeriodicSystem.phase`):
    a reproduction that keeps the demonstrated timing has the same phase at
    the same time.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
    demonstration : Demonstration or ndarray (n, D), optional
        Default: the first demonstration the model learned from.
    dt : float, optional
        Its sampling step (s); default ``demonstration.dt``, else the model's ``dt``.

    Returns
    -------
    dict
        ``t (n,)`` in seconds, ``demonstration (n, D)``, ``reproduction (n, D)``,
        and ``phase_demonstration``, ``phase_reproduction`` (``(n,)`` radians,
        or None without the phase law).
    """
    system = as_system(model)
    if demonstration is None:
        demonstration = system.demonstrations[0]
    if dt is None:
        dt = getattr(demonstration, "dt", None) or system.dt
    x = np.asarray(getattr(demonstration, "positions", demonstration), float)
    x = system.check_states(x, "demonstration")
    n = len(x)
    reproduction = system.rollout(x[:1], t_max=(n - 1) * dt, dt=dt)[0][:n]
    phases = (None, None) if system.phase_loop is None else (system.phase(x), system.phase(reproduction))
    return {"t": np.arange(n) * dt, "demonstration": x, "reproduction": reproduction,
            "phase_demonstration": phases[0], "phase_reproduction": phases[1]}


def lap_durations(system, positions, dt: float) -> np.ndarray:
    """Durations (s) of the whole laps of a recording ``(n, D)``, cut in the system's periodic plane.

    :func:`~periodic_ds.datasets.split_laps` on the plane, else (no period)
    :func:`~periodic_ds.datasets.winding_laps`; empty when neither finds a lap.
    """
    plane = as_system(system).to_plane(np.asarray(positions, float))
    laps = split_laps(plane) or winding_laps(plane)
    return np.array([(s.stop - s.start) * float(dt) for s in laps])


def recording_check(model, recordings, *, laps: float = 1.5, settle_laps: float = 4.0, start=None) -> dict:
    """A fitted skill's settled loop against recordings: its shape, its lap time and (pose skills) the tool.

    One rollout from ``start`` (default the first recording's first sample)
    of ``settle_laps + laps`` lap times (:attr:`~periodic_ds.PeriodicSystem.lap_time`, else the
    demonstrated period; step :func:`~periodic_ds.metrics.check_dt`); its last ``laps`` lap times
    are the settled loop.

    Parameters
    ----------
    model : PeriodicSystem or fitted PeriodicDS
    recordings : list of Demonstration
        In the model's units and frame (those it learned from, or others of the skill).
    laps, settle_laps : float
    start : array-like (D,), optional

    Returns
    -------
    dict
        ``loop_mean_rel`` / ``loop_worst_rel``: distance of the settled samples
        to the nearest recording (each its own polyline), over the bounding-box
        diagonal of all recorded samples (``diagonal``); ``lap_time`` (s, the
        settled rollout's period, :func:`~periodic_ds.datasets.estimate_period_seconds`),
        ``recorded_lap_time`` (the median of the recordings' whole laps,
        :func:`lap_durations`) and ``lap_time_error`` (relative); for a pose
        skill with recorded orientations, ``orientation_error_deg_mean`` /
        ``_max``: the angle between ``R*(x)`` at the settled samples and the
        recorded orientation nearest in position.  Also ``t`` and ``path`` of the
        settled loop (arrays).
    """
    system = as_system(model)
    recs = list(recordings)
    pos = [np.asarray(r.positions, float) for r in recs]
    x0 = pos[0][0] if start is None else np.asarray(start, float)
    lap = float(system.lap_time) if np.isfinite(system.lap_time) else float(system.period)
    dt = metrics.check_dt(lap)
    path = system.rollout(x0, t_max=(settle_laps + laps) * lap, dt=dt)
    settled = path[-int(round(laps * lap / dt)) - 1:]
    allpos = np.concatenate(pos)
    diag = bounding_box_diagonal(allpos)
    dist = np.min([point_to_curve_distance(settled, p) for p in pos], axis=0)
    durations = np.concatenate([lap_durations(system, p, r.dt) for p, r in zip(pos, recs)])
    recorded = float(np.median(durations)) if durations.size else float("nan")
    measured = estimate_period_seconds(system.to_plane(path[len(path) // 2:]), dt, fallback=True)
    out = {"diagonal": diag, "loop_mean_rel": float(dist.mean() / diag), "loop_worst_rel": float(dist.max() / diag),
           "lap_time": float(measured), "recorded_lap_time": recorded,
           "lap_time_error": float(abs(measured / recorded - 1)), "n_recorded_laps": int(durations.size),
           "t": np.arange(len(settled)) * dt, "path": settled}
    quats = [r.orientations for r in recs]
    if system.attitude is not None and all(q is not None for q in quats):
        nearest = cKDTree(allpos).query(settled)[1]
        recorded_rot = Rotation.from_quat(np.concatenate(quats)[nearest])
        angle = np.degrees((system.orientation_target(settled).inv() * recorded_rot).magnitude())
        out.update(orientation_error_deg_mean=float(angle.mean()), orientation_error_deg_max=float(angle.max()))
    return out


def orientation_errors(model, starts, *, t_max: float = 10.0, dt: float = 0.02, tilt_deg: float = 30.0,
                       recordings=None) -> dict:
    """A pose skill's tool from tilted starts: its angle to the target ``R*(x(t))`` and to the recording.

    Each start ``x0`` (rows of ``starts``, ``(m, D)``) begins with the tool
    turned by ``tilt_deg`` from ``R*(x0)`` (about the x, y, z axes in turn),
    then :meth:`~periodic_ds.PeriodicSystem.pose_rollout` runs ``t_max``
    seconds.  With ``recordings`` (Demonstrations with orientations), the
    angle to the recorded orientation nearest in position is added.

    Returns
    -------
    dict
        ``t (n,)``, ``to_target (m, n)`` and, with recordings, ``to_recorded
        (m, n)``, in degrees; ``gain`` (1/s) and ``tilt_deg``.
    """
    system = as_system(model)
    x0 = np.atleast_2d(np.asarray(starts, float))
    axes = np.eye(3)[np.arange(len(x0)) % 3]
    tilt = Rotation.from_rotvec(np.radians(tilt_deg) * axes) * system.orientation_target(x0)
    paths, quats = system.pose_rollout(x0, tilt, t_max=t_max, dt=dt)
    rot = Rotation.from_quat(quats.reshape(-1, 4))
    to_target = np.degrees((system.orientation_target(paths.reshape(-1, paths.shape[-1])).inv() * rot).magnitude())
    out = {"t": np.arange(paths.shape[1]) * dt, "to_target": to_target.reshape(paths.shape[:2]),
           "gain": float(system.attitude.gain * system.tempo), "tilt_deg": float(tilt_deg)}
    recs = [r for r in (recordings or []) if getattr(r, "orientations", None) is not None]
    if recs:
        pos = np.concatenate([r.positions for r in recs])
        near = cKDTree(pos).query(paths.reshape(-1, paths.shape[-1]))[1]
        recorded = Rotation.from_quat(np.concatenate([r.orientations for r in recs])[near])
        out["to_recorded"] = np.degrees((recorded.inv() * rot).magnitude()).reshape(paths.shape[:2])
    return out
