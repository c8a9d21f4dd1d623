"""The learned systems replayed on the simulated Franka Panda.

For each robot-writing shape ("Z", "J" planar; "U", "T" 3-D, paper
section IV.C) fit a model with the defaults (or reuse ``<out>/<shape>/model.safetensors``),
start the simulated arm at its home pose, run the 1 kHz Cartesian velocity
controller for ``--seconds`` and measure, over the last half of the run:

* the distance of the actual end-effector path to the demonstration (all its
  laps; 3-D for U and T, x-y for the planar Z and J, whose height is held),
  mean and worst;
* ``|V − c| / c`` along the actual path;
* the commanded speed against the model's bound, and the joint limits.

It also rolls the learned system out kinematically from the same start
(the ideal, "simulation" curves of the paper's Figs. 8-9) to separate
learning error from the robot's tracking error.

Run::

    python benchmarks/sim_check.py -o benchmarks/results/sim [--render] [--seeds 1 2 3 4]

and it writes ``<out>/<shape>/`` (trajectory.npz, summary.json, figures),
``<out>/results.json`` and ``<out>/REPORT.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from periodic_ds import PeriodicDS, datasets  # noqa: E402
from periodic_ds.geometry import point_to_curve_distance  # noqa: E402
from periodic_ds.io import write_json  # noqa: E402
from periodic_ds.sim import HOME_EE, render_frames, simulate, write_outputs  # noqa: E402

SHAPES = ["U_shape", "T_shape", "Z_shape", "J_shape"]
#: extra runs: label -> (dataset, hyperparameters); the paper's choice of periodic pair for the 3-D letters
VARIANTS = {"U_shape_xy": ("U_shape", {"plane": (0, 1)}), "T_shape_xy": ("T_shape", {"plane": (0, 1)}),
            # the paper's use of the data: every lap, not the medoid lap the default learns 3-D skills from
            "U_shape_all": ("U_shape", {"laps": "all"}), "T_shape_all": ("T_shape", {"laps": "all"})}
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
    demo_pos = demo.positions  # every lap: the model may have learned from one (``laps``)
    files = write_outputs(result, folder, demo_pos, extra_summary={"dataset": name, "params": params, "fit_s": fit_s})
    summary = json.loads(files["summary"].read_text())  # the summary it computed, not a second one
    if render:
        try:
            render_frames(result, folder)
        except Exception as exc:  # rendering is optional: record why it did not happen
            summary["render_error"] = f"{type(exc).__name__}: {exc}"
    ideal = ideal_rollout(model, demo_pos, seconds)
    summary.update({"ideal_mean": ideal["mean"], "ideal_max": ideal["worst"]})
    return summary


def ideal_rollout(model, demo_pos, seconds):
    """The learned system integrated kinematically from the home position (the paper's "simulation" curves):
    distance of the last half to the demonstration (mean, worst) and the largest ``|V − c| / c`` there."""
    start = HOME_EE if model.n_features_in_ == 3 else HOME_EE[:2]
    path = model.rollout(start, t_max=seconds, dt=0.01)
    half = path[len(path) // 2:]
    d = point_to_curve_distance(half, np.asarray(demo_pos)[:, :model.n_features_in_])
    vdev = np.abs(model.energy(half) - model.level_) / model.level_
    return {"mean": float(d.mean()), "worst": float(d.max()), "V_rel_dev_max": float(vdev.max())}


def seed_sweep(name, seeds, seconds):
    """Ideal rollouts (no robot) from the home position of default fits with other ``random_state`` values."""
    demo = datasets.load(name)
    rows = []
    for seed in seeds:
        model = PeriodicDS(random_state=seed).fit(demo)
        rows.append({"seed": seed, **ideal_rollout(model, demo.positions, seconds),
                     "attempts": model.training_.get("attempts"), "passed": model.training_.get("passed")})
    return rows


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
    ap.add_argument("--seeds", type=int, nargs="*", default=[],
                    help="Also fit U and T with these random_state values (ideal rollouts only, no robot).")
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
        f"`python benchmarks/sim_check.py {' '.join(sys.argv[1:] if argv is None else argv)}` — "
        f"{args.seconds:g} s at 1 kHz per shape, "
        f"{os.cpu_count()} cores. Measured over the last half of the run. Limits: mean ≤ {LIMITS['mean_mm']} mm, "
        f"worst ≤ {LIMITS['worst_mm']} mm, max |V−c|/c ≤ {100 * LIMITS['V_rel']:.0f}%, speed bound and joint "
        "limits respected. \"ideal\" is the learned system integrated kinematically from the same start "
        "(no robot). `*_xy` rows use the paper's periodic pair (x, y) instead of the default PCA plane; "
        "`*_all` rows learn from every lap (`laps=\"all\"`, the paper's use of the data) instead of the "
        "medoid lap that the default (`laps=\"auto\"`) picks for 3-D skills.",
        "",
        "| shape | space | robot mean (mm) | robot worst (mm) | ideal mean (mm) | ideal worst (mm) | "
        "mean abs(V−c)/c | max abs(V−c)/c | max cmd speed / bound (m/s) | min joint margin (rad) | "
        "velocity tracking error (mm/s) | real-time factor | pass |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [_row(n, s) for n, s in results.items()]
    if args.seeds:
        sweep = {name: seed_sweep(name, args.seeds, args.seconds) for name in ("U_shape", "T_shape")}
        write_json(args.output / "seeds.json", sweep)
        lines += ["", f"## Other seeds (`--seeds {' '.join(map(str, args.seeds))}`)", "",
                  "Default fits with other `random_state` values, rolled out kinematically from the home position "
                  "(the robot's own error adds under 0.1 mm to these above). Distances to all laps in 3-D, over the "
                  "last half.", "",
                  "| shape | seed | mean (mm) | worst (mm) | max abs(V−c)/c | restarts | rollout check passed | "
                  "within 2 / 6 mm |", "|---|---|---|---|---|---|---|---|"]
        for name, rows in sweep.items():
            for r in rows:
                ok = r["mean"] <= LIMITS["mean_mm"] / 1e3 and r["worst"] <= LIMITS["worst_mm"] / 1e3
                lines.append(f"| {name} | {r['seed']} | {1e3 * r['mean']:.2f} | {1e3 * r['worst']:.2f} | "
                             f"{100 * r['V_rel_dev_max']:.2f}% | {r['attempts']} | {r['passed']} | "
                             f"{'yes' if ok else 'no'} |")
                print(lines[-1], flush=True)
    (args.output / "REPORT.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {args.output / 'REPORT.md'}")


if __name__ == "__main__":
    main()
