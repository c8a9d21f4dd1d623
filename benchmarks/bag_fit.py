"""A ROS bag to a pose skill from the command line, with full defaults: the check of issue 26.

Writes a ROS 2 bag (sqlite3) and a ROS 1 bag of ``geometry_msgs/PoseStamped``
on ``/ee_pose`` at 100 Hz: a loop in a plane tilted by 25° (0.20 × 0.12 m,
3 s per lap) traced four times, the tool tilting by ±15° with the phase
(:func:`periodic_ds.datasets.synthetic_wiping`), beside a second pose topic
``/goal``.  For each, runs ``periodic-ds fit BAG --topic /ee_pose -o
model.safetensors`` (every default), loads the model with ``PeriodicDS.load``
and checks, with :func:`periodic_ds.evaluation.recording_check` (one rollout
from the bag's first pose, settled over its last 1.5 laps):

* a 3-D model with ``dt_`` 0.01 s;
* the settled loop within 2 % mean and 6 % worst of the bag's diagonal;
* ``system_.orientation_target(x)`` on the settled loop within 3° of the
  recorded orientation nearest in position.

    python benchmarks/bag_fit.py [-o benchmarks/results/bag_fit]

Prints the figures and a verdict; writes ``results.json`` there.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch

from periodic_ds import PeriodicDS, datasets
from periodic_ds.benchmark._report import PrintedReport
from periodic_ds.evaluation import recording_check

LIMITS = {"loop_mean_rel": 0.02, "loop_worst_rel": 0.06, "orientation_error_deg_max": 3.0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default="benchmarks/results/bag_fit")
    args = ap.parse_args(argv)
    report = PrintedReport("A ROS bag to a pose skill from the command line",
                           "python benchmarks/bag_fit.py -o benchmarks/results/bag_fit", __doc__.split("\n\n")[0])
    say = report.say
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    demo = datasets.synthetic_wiping(n_laps=4, n_per_lap=300, period=3.0, plane_tilt_deg=25.0)
    beside = datasets.synthetic_wiping(n_laps=4, n_per_lap=300, period=3.0, center=(0.5, 0.2, 0.3), name="goal")
    results = []
    for ros in (2, 1):
        bag = out / ("recording.bag" if ros == 1 else "recording")
        if bag.exists():
            shutil.rmtree(bag) if bag.is_dir() else bag.unlink()
        datasets.write_bag(bag, {"/ee_pose": demo, "/goal": beside}, ros=ros)
        model_path = out / f"model_ros{ros}.safetensors"
        cli = Path(sys.executable).with_name("periodic-ds")
        t0 = time.perf_counter()
        run = subprocess.run([str(cli), "fit", str(bag), "--topic", "/ee_pose", "-o", str(model_path), "--quiet"],
                             capture_output=True, text=True)
        fit_s = time.perf_counter() - t0
        if run.returncode != 0:
            raise SystemExit(f"periodic-ds fit failed on the ROS {ros} bag:\n{run.stdout}\n{run.stderr}")
        model = PeriodicDS.load(model_path)
        check = recording_check(model, [datasets.load_bag(bag, topic="/ee_pose")])
        figures = {k: check[k] for k in ("loop_mean_rel", "loop_worst_rel", "orientation_error_deg_mean",
                                          "orientation_error_deg_max", "lap_time", "recorded_lap_time")}
        passed = {k: bool(figures[k] <= v) for k, v in LIMITS.items()}
        passed.update(dim=model.n_features_in_ == 3, dt=model.dt_ == 0.01)
        results.append({"ros": ros, "fit_s": fit_s, "dim": int(model.n_features_in_), "dt": float(model.dt_),
                        "energy": model.training_["energy"], "attempts": model.training_["attempts"],
                        "cli_output": run.stdout.strip().splitlines(), **figures, "passed": passed,
                        "all_passed": all(passed.values())})
        r = results[-1]
        say(f"ROS {ros} bag: fitted from the command line in {fit_s:.0f} s ({r['energy']} energy, "
              f"{r['attempts']} training(s)); {r['dim']}-D model, dt_ = {r['dt']:g} s")
        for line in r["cli_output"]:
            say(f"  | {line}")
        say(f"  settled loop: mean {100 * r['loop_mean_rel']:.3f}% / worst {100 * r['loop_worst_rel']:.3f}% of the "
              "bag's diagonal (limits 2% / 6%)")
        say(f"  orientation_target on the settled loop: mean {r['orientation_error_deg_mean']:.3f} deg, max "
              f"{r['orientation_error_deg_max']:.3f} deg from the recorded one nearest in position (limit 3 deg)")
        say(f"  lap time {r['lap_time']:.3f} s (recorded {r['recorded_lap_time']:.3f} s)")
        say(f"  verdict: {'PASS' if r['all_passed'] else 'FAIL ' + str(passed)}")
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    report.write(out / "REPORT.md")
    say(f"wrote {out / 'results.json'} and {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
