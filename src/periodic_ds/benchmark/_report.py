"""The markdown report of ``periodic-ds benchmark``: tables and figures."""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..io import write_json
from ..metrics import periodic_floor, rmse, swept_error_area
from ..plotting import plot_energy
from ._data import METHOD_LABELS, PUBLISHED, load_demo

__all__ = ["write_report", "write_modes_report", "PrintedReport", "dataset_arguments", "map_datasets", "write_outputs"]


def dataset_arguments(doc: str, output: str, datasets, argv=None):
    """A per-dataset benchmark's command line: ``-o/--output`` (default ``output``), ``--datasets``, ``--jobs``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=Path(output))
    ap.add_argument("--datasets", nargs="+", default=list(datasets))
    ap.add_argument("--jobs", type=int, default=1)
    return ap.parse_args(argv)


def map_datasets(run, names, jobs: int = 1) -> list:
    """``[run(name) for name in names]``, in ``jobs`` processes when ``jobs > 1`` (order kept)."""
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            return list(pool.map(run, names))
    return [run(name) for name in names]


def write_outputs(output, rows: list, text: str) -> None:
    """``output/results.json`` (the rows) and ``output/REPORT.md`` (``text``), and say so."""
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    (output / "results.json").write_text(json.dumps(rows, indent=2))
    (output / "REPORT.md").write_text(text)
    print(f"wrote {output / 'REPORT.md'}")


class PrintedReport:
    """A benchmark's printed lines, kept for its ``REPORT.md``: a title, the command and a summary, then the lines.

    ``say(text)`` prints a line and keeps it; ``write(path)`` writes the
    report, the lines as one preformatted block.
    """

    def __init__(self, title: str, command: str, summary: str):
        self.head = [f"# {title}", "", f"Command: `{command}`. {' '.join(summary.split())}", ""]
        self.lines: list[str] = []

    def say(self, text: str) -> None:
        print(text)
        self.lines.append(text)

    def write(self, path) -> None:
        Path(path).write_text("\n".join(self.head + ["```", *self.lines, "```"]) + "\n")


def _f(x, digits=4):
    if x is None:
        return "–"
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return "∞" if math.isinf(x) else "n/a"
    return f"{x:.{digits}g}"


def _pct(x):
    return "–" if x is None else f"{100 * x:.2f}%"


def _ratio(value, floor):
    """``value (value/floor ×)``, or ``–`` where either is missing."""
    if value is None or floor is None or not np.isfinite(floor) or floor <= 0:
        return _f(value)
    return f"{_f(value)} ({value / floor:.3f}×)"


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return lines


def _grid_figure(path, entries, title):
    import matplotlib.pyplot as plt


    n = len(entries)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axs = plt.subplots(rows, cols, figsize=(4 * cols, 3.6 * rows), squeeze=False)
    for ax, (label, r) in zip(axs.flat, entries):
        X, Y, V = r["grid"]
        plot_energy(ax, X, Y, V, demonstrations=[r["demo"]], center=r.get("center"))
        ax.set_title(f"{label}\nloop mean {100 * r['loop_mean_rel']:.2f}%, basin {r.get('basin_coverage', 0):.2f}",
                     fontsize=9)
    for ax in list(axs.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _overlay_figure(path, results, names):
    import matplotlib.pyplot as plt


    fig, axs = plt.subplots(1, len(names), figsize=(5.5 * len(names), 5), squeeze=False)
    for ax, name in zip(axs.flat, names):
        demo = load_demo(name).positions
        ax.plot(demo[:, 0], demo[:, 1], ".", ms=2, color="0.6", label="demonstration")
        for method, style in (("dmp", "tab:orange"), ("gp", "tab:green"), ("ours", "black")):
            r = results.get(f"{name}/{method}")
            if r is not None:
                a = r["aligned"]
                ax.plot(a[:, 0], a[:, 1], "-", lw=1, color=style,
                        label=f"{METHOD_LABELS[method]} (RMSE {_f(r['rmse'], 3)})")
        ax.set_aspect("equal")
        ax.set_title(f"{name}: reproductions from the demonstration's first point")
        ax.set_xlabel("x (data units)")
        ax.set_ylabel("y (data units)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _floor_of(name):
    demo = load_demo(name)
    try:
        return periodic_floor(demo.positions, demo.dt)
    except ValueError:  # no period to replay at
        return None


def _modes_section(results, table2, datasets2d) -> list:
    """Table II and every dataset by replay mode: autonomous phase-aligned, synchronised, against the floor."""
    lines = ["## Table II by replay mode: phase-aligned and synchronised, against the floor", "",
             "An autonomous system started on the demonstration's first point starts at that point's phase, a "
             "clock-driven DMP at its clock's, so the time-aligned figures (Table II) mix the shape and timing of a "
             "replay with where it starts. Here each reproduction is also measured **phase-aligned** (the same "
             "rollout at its own best constant time shift within 1.1 periods, `periodic_ds.metrics.phase_aligned`; "
             "SEA at the RMSE's shift) and, for periodic-ds, **synchronised** from the first point "
             "(`rollout(x0, phase_reference=model.demonstration_clock)`: the skill's clock in step with the "
             "recording's own, fitted over all laps, time-aligned). A DMP's time-aligned replay is already in step "
             "with its clock, so it is the DMP's synchronised figure. `(…×)`: the ratio to the floor, the best "
             "strictly periodic replay (`periodic_ds.metrics.periodic_floor`); targets for the synchronised "
             "replay: RMSE within 1.05× the floor, and no worse than the DMP.", ""]
    rows, verdict = [], []
    for name in table2:
        floor = _floor_of(name)
        fr, fs = (floor["rmse"], floor["sea"]) if floor else (None, None)
        for method in ("dmp", "gp", "paper", "ours"):
            r = results.get(f"{name}/{method}")
            if r is None or "error" in r:
                continue
            rows.append([name, METHOD_LABELS[method], _ratio(r["rmse"], fr), _ratio(r["sea"], fs),
                         _ratio(r.get("rmse_phase"), fr), _ratio(r.get("sea_phase"), fs),
                         _ratio(r.get("rmse_sync"), fr), _ratio(r.get("sea_sync"), fs)])
        verdict += _mode_verdicts(name, results, fr)
    lines += _table(["dataset", "method", "time-aligned RMSE", "SEA", "phase-aligned RMSE", "SEA",
                     "synchronised RMSE", "SEA"], rows)
    lines += [""] + verdict + [""]
    lines += ["### Every 2-D dataset by replay mode", "",
              "The same measures for `ours` and the DMP on every 2-D dataset (this library's conventions).", ""]
    rows, tally = [], {"n": 0, "floor": 0, "rmse": 0, "sea": 0, "phase_rmse": 0, "phase_sea": 0}
    for name in datasets2d:
        ours, dmp = results.get(f"{name}/ours"), results.get(f"{name}/dmp")
        if ours is None or "error" in ours:
            continue
        floor = _floor_of(name)
        fr, fs = (floor["rmse"], floor["sea"]) if floor else (None, None)
        has_dmp = dmp is not None and "error" not in dmp
        sync = ours.get("rmse_sync")
        if has_dmp and sync is not None and fr is not None:
            tally["n"] += 1
            tally["floor"] += sync <= 1.05 * fr
            tally["rmse"] += sync <= dmp["rmse"]
            tally["sea"] += ours["sea_sync"] <= dmp["sea"]
            tally["phase_rmse"] += ours["rmse_phase"] <= dmp["rmse_phase"]
            tally["phase_sea"] += ours["sea_phase"] <= dmp["sea_phase"]
        dm = [_ratio(dmp[k], fr if "rmse" in k else fs) if has_dmp else "failed"
              for k in ("rmse", "sea", "rmse_phase", "sea_phase")]
        rows.append([name, _f(fr), _f(fs), _ratio(ours["rmse_phase"], fr), _ratio(ours["sea_phase"], fs),
                     _ratio(sync, fr), _ratio(ours.get("sea_sync"), fs)] + dm
                    + [_targets(ours, dmp if has_dmp else None, fr)])
    lines += _table(["dataset", "floor RMSE", "floor SEA", "ours phase-aligned RMSE", "SEA", "ours synchronised RMSE",
                     "SEA", "DMP RMSE", "SEA", "DMP phase-aligned RMSE", "SEA", "targets"], rows)
    lines += ["", "`targets`: `sync≤1.05` the synchronised RMSE within 1.05× the floor; `phase RMSE`, `phase SEA` "
              "ours phase-aligned no worse than the DMP phase-aligned; a `✗` marks a target missed."]
    diag = [[name, _f(_floor_of(name)["rmse"]), _ratio(results[f"{name}/ours"]["rmse_phase"], _floor_of(name)["rmse"]),
             _ratio(results[f"{name}/ours"]["clock_timed"]["rmse_phase"], _floor_of(name)["rmse"]),
             _ratio(results[f"{name}/dmp"]["rmse_phase"], _floor_of(name)["rmse"])]
            for name in datasets2d if "clock_timed" in results.get(f"{name}/ours", {}) and _floor_of(name)
            and "error" not in results.get(f"{name}/dmp", {"error": ""})]
    if diag:
        lines += ["", "**A diagnostic: the autonomous law at the demonstration clock's timing.** The phase law's "
                  "node speeds replaced by the clock's (one lap per clock period, the recordings' mean timing "
                  "within it; `benchmark._run._clock_timed`, not a library option: the autonomous law stays as "
                  "fitted), measured phase-aligned as above. It separates the law's timing, calibrated for a replay "
                  "started at the first point's phase (docs/design.md, section 2.9), from what a periodic replay "
                  "of our loop can reach against the DMP, whose start transient undercuts the floor.", ""]
        lines += _table(["dataset", "floor RMSE", "ours phase-aligned RMSE", "clock-timed law, phase-aligned",
                         "DMP phase-aligned"], diag)
    n = tally["n"]
    lines += ["", f"Of the {n} datasets with a floor, a DMP and a synchronised replay: ours synchronised is within "
              f"1.05× the floor on {tally['floor']}, has an RMSE no larger than the DMP's on {tally['rmse']} and an "
              f"SEA no larger on {tally['sea']}; phase-aligned, ours has the RMSE no larger than the DMP's on "
              f"{tally['phase_rmse']} and the SEA no larger on {tally['phase_sea']}.", ""]
    return lines


def _targets(ours, dmp, floor_rmse) -> str:
    """The issue's three targets on one dataset, each ``✓`` (met), ``✗`` (missed) or ``–`` (not measurable)."""
    def mark(ok):
        return "–" if ok is None else ("✓" if ok else "✗")

    sync = ours.get("rmse_sync")
    floor_ok = None if sync is None or not floor_rmse else sync <= 1.05 * floor_rmse
    rmse_ok = None if dmp is None else ours["rmse_phase"] <= dmp["rmse_phase"]
    sea_ok = None if dmp is None else ours["sea_phase"] <= dmp["sea_phase"]
    return f"sync≤1.05 {mark(floor_ok)}, phase RMSE {mark(rmse_ok)}, phase SEA {mark(sea_ok)}"


