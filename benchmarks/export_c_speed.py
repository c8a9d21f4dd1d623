"""The C export's call time beside Python's single-state ``velocity``, on default RShape and U_shape models.

For each dataset the script fits a default ``PeriodicDS(random_state=0)``
(or loads it from the output folder, where the fit is kept), writes its C
file with :func:`periodic_ds.export_c.export_c`, compiles it with
``cc -std=c99 -O2`` (plus ``-fPIC -shared``, with a small timing harness in a
second translation unit) and loads it with ctypes.  Then, in the same process
and in alternating rounds, it times

* ``system.velocity(x)`` called on one state ``x (D,)`` at a time, and
* ``periodic_ds_velocity(x, v)`` called on the same states from C (the
  harness loops over them and reads ``CLOCK_MONOTONIC``, so no ctypes
  overhead is counted),

over the demonstration's samples (states on and near the loop, as a
controller sees them).  It reports the median over the rounds of each
per-call time and their ratio (the target: C at most a third of Python).  It
also checks the agreement on 10⁴ states drawn over ten times the
demonstration's box and next to the loop (largest relative difference).

Usage::

    python benchmarks/export_c_speed.py [-o benchmarks/results/export_c] [--rounds 15] [--report PATH]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402  (the fit uses torch; one thread on a shared machine)

torch.set_num_threads(1)

from periodic_ds import PeriodicDS, PeriodicSystem  # noqa: E402
from periodic_ds.benchmark._data import load_demo  # noqa: E402
from periodic_ds.export_c import export_c  # noqa: E402

DATASETS = ("RShape", "U_shape")
CFLAGS = ["-std=c99", "-O2"]
HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <time.h>
int periodic_ds_velocity(const double *x, double *v);
int periodic_ds_velocity_feasible(const double *x, double *v, int *feasible);

/* mean nanoseconds per call over reps passes through the n states x (n, dim); sink keeps the results live */
double bench_ns(const double *x, int n, int dim, int reps, double *sink)
{
    struct timespec t0, t1;
    double v[64], acc = 0.0;
    int r, i;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (r = 0; r < reps; ++r) {
        for (i = 0; i < n; ++i) {
            periodic_ds_velocity(x + dim * i, v);
            acc += v[0];
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    *sink = acc;
    return ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec)) / ((double)n * reps);
}

/* v (n, dim) and feasible (n) at the states x (n, dim) */
void evaluate(const double *x, int n, int dim, double *v, int *feasible)
{
    int i;
    for (i = 0; i < n; ++i) {
        periodic_ds_velocity_feasible(x + dim * i, v + dim * i, feasible + i);
    }
}
"""


def model_for(name: str, folder: Path) -> tuple[PeriodicSystem, float | None]:
    """The default model of ``name`` (fitted once, then loaded) and the fit's seconds (None if loaded)."""
    path = folder / f"{name}.safetensors"
    if path.exists():
        return PeriodicSystem.load(path), None
    t0 = time.perf_counter()
    model = PeriodicDS(random_state=0).fit(load_demo(name))
    seconds = time.perf_counter() - t0
    model.save(path)
    return model.system_, seconds


