"""Detours from far and inside starts: how much farther from the demonstrated path a rollout gets than it started.

For each dataset the default model (``PeriodicDS(random_state=0)``) is rolled out for ``max(10 s, 4 periods)``
from 16 starts on a ring 1.5 times the half-extent of the demonstration's box and 8 starts drawn uniformly in
the box 1.5 times the demonstration (seed 0), and the detour of each rollout is measured two ways
(:func:`periodic_ds.metrics.detours`, % of the diagonal):

* ``raw``: ``max_t d(x(t)) − d(x(0))``, with ``d`` the distance to the nearest demonstrated sample;
* ``verify``: the allowance is ``max(d(x(0)), d(q(t)))``, ``q(t)`` the settled loop's sample nearest to
  ``x(t)`` (``verify``'s ``detour`` check: a rollout may come as far from the demonstration as its own loop is
  there, where laps drawn apart leave the loop between them).

To attribute the remedies (docs/design.md, section 2.25), the same starts are also rolled out from the same
model at the last release's convergence rate (``rate=3``, ``system.replace``), without the fade of the phase
law's speed off the loop (``tangent_band=0``), and from a refit without the flow's shape term (``flow_shape=0``).

Usage::

    python benchmarks/detours.py -o benchmarks/results/detours [--datasets RShape SShape] [--jobs 2]
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

from periodic_ds.benchmark._report import dataset_arguments, map_datasets, write_outputs  # noqa: E402

DATASETS = ["RShape", "SShape", "IShape", "star2", "OShape", "circle", "rectangle", "star", "unregular", "Z_shape",
            "J_shape", "U_shape", "T_shape", "unseen:rose", "unseen:bean", "unseen:banana", "unseen:crescent"]
LIMIT = 0.02


def starts(plane, seed=0):
    """The issue's starts: 16 on the ring 1.5× the half-extent, 8 uniform in the box 1.5× the demonstration."""
    from periodic_ds.metrics import ring_starts

    lo, hi = plane.min(0), plane.max(0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    inside = np.random.default_rng(seed).uniform(mid - 1.5 * half, mid + 1.5 * half, size=(8, 2))
    return np.vstack([ring_starts(plane, 16, 1.5), inside])


def measure(system):
    """Worst raw and verify detours (fractions of the diagonal) and where the raw one starts, for ``system``."""
    from periodic_ds.metrics import check_dt, detours, rollout_horizon

    plane_demos = [system.to_plane(d) for d in system.demonstrations]
    plane = np.concatenate(plane_demos)
    x0p = starts(plane)
    x0 = system.from_plane(x0p) if system.n_features > 2 else x0p
    dt = check_dt(system.period)
    t_max = rollout_horizon(system.period)
    paths = system.rollout(np.vstack([system.demonstrations[0][:1], x0]), t_max=t_max, dt=dt)
    flat = system.to_plane(paths.reshape(-1, system.n_features)).reshape(len(paths), -1, 2)
    n_tail = max(2, int(round(min(0.5, 1.5 * system.period / t_max) * flat.shape[1])))
    loop = flat[0, -n_tail:]
    raw = detours(flat[1:], plane_demos)
    ver = detours(flat[1:], plane_demos, loop=loop)
    return {"raw": raw["worst"], "verify": ver["worst"], "raw_from": x0p[raw["worst_index"]].tolist(),
            "raw_all": raw["growth"].tolist()}


def run(name):
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from certified import make_demo

    from periodic_ds import PeriodicDS

    torch.set_num_threads(1)
    demo = make_demo(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(random_state=0).fit(demo)
        plain = PeriodicDS(random_state=0, flow_shape=0.0).fit(demo)
    system = model.system_
    return {"dataset": name, "energy": model.training_["energy"], "rate": system.rate,
            "default": measure(system), "rate_3": measure(system.replace(rate=3.0)),
            "no_fade": measure(system.replace(tangent_band=0.0)),
            "no_shape_term": measure(plain.system_), "no_remedy": measure(plain.system_.replace(rate=3.0,
                                                                                               tangent_band=0.0))}


def report(rows, command):
    pct = lambda v: f"{100 * v:.1f}"  # noqa: E731
    lines = ["# Detours from far and inside starts", "",
             f"Command: `{command}`.  Default fits (`PeriodicDS(random_state=0)`); 16 starts on a ring 1.5× the "
             "half-extent and 8 uniform in the box 1.5× the demonstration (seed 0); rollouts of max(10 s, 4 "
             "periods).  `raw`: the largest growth of a rollout's distance to the nearest demonstrated sample "
             "beyond its start's own distance; `verify`: beyond the larger of that and the settled loop's own "
             "distance where it heads (`verify`'s detour check).  % of the diagonal; limit 2 %.  The other columns "
             "(raw) take one remedy away at a time: the last release's rate of 3 /s, no fade of the phase law's "
             "speed off the loop, a refit without the shape term, and all three.", "",
             "| dataset | kept energy | rate (1/s) | raw | verify | verdict | rate 3 | no fade | no shape term | "
             "none of them | worst raw start |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["default"]
        ok = d["raw"] <= LIMIT
        lines.append(f"| {r['dataset']} | {r['energy']} | {r['rate']:.1f} | {pct(d['raw'])} | {pct(d['verify'])} | "
                     f"{'within 2 %' if ok else '**over 2 %**'} | {pct(r['rate_3']['raw'])} | "
                     f"{pct(r['no_fade']['raw'])} | {pct(r['no_shape_term']['raw'])} | {pct(r['no_remedy']['raw'])} "
                     f"| ({', '.join(f'{v:.3g}' for v in d['raw_from'])}) |")
    n_ok = sum(r["default"]["raw"] <= LIMIT for r in rows)
    lines += ["", f"Raw detour within 2 % of the diagonal on {n_ok} of {len(rows)} shapes; `verify`'s measure on "
              f"{sum(r['default']['verify'] <= LIMIT for r in rows)} of {len(rows)}.", ""]
    return "\n".join(lines)


def main(argv=None):
    args = dataset_arguments(__doc__, "benchmarks/results/detours", DATASETS, argv)
    rows = map_datasets(run, args.datasets, args.jobs)
    for r in rows:
        print(f"{r['dataset']:16s} raw {100 * r['default']['raw']:5.2f}%  verify {100 * r['default']['verify']:5.2f}%"
              f"  (rate 3: {100 * r['rate_3']['raw']:.1f}%, no fade {100 * r['no_fade']['raw']:.1f}%, no shape "
              f"{100 * r['no_shape_term']['raw']:.1f}%, none {100 * r['no_remedy']['raw']:.1f}%)", flush=True)
    command = "python benchmarks/detours.py " + " ".join(argv if argv is not None else sys.argv[1:])
    write_outputs(args.output, rows, report(rows, command.strip()))


if __name__ == "__main__":
    main()
