"""Paper Fig. 9c in 3-D: time-aligned SEA (and RMSE) of periodic-ds against a rhythmic DMP on "U" and "T".

Both methods are fitted on the same 3-D recording (approach removed, every
5th row, as the shared loader gives it) and rolled out from its first point
with its own step and number of samples (:func:`periodic_ds.evaluation.evaluate`).
SEA in 3-D is the area of the two triangles of each quadrilateral
(:func:`periodic_ds.metrics.swept_error_area`); the floor is the
recording's own best periodic replay (:func:`periodic_ds.metrics.periodic_floor`).
Writes ``OUT/REPORT.md`` and ``OUT/results.json``.

Usage::

    python benchmarks/fig9c.py -o benchmarks/results/fig9c [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

DATASETS = ["U_shape", "T_shape"]


def run(task):
    import torch

    from periodic_ds import PeriodicDS
    from periodic_ds.baselines import RhythmicDMP
    from periodic_ds.benchmark._data import load_demo
    from periodic_ds.evaluation import evaluate

    torch.set_num_threads(1)
    name, method, seed = task
    demo = load_demo(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model = RhythmicDMP().fit(demo) if method == "dmp" else PeriodicDS(random_state=seed).fit(demo)
    r = evaluate(model, demo.positions, demo.dt, basin_n=0)
    return {"dataset": name, "method": method, "seed": seed, "rmse": r["rmse"], "sea": r["sea"],
            "loop_mean_rel": r["loop_mean_rel"], "loop_worst_rel": r["loop_worst_rel"],
            "period_error": r["period_error"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/fig9c")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    from tqdm.auto import tqdm

    from periodic_ds.benchmark._data import load_demo
    from periodic_ds.io import write_json
    from periodic_ds.metrics import periodic_floor

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(n, "ours", s) for n in DATASETS for s in args.seeds] + [(n, "dmp", 0) for n in DATASETS]
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(tqdm(ex.map(run, tasks), total=len(tasks), desc="fig9c"))
    lines = ["# Paper Fig. 9c in 3-D: periodic-ds against a rhythmic DMP on \"U\" and \"T\"", "",
             "Time-aligned RMSE (m) and SEA (m², the two triangles of each quadrilateral) of a reproduction from the "
             "recording's first point with its own step and number of samples; `floor` = the recording's best "
             "strictly periodic replay (`periodic_ds.metrics.periodic_floor`). periodic-ds: `PeriodicDS()` "
             "defaults (periodic pair in the plane of largest spread, z tracked by eq. 16, medoid lap), one row per "
             "seed; DMP: `RhythmicDMP()` defaults, in all three coordinates. Loop distances: settled loop to the "
             f"recording, % of its diagonal. Command: `python benchmarks/fig9c.py -o {out}`.", "",
             "| dataset | method | seed | RMSE (m) | SEA (m²) | × floor SEA | loop mean | loop worst | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    floors = {}
    for name in DATASETS:
        demo = load_demo(name)
        f = periodic_floor(demo.positions, demo.dt)
        floors[name] = {k: v for k, v in f.items() if k != "replay"}
        lines.append(f"| {name} | floor | – | {f['rmse']:.4g} | {f['sea']:.4g} | 1 | – | – | – |")
        dmp = next(r for r in results if r["dataset"] == name and r["method"] == "dmp")
        for r in [x for x in results if x["dataset"] == name]:
            verdict = "–" if r["method"] == "dmp" else (
                "SEA better than the DMP" if r["sea"] < dmp["sea"] else "**SEA worse than the DMP**")
            lines.append(f"| {name} | {'rhythmic DMP' if r['method'] == 'dmp' else 'periodic-ds'} | "
                         f"{r['seed'] if r['method'] == 'ours' else '–'} | {r['rmse']:.4g} | {r['sea']:.4g} | "
                         f"{r['sea'] / f['sea']:.3f} | {100 * r['loop_mean_rel']:.2f}% | "
                         f"{100 * r['loop_worst_rel']:.2f}% | {verdict} |")
    (out / "REPORT.md").write_text("\n".join(lines) + "\n")
    write_json(out / "results.json", {"runs": results, "floor": floors})
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