def build(system: PeriodicSystem, folder: Path, name: str):
    """Export, compile and load ``system``; returns the library and the compile command."""
    src = export_c(system, folder / f"{name}.c")
    harness = folder / "harness.c"
    harness.write_text(HARNESS)
    lib = folder / f"{name}.so"
    cmd = ["cc", *CFLAGS, "-fPIC", "-shared", str(src), str(harness), "-o", str(lib), "-lm"]
    subprocess.run(cmd, check=True)
    dll = ctypes.CDLL(str(lib))
    dptr = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    dll.bench_ns.argtypes = [dptr, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
    dll.bench_ns.restype = ctypes.c_double
    dll.evaluate.argtypes = [dptr, ctypes.c_int, ctypes.c_int, dptr,
                             np.ctypeslib.ndpointer(np.int32, flags="C_CONTIGUOUS")]
    dll.evaluate.restype = None
    return dll, " ".join(["cc", *CFLAGS, "<model>.c", "-lm"])


def agreement_states(system: PeriodicSystem, n: int = 10_000, seed: int = 0) -> np.ndarray:
    """``n`` states: half uniform over ten times the demonstration's box, half next to the loop."""
    rng = np.random.default_rng(seed)
    demo = np.vstack(system.demonstrations)
    lo, hi = demo.min(0), demo.max(0)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    far = mid + rng.uniform(-10, 10, size=(n // 2, demo.shape[1])) * half
    m = n - n // 2
    near = demo[rng.integers(0, len(demo), m)] + rng.normal(scale=0.02, size=(m, demo.shape[1])) * half
    return np.ascontiguousarray(np.vstack([far, near]))


def measure(name: str, folder: Path, rounds: int) -> dict:
    system, fit_s = model_for(name, folder)
    dll, cmd = build(system, folder, name)
    dim = system.n_features
    states = np.ascontiguousarray(np.vstack(system.demonstrations)[::2], float)
    n = len(states)
    sink = ctypes.c_double()
    for x in states[:50]:  # warm both paths
        system.velocity(x)
    dll.bench_ns(states, n, dim, 1, ctypes.byref(sink))
    py_us, c_us = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for x in states:
            system.velocity(x)
        py_us.append((time.perf_counter() - t0) / n * 1e6)
        c_us.append(dll.bench_ns(states, n, dim, 3, ctypes.byref(sink)) / 1e3)
    X = agreement_states(system)
    far = np.ascontiguousarray(X[: len(X) // 2])
    c_far_us = min(dll.bench_ns(far, len(far), dim, 1, ctypes.byref(sink)) for _ in range(3)) / 1e3
    t0 = time.perf_counter()
    for x in far[:1000]:
        system.velocity(x)
    py_far_us = (time.perf_counter() - t0) / 1000 * 1e6
    v = np.empty_like(X)
    feas = np.empty(len(X), np.int32)
    dll.evaluate(X, len(X), dim, v, feas)
    ref, ok = system.velocity_and_feasible(X)
    rel = np.abs(v - ref).max(1) / np.maximum(np.linalg.norm(ref, axis=1), np.finfo(float).tiny)
    k = system.kernel_state
    return {
        "dataset": name, "dim": dim, "energy": k.energy_kind, "tangential": k.tangential,
        "gp_points": len(k.gp_X), "phase_nodes": len(k.phase), "tracker_points": len(k.track_X),
        "fit_seconds": fit_s, "states_timed": n, "rounds": rounds, "compile": cmd,
        "c_file_bytes": (folder / f"{name}.c").stat().st_size,
        "python_us": py_us, "c_us": c_us,
        "python_us_median": float(np.median(py_us)), "c_us_median": float(np.median(c_us)),
        "python_us_min": float(min(py_us)), "c_us_min": float(min(c_us)),
        "ratio_median": float(np.median(c_us) / np.median(py_us)), "ratio_min": float(min(c_us) / min(py_us)),
        "ratio_rounds": [float(c / p) for c, p in zip(c_us, py_us)], "c_us_far_box": float(c_far_us),
        "python_us_far_box": float(py_far_us),
        "agreement_states": len(X), "max_rel_diff": float(rel.max()),
        "bitwise_equal_fraction": float(np.mean(np.all(v == ref, axis=1))),
        "feasible_agree": bool(np.all(feas.astype(bool) == ok)), "infeasible_fraction": float(np.mean(~ok)),
    }


TABLE_HEAD = ("| dataset | D | energy, tangential | Python µs/call, median (min) | C µs/call, median (min) "
              "| C / Python, medians | C / Python, minima | C / Python, median of the rounds' ratios "
              "| 10× box: Python, C µs/call | max relative difference | bitwise equal |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|")


def report(results: list[dict], command: str) -> str:
    cc = subprocess.run(["cc", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    rows = "\n".join(
        f"| {r['dataset']} | {r['dim']} | {r['energy']}, {r['tangential']} | {r['python_us_median']:.1f} "
        f"({r['python_us_min']:.1f}) | {r['c_us_median']:.2f} ({r['c_us_min']:.2f}) | {r['ratio_median']:.3f} | "
        f"{r['ratio_min']:.3f} | {np.median(r['ratio_rounds']):.3f} | {r['python_us_far_box']:.1f}, "
        f"{r['c_us_far_box']:.1f} | "
        f"{r['max_rel_diff']:.1e} | {r['bitwise_equal_fraction']:.3f} |" for r in results)
    sizes = "; ".join(f"{r['dataset']}: {r['gp_points']} GP points, {r['phase_nodes']} phase nodes, "
                      f"{r['tracker_points']} tracker points, a C file of {r['c_file_bytes'] / 1e3:.0f} kB"
                      for r in results)
    return f"""# The C export: call time and agreement

Command: `{command}` (the models, C files and `results.json` go to
`benchmarks/results/export_c/`; a copy of `results.json` is beside this file).

Default models (`PeriodicDS(random_state=0)`, fitted once and then loaded) of
RShape and U_shape, exported with `periodic_ds.export_c.export_c` and compiled
with `{results[0]['compile']}` (`{cc}`, {platform.machine()}; the library adds
`-fPIC -shared` and a timing harness in its own translation unit).  {sizes}.

Per-call times come from {results[0]['rounds']} alternating rounds of
single-state calls on every other demonstration sample (on and near the loop).
Python is `system.velocity(x)` with `x` of shape `(D,)`; C is
`periodic_ds_velocity(x, v)`, timed inside C.  The table gives the median and
the minimum over the rounds.

{TABLE_HEAD}
{rows}

The target is a ratio of at most 1/3.  "10× box" times the calls on
{results[0]['agreement_states'] // 2} states drawn uniformly over ten times the
demonstration's box, far from the data.  There the GP's kernel values underflow
towards subnormal numbers, which the CPU processes slowly, in C as in the
compiled Python kernel; this is the slowest case of a call.

The agreement is measured on {results[0]['agreement_states']} states: those far
states plus as many next to the loop.  The feasibility flags agree on all of
them: {all(r['feasible_agree'] for r in results)}.  The energies kept by the default
fits: {", ".join(f"{r['dataset']} {r['energy']}" for r in results)}.  A flow's hidden
units use the kernel's vectorisable `tanh` instead of libm's, and in 3-D NumPy's
BLAS (which may fuse multiply-adds) computes the frame's products.  So the
velocities agree to rounding but are not bitwise equal.

The machine was shared with other benchmarks while this ran, so absolute
times vary between runs.  The ratios come from one process, in alternating rounds.
"""


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", default="benchmarks/results/export_c", help="folder for models, C files, JSON")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--report", default=None, help="also write the markdown report to this path")
    args = ap.parse_args(argv)
    if shutil.which("cc") is None:
        raise SystemExit("no C compiler (cc) on PATH")
    folder = Path(args.out)
    folder.mkdir(parents=True, exist_ok=True)
    results = []
    for name in DATASETS:
        r = measure(name, folder, args.rounds)
        results.append(r)
        print(f"{name:8s} D={r['dim']} {r['energy']:4s}  python {r['python_us_median']:7.1f} us (min "
              f"{r['python_us_min']:.1f})  C {r['c_us_median']:6.2f} us (min {r['c_us_min']:.2f})  ratio "
              f"{r['ratio_median']:.3f} (minima {r['ratio_min']:.3f})  C far {r['c_us_far_box']:.1f} us  "
              f"max rel diff {r['max_rel_diff']:.1e}", flush=True)
    (folder / "results.json").write_text(json.dumps(results, indent=2))
    command = "python benchmarks/export_c_speed.py" + (f" --report {args.report}" if args.report else "")
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(report(results, command))
        (Path(args.report).parent / "results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
