"""Tasks, experiments and the report of ``periodic-ds benchmark``."""

from __future__ import annotations

import multiprocessing
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

from ..baselines import GPPeriodic, RhythmicDMP
from ..evaluation import evaluate, reproduce, timing_oracle
from ..fit import PeriodicDS
from ..geometry import area_centroid
from ..grids import energy_grid, grid_bounds
from ..metrics import bounding_box_diagonal, phase_aligned
from ..plotting import write_figures
from ._data import PAPER_PARAMS, PUBLISHED, fitted_model, load_demo
from ._report import write_modes_report, write_report

__all__ = ["run", "PUBLISHED"]

DATASETS_2D = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
               "Z_shape", "J_shape"]
TABLE2 = ["star2", "RShape", "SShape"]

# --------------------------------------------------------------------------- tasks
def _make(method, params, seed):

    if method == "dmp":
        return RhythmicDMP()
    if method == "gp":
        return GPPeriodic()
    # the pool runs one task per core already: each fit's restarts stay in its worker (same model for any n_jobs)
    kw = dict(random_state=seed, n_jobs=1)
    if method == "paper":
        kw.update(PAPER_PARAMS)
    kw.update(params)
    return PeriodicDS(**kw)


def _task(spec):
    """Fit one method on one (possibly noisy) dataset and measure it.

    A method that fails (for instance a DMP that finds no period) is recorded
    with its error message instead of stopping the benchmark.
    """
    try:
        return _task_unsafe(spec)
    except Exception as exc:  # noqa: BLE001 - reported in the results, never hidden
        return {"id": spec["id"], "dataset": spec["dataset"], "method": spec["method"],
                "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}


def _task_unsafe(spec):


    torch.set_num_threads(1)

    demo = load_demo(spec["dataset"], spec.get("noise", 0.0), spec.get("seed", 0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if spec["method"] == "ours" and "models" in spec:  # the defaults, through the shared model folder
            model, fit_s = fitted_model(spec["dataset"], spec["models"], spec.get("seed", 0))
        else:
            model = _make(spec["method"], spec.get("params", {}), spec.get("seed", 0))
            t0 = time.perf_counter()
            model.fit(demo)
            fit_s = time.perf_counter() - t0
    res = {"id": spec["id"], "dataset": spec["dataset"], "method": spec["method"], "fit_s": fit_s,
           "warnings": sorted({str(w.message)[:200] for w in caught})}
    res.update(evaluate(model, demo.positions, demo.dt, basin_n=spec.get("basin_n", 8),
                        min_duration=spec.get("t_max", 30.0), return_aligned=True))
    if hasattr(model, "training_"):
        res["training"] = {k: v for k, v in model.training_.items() if not isinstance(v, list)}
        res["fit_times"] = getattr(model, "fit_times_", None)  # a model read from a file has none
        res["center"] = model.center_
        if not spec.get("modes"):
            x = model.demonstrations_[0][:1]
            model.velocity(x)
            times = []
            for _ in range(200):
                t1 = time.perf_counter()
                model.velocity(x)
                times.append(time.perf_counter() - t1)
            res["correction_ms"] = 1e3 * float(np.median(times))
        if spec.get("modes") and getattr(model.system_, "recording_clock", None) is not None:
            res["clock_timed"] = _clock_timed(model.system_, demo)
        if getattr(model.system_, "phase_loop", None) is not None:
            try:
                oracle = timing_oracle(model, demo.positions, demo.dt)
                res["timing_oracle"] = {"rmse": oracle["rmse"], "sea": oracle["sea"]}
            except ValueError as exc:  # no period: recorded, not hidden
                res["timing_oracle"] = {"error": str(exc)}
        if spec.get("grid"):
            b = grid_bounds(demo.positions, 0.15)
            res["grid"] = energy_grid(model, b, 120)
            res["demo"] = demo.positions
        if spec.get("figures"):
            summary, t, paths, energies = reproduce(model, t_max=spec.get("t_max", 30.0), dt=0.02)
            write_figures(model, spec["figures"], t, paths, energies, name=spec["dataset"])
    return res


def _clock_timed(system, demo) -> dict:
    """A diagnostic: the autonomous law with the demonstration clock's timing, phase-aligned (RMSE, SEA, shift).

    The phase law's node speeds are replaced by the clock's own,
    ``s_j = ω (r_{j−1} + r_j) / 2`` (``r`` the clock's arc length per radian
    of its segments, ``ω`` its rate; capped at the speed bound), so that the
    skill runs one lap per clock period with the recordings' mean timing
    within it, and the rollout from the first point is measured as
    :func:`~periodic_ds.evaluation.evaluate` measures ``rmse_phase``.  It is
    not an option of the library: the autonomous law stays as fitted.
    """
    clock = system.loop_clock
    seg = clock.ratio * clock.omega
    timed = system.replace(phase_speed=np.minimum(0.5 * (seg + np.roll(seg, 1)), system.max_speed / system.scale))
    x, dt = demo.positions, demo.dt
    k = int(np.ceil(1.1 * timed.demonstration_clock.period / dt))
    path = timed.rollout(x[0], t_max=(len(x) - 1 + k) * dt, dt=dt)
    out = phase_aligned(path, x, k)
    return {"rmse_phase": out["rmse"], "sea_phase": out["sea"], "lap_time": float(timed.lap_time)}


# --------------------------------------------------------------------- experiments
def _specs(quick, out):
    epochs = 150 if quick else 2000
    basin = 3 if quick else 8
    t_max = 10.0 if quick else 30.0
    heavy = {"epochs": epochs}
    # one training each: the effect, not the restarts; the paper's energy, whose loss terms (J_t, J_s) and μ1 they vary
    sweep = {"epochs": epochs, "n_init": 1, "energy_type": "neum"}
    datasets2d = ["RShape", "star2"] if quick else DATASETS_2D
    table2 = ["star2", "RShape"] if quick else TABLE2
    specs = []

    def add(id_, dataset, method, params=None, **kw):
        specs.append({"id": id_, "dataset": dataset, "method": method, "params": params or {},
                      "basin_n": basin, "t_max": t_max, **kw})

    for name in datasets2d:
        for method in ("dmp", "gp"):
            add(f"{name}/{method}", name, method)
        add(f"{name}/ours", name, "ours", heavy, figures=str(out / "gallery" / name), grid=True)
        if name in table2:
            add(f"{name}/paper", name, "paper", heavy)
    # Fig. 5: ablations on RShape
    add("ablation/no_Jt", "RShape", "ours", {**sweep, "use_trend": False}, grid=True)
    add("ablation/learned", "RShape", "ours", sweep, grid=True)
    add("ablation/no_Js", "RShape", "ours", {**sweep, "mu3": 0.0}, grid=True)
    add("ablation/no_tangential", "RShape", "ours", {**sweep, "tangential": "none"}, grid=True)
    add("ablation/mean_init", "RShape", "ours", {**sweep, "center_init": "mean"}, grid=True)
    demo = load_demo("RShape")

    c = area_centroid(demo.positions)
    diag = bounding_box_diagonal(demo.positions)
    for off in ((0.0,) if quick else (0.0, 0.1, 0.2, 0.3)):
        centre = (c + np.array([off * diag, 0.0])).tolist()
        add(f"ablation/fixed_{off:.1f}", "RShape", "ours",
            {**sweep, "learn_center": False, "center_init": centre}, grid=True)
    for sigma in ((0.0, 0.03) if quick else (0.0, 0.01, 0.02, 0.03, 0.05)):
        add(f"noise/{sigma:.2f}", "RShape", "ours", sweep, noise=sigma, grid=True)
    for mu1 in ((0.0, 0.3, 5.0) if quick else (0.0, 0.05, 0.1, 0.3, 0.8, 1.0, 2.0, 5.0, 10.0)):
        add(f"mu1/{mu1:g}", "RShape", "ours", {**sweep, "mu1": mu1})
    return specs, datasets2d, table2


def _mode_specs(quick, models):
    """``ours`` (defaults, ``random_state=0``) and the DMP on every 2-D dataset, without the basin grid."""
    datasets2d = ["RShape", "star2"] if quick else DATASETS_2D
    table2 = ["star2", "RShape"] if quick else TABLE2
    specs = []
    for name in datasets2d:
        specs.append({"id": f"{name}/dmp", "dataset": name, "method": "dmp", "basin_n": 0, "modes": True})
        ours = {"id": f"{name}/ours", "dataset": name, "method": "ours", "basin_n": 0, "modes": True,
                "models": None if models is None else str(models)}
        if quick:
            ours.pop("models")
            ours["params"] = {"epochs": 150}
        specs.append(ours)
    return specs, datasets2d, table2


def run(output="benchmarks/results/paper", quick=False, jobs=2, progress=True, modes=False, models=None):
    """Run every experiment and write ``REPORT.md``, ``results.json`` and figures.

    Parameters
    ----------
    output : path
        Folder for the report.
    quick : bool
        Small settings (150 epochs, two datasets, short sweeps): a smoke test.
    jobs : int
        Worker processes.
    modes : bool
        Only Table II and every 2-D dataset by replay mode (autonomous
        phase-aligned, synchronised from the first point, the floor, the
        DMP; :func:`~periodic_ds.benchmark._report.write_modes_report`), with
        ``PeriodicDS(random_state=0)`` defaults.
    models : path or None
        With ``modes``: a folder of fitted models to read, or to fill
        (:func:`~periodic_ds.benchmark._data.fitted_model`).

    Returns
    -------
    Path
        The report file.
    """
    from tqdm.auto import tqdm

    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    specs, datasets2d, table2 = _mode_specs(quick, models) if modes else _specs(quick, out)
    results = {}
    # heavy tasks first so that the pool stays busy
    order = sorted(specs, key=lambda s: s["method"] in ("dmp", "gp"))
    with ProcessPoolExecutor(max(1, jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        futures = {ex.submit(_task, s): s["id"] for s in order}
        from concurrent.futures import as_completed

        for fut in tqdm(as_completed(futures), total=len(futures), desc="benchmark", disable=not progress):
            results[futures[fut]] = fut.result()
    if modes:
        return write_modes_report(out, results, datasets2d, table2, models)
    return write_report(out, results, datasets2d, table2, quick)

