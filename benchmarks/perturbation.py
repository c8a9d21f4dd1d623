"""Perturbation benchmark: a blocked robot and pushes in mid-lap, periodic-ds against a rhythmic DMP.

For each dataset, fits ``PeriodicDS()`` (defaults) and ``RhythmicDMP()`` on
the same demonstration, runs every scenario of
:data:`periodic_ds.benchmark._perturb.SCENARIOS` from the demonstration's
first point (perturbation at 1.5 demonstrated periods, step 0.01 s) and
measures the recovery (:func:`periodic_ds.benchmark._perturb.recovery`).
periodic-ds runs twice: autonomous, and synchronised to the demonstration's
own clock (``phase_reference=model.demonstration_clock``, which runs on
through a hold as the DMP's clock does).  Writes ``OUT/REPORT.md``,
``OUT/results.json``, one figure of paths per dataset and ``phase_error.png``
(the phase against the demonstration's clock after a hold and a push).

Usage::

    python benchmarks/perturbation.py -o benchmarks/results/perturb [--datasets star2 RShape SShape] [--jobs 2] \
        [--models benchmarks/results/models]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

DATASETS = ["star2", "RShape", "SShape", "OShape", "circle", "star", "Z_shape", "J_shape"]
DT = 0.01
TOL = 0.02
FIGURES = 3  # the report shows the first three datasets' figures
#: the scenarios of the phase-error figure
PHASE_FIGURE = ("hold 1 s", "normal 15%")
#: the methods, in the tables' order: key, label, colour
METHODS = (("ours", "periodic-ds autonomous", "tab:blue"), ("sync", "periodic-ds synchronised", "tab:green"),
           ("dmp", "rhythmic DMP", "tab:orange"))


def run_dataset(name, models=None):
    import torch

    from periodic_ds.baselines import RhythmicDMP
    from periodic_ds.benchmark._data import fitted_model, load_demo
    from periodic_ds.benchmark._perturb import (
        SCENARIOS,
        catch_up,
        phase_error,
        recovery,
        reference_lap,
        simulate_dmp,
        simulate_system,
    )
    from periodic_ds.datasets import estimate_period_seconds
    from periodic_ds.dynamics import wrap_phase
    from periodic_ds.metrics import bounding_box_diagonal

    torch.set_num_threads(1)
    demo = load_demo(name)
    x = demo.positions
    diag = bounding_box_diagonal(x)
    lap = reference_lap(x)
    period = float(estimate_period_seconds(x, demo.dt))
    model, fit_s = fitted_model(name, models)  # PeriodicDS(random_state=0) defaults, fitted or read
    system = model.system_
    dmp = RhythmicDMP().fit(demo)
    clock = system.demonstration_clock
    out = {"dataset": name, "diagonal": diag, "period": period, "fit_s": fit_s, "scenarios": {},
           "clock_period": clock.period}
    t_p, t_after = 1.5 * period, 2.0 * period
    methods = (("ours", simulate_system, system, {}), ("sync", simulate_system, system, {"reference": clock}),
               ("dmp", simulate_dmp, dmp, {}))
    own = {}
    for method, sim, model, kw in methods:  # each method's own settled loop, unperturbed
        _, path, _, _ = sim(model, x[0], t_p=t_p, kind="hold", size=0.0, diag=diag, lap=lap, t_after=t_after, dt=DT,
                            **kw)
        own[method] = path[-int(round(period / DT)) - 1:]
    for label, kind, size in SCENARIOS:
        rows = {}
        for method, sim, model, kw in methods:
            t, path, p, r = sim(model, x[0], t_p=t_p, kind=kind, size=size, diag=diag, lap=lap, t_after=t_after,
                                dt=DT, **kw)
            m = recovery(path, p, r, x, own[method], DT, tol=TOL)
            err = phase_error(system, clock, path, DT)  # every method against the demonstration's clock
            k = min(len(path) - 1, r + int(round(1.0 / DT)))
            rows[method] = {**m, **catch_up(path, r, err, x, DT), "phase_lost": float(err[r]) / (2 * np.pi),
                            "path": path, "perturbed": p, "release": r, "phase_error": err,
                            "lag_after_1s": float(wrap_phase(err[k] - err[p - 1])) / (2 * np.pi)}
        out["scenarios"][label] = rows
    out["demo"] = x
    out["lap"] = lap
    return out


def _fmt_time(v):
    return "never" if not np.isfinite(v) else f"{v:.2f}"


def _verdict(a, b):
    """``a`` against ``b`` on (largest distance, return time, skipped share): more of the three better wins."""
    score_a = (a["max_distance"], a["return_time"], a["skipped"])
    score_b = (b["max_distance"], b["return_time"], b["skipped"])
    wins = sum(x < y - 1e-9 for x, y in zip(score_a, score_b))
    losses = sum(y < x - 1e-9 for x, y in zip(score_a, score_b))
    return "better" if wins > losses else ("worse" if losses > wins else "even")


def write_report(out, results, models=None):
    models = f" --models {models}" if models else ""
    lines = ["# Perturbations in mid-lap: periodic-ds, autonomous and synchronised, against a rhythmic DMP", "",
             "Each run starts on the demonstration's first point; at 1.5 demonstrated periods (mid-lap, after "
             "one settled lap) the robot is held still for 1 s, or pushed by 5 % or 15 % of the demonstration's "
             "bounding-box diagonal along the outward normal or forward along the tangent of the demonstrated "
             "path. `return` = seconds after the release until the state is within 2 % of the diagonal of the "
             "method's own unperturbed loop for good (so that a method's accuracy on the loop does not count as a "
             "slow recovery); `max dist` = largest distance from the demonstrated path until then (% of the "
             "diagonal); `skipped` = share of the loop's length ahead of the perturbation that the state did not "
             "come within 2 % of before it returned; `lag 1 s` = how far behind the demonstration's clock the "
             "state is 1 s after the release, less how far it was just before the perturbation (% of a lap; "
             "measured for every method with the same yardstick, the clock phase of the nearest point of "
             "periodic-ds's loop). `ours` = `PeriodicDS()` defaults, autonomous; `sync` = the same model "
             "synchronised to the demonstration's own clock (`phase_reference=model.demonstration_clock`; the "
             "clock runs on while the robot is held, and the skill catches up along the loop at up to its speed "
             "bound); DMP = `RhythmicDMP()` defaults (its clock runs on while the robot is held; a push keeps "
             "its phase). Verdicts: more of (max dist, return, skipped) better. Step 0.01 s, reference path: the "
             f"demonstration's first whole lap. Command: `python benchmarks/perturbation.py -o {out}{models}` "
             "(`--models`: the fitted models, read or written, shared with `periodic-ds benchmark --modes`).", ""]
    header = ["dataset", "scenario", "return ours / sync / DMP (s)", "max dist ours / sync / DMP",
              "skipped ours / sync / DMP", "lag 1 s ours / sync / DMP", "ours vs DMP", "sync vs DMP"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    summary = {m: {"better": 0, "worse": 0, "even": 0} for m in ("ours", "sync")}
    for res in results:
        for label, rows in res["scenarios"].items():
            cells = [" / ".join(_fmt_time(rows[m]["return_time"]) for m in ("ours", "sync", "dmp")),
                     " / ".join(f"{100 * rows[m]['max_distance']:.1f}%" for m in ("ours", "sync", "dmp")),
                     " / ".join(f"{100 * rows[m]['skipped']:.1f}%" for m in ("ours", "sync", "dmp")),
                     " / ".join(f"{100 * rows[m]['lag_after_1s']:+.1f}%" for m in ("ours", "sync", "dmp"))]
            verdicts = []
            for m in ("ours", "sync"):
                v = _verdict(rows[m], rows["dmp"])
                summary[m][v] += 1
                verdicts.append({"better": "better", "worse": "DMP better", "even": "even"}[v])
            lines.append(f"| {res['dataset']} | {label} | " + " | ".join(cells + verdicts) + " |")
    lines += [""]
    for m, name in (("ours", "periodic-ds (autonomous)"), ("sync", "periodic-ds synchronised")):
        c = summary[m]
        lines.append(f"- {name} against the DMP: better in {c['better']} runs, the DMP in {c['worse']}, even in "
                     f"{c['even']}.")
    lines += ["", "## The synchronised skill catching up", "",
              "After the release (the push), `sync` is behind or ahead of the demonstration's clock; `catch-up` = "
              "seconds until its phase error stays within 0.02 rad (1/300 of a lap), `max dist while catching up` = "
              "the largest distance from the demonstrated path from the release until then (% of the diagonal; the "
              "issue's target after a hold: at most 2 %; a push's own displacement counts in it). `phase lost` = "
              "the phase error at the release (% of a lap): what the hold or the push cost.", "",
              "| dataset | scenario | phase lost | catch-up (s) | max dist while catching up | ≤ 2 % |",
              "|---|---|---|---|---|---|"]
    held_ok = []
    for res in results:
        for label, rows in res["scenarios"].items():
            r = rows["sync"]
            ok = r["catch_up_distance"] <= 0.02
            if label.startswith("hold"):
                held_ok.append(ok)
                mark = "yes" if ok else "**no**"
            else:  # a push puts the state 5 or 15 % off by itself
                mark = "– (pushed off)"
            lines.append(f"| {res['dataset']} | {label} | {100 * r['phase_lost']:+.1f}% | "
                         f"{_fmt_time(r['catch_up_time'])} | {100 * r['catch_up_distance']:.2f}% | {mark} |")
    lines += ["", f"After the 1 s hold the synchronised skill stays within 2 % of the demonstrated path while it "
              f"catches up on {sum(held_ok)} of {len(held_ok)} datasets.", "",
              "## Phase error after a hold and after a push", "",
              "The phase of each method's path against the demonstration's clock (the clock phase of the nearest "
              "point of periodic-ds's loop, the same yardstick for all three), from 1.5 s before the release to "
              "5 s after it (the error is wrapped to ±50 % of a lap: SShape's and OShape's holds cost more than half "
              "of their laps, 1.7 s and 1.4 s, so the synchronised skill finds itself ahead and waits for the clock, "
              "never running backwards): the "
              "synchronised skill gets back to zero along its loop, the autonomous one keeps what the hold cost, the "
              "DMP's clock ran on through the hold and its state follows it, across the shape.", "",
              "![phase error after a hold and a push](phase_error.png)", ""]
    for res in results[:FIGURES]:
        lines += [f"![{res['dataset']}]({res['dataset']}.png)", ""]
    (out / "REPORT.md").write_text("\n".join(lines))


def phase_panels(res, label):
    """Times ``(k,)`` (s from the release) and each method's phase error ``(k,)`` (rad), from 1.5 s before it to
    5 s after it, and the span held still (or None)."""
    out = {}
    for method, name, _ in METHODS:
        r = res["scenarios"][label][method]
        t = (np.arange(len(r["path"])) - r["release"]) * DT
        keep = (t >= -1.5) & (t <= 5.0)
        out[name] = r["phase_error"][keep]
    held = (r["release"] - r["perturbed"]) * DT
    return t[keep], out, ((-held, 0.0) if held > 0 else None)


def draw_phase(out, results):
    """``phase_error.png``: a row per dataset, a panel per scenario of :data:`PHASE_FIGURE`."""
    from matplotlib.figure import Figure

    from periodic_ds.plotting import plot_phase_error, save_figure

    fig = Figure(figsize=(5.6 * len(PHASE_FIGURE), 3.6 * len(results)))
    axs = fig.subplots(len(results), len(PHASE_FIGURE), squeeze=False)
    colors = {name: color for _, name, color in METHODS}
    for row, res in enumerate(results):
        for col, label in enumerate(PHASE_FIGURE):
            t, errors, held = phase_panels(res, label)
            plot_phase_error(axs[row, col], t, errors, held=held, colors=colors,
                             title=f"{res['dataset']}: {label} at 1.5 periods")
    fig.suptitle("Phase against the demonstration's clock after a hold and after a push")
    fig.tight_layout()
    save_figure(fig, out / "phase_error.png", dpi=90)


def draw(out, res):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    labels = list(res["scenarios"])
    fig = Figure(figsize=(3.2 * len(labels), 3.3 * len(METHODS)))
    axs = fig.subplots(len(METHODS), len(labels), squeeze=False)
    demo = res["demo"]
    for col, label in enumerate(labels):
        for row, (method, name, color) in enumerate(METHODS):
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
    fig.suptitle(f"{res['dataset']}: perturbations at 1.5 periods (rows: periodic-ds, periodic-ds synchronised, "
                 "rhythmic DMP)")
    fig.tight_layout()
    fig.savefig(out / f"{res['dataset']}.png", dpi=90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/perturb")
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--models", default=None, help="folder of fitted models to read or fill "
                    "(periodic_ds.benchmark._data.fitted_model)")
    args = ap.parse_args(argv)
    from tqdm.auto import tqdm

    from periodic_ds.io import write_json

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max(1, args.jobs), mp_context=multiprocessing.get_context("spawn")) as ex:
        results = list(tqdm(ex.map(partial(run_dataset, models=args.models), args.datasets),
                            total=len(args.datasets), desc="perturbation"))
    for res in results[:FIGURES]:
        draw(out, res)
    draw_phase(out, results[:FIGURES])
    write_report(out, results, args.models)
    slim = [{**{k: v for k, v in r.items() if k not in ("demo", "lap", "scenarios")},
             "scenarios": {lab: {m: {k: v for k, v in row.items() if k not in ("path", "phase_error")}
                                 for m, row in rows.items()}
                           for lab, rows in r["scenarios"].items()}} for r in results]
    write_json(out / "results.json", slim)
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
