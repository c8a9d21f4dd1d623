"""Paper Fig. 9c in 3-D: SEA (and RMSE) of periodic-ds against a rhythmic DMP on "U" and "T", by replay mode.

Both methods are fitted on the same 3-D recording (approach removed, every
5th row, as the shared loader gives it) and rolled out from its first point
with its own step and number of samples (:func:`periodic_ds.evaluation.evaluate`):
time-aligned, phase-aligned (autonomous replay at its best constant phase)
and, for periodic-ds, synchronised to the recording's own clock.
SEA in 3-D is the area of the two triangles of each quadrilateral
(:func:`periodic_ds.metrics.swept_error_area`); the floor is the
recording's own best periodic replay (:func:`periodic_ds.metrics.periodic_floor`).
Writes ``OUT/REPORT.md`` and ``OUT/results.json``.

Usage::

    python benchmarks/fig9c.py -o benchmarks/results/fig9c [--seeds 0 1 2] [--models benchmarks/results/models]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

DATASETS = ["U_shape", "T_shape"]


def run(task):
    import torch

    from periodic_ds.baselines import RhythmicDMP
    from periodic_ds.benchmark._data import fitted_model, load_demo
    from periodic_ds.evaluation import evaluate

    torch.set_num_threads(1)
    name, method, seed, models = task
    demo = load_demo(name)
    model = RhythmicDMP().fit(demo) if method == "dmp" else fitted_model(name, models, seed)[0]
    r = evaluate(model, demo.positions, demo.dt, basin_n=0)
    keys = ("rmse", "sea", "rmse_phase", "sea_phase", "phase_shift", "rmse_sync", "sea_sync", "loop_mean_rel",
            "loop_worst_rel", "period_error")
    return {"dataset": name, "method": method, "seed": seed, **{k: r[k] for k in keys if k in r}}


def _cell(value, floor):
    """``value (value/floor ×)``, or ``–`` for a missing value."""
    return "–" if value is None else f"{value:.4g} ({value / floor:.3f}×)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/fig9c")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--models", default=None, help="folder of fitted models to read or fill "
                    "(periodic_ds.benchmark._data.fitted_model)")
    args = ap.parse_args(argv)
    import numpy as np
    from tqdm.auto import tqdm

    from periodic_ds.benchmark._data import load_demo
    from periodic_ds.io import write_json
    from periodic_ds.metrics import periodic_floor

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    tasks = ([(n, "ours", s, args.models) for n in DATASETS for s in args.seeds]
             + [(n, "dmp", 0, None) for n in DATASETS])
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(tqdm(ex.map(run, tasks), total=len(tasks), desc="fig9c"))
    models = f" --models {args.models}" if args.models else ""
    lines = ["# Paper Fig. 9c in 3-D: periodic-ds against a rhythmic DMP on \"U\" and \"T\", by replay mode", "",
             "RMSE (m) and SEA (m², the two triangles of each quadrilateral) of a reproduction from the recording's "
             "first point with its own step and number of samples, in three modes: **time-aligned** (the paper's "
             "Fig. 9c), **phase-aligned** (the same rollout at its own best constant time shift within 1.1 periods, "
             "`periodic_ds.metrics.phase_aligned`, SEA at the RMSE's shift: how autonomous replay is judged) and "
             "**synchronised** (periodic-ds only: `rollout(x0, phase_reference=model.demonstration_clock)`, "
             "time-aligned; a DMP's time-aligned replay is already in step with its clock). `(…×)`: the ratio to "
             "the floor, the recording's best strictly periodic replay (`periodic_ds.metrics.periodic_floor`). "
             "periodic-ds: `PeriodicDS(random_state=seed)` defaults (periodic pair in the plane of largest spread, "
             "z tracked by eq. 16, medoid lap), one row per seed; DMP: `RhythmicDMP()` defaults, in all three "
             "coordinates. Loop distances: settled loop to the recording, % of its diagonal. Verdicts: SEA "
             "phase-aligned against the DMP's phase-aligned, SEA synchronised against the DMP's time-aligned. "
             f"Command: `python benchmarks/fig9c.py -o {out}{models}`.", "",
             "| dataset | method | seed | time-aligned RMSE (m) | SEA (m²) | phase-aligned RMSE | SEA | "
             "synchronised RMSE | SEA | loop mean | loop worst | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    floors, tally = {}, {"n": 0, "phase": 0, "sync": 0}
    for name in DATASETS:
        demo = load_demo(name)
        f = periodic_floor(demo.positions, demo.dt)
        floors[name] = {k: v for k, v in f.items() if k != "replay"}
        fr, fs = f["rmse"], f["sea"]
        lines.append(f"| {name} | floor | – | {fr:.4g} | {fs:.4g} | – | – | – | – | – | – | – |")
        dmp = next(r for r in results if r["dataset"] == name and r["method"] == "dmp")
        for r in [x for x in results if x["dataset"] == name]:
            if r["method"] == "dmp":
                verdict = "–"
            else:
                phase_ok, sync_ok = r["sea_phase"] <= dmp["sea_phase"], r.get("sea_sync", np.inf) <= dmp["sea"]
                tally["n"] += 1
                tally["phase"] += phase_ok
                tally["sync"] += sync_ok
                verdict = (f"phase-aligned SEA {'no worse' if phase_ok else '**worse**'}, synchronised SEA "
                           f"{'no worse' if sync_ok else '**worse**'}")
            lines.append(f"| {name} | {'rhythmic DMP' if r['method'] == 'dmp' else 'periodic-ds'} | "
                         f"{r['seed'] if r['method'] == 'ours' else '–'} | {_cell(r['rmse'], fr)} | "
                         f"{_cell(r['sea'], fs)} | {_cell(r['rmse_phase'], fr)} | {_cell(r['sea_phase'], fs)} | "
                         f"{_cell(r.get('rmse_sync'), fr)} | {_cell(r.get('sea_sync'), fs)} | "
                         f"{100 * r['loop_mean_rel']:.2f}% | {100 * r['loop_worst_rel']:.2f}% | {verdict} |")
    lines += ["", f"Of {tally['n']} periodic-ds fits (datasets × seeds): phase-aligned SEA no worse than the DMP's "
              f"phase-aligned on {tally['phase']}, synchronised SEA no worse than the DMP's on {tally['sync']}."]
    for name in DATASETS:
        ours = {(r["rmse"], r["sea"], r.get("rmse_sync")) for r in results if r["dataset"] == name
                and r["method"] == "ours"}
        if len(args.seeds) > 1 and len(ours) == 1:
            lines += ["", f"On {name} every seed gives the same figures: the default fit does not depend on "
                      "`random_state` there."]
    (out / "REPORT.md").write_text("\n".join(lines) + "\n")
    write_json(out / "results.json", {"runs": results, "floor": floors})
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
