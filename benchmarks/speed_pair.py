"""One process's default fit and run-time law, for timing two versions of periodic-ds against each other.

Appends one JSON line to OUT: the default ``PeriodicDS(random_state=0).fit(RShape)`` (s, wall), one
``velocity(x)`` of one state (µs, the mean of 50 calls on each of RShape's every 50th samples), a 200 × 200
grid of ``velocity`` (ms) and 16 × 3000 RK4 steps of ``rollout`` (s).  Run it under each version's
environment, alternated pair by pair, e.g.

    farm-bench -n 3 --warmup 1 --timeout 1200 \\
        --vs "sh -c 'exec OLD/bin/python benchmarks/speed_pair.py /tmp/old.jsonl'" \\
        -- sh -c 'exec NEW/bin/python benchmarks/speed_pair.py /tmp/new.jsonl'

and compare the medians of the lines (the warm-up run's line comes first).
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from periodic_ds import PeriodicDS, datasets  # noqa: E402


def main(out: str) -> None:
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    demo = datasets.load("RShape")
    t0 = time.perf_counter()
    model = PeriodicDS(random_state=0).fit(demo)
    fit = time.perf_counter() - t0
    states = demo.positions[::50]
    model.velocity(states[0])
    t0 = time.perf_counter()
    for x in states:
        for _ in range(50):
            model.velocity(x)
    one = (time.perf_counter() - t0) / (50 * len(states))
    lo, hi = demo.positions.min(0), demo.positions.max(0)
    grid = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 200), np.linspace(lo[1], hi[1], 200)), -1).reshape(-1, 2)
    model.velocity(grid)
    t0 = time.perf_counter()
    model.velocity(grid)
    grid_s = time.perf_counter() - t0
    starts = demo.positions[:: len(demo.positions) // 16][:16]
    model.rollout(starts[:1], t_max=1.0, dt=0.01)
    t0 = time.perf_counter()
    model.rollout(starts, t_max=30.0, dt=0.01)
    rollouts = time.perf_counter() - t0
    with open(out, "a") as fh:
        fh.write(json.dumps({"fit_s": fit, "one_us": 1e6 * one, "grid_ms": 1e3 * grid_s, "rollouts_s": rollouts,
                             "energy": model.training_.get("energy")}) + "\n")


if __name__ == "__main__":
    main(sys.argv[1])
