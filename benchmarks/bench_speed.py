"""Speed benchmark: training, GP fit, control step, grids and rollouts, medians of repeated runs.

Thin wrapper around :func:`periodic_ds.benchmark._speed.run` (also ``periodic-ds benchmark --speed``).

Usage::

    python benchmarks/bench_speed.py [-o benchmarks/results/speed.json] [--quick] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MPLBACKEND", "Agg")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=None, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="fewer epochs and repeats (a smoke test)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from periodic_ds.benchmark._speed import run

    run(args.output, quick=args.quick, repeats=args.repeats)


if __name__ == "__main__":
    main()
