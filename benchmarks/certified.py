"""The paper's energy against the flow energy on every 2-D dataset: verify's verdicts, fit time, trainings.

For each dataset and each ``energy`` ("neum", the paper's; "flow", a radial
energy behind a learned diffeomorphism), fits ``PeriodicDS(energy_type=...)``
with every other setting at its default, runs
:func:`periodic_ds.verify.verify` on it, and records the warnings the fit
raised, its time as a multiple of one training of ``V`` in the same fit,
the number of trainings and the settled loop's distances.  Writes
``OUT/REPORT.md`` and ``OUT/results.json``.

Usage::

    python benchmarks/certified.py -o benchmarks/results/certified [--datasets RShape SShape] [--jobs 1] [--unseen]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape"]


UNSEEN = ["unseen:rose", "unseen:bean", "unseen:banana", "unseen:crescent"]


def bent_band(name: str, bend: float, n_per_loop: int = 200, n_loops: int = 3, dt: float = 0.02, seed: int = 0):
    """A rounded band 4 × 0.9 bent along an arc of ``bend`` radians: star-shaped when bent a little, not when bent far.

    Traced ``n_loops`` times, the speed varying by ±30 % along the lap, with Gaussian noise of 0.2 % of its size.
    """
    import numpy as np

    from periodic_ds.datasets import Demonstration

    t = np.linspace(0, 2 * np.pi, 20001)
    c, s = np.cos(t), np.sin(t)
    x, y = 2.0 * np.sign(c) * np.abs(c) ** 0.5, 0.45 * np.sign(s) * np.abs(s) ** 0.5  # a superellipse
    r = 4.0 / bend
    dense = np.c_[(r + y) * np.sin(x / r), (r + y) * np.cos(x / r)]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    tau = np.arange(n_loops * n_per_loop) / n_per_loop  # laps
    along = arc[-1] * ((tau % 1) + 0.3 / (2 * np.pi) * np.sin(2 * np.pi * tau))  # speed ∝ 1 + 0.3 cos(2π τ)
    pos = np.c_[np.interp(along % arc[-1], arc, dense[:, 0]), np.interp(along % arc[-1], arc, dense[:, 1])]
    pos = pos + np.random.default_rng(seed).normal(scale=0.002 * np.ptp(pos, axis=0).max(), size=pos.shape)
    return Demonstration(pos, dt=dt, name=name)


def make_demo(name: str):
    """A dataset of the shared folder, or a closed shape no default was tuned on (``unseen:<kind>``)."""
    from periodic_ds import datasets
    from periodic_ds.benchmark._data import load_demo

    if not name.startswith("unseen:"):
        return load_demo(name)
    kind = name.split(":", 1)[1]
    if kind in ("rose", "bean"):
        return datasets.synthetic(kind, random_state=0)
    return bent_band(kind, {"banana": 1.5, "crescent": 3.6}[kind])


def run(task):
    import torch

    from periodic_ds import PeriodicDS
    from periodic_ds.evaluation import evaluate
    from periodic_ds.verify import verify

    torch.set_num_threads(1)
    name, energy = task
    demo = make_demo(name)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = PeriodicDS(energy_type=energy, random_state=0).fit(demo)
    fit_s = time.perf_counter() - t0
    rep = verify(model)
    crit = rep["critical_points"]
    r = evaluate(model, demo.positions, demo.dt, basin_n=0)
    kept = int(model.training_["kept_attempt"])
    one = float(model.fit_times_["energy_s"][kept])  # one training of the energy that was kept
    return {"dataset": name, "energy": energy, "fit_s": fit_s, "one_training_s": one,
            "fit_over_training": fit_s / one, "trainings": int(model.training_["attempts"]),
            "attempt_energies": list(model.training_["attempt_energies"]), "kept": kept,
            "attempt_scores": [float(s) for s in model.training_["attempt_scores"]],
            "training_s": [float(v) for v in model.fit_times_["energy_s"]],
            "passed": bool(rep.passed), "failed_checks": [c.name for c in rep.checks if not c.passed],
            "critical_points": crit.message, "warnings": sorted({str(w.message)[:160] for w in caught}),
            "loop_mean": r["loop_mean_rel"], "loop_worst": r["loop_worst_rel"],
            "cover_worst": r["loop_coverage_worst_rel"], "rmse": r["rmse"], "sea": r["sea"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/certified")
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--jobs", type=int, default=1,
                    help="fits at once (each default fit already runs its restarts on two cores)")
    ap.add_argument("--energies", nargs="+", default=["auto", "flow", "neum"], choices=["auto", "flow", "neum"])
    ap.add_argument("--unseen", action="store_true",
                    help="also closed shapes no default was tuned on: " + ", ".join(UNSEEN))
    args = ap.parse_args(argv)
    args.datasets = list(args.datasets) + (UNSEEN if args.unseen else [])
    from tqdm.auto import tqdm

    from periodic_ds.io import atomic_write, write_json

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(n, e) for e in args.energies for n in args.datasets]
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(tqdm(ex.map(run, tasks), total=len(tasks), desc="certified"))
    lines = ["# The paper's energy against the flow energy: verify on every 2-D dataset", "",
             "`PeriodicDS(energy_type=..., random_state=0)`, every other setting at its default; `verify(model)` with "
             "its default (strict) limits (`auto`, the default: the flow first, the paper's energy next, "
             "alternating; the first candidate that passes both validations is kept). `trainings`: the energy of "
             "each training run, `*` the kept one. `fit / training` = the fit's wall time over one training of "
             "the kept energy, in the same fit. Loop distances: settled loop to the demonstration, % of its "
             "diagonal. Command: "
             f"`python benchmarks/certified.py -o {out}`."
             + (" `unseen:*`: closed shapes no default was tuned on, made by the script (`--unseen`): "
                "`datasets.synthetic` rose and bean, and a rounded 4 × 0.9 band bent along an arc of 1.5 rad "
                "(banana) or 3.6 rad (crescent, bent past a half ring), traced three "
                "times with the speed varying ±30 % along the lap." if any(n in UNSEEN for n in args.datasets)
                else ""), "",
             "| dataset | energy | verify | failed checks | critical points | trainings | fit (s) | fit / training "
             "| loop mean | loop worst | cover worst | RMSE | warnings |", "|" + "---|" * 13]
    for name in args.datasets:
        for r in [x for x in results if x["dataset"] == name]:
            runs = " ".join(e + ("*" if i == r["kept"] else "")
                            for i, e in enumerate(r["attempt_energies"]))
            lines.append(f"| {name} | {r['energy']} | {'pass' if r['passed'] else '**fail**'} | "
                         f"{', '.join(r['failed_checks']) or '–'} | {r['critical_points'][:90]} | {runs} | "
                         f"{r['fit_s']:.1f} | {r['fit_over_training']:.2f} | {100 * r['loop_mean']:.2f}% | "
                         f"{100 * r['loop_worst']:.2f}% | {100 * r['cover_worst']:.2f}% | {r['rmse']:.4g} | "
                         f"{len(r['warnings'])} |")
    for e in args.energies:
        rs = [r for r in results if r["energy"] == e]
        lines += ["", f"- `{e}`: verify passes on {sum(r['passed'] for r in rs)} of {len(rs)}; no warning on "
                  f"{sum(not r['warnings'] for r in rs)}; fit within 1.5 trainings on "
                  f"{sum(r['fit_over_training'] <= 1.5 for r in rs)}."]
    lines += ["", "Warnings raised by the fits:", ""]
    lines += [f"- {r['dataset']} ({r['energy']}): {w}" for r in results for w in r["warnings"]] or ["- none"]
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    write_json(out / "results.json", results)
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
