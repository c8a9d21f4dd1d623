"""Disturbances on the simulated Panda: a push and a hold in mid-lap, periodic-ds against the rhythmic DMP.

Fits ``PeriodicDS()`` (defaults, ``random_state=0``) and ``RhythmicDMP()``
(defaults) on U_shape, a 3-D robot recording, and replays both on the
simulated arm from its home pose (:func:`periodic_ds.sim.simulate`, 1 kHz):

* ours: the learned field ``v = f(x)``;
* DMP: clock-driven, rolled out open-loop from the arm's start and
  followed with ``v = ṙ(t) + k (r(t) − x)`` (:func:`periodic_ds.sim.dmp_field`,
  ``k = --gain``); same speed bound as ours.

For each, an undisturbed run, then one with a push of ``--force`` newtons
for 0.2 s and one with a hold of 1 s, both at 1.5 demonstrated periods
(mid-lap, after one settled lap), plus pushes of the ``--sweep`` forces.
The push is along the loop's outward normal at the arm's undisturbed
position then (in the loop's plane, away from its centroid, perpendicular to
the undisturbed velocity).  Recovery (:func:`periodic_ds.sim.recovery_measures`):

* against the demonstration (every lap): the issue's measure;
* against the method's own undisturbed path from one period before the
  disturbance on, so that its accuracy on the loop does not count as a
  slow recovery;

the phase along the demonstration's medoid lap, its progress compared with
the same method's undisturbed run.

Usage::

    python benchmarks/sim_disturb.py [-o benchmarks/reports/sim_disturb]

Writes ``OUT/REPORT.md``, ``OUT/results.json`` and ``OUT/disturbances.png``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from periodic_ds import PeriodicDS  # noqa: E402
from periodic_ds.baselines import RhythmicDMP  # noqa: E402
from periodic_ds.benchmark._data import load_demo  # noqa: E402
from periodic_ds.datasets import estimate_period_seconds  # noqa: E402
from periodic_ds.geometry import point_to_curve_distance  # noqa: E402
from periodic_ds.io import atomic_write, write_json  # noqa: E402
from periodic_ds.sim import (  # noqa: E402
    RECOVERY_WINDOW,
    PandaVelocityController,
    dmp_field,
    recovery_measures,
    reference_loop,
    simulate,
)

DATASET = "U_shape"
PUSH_S, HOLD_S = 0.2, 1.0
AFTER_S = 10.0  # simulated after the disturbance
TARGET_S = 2.0  # the target: back within 2 mm within this time after a 20 N push


def outward(x, v, loop):
    """Unit push direction at ``x`` (3,): in the loop's best-fit plane, away from its centroid, normal to ``v``."""
    c = loop.mean(0)
    normal = np.linalg.svd(loop - c)[2][2]  # the plane's normal: least-spread direction
    t = v / np.linalg.norm(v)
    d = x - c
    d = d - (d @ normal) * normal - (d @ t) * t
    return d / np.linalg.norm(d)


