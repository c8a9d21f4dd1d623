"""Replay a learned skill on the simulated Franka Panda (MuJoCo; the ``sim`` extra).

    python examples/simulated_robot.py [--epochs N] [--seconds S] [-o out/]

A synthetic planar loop sized for the arm's workspace is learned and drawn at
the home height, from the home pose, at 1 kHz.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from periodic_ds import Demonstration, PeriodicDS, sim


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--n-init", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("-o", "--output", type=Path, default=None)
    args = ap.parse_args(argv)
    a = np.linspace(0, 6 * np.pi, 600, endpoint=False)
    centre = sim.HOME_EE[:2]
    loop = centre + np.column_stack([0.08 * np.cos(a) + 0.015 * np.cos(2 * a), 0.06 * np.sin(a)])  # metres
    demo = Demonstration(loop, dt=0.02, name="loop")
    model = PeriodicDS(epochs=args.epochs, n_init=args.n_init, random_state=0).fit(demo)
    result = sim.simulate(model, seconds=args.seconds)
    summary = result.summary(loop)
    print(f"simulated {args.seconds:g} s: mean / worst distance to the demonstration "
          f"{1000 * summary['path_to_demo_mean']:.2f} / {1000 * summary['path_to_demo_max']:.2f} mm, "
          f"largest command {result.max_cmd_speed:.3f} m/s (bound {result.speed_bound:.3f} m/s)")
    out = args.output or Path(tempfile.mkdtemp(prefix="periodic-ds-sim-"))
    files = sim.write_outputs(result, out, loop)
    print(f"wrote {len(files)} files to {out}")


if __name__ == "__main__":
    main()
