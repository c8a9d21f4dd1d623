"""Perturbation benchmark: a blocked robot and pushes in mid-lap, periodic-ds against a rhythmic DMP.

For each dataset, fits ``PeriodicDS()`` (defaults) and ``RhythmicDMP()`` on
the same demonstration, runs every scenario of
:data:`periodic_ds.benchmark._perturb.SCENARIOS` from the demonstration's
first point (perturbation at 1.5 demonstrated periods, step 0.01 s) and
measures the recovery (:func:`periodic_ds.benchmark._perturb.recovery`).
Writes ``OUT/REPORT.md``, ``OUT/results.json`` and one figure per dataset.

Usage::

    python benchmarks/perturbation.py -o benchmarks/results/perturb [--datasets star2 RShape SShape] [--jobs 2]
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

import numpy as np  # noqa: E402

DATASETS = ["star2", "RShape", "SShape", "OShape", "circle", "star", "Z_shape", "J_shape"]
DT = 0.01
TOL = 0.02
FIGURES = 3  # the report shows the first three datasets' figures


def run_dataset(name):
    import torch

    from periodic_ds import PeriodicDS
    from periodic_ds.baselines import RhythmicDMP
    from periodic_ds.benchmark._data import load_demo
    from periodic_ds.benchmark._perturb import SCENARIOS, recovery, reference_lap, simulate_dmp, simulate_system
    from periodic_ds.datasets import estimate_period_seconds
    from periodic_ds.metrics import bounding_box_diagonal

    torch.set_num_threads(1)
    demo = load_demo(name)
    x = demo.positions
    diag = bounding_box_diagonal(x)
    lap = reference_lap(x)
    period = float(estimate_period_seconds(x, demo.dt))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        system = PeriodicDS(random_state=0).fit(demo).system_
    fit_s = time.perf_counter() - t0
    dmp = RhythmicDMP().fit(demo)
    out = {"dataset": name, "diagonal": diag, "period": period, "fit_s": fit_s, "scenarios": {}}
    t_p, t_after = 1.5 * period, 2.0 * period
    methods = (("ours", simulate_system, system), ("dmp", simulate_dmp, dmp))
    own = {}
    for method, sim, model in methods:  # each method's own settled loop, unperturbed
        _, path, _, _ = sim(model, x[0], t_p=t_p, kind="hold", size=0.0, diag=diag, lap=lap, t_after=t_after, dt=DT)
        own[method] = path[-int(round(period / DT)) - 1:]
    for label, kind, size in SCENARIOS:
        rows = {}
        for method, sim, model in methods:
            t, path, p, r = sim(model, x[0], t_p=t_p, kind=kind, size=size, diag=diag, lap=lap, t_after=t_after,
                                dt=DT)
            m = recovery(path, p, r, x, own[method], DT, tol=TOL)
            rows[method] = {**m, "path": path, "perturbed": p, "release": r}
        out["scenarios"][label] = rows
    out["demo"] = x
    out["lap"] = lap
    return out


def _fmt_time(v):
    return "never" if not np.isfinite(v) else f"{v:.2f}"


def write_report(out, results):
    lines = ["# Perturbations in mid-lap: periodic-ds against a rhythmic DMP", "",
             "Each run starts on the demonstration's first point; at 1.5 demonstrated periods (mid-lap, after "
             "one settled lap) the robot is held still for 1 s, or pushed by 5 % or 15 % of the demonstration's "
             "bounding-box diagonal along the outward normal or forward along the tangent of the demonstrated "
             "path. `return` = seconds after the release until the state is within 2 % of the diagonal of the "
             "method's own unperturbed loop for good (so that a method's accuracy on the loop does not count as a "
             "slow recovery); `max dist` = largest distance from the demonstrated path until then (% of the "
             "diagonal); `skipped` = share of the loop's length ahead of the perturbation that the state did not "
             "come within 2 % of before it returned. periodic-ds: `PeriodicDS()` defaults; DMP: `RhythmicDMP()` "
             "defaults (its clock runs on while the robot is held; a push keeps its phase). Step 0.01 s, "
             f"reference path: the demonstration's first whole lap. Command: `python benchmarks/perturbation.py -o "
             f"{out}`.", ""]
    header = ["dataset", "scenario", "return ours (s)", "return DMP (s)", "max dist ours", "max dist DMP",
              "skipped ours", "skipped DMP", "verdict"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    summary = {"ours": 0, "dmp": 0, "tie": 0}
    for res in results:
        for label, rows in res["scenarios"].items():
            o, d = rows["ours"], rows["dmp"]
            # better: returns sooner (never counts as infinitely late) with no larger detour, or a smaller detour
            score_o = (o["max_distance"], o["return_time"], o["skipped"])
            score_d = (d["max_distance"], d["return_time"], d["skipped"])
            wins = sum(a < b - 1e-9 for a, b in zip(score_o, score_d))
            losses = sum(b < a - 1e-9 for a, b in zip(score_o, score_d))
            verdict = "ours better" if wins > losses else ("DMP better" if losses > wins else "even")
            summary["ours" if wins > losses else ("dmp" if losses > wins else "tie")] += 1
            lines.append(f"| {res['dataset']} | {label} | {_fmt_time(o['return_time'])} | "
                         f"{_fmt_time(d['return_time'])} | {100 * o['max_distance']:.1f}% | "
                         f"{100 * d['max_distance']:.1f}% | {100 * o['skipped']:.1f}% | {100 * d['skipped']:.1f}% | "
                         f"{verdict} |")
    lines += ["", f"Verdict (more of the three measures better): periodic-ds better in {summary['ours']} runs, the "
              f"DMP in {summary['dmp']}, even in {summary['tie']}.", ""]
    for res in results[:FIGURES]:
        lines += [f"![{res['dataset']}]({res['dataset']}.png)", ""]
    (out / "REPORT.md").write_text("\n".join(lines))


def draw(out, res):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    labels = list(res["scenarios"])
    fig = Figure(figsize=(3.2 * len(labels), 6.6))
    axs = fig.subplots(2, len(labels), squeeze=False)
    demo = res["demo"]
    for col, label in enumerate(labels):
        for row, (method, name, color) in enumerate((("ours", "periodic-ds", "tab:blue"),
                                                     ("dmp", "rhythmic DMP", "tab:orange"))):
            ax = axs[row, col]
            r = res["scenarios"][label][method]
            path, p, rel = r["path"], r["perturbed"], r["release"]
            ret = r["return_index"] if r["return_index"] is not None else len(path) - 1
            stop = min(len(path), ret + int(1.0 / DT))
            ax.plot(demo[:, 0], demo[:, 1], color="0.75", lw=3, label="demonstration")
            pre = p - 1 if rel == p else p  # a push replaces the state at its instant
            ax.plot(path[:pre + 1, 0], path[:pre + 1, 1], color=color, lw=0.8, alpha=0.4, label="before")
            ax.plot(path[rel:stop, 0], path[rel:stop, 1], color=color, lw=1.6, label="after release (+1 s)")
            ax.plot(*path[pre], "kx", ms=8, label="perturbed here")
            ax.plot(*path[rel], "o", mfc="none", mec="k", ms=7, label="released here")
            ax.set_aspect("equal")
            ax.set_title(f"{name}: {label}\nreturn {_fmt_time(r['return_time'])} s, max "
                         f"{100 * r['max_distance']:.1f}%, skipped {100 * r['skipped']:.1f}%", fontsize=8)
            ax.set_xlabel("x (data units)", fontsize=8)
            ax.set_ylabel("y (data units)", fontsize=8)
            ax.tick_params(labelsize=7)
    axs[0, 0].legend(fontsize=6, loc="best")
    fig.suptitle(f"{res['dataset']}: perturbations at 1.5 periods (top: periodic-ds, bottom: rhythmic DMP)")
    fig.tight_layout()
    fig.savefig(out / f"{res['dataset']}.png", dpi=90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/perturb")
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    from tqdm.auto import tqdm

    from periodic_ds.io import write_json

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(tqdm(ex.map(run_dataset, args.datasets), total=len(args.datasets), desc="perturbation"))
    for res in results[:FIGURES]:
        draw(out, res)
    write_report(out, results)
    slim = [{**{k: v for k, v in r.items() if k not in ("demo", "lap", "scenarios")},
             "scenarios": {lab: {m: {k: v for k, v in row.items() if k != "path"} for m, row in rows.items()}
                           for lab, rows in r["scenarios"].items()}} for r in results]
    write_json(out / "results.json", slim)
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
