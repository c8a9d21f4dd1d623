"""verify's rollout step: the basin check at the old step (min(0.05 s, T/60)) against the checks' step.

Fits the default model of a dataset (or loads ``--model``), runs
``verify`` with the old step and with :func:`periodic_ds.metrics.check_dt`,
and for every basin start that fails at the old step integrates it at both
steps: the settled tails' distance to the demonstration (% of its
diagonal), and one figure of those tails.  Writes ``REPORT.md``,
``results.json`` and ``steps.png`` to ``-o``.

Usage::

    python benchmarks/verify_step.py -o benchmarks/results/verify_step [--dataset RShape] [--model m.safetensors]
"""

from __future__ import annotations

import argparse
import json
import os
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

from periodic_ds import PeriodicDS, datasets  # noqa: E402
from periodic_ds.geometry import point_to_curve_distance  # noqa: E402
from periodic_ds.metrics import bounding_box_diagonal, check_dt, rollout_horizon, tail  # noqa: E402
from periodic_ds.verify import verify  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("benchmarks/results/verify_step"))
    ap.add_argument("--dataset", default="RShape")
    ap.add_argument("--model", type=Path, default=None, help="a saved model (default: fit PeriodicDS(random_state=0))")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    demo_obj = datasets.load(args.dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS.load(args.model) if args.model else PeriodicDS(random_state=0).fit(demo_obj)
    if not args.model:
        model.save(args.out / "model.safetensors")  # for a rerun with --model
    system = model.system_
    period = system.period
    old_dt, new_dt = min(0.05, period / 60), check_dt(period)
    reports = {dt: verify(model, dt=dt) for dt in (old_dt, new_dt)}
    old = reports[old_dt]["basin_coverage"]
    failed = np.asarray(old.details["failed_starts"], float).reshape(-1, 2)
    demo = np.concatenate(system.demonstrations)
    diag = bounding_box_diagonal(demo)
    t_max = rollout_horizon(period)
    tails, rows = {}, []
    for dt in (old_dt, new_dt):
        if len(failed):
            paths = system.rollout(failed, t_max=t_max, dt=dt)
            tails[dt] = tail(paths, 0.2)
    for i, start in enumerate(failed):
        row = {"start": start.tolist()}
        for key, dt in (("old", old_dt), ("new", new_dt)):
            d = point_to_curve_distance(tails[dt][i], demo) / diag
            row.update({f"{key}_mean": float(d.mean()), f"{key}_worst": float(d.max())})
        rows.append(row)
    results = {"dataset": args.dataset, "period_s": period, "old_dt": old_dt, "new_dt": new_dt,
               "basin_tol_rel": old.details["tol"] / diag,
               "verdict": {f"{dt:.4g}": reports[dt].verdict for dt in (old_dt, new_dt)},
               "basin_coverage": {f"{dt:.4g}": reports[dt]["basin_coverage"].value for dt in (old_dt, new_dt)},
               "failed_starts": rows}
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    ax.plot(demo[:, 0], demo[:, 1], ".", color="0.6", ms=1.5, label="demonstration")
    for dt, style, label in ((old_dt, "-", f"settled tails, RK4 step {old_dt:.3g} s (old)"),
                             (new_dt, "-", f"settled tails, RK4 step {new_dt:.3g} s (check_dt)")):
        for i in range(len(failed)):
            ax.plot(tails[dt][i, :, 0], tails[dt][i, :, 1], style, lw=0.9,
                    color="tab:red" if dt == old_dt else "tab:blue", label=label if i == 0 else None)
    ax.plot(failed[:, 0], failed[:, 1], "ko", ms=4, label="basin starts that failed at the old step")
    ax.set_xlabel("x (data units)")
    ax.set_ylabel("y (data units)")
    ax.set_aspect("equal")
    ax.set_title(f"{args.dataset}: verify's basin rollouts at two RK4 steps")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.tight_layout()
    fig.savefig(args.out / "steps.png", dpi=110)
    plt.close(fig)

    lines = [f"# verify's rollout step on {args.dataset}", "",
             f"`python benchmarks/verify_step.py -o {args.out} --dataset {args.dataset}` "
             f"(default fit `PeriodicDS(random_state=0)` unless `--model`). Period {period:.3g} s; basin tolerance "
             f"{100 * results['basin_tol_rel']:.1f} % of the diagonal (mean; 3x for the worst).", "",
             "| RK4 step | basin coverage | verdict |", "|---|---|---|"]
    for dt, name in ((old_dt, "old: min(0.05 s, T/60)"), (new_dt, "check_dt: min(0.02 s, T/100)")):
        lines.append(f"| {dt:.4g} s ({name}) | {100 * reports[dt]['basin_coverage'].value:.0f} % | "
                     f"{reports[dt].verdict} |")
    lines += ["", "The starts that fail at the old step, settled tail (last 20 %) to the demonstration, "
              "% of its diagonal:", "", "| start | old step: mean / worst | check_dt: mean / worst |", "|---|---|---|"]
    for r in rows:
        lines.append(f"| ({r['start'][0]:.2f}, {r['start'][1]:.2f}) | {100 * r['old_mean']:.2f} / "
                     f"{100 * r['old_worst']:.2f} | {100 * r['new_mean']:.2f} / {100 * r['new_worst']:.2f} |")
    lines += ["", "![tails](steps.png)", ""]
    (args.out / "REPORT.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
