"""Speed benchmark of the fitting and run-time paths (``periodic-ds benchmark --speed``).

Every figure is the median of repeated runs on real data, with the machine's
state printed beside it (cores, torch and numba threads, load average), since
on a shared CPU single timings are noisy.  Figures and targets:

====================================================  ==========
learn V, 2000 epochs, RShape (838 points)              <= 3 s
GP o(x) with hyperparameters, U_shape (1102 points)    <= 1 s
one control step, one state, 2-D                       <= 50 µs
one control step, one state, 3-D (one tracked coord.)  <= 50 µs
velocity on a 200 x 200 grid                           <= 50 ms
16 rollouts x 3000 RK4 steps, batched                  <= 1 s
fit of a 10 000-point demonstration                    well under 60 s
====================================================  ==========

The torch reference paths (autograd training, ``PeriodicDS.velocity``) are
timed on short runs and extrapolated, for comparison.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from .. import datasets, runtime
from ..dynamics import GPVelocityField
from ..energy import EnergyTrainingSet, NeumEnergy, train_energy
from ..fit import PeriodicDS, inner_point
from ..integrate import rk4

__all__ = ["run", "TARGETS"]

#: target seconds per figure
TARGETS = {
    "train_V_s": 3.0,
    "gp_fit_s": 1.0,
    "control_step_2d_s": 50e-6,
    "control_step_3d_s": 50e-6,
    "velocity_public_2d_s": 50e-6,
    "velocity_public_3d_s": 50e-6,
    "grid_velocity_s": 50e-3,
    "grid_velocity_public_s": 50e-3,
    "rollout_16x3000_s": 1.0,
    "rollout_public_16x3000_s": 1.0,
    "scale_fit_10k_s": 60.0,
}


def _load():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        return None


def _env():
    import torch

    env = {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
           "numpy": np.__version__, "numba": None, "numba_threads": None, "load_average": _load()}
    env.update(numba=numba.__version__, numba_threads=numba.get_num_threads())
    return env


def _timeit(fn, repeats, inner=1):
    """Median wall and CPU seconds per call over ``repeats`` rounds of ``inner`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(inner):
            fn()
        wall.append((time.perf_counter() - t0) / inner)
        cpu.append((time.process_time() - c0) / inner)
    return {"median_s": float(np.median(wall)), "cpu_median_s": float(np.median(cpu)),
            "runs_s": [float(w) for w in wall], "load_average": _load()}


def _normalised(demo):
    pos = np.asarray(demo.positions, float)[:, :2]
    vel = np.asarray(demo.velocities, float)[:, :2]
    off = pos.mean(0)
    scale = float(np.sqrt(((pos - off) ** 2).sum(-1).mean()))
    return pos, vel, off, scale


def _training_set(demo, dtype, max_points="default"):
    import torch

    pos, vel, off, scale = _normalised(demo)
    npos, nvel = (pos - off) / scale, vel / scale
    c0 = inner_point([npos])  # PeriodicDS's default centre_init="inner"
    kw = {} if max_points == "default" else {"max_points": max_points}
    data = EnergyTrainingSet.build([npos], [nvel], center=c0, dtype=torch.float32 if dtype == "float32"
                                   else torch.float64, **kw)
    return data, c0, (npos, nvel)


def _train_once(data, c0, epochs, backend, seed=0, dtype="float32"):
    import torch

    torch.manual_seed(seed)
    energy = NeumEnergy(2, center=c0).to(torch.float32 if dtype == "float32" else torch.float64)
    terms = train_energy(energy, data, epochs=epochs, backend=backend)
    return energy, terms


def bench_train(epochs=2000, repeats=3, reference_epochs=100, echo=print):
    """Learning V on RShape with PeriodicDS's defaults (width 10, float32, J_s included)."""

    data, c0, _ = _training_set(datasets.load("RShape"), "float32")
    t0 = time.perf_counter()
    _train_once(data, c0, 5, "compiled")  # first use in the process: imports numba, loads its cached kernels
    res_first = time.perf_counter() - t0
    res = _timeit(lambda: _train_once(data, c0, epochs, "compiled"), repeats)
    res.update(epochs=epochs, n_points=int(len(data.x)), first_use_overhead_s=res_first)
    _train_once(data, c0, 10, "torch")  # autograd's first call is slow: warm up
    ref = _timeit(lambda: _train_once(data, c0, reference_epochs, "torch"), 2)
    res["reference_torch_s_extrapolated"] = min(ref["runs_s"]) * 2000 / reference_epochs
    echo(f"learn V ({epochs} epochs, RShape {len(data.x)} pts): {res['median_s']:.2f} s "
         f"(cpu {res['cpu_median_s']:.2f} s; torch autograd reference ~{res['reference_torch_s_extrapolated']:.1f} s "
         f"per 2000 epochs; first use in a process +{res_first:.2f} s) "
         f"load {res['load_average']}")
    return res


def _gp_targets(demo):
    pos, vel, off, scale = _normalised(demo)
    nvel = vel / scale
    return (pos - off) / scale, np.column_stack([nvel, np.linalg.norm(nvel, axis=-1)]), off, scale


def bench_gp(repeats=5, echo=print):
    """GP of [vx, vy, speed] with hyperparameters on U_shape (1102 points, subsampled to 400)."""

    d = datasets.load("U_shape")
    X, Y, _, _ = _gp_targets(d)
    res = _timeit(lambda: GPVelocityField(random_state=0).fit(X, Y, center_y=[False, False, True]), repeats)
    res["n_points"] = int(len(X))
    echo(f"GP fit (U_shape, {len(X)} pts -> 400): {1e3 * res['median_s']:.0f} ms (cpu "
         f"{1e3 * res['cpu_median_s']:.0f} ms) load {res['load_average']}")
    return res


def bench_runtime(model, state, state3, y3, repeats=5, echo=print):
    """Control step, grid and batched rollouts with the run-time kernel (and the torch reference)."""

    out = {"numba": True}
    t0 = time.perf_counter()
    runtime.warmup(state3)
    out["warmup_s"] = time.perf_counter() - t0
    demo = model.demonstrations_[0]
    x1 = (demo[7:8] - model.offset_) / model.scale_
    out["control_step_2d"] = _timeit(lambda: runtime.field(state, x1), repeats, 2000)
    y1 = y3[7:8]
    out["control_step_3d"] = _timeit(lambda: runtime.field_full(state3, y1), repeats, 2000)
    out["velocity_single_public"] = _timeit(lambda: model.velocity(demo[7]), repeats, 2000)
    out["velocity_single_reference"] = _timeit(lambda: model.velocity(demo[7], backend="torch"), 3, 50)
    lo, hi = demo.min(0), demo.max(0)
    ext = hi - lo
    axes = [np.linspace(lo[k] - 0.25 * ext[k], hi[k] + 0.25 * ext[k], 200) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes), -1).reshape(-1, 2)
    gn = (grid - model.offset_) / model.scale_
    out["grid_velocity"] = _timeit(lambda: runtime.field(state, gn), repeats)
    out["grid_velocity_public"] = _timeit(lambda: model.velocity(grid), repeats)
    out["grid_velocity_reference"] = _timeit(lambda: model.velocity(grid, backend="torch"), 1)
    rng = np.random.default_rng(0)
    x0 = grid[rng.choice(len(grid), 16, replace=False)]
    dt = 0.01
    out["rollout_16x3000"] = _timeit(lambda: runtime.rollout(state, x0, dt, 3000), max(1, repeats // 2))
    out["rollout_16x3000_public"] = _timeit(lambda: model.rollout(x0, t_max=3000 * dt, dt=dt), max(1, repeats // 2))

    ref = _timeit(lambda: rk4(lambda z: model.velocity(z, backend="torch"), x0, dt, 30), 1)
    out["rollout_reference_s_extrapolated"] = ref["median_s"] * 100
    c2, c3 = out["control_step_2d"]["median_s"], out["control_step_3d"]["median_s"]
    echo(f"control step, 1 state: kernel 2-D {1e6 * c2:.1f} µs, 3-D (q=1) {1e6 * c3:.1f} µs; "
         f"PeriodicDS.velocity 2-D {1e6 * out['velocity_single_public']['median_s']:.1f} µs (torch reference "
         f"{1e6 * out['velocity_single_reference']['median_s']:.0f} µs) load {out['control_step_3d']['load_average']}")
    echo(f"velocity, 200x200 grid: kernel {1e3 * out['grid_velocity']['median_s']:.0f} ms, PeriodicDS.velocity "
         f"{1e3 * out['grid_velocity_public']['median_s']:.0f} ms (torch reference "
         f"{1e3 * out['grid_velocity_reference']['median_s']:.0f} ms) load {out['grid_velocity']['load_average']}")
    echo(f"16 rollouts x 3000 RK4 steps: kernel {out['rollout_16x3000']['median_s']:.2f} s, PeriodicDS.rollout "
         f"{out['rollout_16x3000_public']['median_s']:.2f} s (torch reference ~"
         f"{out['rollout_reference_s_extrapolated']:.0f} s) load {out['rollout_16x3000']['load_average']}")
    return out


def bench_compile(echo=print):
    """First-call compile time of the numba kernels (empty cache, fresh process) and cached load time."""

    code = "from periodic_ds import runtime; import sys; sys.stdout.write(repr(runtime.warmup()))"
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        env["NUMBA_CACHE_DIR"] = tmp
        for key in ("cold_s", "cached_s"):
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            res[key] = float(p.stdout.strip() or "nan")
            res[key + "_process"] = time.perf_counter() - t0
    echo(f"numba kernels: first compile {res['cold_s']:.1f} s, from cache {res['cached_s']:.2f} s")
    return res


def bench_scale(epochs=2000, quick=False, echo=print):
    """A 10 000-point demonstration: fit time, per-step time, and what subsets cost in accuracy."""
    import torch

    demo = datasets.synthetic("rose", n_loops=50, points_per_loop=200, random_state=0)
    out = {"n_points": int(len(demo.positions))}
    t0 = time.perf_counter()
    model = PeriodicDS(epochs=epochs, n_init=1, random_state=0).fit(demo)
    out["fit_s"] = time.perf_counter() - t0
    out["fit_times"] = {k: v for k, v in model.fit_times_.items()}
    out["load_average"] = _load()
    state = model.system_.kernel_state
    x1 = (demo.positions[3:4] - model.offset_) / model.scale_
    out["control_step_2d"] = _timeit(lambda: runtime.field(state, x1), 5, 1000)
    echo(f"10k-point demo: fit {out['fit_s']:.1f} s (V {sum(model.fit_times_['energy_s']):.1f} s, GP "
         f"{model.fit_times_['original_system_s']:.2f} s), control step {1e6 * out['control_step_2d']['median_s']:.1f}"
         f" µs load {out['load_average']}")
    # GP subsets: RMSE of [vx, vy, speed] over all 10k samples (normalised units), and fit time
    X, Y, _, _ = _gp_targets(demo)
    gp_rows = []
    for mp in (200, 400, 800, 1600):
        t0 = time.perf_counter()
        gp = GPVelocityField(max_points=mp, random_state=0).fit(X, Y, center_y=[False, False, True])
        ft = time.perf_counter() - t0
        rmse = float(np.sqrt(np.mean((gp.predict(X) - Y) ** 2)))
        gp_rows.append({"max_points": mp, "fit_s": ft, "rmse": rmse, "rmse_rel": rmse / float(np.sqrt(np.mean(Y**2)))})
    out["gp_subsets"] = gp_rows
    echo("  GP subset -> RMSE over all samples (relative): " + ", ".join(
        f"{r['max_points']}: {100 * r['rmse_rel']:.2f}% ({r['fit_s']:.2f} s)" for r in gp_rows))
    # energy subsets: level error |V - c| / c over all samples and training time
    _, _, (npos, _) = _training_set(demo, "float32", max_points=None)
    allx = torch.as_tensor(npos, dtype=torch.float64)
    e_rows = []
    for mp in ((1000, 2000) if quick else (1000, 2000, None)):
        data, c0, _ = _training_set(demo, "float32", max_points=mp)
        t0 = time.perf_counter()
        energy, _ = _train_once(data, c0, epochs, "compiled")
        tt = time.perf_counter() - t0
        with torch.no_grad():
            lev = float((energy.double()(allx) - 1.0).abs().mean())
        e_rows.append({"max_points": mp, "n_used": int(len(data.x)), "train_s": tt, "level_error_all": lev})
    out["energy_subsets"] = e_rows
    echo("  V subset -> mean |V - c|/c over all samples: " + ", ".join(
        f"{r['n_used']}: {100 * r['level_error_all']:.2f}% ({r['train_s']:.1f} s)" for r in e_rows))
    return out


def run(output=None, quick=False, repeats=3, echo=print) -> dict:
    """Run every figure; print them and (with ``output``) write JSON.  Returns the results.

    ``quick`` uses fewer epochs (times are then extrapolated to 2000 epochs)
    and repeats, and skips the cold-compile and full 10k-point trainings.
    """
    import torch

    torch.set_num_threads(int(os.environ.get("PERIODIC_DS_THREADS", "1")))
    res = {"env": _env()}
    echo(f"cpus {res['env']['cpu_count']}, torch threads {res['env']['torch_threads']}, numba "
         f"{res['env']['numba']} ({res['env']['numba_threads']} threads), load {res['env']['load_average']}")
    epochs = 300 if quick else 2000
    tr = bench_train(epochs=epochs, repeats=1 if quick else repeats, echo=echo)
    tr["median_s_2000"] = tr["median_s"] * 2000 / epochs
    res["train_V"] = tr
    res["gp_fit"] = bench_gp(repeats=2 if quick else 5, echo=echo)
    # fitted models for the run-time figures: RShape (2-D) and U_shape (planar part + tracked z)
    model = PeriodicDS(epochs=epochs, n_init=1, random_state=0).fit(datasets.load("RShape"))
    u = datasets.load("U_shape")
    m3 = PeriodicDS(epochs=min(epochs, 500), n_init=1, random_state=0).fit(u)  # periodic plane + tracked z
    state, state3 = model.system_.kernel_state, m3.system_.kernel_state  # built once by each system
    y3 = m3.system_.frame_coords(np.asarray(u.positions, float))
    res["runtime"] = bench_runtime(model, state, state3, y3, repeats=3 if quick else repeats + 2, echo=echo)
    x3 = np.asarray(u.positions[7], float)
    res["runtime"]["velocity_single_public_3d"] = _timeit(lambda: m3.velocity(x3), repeats, 2000)
    echo(f"PeriodicDS.velocity, 1 state, 3-D U_shape model: "
         f"{1e6 * res['runtime']['velocity_single_public_3d']['median_s']:.1f} µs")
    res["compile"] = None if quick else bench_compile(echo=echo)
    res["scale_10k"] = bench_scale(epochs=epochs, quick=quick, echo=echo)
    rt = res["runtime"]
    figures = {
        "train_V_s": tr["median_s_2000"],
        "gp_fit_s": res["gp_fit"]["median_s"],
        "control_step_2d_s": rt["control_step_2d"]["median_s"],
        "control_step_3d_s": rt["control_step_3d"]["median_s"],
        "velocity_public_2d_s": rt["velocity_single_public"]["median_s"],
        "velocity_public_3d_s": rt["velocity_single_public_3d"]["median_s"],
        "grid_velocity_public_s": rt["grid_velocity_public"]["median_s"],
        "rollout_public_16x3000_s": rt["rollout_16x3000_public"]["median_s"],
        "grid_velocity_s": rt["grid_velocity"]["median_s"],
        "rollout_16x3000_s": rt["rollout_16x3000"]["median_s"],
        "scale_fit_10k_s": res["scale_10k"]["fit_s"] * (2000 / epochs if quick else 1.0),
    }
    res["figures"] = figures
    res["targets"] = TARGETS
    res["met"] = {k: bool(figures[k] <= TARGETS[k]) for k in TARGETS}
    res["env"]["load_average_end"] = _load()
    echo("summary (median; target):")
    for k, v in figures.items():
        echo(f"  {k:22s} {v:10.4g} s  (<= {TARGETS[k]:g} s)  {'ok' if res['met'][k] else 'MISSED'}")
    if output is not None:
        output = Path(output)
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(res, indent=2, default=float))
        echo(f"wrote {output}")
    return res
