"""The flow energy's stopping rule, per dataset: steps, time and fit against the whole budget.

For each dataset, fits ``PeriodicDS(energy_type="flow", n_init=1, random_state=0)`` twice: with the default
stopping rule (``flow_tol=0.01``: a stage ends when its loss fell by less than 1 % over 100 steps, then the last
stage anneals once; docs/design.md, section 2.17) and with the whole budget of 3000 steps (``flow_tol=None``).
For each it reports the training steps, the training's seconds (as a fraction of the other's), the curve loss's
RMSE (normalised units) and the fit's rollout check of the settled loop (mean and worst distance to the
demonstration, and the coverage, % of the diagonal; the fit's limits 1.5 %, 5 %, 5 %).

Usage::

    python benchmarks/flow_training.py -o benchmarks/results/flow_training [--datasets RShape SShape] [--jobs 2]
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

from periodic_ds.benchmark._report import dataset_arguments, map_datasets, write_outputs  # noqa: E402

DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape", "U_shape", "T_shape", "unseen:rose", "unseen:bean", "unseen:banana",
            "unseen:crescent"]


def run(name):
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from certified import make_demo

    from periodic_ds import PeriodicDS
    from periodic_ds.fit import rollout_check

    torch.set_num_threads(1)
    demo = make_demo(name)
    out = {"dataset": name}
    for label, tol in (("rule", 0.01), ("budget", None)):
        t0, c0 = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = PeriodicDS(energy_type="flow", n_init=1, random_state=0, flow_tol=tol).fit(demo)
        fit_s, fit_cpu = time.perf_counter() - t0, time.process_time() - c0
        check = rollout_check(model.system_)
        t = model.training_
        out[label] = {"steps": int(t["epochs_run"]), "free_from": t["free_from"], "train_s": float(model.fit_times_[
            "energy_s"][0]), "fit_s": fit_s, "fit_cpu_s": fit_cpu, "curve_rmse": float(t["curve_rmse"]),
            "shape_rmse": float(t.get("shape_rmse", 0.0)), "loop_mean": check["check_mean"],
            "loop_worst": check["check_worst"], "coverage": check["check_coverage"], "passed": check["passed"]}
    return out


def report(rows, command):
    lines = ["# The flow's stopping rule against its whole budget", "",
             f"Command: `{command}`.  One flow training per fit (`PeriodicDS(energy_type=\"flow\", n_init=1, "
             "random_state=0)`), with the default rule (`flow_tol=0.01`) and with the whole budget of 3000 steps "
             "(`flow_tol=None`).  `CPU` is the whole fit's processor time under the rule as a fraction of the "
             "whole budget's (processor time, so that other jobs on the machine do not count); the loop figures "
             "are the fit's rollout check of the settled loop (% of the diagonal; the fit's limits: mean 1.5, "
             "worst 5, coverage 5).", "",
             "| dataset | steps: rule / budget | CPU | curve RMSE: rule / budget | loop mean | loop worst | "
             "coverage | rollout check |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["rule"], r["budget"]
        lines.append(
            f"| {r['dataset']} | {a['steps']} / {b['steps']} | {a['fit_cpu_s'] / b['fit_cpu_s']:.2f} | "
            f"{a['curve_rmse']:.4f} / {b['curve_rmse']:.4f} | {100 * a['loop_mean']:.2f} / {100 * b['loop_mean']:.2f} "
            f"| {100 * a['loop_worst']:.2f} / {100 * b['loop_worst']:.2f} | {100 * a['coverage']:.2f} / "
            f"{100 * b['coverage']:.2f} | {'pass' if a['passed'] else 'FAIL'} / {'pass' if b['passed'] else 'FAIL'} |")
    steps = [r["rule"]["steps"] for r in rows]
    frac = [r["rule"]["fit_cpu_s"] / r["budget"]["fit_cpu_s"] for r in rows]
    lines += ["", f"The rule ran {min(steps)}–{max(steps)} steps (median {sorted(steps)[len(steps) // 2]}), "
              f"{min(frac):.2f}–{max(frac):.2f} of the whole budget's processor time; the rollout check passes on "
              f"{sum(r['rule']['passed'] for r in rows)} of {len(rows)} under the rule and "
              f"{sum(r['budget']['passed'] for r in rows)} with the whole budget.", ""]
    return "\n".join(lines)


def main(argv=None):
    args = dataset_arguments(__doc__, "benchmarks/results/flow_training", DATASETS, argv)
    rows = map_datasets(run, args.datasets, args.jobs)
    for r in rows:
        print(f"{r['dataset']:16s} steps {r['rule']['steps']:5d} / {r['budget']['steps']:5d}  curve "
              f"{r['rule']['curve_rmse']:.4f} / {r['budget']['curve_rmse']:.4f}  worst "
              f"{100 * r['rule']['loop_worst']:.2f}% / {100 * r['budget']['loop_worst']:.2f}%", flush=True)
    command = "python benchmarks/flow_training.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write_outputs(args.output, rows, report(rows, command.strip()))


if __name__ == "__main__":
    main()