def _mode_verdicts(name, results, floor_rmse) -> list:
    """One line per target of the synchronised and phase-aligned replays on ``name``."""
    ours, dmp = results.get(f"{name}/ours"), results.get(f"{name}/dmp")
    if ours is None or "error" in ours or ours.get("rmse_sync") is None:
        return [f"- {name}: no synchronised replay (the fit has no demonstration clock)."] if ours else []
    out = []
    if floor_rmse:
        ratio = ours["rmse_sync"] / floor_rmse
        out.append(f"- {name}: synchronised RMSE {ratio:.3f}× the floor "
                   f"({'within' if ratio <= 1.05 else '**above**'} the 1.05× target).")
    if dmp is not None and "error" not in dmp:
        for key, label in (("rmse", "RMSE"), ("sea", "SEA")):
            sync, phase = ours[f"{key}_sync"], ours[f"{key}_phase"]
            out.append(f"  - synchronised {label} {_f(sync)} against the DMP's {_f(dmp[key])} "
                       f"({'no worse' if sync <= dmp[key] else '**worse**'}); phase-aligned {_f(phase)} against "
                       f"{_f(dmp[f'{key}_phase'])} ({'no worse' if phase <= dmp[f'{key}_phase'] else '**worse**'}).")
    return out


def write_report(out: Path, results: dict, datasets2d, table2, quick):
    """Write ``REPORT.md`` (and figures, ``results.json``) into ``out``; return its path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    lines = ["# periodic-ds: the paper's experiments, reproduced", ""]
    if quick:
        lines += ["**Quick mode** (150 epochs, two datasets, short sweeps): a smoke test, not the results.", ""]
    lines += [
        "All methods are fitted on the same demonstration (the shared datasets, robot recordings with their "
        "approach segment removed) and measured in one harness (`periodic_ds.evaluation.evaluate`): the "
        "time-aligned RMSE and SEA of a rollout from the demonstration's first point with the "
        "demonstration's step and number of samples, and phase-free measures on the settled loop of a "
        "longer rollout from the same point. `ours` = `PeriodicDS` defaults; `paper's choices` = "
        "`PeriodicDS(mu3=0, tangential='none', center_init='mean', n_init=1)` (the paper's loss and system, "
        "centre started at the data mean, one training).", ""]

    # -- Table II
    lines += ["## Table II: time-aligned accuracy (same harness) beside the paper's figures", "",
              "RMSE and SEA in this library's conventions (RMSE: root mean squared distance; SEA: crossed "
              "quadrilaterals split at the crossing) and in the paper code's (`paper`: squared error averaged "
              "over the coordinates too, SEA by the shoelace formula throughout), which is how the published "
              "figures were computed. `floor` is the demonstration's own best strictly periodic replay "
              "(`periodic_ds.metrics.periodic_floor`: its mean lap at its best period and phase); `× floor` is "
              "a method's RMSE over the floor's. A system that starts on the demonstration's first point can "
              "undercut the floor only during its first transient. `ours' loop at the floor's timing` "
              "(`periodic_ds.evaluation.timing_oracle`) replays our settled loop with the floor's timing: "
              "what our loop's shape allows with the best periodic timing, free of the constraint that an "
              "autonomous system started on the demonstration's first point starts at that point's phase.", ""]
    rows, conv = [], {}
    for name in table2:
        pub = PUBLISHED.get(name, {})
        demo = load_demo(name)
        floor = periodic_floor(demo.positions, demo.dt)
        rows.append([name, "floor (demonstration's mean lap)", _f(floor["rmse"]), _f(floor["sea"]),
                     _f(floor["rmse_paper"]), _f(floor["sea_paper"]), "1", "–", "–"])
        conv[(name, "floor")] = floor
        for method in ("dmp", "gp", "paper", "ours"):
            r = results.get(f"{name}/{method}")
            if r is None:
                continue
            p = pub.get(method if method != "ours" else "paper")
            pubs = [_f(p[0]) if p else "–", _f(p[1]) if p else "–"]
            if "error" in r:
                rows.append([name, METHOD_LABELS[method]] + ["failed"] * 5 + pubs)
                continue
            a = np.asarray(r["aligned"], float)
            c = {"rmse": r["rmse"], "sea": r["sea"], "rmse_paper": rmse(a, demo.positions, per_coordinate=True),
                 "sea_paper": swept_error_area(a, demo.positions, split_crossed=False)}
            conv[(name, method)] = c
            rows.append([name, METHOD_LABELS[method], _f(c["rmse"]), _f(c["sea"]), _f(c["rmse_paper"]),
                         _f(c["sea_paper"]), _f(c["rmse"] / floor["rmse"], 3)] + pubs)
            oracle = r.get("timing_oracle", {})
            if method == "ours" and "rmse" in oracle:
                rows.append([name, "ours' loop at the floor's timing", _f(oracle["rmse"]), _f(oracle["sea"]),
                             _f(oracle["rmse"] / np.sqrt(demo.positions.shape[1])), "–",
                             _f(oracle["rmse"] / floor["rmse"], 3), "–", "–"])
    lines += _table(["dataset", "method", "RMSE", "SEA", "RMSE (paper)", "SEA (paper)", "× floor",
                     "published RMSE", "published SEA"], rows)
    lines += ["", "Published column for `ours` and `paper's choices`: the paper's own method (PA).", ""]
    verdict = []
    for name in table2:
        ours, dmp = conv.get((name, "ours")), conv.get((name, "dmp"))
        pa = PUBLISHED.get(name, {}).get("paper")
        if ours is None:
            continue
        if pa:
            for key, label in (("", "this library's"), ("_paper", "the paper's")):
                r_ok, s_ok = ours["rmse" + key] < pa[0], ours["sea" + key] < pa[1]
                verdict.append(f"- {name}, {label} conventions: against the paper's published PA figures, RMSE "
                               f"{_f(ours['rmse' + key])} vs {_f(pa[0])} ({'better' if r_ok else '**worse**'}), "
                               f"SEA {_f(ours['sea' + key])} vs {_f(pa[1])} ({'better' if s_ok else '**worse**'}).")
        if dmp:
            r_ok, s_ok = ours["rmse"] < dmp["rmse"], ours["sea"] < dmp["sea"]
            verdict.append(f"- {name}: against the DMP in this harness, RMSE {_f(ours['rmse'])} vs "
                           f"{_f(dmp['rmse'])} ({'better' if r_ok else '**worse**'}), SEA {_f(ours['sea'])} vs "
                           f"{_f(dmp['sea'])} ({'better' if s_ok else '**worse**'}).")
    lines += verdict + [""]

    lines += _modes_section(results, table2, datasets2d)

    # -- time-aligned on every dataset
    lines += ["## Time-aligned accuracy on every 2-D dataset", "",
              "The same harness as Table II on the datasets the paper does not tabulate (this library's "
              "conventions); `× floor` = RMSE over the demonstration's own periodic floor.", ""]
    rows, tally = [], {"rmse": 0, "sea": 0, "n": 0}
    for name in datasets2d:
        ours, dmp = results.get(f"{name}/ours"), results.get(f"{name}/dmp")
        if ours is None or "error" in ours:
            continue
        demo = load_demo(name)
        try:
            floor = periodic_floor(demo.positions, demo.dt)
        except ValueError:  # no period to replay at
            floor = {"rmse": float("nan")}
        has_dmp = dmp is not None and "error" not in dmp
        if has_dmp:
            tally["n"] += 1
            tally["rmse"] += ours["rmse"] < dmp["rmse"]
            tally["sea"] += ours["sea"] < dmp["sea"]
        rows.append([name, _f(floor["rmse"]), _f(ours["rmse"]), _f(ours["sea"]), _f(ours["rmse"] / floor["rmse"], 3),
                     _f(dmp["rmse"]) if has_dmp else "failed", _f(dmp["sea"]) if has_dmp else "failed",
                     _f(dmp["rmse"] / floor["rmse"], 3) if has_dmp else "–"])
    lines += _table(["dataset", "floor RMSE", "ours RMSE", "ours SEA", "ours × floor", "DMP RMSE", "DMP SEA",
                     "DMP × floor"], rows)
    lines += ["", f"Ours has the smaller RMSE on {tally['rmse']} and the smaller SEA on {tally['sea']} of the "
              f"{tally['n']} datasets where the DMP could be fitted. `n/a`: the demonstration shows no period, so "
              "there is no periodic floor.", ""]

    # -- phase-free
    lines += ["## Phase-free accuracy on every 2-D dataset", "",
              "Distances relative to the bounding-box diagonal; `loop` = settled loop to demonstration, "
              "`cover` = demonstration to loop (worst); Fréchet and DTW (mean matched distance) over one "
              "period, cyclically aligned, in data units; period error relative; convergence time: after which "
              "the rollout stays within 6% of the diagonal; basin = share of a grid of starts over a box 1.5x the "
              "demonstration that settle on it.", ""]
    rows = []
    for name in datasets2d:
        for method in ("dmp", "gp", "paper", "ours"):
            r = results.get(f"{name}/{method}")
            if r is None:
                continue
            if "error" in r:
                rows.append([name, METHOD_LABELS[method], "failed"] + ["–"] * 7)
                continue
            rows.append([name, METHOD_LABELS[method], _pct(r["loop_mean_rel"]), _pct(r["loop_worst_rel"]),
                         _pct(r["loop_coverage_worst_rel"]), _f(r["frechet"], 3), _f(r["dtw"], 3),
                         _pct(r["period_error"]), _f(r["time_to_converge"], 3), _f(r.get("basin_coverage"), 3)])
    lines += _table(["dataset", "method", "loop mean", "loop worst", "cover worst", "Fréchet", "DTW",
                     "period err", "t conv (s)", "basin"], rows)
    lines += [""]

    failed = sorted((k, r["error"]) for k, r in results.items() if "error" in r)
    if failed:
        lines += ["Failed fits (the method could not be applied):", ""] + [f"- {k}: {e}" for k, e in failed] + [""]

    # -- timings
    lines += ["## Timings (this machine, one thread)", "",
              "Paper (laptop i9 + RTX 3060): learning V 23.7–38.4 s, original system 9.3–10.3 s, "
              "one correction 0.24 ms.", ""]
    rows = []
    for name in table2:
        r = results.get(f"{name}/ours")
        if r is None or "error" in r:
            continue
        ft = r["fit_times"]
        rows.append([name, _f(ft["energy_s"][0], 3), len(ft["energy_s"]), _f(ft["original_system_s"], 3),
                     _f(r["correction_ms"], 3)])
    lines += _table(["dataset", "learn V, one training (s)", "trainings", "fit o(x) (s)",
                     "one velocity(x) incl. u(x) (ms)"], rows)
    lines += [""]

    # -- gallery
    lines += ["## Fig. 3–4: energy and vector field per dataset", ""]
    for name in datasets2d:
        if (out / "gallery" / name / "energy.png").exists():
            lines += [f"### {name}", "", f"![energy](gallery/{name}/energy.png) "
                      f"![vector field](gallery/{name}/vector_field.png)", ""]

    # -- ablations
    ok = {k: r for k, r in results.items() if "error" not in r}
    abl = [(k.split("/", 1)[1], r) for k, r in sorted(ok.items()) if k.startswith("ablation/")]
    if abl:
        _grid_figure(out / "ablation.png", abl, "RShape ablations (one training each)")
        lines += ["## Fig. 5: ablations on RShape (the paper's energy, one training each, no restarts)", ""]
        rows = [[k, _pct(r["loop_mean_rel"]), _pct(r["loop_worst_rel"]), _pct(r["loop_coverage_worst_rel"]),
                 _f(r["rmse"]), _f(r.get("basin_coverage"), 3), _f(r["training"].get("level_error"), 3)]
                for k, r in abl]
        lines += _table(["variant", "loop mean", "loop worst", "cover worst", "RMSE", "basin",
                         "mean abs(V-c) on demo"], rows)
        lines += ["", "![ablations](ablation.png)", ""]
    noise = [(k.split("/", 1)[1], r) for k, r in sorted(ok.items()) if k.startswith("noise/")]
    if noise:
        _grid_figure(out / "noise.png", [(f"σ = {k}", r) for k, r in noise], "RShape with demonstration noise")
        lines += ["## Fig. 5 (h–j): robustness to demonstration noise (the paper's energy; σ relative to the "
                  "diagonal)", ""]
        rows = [[k, _pct(r["loop_mean_rel"]), _pct(r["loop_worst_rel"]), _pct(r["loop_coverage_worst_rel"]),
                 _f(r["rmse"]), _f(r.get("basin_coverage"), 3)] for k, r in noise]
        lines += _table(["σ", "loop mean", "loop worst", "cover worst", "RMSE", "basin"], rows)
        lines += ["", "(distances to the *noisy* demonstration)", "", "![noise](noise.png)", ""]

    # -- mu1
    mu = sorted(((float(k.split("/", 1)[1]), r) for k, r in ok.items() if k.startswith("mu1/")),
                key=lambda item: item[0])
    if mu:
        lines += ["## Table I: sweep over μ1 (RShape, the paper's energy, one training each)", ""]
        rows = [[_f(m, 3), _f(r["training"]["J1"], 3), _f(r["training"]["Jc"], 3), _f(r["training"].get("Jt"), 3),
                 _f(r["training"].get("level_error"), 3), _pct(r["loop_mean_rel"]), _pct(r["loop_worst_rel"]),
                 _f(r["rmse"]), _f(r.get("basin_coverage"), 3)] for m, r in mu]
        lines += _table(["μ1", "J1", "Jc", "Jt", "mean abs(V-c)", "loop mean", "loop worst", "RMSE", "basin"],
                        rows)
        lines += [""]

    # -- overlay
    names = [n for n in ("star2", "RShape") if f"{n}/ours" in ok]
    if names:
        _overlay_figure(out / "overlay.png", ok, names)
        lines += ["## Fig. 6: DMP, GP and ours from the demonstration's first point", "", "![overlay](overlay.png)",
                  ""]
    warn = sorted({f"{k}: {w}" for k, r in results.items() for w in r.get("warnings", [])})
    if warn:
        lines += ["## Warnings raised while fitting", ""] + [f"- {w}" for w in warn] + [""]

    slim = {k: {kk: vv for kk, vv in r.items() if kk not in ("aligned", "synced", "grid", "demo")}
            for k, r in results.items()}
    slim["table2"] = {f"{n}/{m}": {k: v for k, v in c.items() if k != "replay"} for (n, m), c in conv.items()}
    write_json(out / "results.json", slim)
    report = out / "REPORT.md"
    report.write_text("\n".join(lines))
    return report


def write_modes_report(out: Path, results: dict, datasets2d, table2, models=None):
    """``periodic-ds benchmark --modes``: only the replay-mode tables (``REPORT.md``, ``results.json``); its path."""
    lines = ["# periodic-ds: Table II and every 2-D dataset by replay mode", "",
             "`ours` = `PeriodicDS(random_state=0)` defaults (the models the perturbation benchmark measures"
             + (f", kept in `{models}`" if models else "") + "); the DMP = `RhythmicDMP()` defaults. Each is "
             "measured by `periodic_ds.evaluation.evaluate` (no basin grid). Command: `periodic-ds benchmark "
             f"--modes -o {out}" + (f" --models {models}" if models else "") + "`.", ""]
    lines += _modes_section(results, table2, datasets2d)
    slim = {k: {kk: vv for kk, vv in r.items() if kk not in ("aligned", "synced", "grid", "demo")}
            for k, r in results.items()}
    floors = {}
    for name in datasets2d:
        f = _floor_of(name)
        floors[name] = None if f is None else {k: v for k, v in f.items() if k != "replay"}
    write_json(out / "results.json", {"results": slim, "floors": floors})
    report = out / "REPORT.md"
    report.write_text("\n".join(lines))
    return report