def run_method(name, field, args, ctl, x_start, t_dist, seconds, speed_bound, demo, lap):
    base = simulate(field, seconds, controller=ctl, max_speed=speed_bound)
    k = int(np.argmin(np.abs(base.t - t_dist)))
    direction = outward(base.ee_pos[k], base.ee_vel[k], lap)
    own = base.ee_pos[base.t >= t_dist - args.period]
    scenarios = [("hold 1 s", None, [{"t": t_dist, "duration": HOLD_S}])]
    scenarios += [(f"push {f:g} N", [{"t": t_dist, "duration": PUSH_S, "force": tuple(f * direction)}], None)
                  for f in [args.force] + list(args.sweep)]
    runs_own = own
    # the undisturbed run measured as if pushed: what the loop's own distance to the demonstration contributes
    stop = min(t_dist + PUSH_S + RECOVERY_WINDOW, seconds)
    none = recovery_measures(base.t, base.ee_pos, lap, t_dist, t_dist + PUSH_S, stop=stop, reference=demo,
                             undisturbed=base.ee_pos)
    out = {"undisturbed": {"path_to_demo_mean_mm": 1e3 * float(point_to_curve_distance(own, demo).mean()),
                           "push_direction": direction.tolist(), "to_demo_as_if_pushed": none},
           "scenarios": {}}
    runs = {"undisturbed": base}
    for label, pushes, holds in scenarios:
        res = simulate(field, seconds, controller=ctl, max_speed=speed_bound, pushes=pushes, holds=holds)
        end = t_dist + (HOLD_S if holds else PUSH_S)
        held = holds is not None
        stop = min(end + RECOVERY_WINDOW, seconds)
        to_demo = recovery_measures(res.t, res.ee_pos, lap, t_dist, end, stop=stop, held=held, reference=demo,
                                    undisturbed=base.ee_pos)
        to_own = recovery_measures(res.t, res.ee_pos, lap, t_dist, end, stop=stop, held=held, reference=own,
                                   undisturbed=base.ee_pos)
        summary = res.summary(demo)
        w = (res.t >= t_dist) & (res.t < end)
        out["scenarios"][label] = {
            "to_demo": to_demo, "to_own_loop": to_own,
            "summary_disturbance": summary["disturbances"][0],
            "max_cmd_speed": res.max_cmd_speed, "speed_bound": res.speed_bound,
            "speed_bound_respected": summary["speed_bound_respected"],
            "max_ee_speed_in_window": float(np.linalg.norm(res.ee_vel[w], axis=1).max()),
            "joint_limit_violation": res.joint_limit_violation,
        }
        runs[label] = res
        print(f"{name:4s} {label:12s} max dev {1e3 * to_demo['max_deviation']:6.2f} mm, return "
              f"{_s(to_demo['return_time'])} (own loop {_s(to_own['return_time'])}), skipped "
              f"{100 * to_demo['skipped_share']:.1f}%, shift {100 * to_demo['phase_shift']:+.1f}%", flush=True)
    runs["own_loop"] = runs_own
    return out, runs


def _fit(v):
    return "reused" if v is None else f"{v:.0f} s"


def _s(v):
    return "never" if v is None else f"{v:.2f} s"


def draw(path, runs, demo, t_dist, labels):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.2 * len(labels)))
    axes = fig.subplots(len(labels), 2, squeeze=False)
    colours = {"ours": "tab:blue", "dmp": "tab:red"}
    names = {"ours": "periodic-ds", "dmp": "rhythmic DMP + tracking"}
    for row, label in enumerate(labels):
        dur = HOLD_S if label.startswith("hold") else PUSH_S
        ax_p, ax_d = axes[row]
        ax_p.plot(1e3 * demo[:, 0], 1e3 * demo[:, 1], color="0.75", lw=0.8, label="demonstration (every lap)")
        top = 2.5
        for m, res in runs.items():
            r = res[label]
            win = (r.t >= t_dist - 1.0) & (r.t <= t_dist + 6.0)
            ax_p.plot(1e3 * r.ee_pos[win, 0], 1e3 * r.ee_pos[win, 1], color=colours[m], lw=1.2,
                      label=f"{names[m]}, {t_dist - 1:.1f}–{t_dist + 6:.1f} s")
            k = int(np.argmin(np.abs(r.t - t_dist)))
            ax_p.plot(1e3 * r.ee_pos[k, 0], 1e3 * r.ee_pos[k, 1], "o", color=colours[m], ms=6,
                      label=f"{names[m]}: {label} starts")
            win = (r.t >= t_dist - 1.0) & (r.t <= t_dist + dur + RECOVERY_WINDOW)
            d_own = 1e3 * point_to_curve_distance(r.ee_pos[win], res["own_loop"])
            d_demo = 1e3 * point_to_curve_distance(r.ee_pos[win], demo)
            ax_d.plot(r.t[win], d_own, color=colours[m], lw=1.4, label=f"{names[m]}: to its own undisturbed loop")
            ax_d.plot(r.t[win], d_demo, color=colours[m], lw=0.8, ls=":", label=f"{names[m]}: to the demonstration")
            top = max(top, d_own.max(), d_demo.max())
        ax_d.axvspan(t_dist, t_dist + dur, color="0.85", label=f"{label} ({dur:g} s)")
        ax_d.axhline(2.0, color="k", lw=0.8, ls="--", label="2 mm")
        ax_d.set_ylim(0.0, 1.05 * top)
        ax_p.set(xlabel="x (mm, base frame)", ylabel="y (mm, base frame)", title=f"{label}: end-effector path (x-y)")
        ax_p.set_aspect("equal", adjustable="datalim")
        ax_d.set(xlabel="time (s)", ylabel="distance of the end effector (mm)",
                 title=f"{label}: distance to the loop")
        ax_p.legend(fontsize=7, loc="lower left")
        ax_d.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Simulated Panda, {DATASET}: pushes and a hold in mid-lap, periodic-ds vs rhythmic DMP")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))


