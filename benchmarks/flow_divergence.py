"""Why the flow's training steps back from a divergence (docs/design.md, section 2.17).

For each dataset and seed, fits ``PeriodicDS(energy_type="flow", n_init=1,
tangential="none", random_state=seed)``: the default fit's first candidate
(same training set, phases, centre and seed, 1500 steps of the curve loss at
``lr = 0.003``, float32),
trained alone, twice: as ``train_flow`` does now
(a loss above ``JUMP`` relative to the lowest so far restores the
lowest-loss parameters and halves the rate), and with that guard switched
off (``JUMP = (inf, inf)``, the plain Adam loop of earlier versions).
Prints and writes the final loss ``J``, the mean level error ``|V − c|/c``,
the largest loss after epoch 300 and the number of rollbacks.  Writes
``OUT/REPORT.md`` and ``OUT/results.json``.

Usage::

    python benchmarks/flow_divergence.py -o benchmarks/results/flow_divergence [--datasets SShape star] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

import periodic_ds.energy._flow as flow_module  # noqa: E402
from periodic_ds import PeriodicDS  # noqa: E402
from periodic_ds.benchmark._data import load_demo  # noqa: E402
from periodic_ds.io import atomic_write, write_json  # noqa: E402

DATASETS = ["SShape", "star", "star2", "RShape", "IShape"]
GUARD = flow_module.JUMP  # the library's guard
DIVERGED = 0.1  # a final J above this is a collapsed training: the curve 0.32 (a third of the RMS radius) off


def train(name: str, seed: int, guard: bool) -> dict:
    """The default fit's first flow candidate (``n_init=1``: its training alone, no restarts, no timing law)."""
    flow_module.JUMP = GUARD if guard else (np.inf, np.inf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a collapsed training fails the quick checks: the point of the comparison
        model = PeriodicDS(energy_type="flow", n_init=1, tangential="none", random_state=seed).fit(load_demo(name))
    t, h = model.training_, model.loss_history_
    return {"J": t["J"], "level_error": t["level_error"], "late_max": float(np.nanmax(h[300:])),
            "rollbacks": t["rollbacks"], "seconds": model.fit_times_["energy_s"][0]}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/flow_divergence")
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    args = ap.parse_args(argv)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.datasets:
        for seed in args.seeds:
            row = {"dataset": name, "seed": seed}
            for label, guard in (("plain", False), ("guarded", True)):
                row[label] = train(name, seed, guard)
            rows.append(row)
            p, g = row["plain"], row["guarded"]
            print(f"{name:10s} seed {seed}: plain J {p['J']:.4f} (late max {p['late_max']:.3g}), "
                  f"guarded J {g['J']:.4f} ({g['rollbacks']} rollbacks)", flush=True)
    flow_module.JUMP = GUARD
    lines = ["# The flow's training with and without its divergence guard", "",
             "The default fit's first flow candidate (same data, phases, centre, seed; 1500 steps, lr 0.003, "
             "float32), "
             "trained by `train_flow` with its guard (a loss above 3 × the lowest so far + 0.05, or not finite, "
             "restores the lowest-loss parameters and halves the rate) and without it. `J`: the final curve loss "
             "(`energy.curve_loss`, normalised units²); `level`: mean `|V − c|/c` on the demonstration; `late max`: "
             f"the largest loss after epoch 300. Diverged: final `J` above {DIVERGED}. Command: "
             f"`python benchmarks/flow_divergence.py -o {out}"
             + ("" if args.datasets == DATASETS else " --datasets " + " ".join(args.datasets))
             + ("" if args.seeds == [0, 1, 2] else " --seeds " + " ".join(map(str, args.seeds))) + "`.", "",
             "| dataset | seed | plain J | plain level | plain late max | guarded J | guarded level | rollbacks |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, g = r["plain"], r["guarded"]
        lines.append(f"| {r['dataset']} | {r['seed']} | {p['J']:.4f} | {p['level_error']:.3f} | {p['late_max']:.3g} "
                     f"| {g['J']:.4f} | {g['level_error']:.3f} | {g['rollbacks']} |")
    n_plain = sum(r["plain"]["J"] > DIVERGED for r in rows)
    n_guard = sum(r["guarded"]["J"] > DIVERGED for r in rows)
    lines += ["", f"Diverged: {n_plain} of {len(rows)} plain trainings, {n_guard} of {len(rows)} guarded ones."]
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    write_json(out / "results.json", rows)
    print("\n".join(lines[-1:]))
    print(f"wrote {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
