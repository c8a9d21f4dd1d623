"""Soak run of the real-time controller: 10⁷ steps at 1 kHz (2.8 h of simulated time) with sensor faults.

The model is fitted with small, fast settings (``PeriodicDS(epochs=300, n_init=1, gp_max_points=150,
random_state=0)`` on the synthetic rose, two laps of 120 samples: the test suite's ``small_model``).
Then :meth:`PeriodicDS.controller` ``(dt=0.001, max_acceleration=A)`` closes the loop on a simulated plant
whose state integrates the commanded velocity (``x += u dt``), starting on the demonstration, while the
sensor it reads is faulted on a fixed schedule (one fault every 100 s of simulated time, kinds in turn):

* **NaN**: one or both coordinates read NaN for 1-200 steps;
* **spike**: the reading is off by 2-10 demonstration diagonals for 1-5 steps;
* **stale**: the reading repeats its last value for 10-200 steps (a frozen driver);
* **jump**: the true state is moved (the robot is pushed) across the loop, onto its centre, or 1-3
  diagonals outside it.

Checked at every step: the command is finite; its norm is at most the speed bound; its change is at most
``A · dt``.  The tolerances are rounding, not slack: the controller scales a command into the bound by
``L / ‖u‖``, so its norm is ``L (1 ± a few ε)``, and ``‖u_k − u_{k−1}‖`` is computed from two rounded
vectors, so it can exceed ``A dt`` by about ``ε (‖u_k‖ + ‖u_{k−1}‖)``; both are checked against
``8 ε`` of the quantities involved (ε = 2.2e-16).  After each fault, the distance of the true state to the
learned loop (the settled rollout's last period, 1 ms apart) is sampled every 10 ms until it is within
the re-acquisition bound (1 % of the demonstration's diagonal), and that time must be within 5 periods.
Memory: the process's RSS is sampled every 10⁵ steps and ``tracemalloc`` traces two windows of 2·10⁵
steps (after the warm-up and at the end); a leak of one small object per step would show as megabytes.

The same schedule then runs through the C export: ``model.export_c`` compiled with
``cc -std=c99 -O2 -lm`` beside ``benchmarks/soak_harness.c``, which drives the public
``periodic_ds_velocity`` with the same limits (the robot's side of the loop, written in C).

Usage::

    python benchmarks/soak.py -o benchmarks/reports/soak [--steps 10000000] [--no-c] [--no-python]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)

from tqdm import tqdm  # noqa: E402

from periodic_ds import PeriodicDS, datasets  # noqa: E402

HERE = Path(__file__).resolve().parent
FIT = dict(epochs=300, n_init=1, gp_max_points=150, random_state=0)
DT = 0.001
EVERY = 100_000  # steps between faults (100 s of simulated time)
KINDS = ("nan", "spike", "stale", "jump")
EPS = np.finfo(float).eps
REACQ_FRACTION = 0.01  # of the demonstration's diagonal: back on the loop
REACQ_PERIODS = 5.0  # allowed time to get there, in periods of the learned motion


def fit_model():
    demo = datasets.synthetic("rose", n_loops=2, points_per_loop=120, noise=0.0, random_state=0)
    t0 = time.perf_counter()
    model = PeriodicDS(**FIT).fit(demo)
    return model, demo, time.perf_counter() - t0


def learned_loop(model, demo) -> np.ndarray:
    """The settled rollout's last period, sampled every ``DT``: points along the learned loop (m, 2)."""
    period = float(model.period_)
    path = model.rollout(demo.positions[0], t_max=12 * period, dt=DT)
    return path[-int(round(period / DT)) - 1:]