def _reading(results, args):
    """Sentences on what the tables show, from the measured numbers."""
    own = {m: results[m]["scenarios"] for m in ("ours", "dmp")}
    main = f"push {args.force:g} N"
    o, d = own["ours"][main]["to_own_loop"], own["dmp"][main]["to_own_loop"]
    lines = [f"- A {args.force:g} N push of 0.2 s moves the velocity-servoed arm only "
             f"{1e3 * o['max_deviation']:.2f} mm (ours) and {1e3 * d['max_deviation']:.2f} mm (DMP) off its own "
             + ("loop: the joint servos resist it, so the 2 mm target is met without leaving the band."
                if max(o["max_deviation"], d["max_deviation"]) <= 2e-3 else
                f"loop; back within 2 mm in {_s(o['return_time'])} (ours) and {_s(d['return_time'])} (DMP).")]
    for f in args.sweep:
        o, d = own["ours"][f"push {f:g} N"]["to_own_loop"], own["dmp"][f"push {f:g} N"]["to_own_loop"]
        later = o["return_time"] > d["return_time"] + 0.02
        farther = o["max_deviation"] > 1.1 * d["max_deviation"] + 5e-4
        verdict = ("the DMP returns sooner: its tracking gain "
                   f"{args.gain:g}/s pulls harder than the learned field's convergence" if later else
                   "ours returns no later")
        verdict += ", ours strays farther" if farther else ", ours strays no farther"
        lines.append(f"- {f:g} N: ours {1e3 * o['max_deviation']:.1f} mm off, back within 2 mm in "
                     f"{_s(o['return_time'])}; DMP {1e3 * d['max_deviation']:.1f} mm, {_s(d['return_time'])} "
                     f"({verdict}; tolerances: +0.02 s, ×1.1 + 0.5 mm).")
    o, d = own["ours"]["hold 1 s"]["to_demo"], own["dmp"]["hold 1 s"]["to_demo"]
    lines.append(f"- Hold of 1 s: ours resumes where it was stopped, skips {100 * o['skipped_share']:.1f}% of the "
                 f"lap and is {100 * -o['phase_shift']:.1f}% of a lap behind an undisturbed run; the DMP's clock "
                 f"runs on, so on release it cuts ahead and skips {100 * d['skipped_share']:.1f}% of the lap "
                 f"({1e3 * own['dmp']['hold 1 s']['to_own_loop']['max_deviation']:.1f} mm off its loop while it "
                 "catches up).")
    none = results["ours"]["undisturbed"]["to_demo_as_if_pushed"]
    lines.append(f"- Against the demonstration the returns mostly measure the loops' own distance to it: undisturbed, "
                 f"ours is up to {1e3 * none['max_deviation']:.1f} mm from the demonstration in that stretch and "
                 f"'returns' in {_s(none['return_time'])} without any push.")
    return lines


