"""Checking a fitted model: reproductions from many starts, and their figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .datasets import estimate_period
from .io import atomic_write
from .metrics import bounding_box_diagonal, loop_errors, min_speed, tail
from .plotting import default_starts, energy_grid, grid_bounds, velocity_grid

__all__ = ["reproduce", "write_figures", "write_json"]


def reproduce(model, t_max=30.0, dt=0.02, n_starts=8, settle_fraction=0.3):
    """Roll out from the demonstration's first point and from a ring of starts.

    The starts lie on the border of the demonstration's box enlarged to 1.5×
    its extent.  Each rollout's last part is taken as its settled loop and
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
        demonstration's median speed), final ``|V − c| / c``, and
        ``period_ratio``: the settled rollout's period over the demonstrated
        one (both estimated by :func:`periodic_ds.datasets.estimate_period`).
    t : ndarray (n_steps + 1,)
    paths : ndarray (m, n_steps + 1, 2)
    energies : ndarray (m, n_steps + 1)
    """
    demo = np.concatenate(model.demonstrations_)
    diag = bounding_box_diagonal(demo)
    starts = np.vstack([model.demonstrations_[0][:1], default_starts(demo, n_starts)])
    paths = model.rollout(starts, t_max=t_max, dt=dt)
    t = np.arange(paths.shape[1]) * dt
    energies = model.energy(paths)
    demo_speed = np.median(np.linalg.norm(np.diff(model.demonstrations_[0], axis=0), axis=-1)) / model.dt_
    period = estimate_period(model.demonstrations_[0])
    frac = settle_fraction if period is None else max(settle_fraction, 1.5 * period * model.dt_ / t_max)
    settled = tail(paths, min(frac, 0.5))
    # the period of each settled rollout, from its last half (at least 1.25 periods needed)
    periods = [estimate_period(p) for p in tail(paths, 0.5)]
    per = []
    for k, loop in enumerate(settled):  # a handful of starts; each is vectorised
        e = loop_errors(loop, demo)
        per.append({
            "start": starts[k].tolist(),
            **{key: val / diag for key, val in e.items()},
            "min_speed": float(min_speed(loop, dt)) / demo_speed,
            "final_level_error": float(abs(energies[k, -1] - model.level_) / model.level_),
            "period_ratio": (None if periods[k] is None or period is None
                             else periods[k] * dt / (period * model.dt_)),
        })
    agg = {key: float(max(p[key] for p in per)) for key in ("mean", "worst", "coverage_mean", "coverage_worst",
                                                             "final_level_error")}
    agg["min_speed"] = float(min(p["min_speed"] for p in per))
    ratios = [p["period_ratio"] for p in per if p["period_ratio"] is not None]
    agg["period_ratio_range"] = [float(min(ratios)), float(max(ratios))] if ratios else None
    summary = {"diagonal": diag, "t_max": t_max, "dt": dt, "settled_fraction": min(frac, 0.5),
               "demo_period": None if period is None else period * model.dt_,
               "worst_over_starts": agg, "per_start": per,
               "note": "distances relative to the demonstration's bounding-box diagonal; "
                       "min_speed relative to the demonstration's median speed"}
    return summary, t, paths, energies


def write_figures(model, out_dir, t, paths, energies, *, name="model", grid_n=200):
    """Energy contours, vector field with reproductions, and ``V(t)``: PNG files in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .plotting import plot_energy, plot_energy_along, plot_vector_field

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bounds = grid_bounds(np.concatenate(model.demonstrations_ + [paths.reshape(-1, 2)]), 0.05)
    files = []

    fig, ax = plt.subplots(figsize=(6, 5))
    X, Y, V = energy_grid(model, bounds, grid_n)
    cs = plot_energy(ax, X, Y, V, demonstrations=model.demonstrations_, center=model.center_, level=model.level_)
    fig.colorbar(cs, ax=ax)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{name}: energy $V$ (red: $V = c$)")
    files.append(_save(fig, out / "energy.png"))

    fig, ax = plt.subplots(figsize=(6, 5))
    plot_vector_field(ax, *velocity_grid(model, bounds, 60), demonstrations=model.demonstrations_, rollouts=paths)
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"{name}: vector field and reproductions")
    files.append(_save(fig, out / "vector_field.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5))
    plot_energy_along(ax, t, energies, level=model.level_, rate=model.rate / model.level_)
    files.append(_save(fig, out / "energy_time.png"))
    return files


def _save(fig, path):
    import matplotlib.pyplot as plt

    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def write_json(path, obj):
    """Write ``obj`` as indented JSON, atomically."""
    text = json.dumps(obj, indent=2, default=_jsonable)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text + "\n"))


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