def schedule(n_steps: int, loop: np.ndarray, diag: float, center: np.ndarray, seed: int = 28) -> np.ndarray:
    """Rows ``(start, kind, duration, p0, p1)``: kind 0 NaN (p0: coordinate mask), 1 spike (offset), 2 stale,
    3 jump (the true state's new position)."""
    rng = np.random.default_rng(seed)
    rows = []
    for j, start in enumerate(range(EVERY // 2, n_steps - EVERY // 2, EVERY)):
        kind = j % 4
        if kind == 0:
            rows.append((start, 0, rng.integers(1, 201), rng.integers(1, 4), 0.0))
        elif kind == 1:
            a = rng.uniform(0, 2 * np.pi)
            r = rng.uniform(2, 10) * diag
            rows.append((start, 1, rng.integers(1, 6), r * np.cos(a), r * np.sin(a)))
        elif kind == 2:
            rows.append((start, 2, rng.integers(10, 201), 0.0, 0.0))
        else:
            where = (j // 4) % 3
            if where == 0:  # across the loop: the point half a loop away from a random one, a little off it
                i = rng.integers(len(loop))
                p = loop[(i + len(loop) // 2) % len(loop)] + rng.normal(0, 0.05 * diag, 2)
            elif where == 1:  # onto the centre (V = 0, where ∇V vanishes)
                p = center + rng.normal(0, 1e-6 * diag, 2)
            else:  # far outside
                a = rng.uniform(0, 2 * np.pi)
                p = center + rng.uniform(1, 3) * diag * np.array([np.cos(a), np.sin(a)])
            rows.append((start, 3, 1, p[0], p[1]))
    return np.array(rows, float)


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def distance(loop: np.ndarray, x: np.ndarray) -> float:
    return float(np.sqrt(np.min(np.sum((loop - x) ** 2, axis=1))))


def run_python(model, faults, n_steps, x0, a_max, loop, bound, window) -> dict:
    """The soak loop through :class:`periodic_ds.control.Controller`; every check, per step."""
    ctrl = model.controller(dt=DT, max_acceleration=a_max)
    limit = ctrl.speed_limit
    reach = a_max * DT
    x = np.array(x0, float)
    u_last = np.zeros(2)
    last_y = x.copy()
    next_fault, active, watch, watch_from = 0, None, -1, 0
    reacq = np.full(len(faults), -1)
    traces = {}  # the first fault of each kind: distance every 10 ms for 5 periods after its start
    nonfinite = speed_viol = step_viol = 0
    worst_speed = worst_step = 0.0
    settled, rss, windows = [], [], []
    tm_windows = [(1_000_000, 1_200_000), (n_steps - 200_000, n_steps)] if n_steps >= 2_000_000 else []
    t0 = time.perf_counter()
    bar = tqdm(total=n_steps, unit="step", unit_scale=True, desc="python soak", mininterval=5, file=sys.stderr)
    for k in range(n_steps):
        if active is not None and k >= active[0] + active[2]:
            active = None
        if active is None and next_fault < len(faults) and k == int(faults[next_fault, 0]):
            active = faults[next_fault]
            if int(active[1]) == 3:
                x = active[3:5].copy()
            watch, watch_from = next_fault, int(active[0] + active[2])
            kind = KINDS[int(active[1])]
            if kind not in traces:
                traces[kind] = {"start": k, "fault": next_fault, "t": [], "d": []}
            next_fault += 1
        y = x.copy()
        if active is not None:
            kind = int(active[1])
            if kind == 0:
                mask = int(active[3])
                if mask & 1:
                    y[0] = np.nan
                if mask & 2:
                    y[1] = np.nan
            elif kind == 1:
                y += active[3:5]
            elif kind == 2:
                y = last_y.copy()
        if active is None or int(active[1]) != 2:
            last_y = y
        u = ctrl.step(y)
        if not (math.isfinite(u[0]) and math.isfinite(u[1])):
            nonfinite += 1
            u = np.zeros(2)
        speed = math.hypot(u[0], u[1])
        step = math.hypot(u[0] - u_last[0], u[1] - u_last[1])
        worst_speed, worst_step = max(worst_speed, speed / limit), max(worst_step, step / reach)
        speed_viol += speed > limit * (1 + 8 * EPS)
        step_viol += step > reach + 8 * EPS * (speed + math.hypot(*u_last) + reach)
        u_last = u
        x = x + u * DT
        if watch >= 0 and k >= watch_from and (k - watch_from) % 10 == 0:
            if distance(loop, x) <= bound:
                reacq[watch], watch = k + 1 - watch_from, -1
            elif k - watch_from > window:
                watch = -1
        for tr in traces.values():
            if 0 <= k - tr["start"] <= window and (k - tr["start"]) % 10 == 0:
                tr["t"].append((k - tr["start"]) * DT)
                tr["d"].append(distance(loop, x))
        if k % 1000 == 999 and active is None and watch < 0:
            settled.append(distance(loop, x))
        if k % 100_000 == 0:
            rss.append((k, rss_mb()))
            bar.update(100_000 if k else 1)
        for a, b in tm_windows:
            if k == a:
                tracemalloc.start()
                start_bytes = tracemalloc.get_traced_memory()[0]
            elif k == b - 1:
                windows.append({"steps": [a, b], "traced_growth_bytes": tracemalloc.get_traced_memory()[0]
                                - start_bytes, "traced_peak_bytes": tracemalloc.get_traced_memory()[1]})
                tracemalloc.stop()
    bar.close()
    wall = time.perf_counter() - t0
    rss.append((n_steps, rss_mb()))
    return {"steps": n_steps, "wall_seconds": wall, "nonfinite_commands": nonfinite,
            "speed_violations": int(speed_viol), "step_violations": int(step_viol),
            "max_speed_ratio": worst_speed, "max_step_ratio": worst_step,
            "settled_distance_mean": float(np.mean(settled)), "settled_distance_max": float(np.max(settled)),
            "reacquisition_steps": reacq.tolist(), "rss_mb": rss, "tracemalloc_windows": windows,
            "traces": traces, "final_state": x.tolist()}


def run_c(model, faults, n_steps, x0, a_max, loop, bound, window, folder: Path) -> dict:
    """The same schedule through the C export and ``benchmarks/soak_harness.c``."""
    cc = shutil.which("cc")
    if cc is None:
        return {"skipped": "no C compiler (cc) on PATH"}
    exported = Path(model.export_c(folder / "periodic_ds_model.c"))
    sources = sorted(exported.glob("*.c")) if exported.is_dir() else [exported]  # one file, or a folder of them
    binary = folder / "soak_harness"
    cmd = [cc, "-std=c99", "-O2", str(HERE / "soak_harness.c"), *map(str, sources), "-lm", "-o", str(binary)]
    subprocess.run(cmd, check=True)
    np.savetxt(folder / "schedule.txt", faults, fmt="%.17g")
    np.savetxt(folder / "loop.txt", loop, fmt="%.17g")
    limit = model.system_.speed_limit
    args = [str(binary), str(n_steps), repr(DT), repr(a_max), repr(limit), str(folder / "schedule.txt"),
            str(folder / "loop.txt"), repr(float(x0[0])), repr(float(x0[1])), repr(bound), str(window)]
    t0 = time.perf_counter()
    out = subprocess.run(args, check=True, capture_output=True, text=True)
    result = json.loads(out.stdout)
    result["process_seconds"] = time.perf_counter() - t0
    result["compile"] = " ".join(Path(c).name if i else "cc" for i, c in enumerate(cmd))
    return result


def summarise(run: dict, faults: np.ndarray, period: float, bound: float, window: int) -> dict:
    steps = np.array(run["reacquisition_steps"])
    out = {"reacquired": int(np.sum(steps >= 0)), "faults": len(steps)}
    for i, kind in enumerate(KINDS):
        mine = steps[faults[:, 1] == i]
        ok = mine[mine >= 0]
        out[kind] = {"faults": len(mine), "reacquired": len(ok),
                     "worst_seconds": float(ok.max() * DT) if len(ok) else None,
                     "median_seconds": float(np.median(ok) * DT) if len(ok) else None}
        if "stay_steps" in run:  # the C harness also times when the state stays within the bound
            stay = np.array(run["stay_steps"])[faults[:, 1] == i]
            out[kind]["stayed"] = int(np.sum(stay >= 0))
            out[kind]["worst_stay_seconds"] = float(stay.max() * DT) if np.all(stay >= 0) else None
    return out


def figure(py: dict, diag: float, bound: float, period: float, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), sharey=True, constrained_layout=True)
    for ax, kind in zip(axes, KINDS):
        tr = py["traces"].get(kind)
        if tr:
            ax.semilogy(tr["t"], 100 * np.maximum(np.array(tr["d"]), 1e-9 * diag) / diag, color="C0",
                        label="distance of the true state")
        ax.axhline(100 * bound / diag, color="C3", ls="--", lw=1, label=f"re-acquired: {100 * bound / diag:g} %")
        ax.axvline(REACQ_PERIODS * period, color="0.5", ls=":", lw=1, label=f"limit: {REACQ_PERIODS:g} periods")
        ax.set_title(f"first {kind} fault")
        ax.set_xlabel("time after the fault starts (s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("distance to the learned loop\n(% of the demonstration's diagonal)")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=HERE / "results" / "soak")
    parser.add_argument("--steps", type=int, default=10_000_000)
    parser.add_argument("--no-python", action="store_true")
    parser.add_argument("--no-c", action="store_true")
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)

    model, demo, fit_s = fit_model()
    loop = learned_loop(model, demo)
    lo, hi = demo.positions.min(0), demo.positions.max(0)
    diag = float(np.linalg.norm(hi - lo))
    period = float(model.period_)
    center = np.asarray(model.system_.center, float)
    vel = np.diff(loop, axis=0) / DT
    a_nominal = float(np.max(np.linalg.norm(np.diff(vel, axis=0), axis=1)) / DT)
    a_max = float(np.ceil(2 * a_nominal))  # twice what the settled motion needs: the limit acts in faults only
    bound = REACQ_FRACTION * diag
    window = int(round(REACQ_PERIODS * period / DT))
    faults = schedule(args.steps, loop, diag, center)
    x0 = demo.positions[0]
    setup = {"fit": FIT, "fit_seconds": fit_s, "energy": model.training_.get("energy"), "period_s": period,
             "speed_limit": model.system_.speed_limit, "diagonal": diag, "max_acceleration": a_max,
             "nominal_max_acceleration": a_nominal, "dt": DT, "steps": args.steps,
             "simulated_hours": args.steps * DT / 3600, "faults": len(faults),
             "reacquisition_bound": bound, "reacquisition_window_s": window * DT,
             "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"}
    print(json.dumps(setup, indent=1), flush=True)
    results = {"setup": setup}
    if not args.no_python:
        py = run_python(model, faults, args.steps, x0, a_max, loop, bound, window)
        py["summary"] = summarise(py, faults, period, bound, window)
        figure(py, diag, bound, period, args.output / "faults.png")
        rss = np.array(py["rss_mb"])
        tenth = rss[rss[:, 0] >= args.steps // 10]
        py["rss_growth_mb_after_first_tenth"] = float(tenth[-1, 1] - tenth[0, 1]) if len(tenth) > 1 else 0.0
        results["python"] = py
        _write(args.output, results)
        print(json.dumps({k: v for k, v in py.items() if k not in ("traces", "rss_mb", "reacquisition_steps")},
                         indent=1), flush=True)
    if not args.no_c:
        with tempfile.TemporaryDirectory() as tmp:
            c = run_c(model, faults, args.steps, x0, a_max, loop, bound, window, Path(tmp))
        if "skipped" not in c:
            c["summary"] = summarise(c, faults, period, bound, window)
        results["c"] = c
        print(json.dumps({k: v for k, v in c.items() if k != "reacquisition_steps"}, indent=1), flush=True)
    print(f"wrote {_write(args.output, results)}")


def _write(folder: Path, results: dict) -> Path:
    path = folder / "results.json"
    path.write_text(json.dumps(results, indent=1, default=float) + "\n")
    return path


if __name__ == "__main__":
    main()