def write_report(out_dir, results, args, command):
    main_push = f"push {args.force:g} N"
    lines = [
        f"# Disturbances on the simulated Panda ({DATASET}): periodic-ds against the rhythmic DMP", "",
        f"`{command}` — fit {_fit(results['fit_s'])}, simulation {results['sim_wall_s']:.0f} s wall on "
        f"{os.cpu_count()} cores (shared).", "",
        f"Both methods run on the simulated arm (1 kHz velocity control) from the home pose for "
        f"{results['seconds']:.1f} s; the disturbance starts at {results['t_disturb']:.1f} s (1.5 demonstrated "
        f"periods of {results['period']:.1f} s: mid-lap, after one settled lap). A push is a force along the "
        "loop's outward normal at the end effector for 0.2 s (`mj_applyFT`); a hold blocks the joints rigidly for "
        "1 s while the controller runs on. periodic-ds: `PeriodicDS(random_state=0)` defaults, `v = f(x)`. "
        f"DMP: `RhythmicDMP()` defaults, rolled out open-loop from the arm's start and followed with "
        f"`v = ṙ(t) + {args.gain:g}/s · (r(t) − x)`; both under the model's speed bound "
        f"{results['speed_bound']:.3f} m/s.", "",
        "`return` = seconds after the release until the end effector is back within 2 mm (first time after its "
        "largest deviation; `never` = not within the window). `max dev` = largest distance from the "
        f"disturbance's start to {RECOVERY_WINDOW:g} s after its release (the window measured). "
        "`skipped` = share of the lap the arm advanced beyond what its own undisturbed run "
        "covers in the time it was free to move (from the push's start, or from a hold's release): the part of "
        "the loop it did not trace. `shift` = phase advance minus the undisturbed run's in the same time "
        "(negative: behind). Phase = nearest-point arc length along the demonstration's medoid lap.", "",
        "## Against the demonstration (the issue's measure)", "",
        "The first row measures the undisturbed runs the same way: where a method's own loop is farther than "
        "2 mm from the demonstration, this measure reports that distance, not the disturbance.", "",
        "| scenario | return ours | return DMP | max dev ours (mm) | max dev DMP (mm) | skipped ours | "
        "skipped DMP | shift ours | shift DMP |", "|---|---|---|---|---|---|---|---|---|",
    ]
    for key in ("to_demo", "to_own_loop"):
        if key == "to_own_loop":
            lines += ["", "## Against each method's own undisturbed loop", "",
                      "The same, with the distance to the method's undisturbed path from one period before the "
                      "disturbance on (its accuracy on the loop taken out).", "",
                      "| scenario | return ours | return DMP | max dev ours (mm) | max dev DMP (mm) | skipped ours "
                      "| skipped DMP | shift ours | shift DMP |", "|---|---|---|---|---|---|---|---|---|"]
        rows = [(label, results["ours"]["scenarios"][label][key], results["dmp"]["scenarios"][label][key])
                for label in results["ours"]["scenarios"]]
        if key == "to_demo":
            rows.insert(0, ("none (undisturbed, measured as a 0.2 s push)",
                            results["ours"]["undisturbed"]["to_demo_as_if_pushed"],
                            results["dmp"]["undisturbed"]["to_demo_as_if_pushed"]))
        for label, a, b in rows:
            lines.append(f"| {label} | {_s(a['return_time'])} | {_s(b['return_time'])} | "
                         f"{1e3 * a['max_deviation']:.2f} | {1e3 * b['max_deviation']:.2f} | "
                         f"{100 * a['skipped_share']:.1f}% | {100 * b['skipped_share']:.1f}% | "
                         f"{100 * a['phase_shift']:+.1f}% | {100 * b['phase_shift']:+.1f}% |")
    sc = {m: results[m]["scenarios"][main_push] for m in ("ours", "dmp")}
    met = {key: sc["ours"][key]["return_time"] is not None and sc["ours"][key]["return_time"] < TARGET_S
           for key in ("to_demo", "to_own_loop")}

    def fig(m, key):
        r = sc[m][key]
        return f"{_s(r['return_time'])} (largest deviation {1e3 * r['max_deviation']:.2f} mm)"

    lines += [
        "", "## The issue's target", "",
        f"After a {args.force:g} N push of 0.2 s in mid-lap, back within 2 mm of the loop in under {TARGET_S:g} s. "
        f"To its own undisturbed loop: periodic-ds {fig('ours', 'to_own_loop')} — "
        f"{'met' if met['to_own_loop'] else 'not met'}; DMP {fig('dmp', 'to_own_loop')}. "
        f"To the demonstration: periodic-ds {fig('ours', 'to_demo')} — {'met' if met['to_demo'] else 'not met'}; "
        f"DMP {fig('dmp', 'to_demo')}.", "",
        "## Reading", "",
        *_reading(results, args), "",
        "Undisturbed, each method's settled path is on average "
        f"{results['ours']['undisturbed']['path_to_demo_mean_mm']:.2f} mm (ours) and "
        f"{results['dmp']['undisturbed']['path_to_demo_mean_mm']:.2f} mm (DMP) from the demonstration.", "",
        "Speed bound during the disturbances (largest commanded speed / bound, m/s): "
        + "; ".join(f"{m} {label}: {s['max_cmd_speed']:.3f} / {s['speed_bound']:.3f}"
                    for m in ("ours", "dmp") for label, s in results[m]["scenarios"].items()) + ".", "",
        "![path and distance to the loop](disturbances.png)", "",
    ]
    atomic_write(out_dir / "REPORT.md", lambda tmp: Path(tmp).write_text("\n".join(lines) + "\n"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/reports/sim_disturb"))
    ap.add_argument("--force", type=float, default=20.0, help="The push, N (default 20).")
    ap.add_argument("--sweep", type=float, nargs="*", default=[60.0, 150.0], help="Further pushes, N.")
    ap.add_argument("--gain", type=float, default=10.0, help="DMP tracking gain, 1/s (default 10).")
    ap.add_argument("--model", type=Path, default=None,
                    help="Reuse this fitted model file if it exists, else fit and save it there.")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    demo = load_demo(DATASET)
    pos = np.asarray(demo.positions, float)
    lap = reference_loop(pos)
    args.period = float(estimate_period_seconds(pos, demo.dt))
    t_dist = 1.5 * args.period
    seconds = t_dist + AFTER_S
    t0 = time.perf_counter()
    if args.model is not None and args.model.exists():
        model, fit_s = PeriodicDS.load(args.model), None
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            model = PeriodicDS(random_state=0).fit(demo)
        fit_s = time.perf_counter() - t0
        if args.model is not None:
            model.save(args.model)
    dmp = RhythmicDMP().fit(demo)
    ctl = PandaVelocityController()
    x_start = ctl.reset()
    bound = float(model.system_.speed_limit)
    t1 = time.perf_counter()
    results = {"dataset": DATASET, "period": args.period, "t_disturb": t_dist, "seconds": seconds,
               "speed_bound": bound, "dmp_gain": args.gain, "fit_s": fit_s}
    runs = {}
    for name, field in (("ours", model), ("dmp", dmp_field(dmp, x_start, seconds + 1.0, gain=args.gain))):
        results[name], runs[name] = run_method(name, field, args, ctl, x_start, t_dist, seconds, bound, pos, lap)
    results["sim_wall_s"] = time.perf_counter() - t1
    args.output.mkdir(parents=True, exist_ok=True)
    write_json(args.output / "results.json", results)
    labels = [f"push {args.force:g} N"] + [f"push {f:g} N" for f in args.sweep[-1:]] + ["hold 1 s"]
    draw(args.output / "disturbances.png", runs, pos, t_dist, labels)
    command = "python benchmarks/sim_disturb.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_report(args.output, results, args, command.strip())
    print(f"wrote {args.output / 'REPORT.md'}")


if __name__ == "__main__":
    main()
