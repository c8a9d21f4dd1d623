"""Pose skill on the simulated Panda: a wiping loop whose tool tilts ±15° along the way.

Fits :class:`periodic_ds.PeriodicDS` on :func:`periodic_ds.datasets.synthetic_wiping`
(positions and orientations), replays it on the simulated arm from ``Q_HOME``
and measures, on the settled loop (the last half of the run), the angle
between the tool and (a) the model's target ``R*(p)``, (b) the nearest
demonstrated orientation; also the path distance and the joint speeds
relative to their limits.

    python benchmarks/pose_sim.py [-o benchmarks/results/pose] [--seconds 20]

Writes ``REPORT.md``, ``results.json`` and ``orientation_error.png`` there.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from periodic_ds import PeriodicDS  # noqa: E402
from periodic_ds.datasets import synthetic_wiping  # noqa: E402
from periodic_ds.sim import JOINT_VELOCITY_LIMITS, simulate  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default="benchmarks/results/pose")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--tilt", type=float, default=15.0, help="tilt amplitude, degrees")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    demo = synthetic_wiping(n_laps=3, n_per_lap=200, period=4.0, tilt_deg=args.tilt)
    t0 = time.perf_counter()
    model = PeriodicDS(random_state=args.seed).fit(demo)
    fit_s = time.perf_counter() - t0
    res = simulate(model, seconds=args.seconds, record_every=5)
    summary = res.summary(demo.positions, orientations=demo.orientations)
    err_model = res.orientation_error_deg()
    err_demo = res.orientation_error_deg(demo.orientations, demo.positions)
    late = res.t >= 0.5 * res.t[-1]
    results = {
        "demonstration": {"kind": "synthetic_wiping", "n_laps": 3, "n_per_lap": 200, "period_s": 4.0,
                          "tilt_deg": args.tilt},
        "seed": args.seed, "seconds": args.seconds, "fit_s": fit_s,
        "wall_time_s": summary["wall_time_s"],
        "orientation_error_deg_mean": summary["orientation_error_deg_mean"],
        "orientation_error_deg_max": summary["orientation_error_deg_max"],
        "orientation_to_demo_deg_mean": summary["orientation_to_demo_deg_mean"],
        "orientation_to_demo_deg_max": summary["orientation_to_demo_deg_max"],
        "orientation_to_demo_deg_start": float(err_demo[0]),
        "path_to_demo_mean_mm": 1e3 * summary["path_to_demo_mean"],
        "path_to_demo_max_mm": 1e3 * summary["path_to_demo_max"],
        "max_joint_speed_ratio": float((np.abs(res.qdot) / JOINT_VELOCITY_LIMITS).max()),
        "max_angular_speed_cmd": float(np.linalg.norm(res.ee_cmd_ang_vel, axis=1).max()),
        "angular_speed_bound": float(model.system_.attitude.max_angular_speed),
        "passed_3deg": bool(summary["orientation_to_demo_deg_max"] < 3.0),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")

    fig, ax = plt.subplots(figsize=(7, 4.4))
    ax.semilogy(res.t, np.maximum(err_model, 1e-4), label="to the model's target R*(p)")
    ax.semilogy(res.t, np.maximum(err_demo, 1e-4), label="to the nearest demonstrated orientation", alpha=0.8)
    ax.axhline(3.0, color="k", ls="--", lw=0.8, label="3° limit")
    ax.axvspan(res.t[late][0], res.t[-1], color="0.9", zorder=0, label="settled loop (measured)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("orientation error (deg)")
    ax.set_title(f"Pose skill on the simulated Panda: wiping, tool tilting ±{args.tilt:g}°")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)  # below the axes, off the data
    fig.tight_layout()
    fig.savefig(out / "orientation_error.png", dpi=120)
    plt.close(fig)

    r = results
    rows = [("tool orientation to the model's target R*(p), deg", "orientation_error_deg", 3),
            ("tool orientation to the nearest demonstrated orientation, deg", "orientation_to_demo_deg", 3),
            ("path to the demonstration, mm", "path_to_demo", 2)]
    table = "\n".join(f"| {label} | {r[key + ('_mean_mm' if nd == 2 else '_mean')]:.{nd}f} | "
                      f"{r[key + ('_max_mm' if nd == 2 else '_max')]:.{nd}f} |" for label, key, nd in rows)
    report = f"""# Pose skill on the simulated Panda

`python benchmarks/pose_sim.py -o {args.out} --seconds {args.seconds:g} --tilt {args.tilt:g} --seed {args.seed}`

A synthetic wiping loop (`periodic_ds.datasets.synthetic_wiping`: a 0.20 × 0.12 m horizontal ellipse
at (0.42, 0, 0.45) m with a 1 cm height wave, 4 s per lap, 3 laps) whose tool tilts by
{args.tilt:g}° · sin θ about the world x axis.  `PeriodicDS(random_state={args.seed})` (defaults; the
orientation tracker uses `track_gain`) is fitted in {r['fit_s']:.1f} s, then replayed on the
simulated arm from `Q_HOME` for {args.seconds:g} s (the start orientation is
{r['orientation_to_demo_deg_start']:.1f}° from the nearest demonstrated one).  Measured on the settled
loop, the last half of the run:

| measure | mean | max |
|---|---|---|
{table}

Largest joint speed / its limit over the run: {r['max_joint_speed_ratio']:.3f}.  Largest commanded angular
speed {r['max_angular_speed_cmd']:.2f} rad/s (bound {r['angular_speed_bound']:.2f} rad/s).
Within 3° of the demonstration on the settled loop: **{'yes' if r['passed_3deg'] else 'no'}**.

![orientation error](orientation_error.png)

The error to the nearest demonstrated orientation includes the phase mismatch of "nearest in
position" (the demonstration's samples are {360 / 200:.1f}° of phase apart) and the GP's fit of r(p);
the error to the model's target is the arm's tracking alone.
"""
    (out / "REPORT.md").write_text(report)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
