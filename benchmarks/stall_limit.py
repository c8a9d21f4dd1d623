"""Why the ``min_speed`` limit follows the demonstration's own slowest stretch (docs/design.md, section 2.18).

For every 2-D dataset: the demonstration's own slowest stretch (windowed
speed over the demonstrated median, windows of 0.15 fitted periods, the
window of ``verify``'s check), the settled loop's (default fit), the old
limit (0.3) and the new one (:func:`periodic_ds.metrics.stall_limit`).
Draws the windowed speeds along one lap for the dataset the old limit
fails (``--figure``, default IShape).  Writes ``OUT/REPORT.md``,
``OUT/results.json`` and ``OUT/stall_limit.png``.

Usage::

    python benchmarks/stall_limit.py -o benchmarks/results/stall
"""

from __future__ import annotations

import argparse
import os
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

DATASETS = ["RShape", "SShape", "OShape", "IShape", "circle", "rectangle", "star", "star2", "unregular",
            "Z_shape", "J_shape"]


def windowed_speed(x, dt, window_s):
    """Average speed over sliding windows of ``window_s`` seconds, ``(n, d) -> (n - w,)``."""
    import numpy as np

    step = np.linalg.norm(np.diff(x, axis=0), axis=1)
    w = max(1, int(round(window_s / dt)))
    c = np.concatenate([[0.0], np.cumsum(step)])
    return (c[w:] - c[:-w]) / (w * dt)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="benchmarks/results/stall")
    ap.add_argument("--figure", default="IShape")
    ap.add_argument("--datasets", nargs="+", default=DATASETS)
    args = ap.parse_args(argv)
    import numpy as np
    import torch
    from matplotlib.figure import Figure
    from tqdm.auto import tqdm

    from periodic_ds import PeriodicDS
    from periodic_ds.benchmark._data import load_demo
    from periodic_ds.io import atomic_write, write_json
    from periodic_ds.metrics import check_dt, rollout_horizon, stall_limit

    torch.set_num_threads(1)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    rows, curves = [], {}
    for name in tqdm(args.datasets, desc="datasets"):
        demo = load_demo(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = PeriodicDS(random_state=0).fit(demo)
        system = model.system_
        period = system.period
        window = 0.15 * period
        limit, own = stall_limit(demo.positions, demo.dt, window)
        dt = check_dt(period)
        path = system.rollout(demo.positions[0], t_max=rollout_horizon(period), dt=dt)
        tail = path[-int(round(1.5 * period / dt)):]
        median = float(np.median(np.linalg.norm(np.diff(demo.positions, axis=0), axis=1))) / demo.dt
        loop = float(windowed_speed(tail, dt, window).min()) / median
        rows.append({"dataset": name, "period_s": period, "demo_slowest": own, "loop_slowest": loop,
                     "old_limit": 0.3, "new_limit": limit, "old_pass": loop >= 0.3, "new_pass": loop >= limit})
        if name == args.figure:
            curves = {"demo": windowed_speed(demo.positions, demo.dt, window) / median,
                      "demo_t": np.arange(len(demo.positions) - max(1, int(round(window / demo.dt)))) * demo.dt,
                      "loop": windowed_speed(tail, dt, window) / median,
                      "loop_t": np.arange(len(tail) - max(1, int(round(window / dt)))) * dt, "limit": limit,
                      "own": own, "loop_min": loop}
    lines = ["# The `min_speed` limit against the demonstration's own slowest stretch", "",
             "Windowed speed (windows of 0.15 fitted periods, as in `verify`) over the demonstrated median "
             "speed; `loop`: the settled loop of the default fit (`PeriodicDS(random_state=0)`), rolled out "
             "from the demonstration's first point. Command: `python benchmarks/stall_limit.py -o "
             "benchmarks/results/stall`.", "",
             "| dataset | period (s) | demonstration's slowest | settled loop's slowest | old limit | verdict | "
             "new limit | verdict |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['dataset']} | {r['period_s']:.2f} | {r['demo_slowest']:.3f}× | {r['loop_slowest']:.3f}× | "
                     f"0.3× | {'pass' if r['old_pass'] else '**fail**'} | {r['new_limit']:.3f}× | "
                     f"{'pass' if r['new_pass'] else '**fail**'} |")
    if curves:
        fig = Figure(figsize=(8, 4), layout="constrained")
        ax = fig.add_subplot()
        ax.plot(curves["demo_t"], curves["demo"], color="0.4", label="demonstration")
        ax.plot(curves["loop_t"], curves["loop"], color="C0", label="settled loop (default fit)")
        ax.axhline(0.3, color="C3", ls="--", label="old limit 0.3×")
        ax.axhline(curves["limit"], color="C2", ls=":", label=f"new limit {curves['limit']:.2f}× "
                   f"(half the demonstration's slowest, {curves['own']:.2f}×)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("windowed speed / demonstrated median speed")
        ax.set_title(f"{args.figure}: windowed speed of the demonstration and of the settled loop, and the limits")
        ax.set_ylim(bottom=0)
        ax.legend(loc="upper right", fontsize=8)
        atomic_write(out / "stall_limit.png", lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        lines += ["", f"![windowed speeds on {args.figure}](stall_limit.png)"]
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))
    write_json(out / "results.json", rows)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
