"""Untidy robot recordings, fitted with the defaults: lead-ins, tails, drift, uneven laps and one that does not close.

:func:`periodic_ds.datasets.synthetic_recordings` makes six pose recordings
like the one of issue 26 (about two laps each at 100 Hz, position and
roll-pitch-yaw, a height that drifts between laps; lead-ins from the home
pose, tails, and one demonstration whose second lap is drawn beside the
first).  They are written as ``t,x,y,z,roll,pitch,yaw`` CSV files and read
back with :func:`periodic_ds.datasets.load_file` (the Euler path of a real
recorder), then fitted by ``PeriodicDS(random_state=SEED)`` through the Python
API and checked with :func:`periodic_ds.evaluation.recording_check` against
the kept, trimmed recordings:

* settled loop within 3 % mean / 8 % worst of the recordings' diagonal;
* lap time within 5 % of the recorded laps' median;
* tool orientation ``R*(x)`` within 5° of the recorded one nearest in position, on average.

    python benchmarks/untidy.py [--seed 0] [--seeds 3] [-o benchmarks/results/untidy]

Prints the figures and a verdict per seed; writes ``results.json`` and the models there.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from periodic_ds import PeriodicDS, datasets
from periodic_ds.benchmark._report import PrintedReport
from periodic_ds.errors import RecordingWarning
from periodic_ds.evaluation import recording_check

LIMITS = {"loop_mean_rel": 0.03, "loop_worst_rel": 0.08, "lap_time_error": 0.05, "orientation_error_deg_mean": 5.0}


def recordings_as_files(seed: int, folder: Path) -> list:
    """The six recordings, written as roll-pitch-yaw CSV files and read back (radians, ROS's 'xyz')."""
    out = []
    for d in datasets.synthetic_recordings(seed=seed):
        rpy = Rotation.from_quat(d.orientations).as_euler("xyz")
        path = folder / f"{d.name.replace('[', '_').replace(']', '')}.csv"
        np.savetxt(path, np.column_stack([d.times, d.positions, rpy]), delimiter=",",
                   header="t,x,y,z,roll,pitch,yaw", comments="")
        out.append((datasets.load_file(path, name=d.name), d.meta["truth"]))
    return out


def run(seed: int, folder: Path, out: Path) -> dict:
    loaded = recordings_as_files(seed, folder)
    demos = [d for d, _ in loaded]
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        model = PeriodicDS(random_state=seed).fit(demos)
    fit_s = time.perf_counter() - t0
    model.save(out / f"model_seed{seed}.safetensors")
    notes = [str(w.message) for w in caught if issubclass(w.category, RecordingWarning)]
    screening = model.training_["screening"]
    out_names = {r["name"] for r in screening["left_out"]}
    trimmed = {r["name"]: r for r in screening["trimmed"]}
    kept = []
    for d, _ in loaded:
        if d.name in out_names:
            continue
        r = trimmed.get(d.name)
        kept.append(d.crop(r["lead_in"], d.n_points - r["tail"]) if r else d)
    check = recording_check(model, kept)
    figures = {k: check[k] for k in ("loop_mean_rel", "loop_worst_rel", "lap_time", "recorded_lap_time",
                                      "lap_time_error", "orientation_error_deg_mean", "orientation_error_deg_max")}
    truth = {d.name: t for d, t in loaded}
    passed = {k: bool(figures[k] <= v) for k, v in LIMITS.items()}
    return {"seed": seed, "fit_s": fit_s, "notes": notes, "left_out": sorted(out_names),
            "truly_not_closing": sorted(n for n, t in truth.items() if not t["closes"]),
            "trimmed_s": {n: [r["lead_in_s"], r["tail_s"]] for n, r in trimmed.items()},
            "true_lead_tail_s": {n: [t["lead_in_s"], t["tail_s"]] for n, t in truth.items()},
            "true_mean_period_s": float(np.mean([t["period"] for n, t in truth.items() if n not in out_names])),
            "energy": model.training_["energy"], "attempts": model.training_["attempts"],
            **figures, "passed": passed, "all_passed": all(passed.values())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="first seed (recordings and fit)")
    ap.add_argument("--seeds", type=int, default=1, help="how many seeds")
    ap.add_argument("-o", "--out", default="benchmarks/results/untidy")
    args = ap.parse_args(argv)
    report = PrintedReport("Untidy pose recordings fitted with the defaults",
                           "python benchmarks/untidy.py --seeds 3 -o benchmarks/results/untidy",
                           __doc__.split("\n\n")[0])
    say = report.say
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seed, args.seed + args.seeds):
            r = run(seed, Path(tmp), out)
            results.append(r)
            say(f"seed {seed}: fitted {6 - len(r['left_out'])} of 6 in {r['fit_s']:.0f} s "
                  f"({r['energy']} energy, {r['attempts']} training(s)); left out {r['left_out']} "
                  f"(the one that does not close: {r['truly_not_closing']})")
            for note in r["notes"]:
                say(f"  note: {note}")
            say(f"  settled loop: mean {100 * r['loop_mean_rel']:.2f}% / worst {100 * r['loop_worst_rel']:.2f}% of "
                  f"the diagonal (limits 3% / 8%)")
            say(f"  lap time {r['lap_time']:.3f} s against {r['recorded_lap_time']:.3f} s recorded: "
                  f"{100 * r['lap_time_error']:.2f}% (limit 5%)")
            say(f"  orientation: mean {r['orientation_error_deg_mean']:.2f} deg, max "
                  f"{r['orientation_error_deg_max']:.2f} deg from the recorded one nearest in position (limit 5 "
                  "deg mean)")
            say(f"  verdict: {'PASS' if r['all_passed'] else 'FAIL ' + str(r['passed'])}")
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    report.write(out / "REPORT.md")
    say(f"wrote {out / 'results.json'} and {out / 'REPORT.md'}")


if __name__ == "__main__":
    main()
