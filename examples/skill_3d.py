"""A 3-D skill (paper section III.D, eq. 16): a loop drawn on a tilted plane with a varying height.

    python examples/skill_3d.py [--epochs N]

The periodic pair is the plane of largest spread; the third coordinate is
tracked as z ≈ f(p).  A start off the surface converges onto the loop.
"""

from __future__ import annotations

import argparse

import numpy as np

from periodic_ds import Demonstration, PeriodicDS


def tilted_loop(n_laps: int = 3, per_lap: int = 200, dt: float = 0.02) -> Demonstration:
    a = np.linspace(0, 2 * np.pi * n_laps, n_laps * per_lap, endpoint=False)
    p = np.column_stack([0.12 * np.cos(a), 0.08 * np.sin(a), 0.01 * np.sin(2 * a)])  # metres
    tilt = np.deg2rad(25.0)
    rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    return Demonstration(p @ rot.T + [0.4, 0.0, 0.3], dt=dt, name="tilted loop")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--n-init", type=int, default=5)
    args = ap.parse_args(argv)
    demo = tilted_loop()
    model = PeriodicDS(epochs=args.epochs, n_init=args.n_init, random_state=0).fit(demo)
    system = model.system_
    print(system)
    print(f"plane normal {np.round(system.frame_basis[:, 2], 3).tolist()}, learned from {model.laps_['mode']} laps")
    start = system.from_plane(system.to_plane(demo.positions[0]), offset=0.03)  # 3 cm off the surface
    path = system.rollout(start, t_max=20.0, dt=0.01)
    lifted = system.from_plane(system.to_plane(path[-1]))
    print(f"height error after 20 s: {1000 * np.linalg.norm(path[-1] - lifted):.3f} mm "
          f"(started at 30 mm; decays as exp(-{system.track_gain:g} t))")
    print(f"V at the end: {system.energy(path[-1]):.4f} (the loop is V = {system.level:g})")


if __name__ == "__main__":
    main()
