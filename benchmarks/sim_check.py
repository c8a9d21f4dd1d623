"""Issue 4's check: the learned systems replayed on the simulated Franka Panda.

For each robot-writing shape ("Z", "J" planar; "U", "T" 3-D, paper
section IV.C) fit a model with the defaults (or reuse ``<out>/<shape>/model.safetensors``),
start the simulated arm at its home pose, run the 1 kHz Cartesian velocity
controller for ``--seconds`` and measure, over the last half of the run:

* the distance of the actual end-effector path to the demonstration (3-D for
  U and T, x-y for the planar Z and J, whose height is held), mean and worst;
* ``|V − c| / c`` along the actual path;
* the commanded speed against the model's bound, and the joint limits.

It also rolls the learned system out kinematically from the same start
(the ideal, "simulation" curves of the paper's Figs. 8-9) to separate
learning error from the robot's tracking error.

Run::

    python benchmarks/sim_check.py -o benchmarks/results/sim [--render]

and it writes ``<out>/<shape>/`` (trajectory.npz, summary.json, figures),
``<out>/results.json`` and ``<out>/REPORT.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from periodic_ds import PeriodicDS, datasets  # noqa: E402
from periodic_ds.evaluation import write_json  # noqa: E402
from periodic_ds.geometry import point_to_curve_distance  # noqa: E402
from periodic_ds.sim import HOME_EE, render_frames, simulate, write_outputs  # noqa: E402

SHAPES = ["U_shape", "T_shape", "Z_shape", "J_shape"]
#: extra runs: label -> (dataset, hyperparameters); the paper's choice of periodic pair for the 3-D letters
VARIANTS = {"U_shape_xy": ("U_shape", {"plane": (0, 1)}), "T_shape_xy": ("T_shape", {"plane": (0, 1)})}
LIMITS = {"mean_mm": 2.0, "worst_mm": 6.0, "V_rel": 0.02}


def check(label, out, seconds, render, refit):
    name, params = VARIANTS.get(label, (label, {}))
    folder = out / label
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "model.safetensors"
    demo = datasets.load(name)
    t0 = time.perf_counter()
    if path.exists() and not refit:
        model = PeriodicDS.load(path)
        fit_s = None
    else:
        model = PeriodicDS(random_state=0, **params).fit(demo)
        model.save(path)
        fit_s = time.perf_counter() - t0
    result = simulate(model, seconds=seconds)
    demo_pos = model.demonstrations_[0]
    files = write_outputs(result, folder, demo_pos, extra_summary={"dataset": name, "params": params, "fit_s": fit_s})
    summary = json.loads(files["summary"].read_text())  # the summary it computed, not a second one
    if render:
        try:
            render_frames(result, folder)
        except Exception as exc:  # rendering is optional: record why it did not happen
            summary["render_error"] = f"{type(exc).__name__}: {exc}"
    # the ideal kinematic rollout from the home position (the paper's "simulation" curves)
    start = HOME_EE if model.n_features_in_ == 3 else HOME_EE[:2]
    ideal = model.rollout(start, t_max=seconds, dt=0.01)
    d = point_to_curve_distance(ideal[len(ideal) // 2:], demo_pos)
    summary.update({"ideal_mean": float(d.mean()), "ideal_max": float(d.max())})
    return summary


def _row(name, s):
    mean, worst = 1e3 * s["path_to_demo_mean"], 1e3 * s["path_to_demo_max"]
    vdev = s.get("V_rel_dev_max", float("nan"))
    ok = (mean <= LIMITS["mean_mm"] and worst <= LIMITS["worst_mm"] and vdev <= LIMITS["V_rel"]
          and s["speed_bound_respected"] and not s["joint_limit_violation"])
    return (f"| {name} | {s['path_to_demo_space']} | {mean:.2f} | {worst:.2f} | {1e3 * s['ideal_mean']:.2f} | "
            f"{1e3 * s['ideal_max']:.2f} | {100 * s.get('V_rel_dev_mean', float('nan')):.2f}% | {100 * vdev:.2f}% | "
            f"{s['max_cmd_speed']:.3f} / {s['speed_bound']:.3f} | {s['worst_joint_margin_rad']:.3f} | "
            f"{1e3 * s['tracking_error_mean']:.2f} | {s['real_time_factor']:.2f} | {'yes' if ok else 'no'} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/sim"))
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--shapes", nargs="*", default=SHAPES + list(VARIANTS),
                    help=f"datasets and variants (default all: {', '.join(SHAPES + list(VARIANTS))})")
    ap.add_argument("--render", action="store_true", help="Also write a frame strip (needs EGL).")
    ap.add_argument("--refit", action="store_true", help="Refit even where a model file exists.")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    args.output.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.shapes:
        results[name] = check(name, args.output, args.seconds, args.render, args.refit)
        print(_row(name, results[name]), flush=True)
    write_json(args.output / "results.json", results)
    lines = [
        "# Simulated Franka Panda: learned systems replayed from the home pose",
        "",
        f"`python benchmarks/sim_check.py -o {args.output}` — {args.seconds:g} s at 1 kHz per shape, "
        f"{os.cpu_count()} cores. Measured over the last half of the run. Limits: mean ≤ {LIMITS['mean_mm']} mm, "
        f"worst ≤ {LIMITS['worst_mm']} mm, max |V−c|/c ≤ {100 * LIMITS['V_rel']:.0f}%, speed bound and joint "
        "limits respected. \"ideal\" is the learned system integrated kinematically from the same start "
        "(no robot). `*_xy` rows use the paper's periodic pair (x, y) instead of the default PCA plane.",
        "",
        "| shape | space | robot mean (mm) | robot worst (mm) | ideal mean (mm) | ideal worst (mm) | "
        "mean abs(V−c)/c | max abs(V−c)/c | max cmd speed / bound (m/s) | min joint margin (rad) | "
        "velocity tracking error (mm/s) | real-time factor | pass |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_row(n, s) for n, s in results.items()]
    (args.output / "REPORT.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output / 'REPORT.md'}")


if __name__ == "__main__":
    main()
