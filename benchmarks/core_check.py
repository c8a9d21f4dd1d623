"""Core acceptance check on every 2-D dataset: settled loops, coverage, stall and period.

Fits ``PeriodicDS`` with default settings on each planar dataset, rolls out
from the demonstration's first point and from 24 starts spread over a box 1.5x the
demonstration's extent (8 on its border, a 4x4 grid inside), and reports per dataset: the settled loop's mean and
worst distance to the demonstration, how well it covers the demonstration,
the smallest windowed speed, the final ``|V − c|``, and whether ``V`` followed
eq. 15.  Writes ``REPORT.md``, ``results.json`` and figures per dataset.

Usage::

    python benchmarks/core_check.py -o benchmarks/results/core [--datasets RShape SShape] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

from periodic_ds.evaluation import CORE_LIMITS  # noqa: E402 - after the backend is set

DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape"]
#: the core limits, by the names of ``reproduce``'s summary (one copy: ``periodic_ds.evaluation.CORE_LIMITS``)
LIMITS = {"mean": CORE_LIMITS["loop_mean_rel"], "worst": CORE_LIMITS["loop_worst_rel"],
          "coverage_mean": CORE_LIMITS["loop_coverage_mean_rel"],
          "coverage_worst": CORE_LIMITS["loop_coverage_worst_rel"]}


def run_one(name, out, params):
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from periodic_ds import PeriodicDS, datasets
    from periodic_ds.evaluation import reproduce
    from periodic_ds.plotting import write_figures

    demo = datasets.load(name)
    t0 = time.perf_counter()
    model = PeriodicDS(**params).fit(demo)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary, t, paths, energies = reproduce(model, t_max=30.0, dt=0.02)
    roll_s = time.perf_counter() - t0
    # eq. 15 where the correction is feasible: compare V with its prediction after 1 s
    feas = model.feasible(paths)
    k = int(round(1.0 / 0.02))
    pred = model.level_ + np.exp(-model.system_.rate / model.level_ * t[k]) * (energies[:, 0] - model.level_)
    ok = feas[:, : k + 1].all(axis=1)
    eq15 = float(np.max(np.abs(energies[ok, k] - pred[ok]) / np.abs(energies[ok, 0] - model.level_ + 1e-12))) \
        if ok.any() else None
    write_figures(model, Path(out) / name, t, paths, energies, name=name)
    model.save(Path(out) / name / "model.safetensors")
    w = summary["worst_over_starts"]
    passed = all(w[key] <= lim for key, lim in LIMITS.items()) and w["min_speed"] > 0.3
    return {"name": name, "n_points": int(sum(len(p) for p in model.demonstrations_)), "fit_s": fit_s,
            "rollout_s": roll_s, "passed": passed, "eq15_rel_error_1s": eq15,
            "n_feasible_from_start": int(ok.sum()), "n_starts": len(paths),
            "training": model.training_, **{f"worst_{k}": v for k, v in w.items()}, "summary": summary}


def _ratio(r):
    rng = r["worst_period_ratio_range"]
    return "n/a" if rng is None else f"{rng[0]:.2f}-{rng[1]:.2f}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/core")
    ap.add_argument("--datasets", nargs="*", default=DATASETS)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=None, help="default: the estimator's (each energy's own budget)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper", action="store_true", help="the paper's loss and system (no J_s, no floor)")
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    params = dict(epochs=args.epochs, random_state=args.seed)
    if args.paper:
        params.update(mu3=0.0, tangential="none", n_init=1)
    with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(ex.map(run_one, args.datasets, [out] * len(args.datasets), [params] * len(args.datasets)))
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    lines = [
        "# Core check: settled loops on every 2-D dataset", "",
        f"Settings: `PeriodicDS({', '.join(f'{k}={v!r}' for k, v in params.items())})`, rollouts of 30 s at "
        "dt = 0.02 (RK4) from the demonstration's first point and 24 starts over a box 1.5x its extent "
        "(8 on the border, 4x4 inside). "
        "Distances are relative to the demonstration's bounding-box diagonal, worst over the 25 starts; "
        "`loop` = settled loop to demonstration, `cover` = demonstration to settled loop; "
        "`min speed` = smallest windowed speed on the settled loop / demonstrated median speed; "
        "`period ratio` = settled period / demonstrated period (range over starts). "
        "Limits: mean 2%, worst 6%, no stall.", "",
        "| dataset | points | loop mean | loop worst | cover mean | cover worst | min speed | final abs(V-c)/c "
        "| period ratio | restarts | fit (s) | pass |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['name']} | {r['n_points']} | {100 * r['worst_mean']:.2f}% | {100 * r['worst_worst']:.2f}% | "
            f"{100 * r['worst_coverage_mean']:.2f}% | {100 * r['worst_coverage_worst']:.2f}% | "
            f"{r['worst_min_speed']:.2f} | {r['worst_final_level_error']:.2g} | {_ratio(r)} | "
            f"{r['training'].get('attempts', 1)} | "
            f"{r['fit_s']:.0f} | {'yes' if r['passed'] else '**no**'} |")
    lines += ["", "Figures per dataset (`<dataset>/energy.png`, `vector_field.png`, `energy_time.png`) are written by "
              "this command and not committed.", ""]
    (out / "REPORT.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
