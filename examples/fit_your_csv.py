"""Fit your own demonstration from a CSV file, check it, replay it faster, and save it.

    python examples/fit_your_csv.py [demo.csv] [--epochs N] [-o model.safetensors]

Without a file, one is written first: three laps of a hand-drawn-like loop
sampled at 50 Hz (columns t, x, y).  The time column is read from the file.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from periodic_ds import PeriodicDS, datasets
from periodic_ds.verify import verify


def write_example_csv(path: Path) -> Path:
    t = np.arange(0, 3 * 4.0, 0.02)  # three laps of 4 s at 50 Hz
    a = 2 * np.pi * t / 4.0
    x = np.column_stack([t, 0.1 * np.cos(a) + 0.02 * np.cos(3 * a), 0.07 * np.sin(a)])  # metres
    np.savetxt(path, x, delimiter=",", header="t,x,y", comments="")
    return path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("csv", nargs="?", type=Path)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--n-init", type=int, default=5)
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="periodic-ds-example-"))
    path = args.csv or write_example_csv(work / "demo.csv")
    demo = datasets.load_file(path)
    print(f"read {path}: {demo.n_points} samples, dt = {demo.dt:.4f} s")

    model = PeriodicDS(epochs=args.epochs, n_init=args.n_init, random_state=0).fit(demo)
    print(f"learned: centre {np.round(model.center_, 4).tolist()}, speed bound {model.max_speed_:.3f} units/s, "
          f"period {model.period_:.2f} s")

    system = model.system_
    if system.tangential == "phase":
        print(f"replays the demonstrated timing: one lap in {system.lap_time:.2f} s; system.with_tempo(2) runs "
              f"the same loop in {system.with_tempo(2.0).lap_time:.2f} s")
    else:
        print(f"replays the demonstrated speed ({model.training_.get('phase_reason')})")

    report = verify(model, grid=80, basin=4)
    print(report.table())
    out = model.save(args.output or work / "model.safetensors")
    print(f"saved {out}; PeriodicDS.load(path) reads it back")


if __name__ == "__main__":
    main()
