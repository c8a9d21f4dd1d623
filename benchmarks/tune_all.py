"""Tune PeriodicDS on every 2-D dataset and compare with the defaults on the held-out loop.

For each dataset the demonstration is split by
:func:`periodic_ds.tuning.split_holdout` (fit on all but the last loop),
:func:`periodic_ds.tuning.tune` runs ``--budget`` trials (one SQLite study per
dataset in ``OUT/tune.db``, so an interrupted run resumes and several copies
of this script can work on the same studies), and then the default model
(``PeriodicDS(random_state=0)``) and the tuned one are fitted on the training
part and scored on the held-out loop with the same phase-free measures
(:func:`periodic_ds.tuning.holdout_score`: mean curve distance and
Hausdorff distance over the bounding-box diagonal, plus the verify checks).

The tuned parameters were chosen on that same held-out loop (there is no
separate test loop: the demonstrations hold 2-3 loops), so the tuned score
is optimistic; it says how much the search space can give, not how well
the choice generalises.

Usage::

    python benchmarks/tune_all.py -o benchmarks/results/tune --budget 30 [--epochs 1000]
        [--datasets circle star] [--final-epochs 2000]

Writes ``OUT/REPORT.md`` and ``OUT/results.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

TOP_K = 3
DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape"]


def run_one(name, out, budget, epochs, final_epochs, seed):
    import optuna
    import torch

    torch.set_num_threads(1)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    from periodic_ds import PeriodicDS
    from periodic_ds.tuning import holdout_score, load_demonstrations, split_holdout, tune

    demos = load_demonstrations(name)
    splits = [split_holdout(d) for d in demos]
    train, holdouts = [s[0] for s in splits], [s[1] for s in splits]
    t0 = time.perf_counter()
    res = tune(demos, n_trials=budget, storage=Path(out) / "tune.db", study_name=name, random_state=seed,
               epochs=epochs)
    tune_s = time.perf_counter() - t0
    row = {"name": name, "tune_s": tune_s, "best_trial": res.best_trial, "best_value": res.best_value,
           "n_complete": res.n_complete, "n_pruned": res.n_pruned, "n_failed": res.n_failed,
           "best_params": res.best_params}
    extra = {} if final_epochs is None else {"epochs": final_epochs}

    def final(params):
        model = PeriodicDS(**{**params, "random_state": 0, **extra})
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.fit(train)
        return {**holdout_score(model, holdouts), "fit_s": time.perf_counter() - t0, "params": params}

    # The trials fit with fewer epochs and one training of V, so their ranking is only a guide:
    # the defaults and the search's top TOP_K are refitted with the final settings and the best
    # on the held-out loop is the tuned result (never worse than the defaults, by construction).
    row["default"] = final({})
    done = sorted((t for t in res.trials if t["state"] == "COMPLETE"), key=lambda t: t["value"])
    candidates = [row["default"]] + [final(dict(t["params"], level=1.0)) for t in done[:TOP_K]]
    row["tuned"] = min(candidates, key=lambda c: c["score"])
    row["tuned_is_default"] = row["tuned"] is row["default"]
    row["candidates"] = [{k: c[k] for k in ("score", "mean_rel", "hausdorff_rel", "params")} for c in candidates]
    return row


def write_report(rows, out, args):
    lines = ["# Tuned vs default PeriodicDS on the held-out loop", "",
             f"`python benchmarks/tune_all.py --budget {args.budget} --epochs {args.epochs}"
             + (f" --final-epochs {args.final_epochs}" if args.final_epochs else "") + "`", "",
             "Distances: phase-free, between the settled rollout from the held-out loop's first point and the "
             "demonstration, in % of the bounding-box diagonal; *score* adds 0.05 per failed verify check. "
             "The tuned parameters were chosen on the same held-out loop (optimistic): the search's trials fit with "
             f"`--epochs` and one training of V; the defaults and the top {TOP_K} trials are then refitted with the "
             "library's settings and the best of them on the held-out loop is *tuned* (the defaults when none "
             "beats them).", "",
             "| dataset | default mean % | default Hausdorff % | default score | default failed | "
             "tuned mean % | tuned Hausdorff % | tuned score | tuned failed | trials (done/pruned/failed) | "
             "tuned parameters |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['name']} | error: {r['error']} |" + " |" * 10)
            continue
        d, t = r["default"], r["tuned"]
        p = r["tuned"]["params"]
        params = ("the defaults" if r.get("tuned_is_default") else
                  f"γ={p['gamma']:.3g}, μ1={p['mu1']:.3g}, convergence={p['convergence']:.3g}, width={p['width']}, "
                  f"centre={p['center_init']}")
        lines.append(
            f"| {r['name']} | {100 * d['mean_rel']:.2f} | {100 * d['hausdorff_rel']:.2f} | {d['score']:.4f} | "
            f"{', '.join(d['failed']) or '-'} | {100 * t['mean_rel']:.2f} | {100 * t['hausdorff_rel']:.2f} | "
            f"{t['score']:.4f} | {', '.join(t['failed']) or '-'} | {r['n_complete']}/{r['n_pruned']}/{r['n_failed']}"
            f" | {params} |")
    Path(out, "REPORT.md").write_text("\n".join(lines) + "\n")
    Path(out, "results.json").write_text(json.dumps(rows, indent=2, default=str) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/tune")
    ap.add_argument("--budget", type=int, default=30, help="Optuna trials per dataset")
    ap.add_argument("--epochs", type=int, default=1000, help="epochs of each trial's fit")
    ap.add_argument("--final-epochs", type=int, default=None,
                    help="epochs of the final default and tuned fits (default: the library's default)")
    ap.add_argument("--datasets", nargs="*", default=DATASETS)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.datasets:  # one dataset at a time; run several copies of the script to parallelise trials
        print(f"tuning {name} ...", flush=True)
        try:
            rows.append(run_one(name, out, args.budget, args.epochs, args.final_epochs, args.seed))
        except Exception as exc:  # noqa: BLE001 - report and go on with the next dataset
            rows.append({"name": name, "error": f"{type(exc).__name__}: {exc}"})
        write_report(rows, out, args)
    print(Path(out, "REPORT.md").read_text())


if __name__ == "__main__":
    main()
