"""Speed of the fit and of the run-time law, as ratios to yardsticks timed in the same run.

Machines here differ by 3–5× from one day to the next, so no figure is a bare
number of seconds.  Two yardsticks are timed first, in the same process:

* ``T``: 2000 Adam steps of the paper's model size in eager torch, the way
  the paper's code trains (:class:`~periodic_ds.energy.NeumEnergy` of width
  10: the rotation network and the three direction networks; RShape's 838
  samples; the paper's loss, eqs. 4–7, through ``∇V`` with
  ``create_graph``; float32, one thread);
* ``S``: one eager-torch ``V`` and ``∇V`` (autograd) of that model at one
  state.

Then every figure is stated against them:

==========================================================  ===========
figure                                                      target
==========================================================  ===========
default ``PeriodicDS(random_state=0).fit(RShape)``, in T     ≤ T/4
one ``velocity(x)`` call, one 2-D state                     ≥ S/40
200 × 200 ``velocity`` grid                                 40000 S / grid ≥ 700
16 rollouts × 3000 RK4 steps                                 reported, in S per state step
one flow training step, compiled / eager torch              reported
==========================================================  ===========

and the figures behind them (the fit's stages, the GP fit, the 3-D model's
velocity, the cold numba compile, a 10 000-point demonstration).  Every
figure is the median of repeated runs, with the load average beside it.
:func:`run` prints them; ``periodic-ds benchmark --speed`` and
``benchmarks/bench_speed.py`` call it and write the JSON and the report.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numba
import numpy as np

from .. import datasets
from ..dynamics import GPVelocityField
from ..energy import EnergyTrainingSet, FlowEnergy, NeumEnergy, train_energy, train_flow
from ..energy._shared import value_and_gradient
from ..fit import PeriodicDS, flow_phases, geodesic_center, inner_point

__all__ = ["run", "TARGETS", "report"]

#: figure -> (comparison, target): "<=" for a fraction of T, ">=" for a multiple of S
TARGETS = {
    "fit_RShape_in_T": ("<=", 0.25),
    "velocity_1_state_S_over": (">=", 40.0),
    "grid_200_S_multiple": (">=", 700.0),
}


def _load():
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover - not on every platform
        return None


def _env():
    import torch

    return {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__,
            "numpy": np.__version__, "numba": numba.__version__, "numba_threads": numba.get_num_threads(),
            "load_average": _load()}


def _timeit(fn, repeats, inner=1):
    """Median wall and CPU seconds per call over ``repeats`` rounds of ``inner`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(inner):
            fn()
        wall.append((time.perf_counter() - t0) / inner)
        cpu.append((time.process_time() - c0) / inner)
    return {"median_s": float(np.median(wall)), "min_s": float(np.min(wall)), "cpu_median_s": float(np.median(cpu)),
            "runs_s": [float(w) for w in wall], "load_average": _load()}


def _normalised(demo):
    pos = np.asarray(demo.positions, float)[:, :2]
    off = pos.mean(0)
    scale = float(np.sqrt(((pos - off) ** 2).sum(-1).mean()))
    return (pos - off) / scale, np.asarray(demo.velocities, float)[:, :2] / scale


def yardsticks(repeats=3, steps=2000, echo=print) -> dict:
    """``T`` (2000 eager-torch Adam steps of the paper's model, its loss through ``∇V``) and ``S`` (one
    eager-torch ``V`` and ``∇V`` at one state), on RShape; float32 and one thread, as the paper's code runs."""
    import torch

    npos, nvel = _normalised(datasets.load("RShape"))
    data = EnergyTrainingSet.build([npos], [nvel], center=inner_point([npos]), dtype=torch.float32)

    def train(n):
        torch.manual_seed(0)
        energy = NeumEnergy(2, width=10, center=inner_point([npos])).float()
        train_energy(energy, data, epochs=n, backend="torch", mu3=0.0)  # the paper's loss: J1 + mu1 (Jc + Jt) + mu2 Jθ
        return energy

    train(20)  # autograd's first calls are slow
    t = _timeit(lambda: train(steps), max(1, repeats - 1))
    energy = train(5)
    x = torch.tensor([[0.3, -0.2]], dtype=torch.float32)
    for _ in range(50):
        value_and_gradient(energy, x)
    s = _timeit(lambda: value_and_gradient(energy, x), repeats, 500)
    out = {"T_s": t["min_s"], "S_s": s["min_s"], "T": t, "S": s, "n_points": int(len(data.x)), "steps": steps}
    echo(f"yardsticks: T = {out['T_s']:.2f} s (2000 eager-torch Adam steps, paper's model, {len(data.x)} points), "
         f"S = {1e3 * out['S_s']:.3f} ms (one eager-torch V and grad V), load {_load()}")
    return out


def bench_fit(T, repeats=3, echo=print) -> dict:
    """The default fit of RShape in units of ``T``, with its stages; the first fit (numba's cache) apart."""
    demo = datasets.load("RShape")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        PeriodicDS(random_state=0).fit(demo)  # loads numba's cached kernels in this process
        first = time.perf_counter() - t0
        models = []

        def fit():
            models.append(PeriodicDS(random_state=0).fit(demo))

        res = _timeit(fit, repeats)
    m = models[-1]
    res.update(first_fit_s=first, in_T=res["min_s"] / T, fit_times=m.fit_times_,
               epochs_run=m.training_.get("epochs_run"), energy=m.training_.get("energy"),
               attempts=m.training_.get("attempts"))
    echo(f"default fit of RShape: {res['min_s']:.2f} s = T/{T / res['min_s']:.1f} (first in a process "
         f"{first:.2f} s; {res['epochs_run']} training steps; stages {m.fit_times_}) load {res['load_average']}")
    return res


def bench_training_step(repeats=3, echo=print) -> dict:
    """One step of the flow's training: the compiled kernel against the eager-torch reference, same loss."""
    import torch

    demo = datasets.load("RShape")
    npos, _ = _normalised(demo)
    x = torch.tensor(npos)
    phases = flow_phases([npos], npos)
    c0 = geodesic_center([npos])

    def steps(backend, n):
        e = FlowEnergy(center=c0).double()
        train_flow(e, x, phases, epochs=n, stopping={"rtol": None}, backend=backend)

    steps("compiled", 5)
    steps("torch", 5)
    comp = _timeit(lambda: steps("compiled", 300), repeats)
    ref = _timeit(lambda: steps("torch", 30), max(1, repeats - 1))
    out = {"compiled_step_s": comp["min_s"] / 300, "torch_step_s": ref["min_s"] / 30, "compiled": comp, "torch": ref}
    out["ratio"] = out["compiled_step_s"] / out["torch_step_s"]
    echo(f"flow training step (RShape, {len(npos)} samples + 256 curve points): compiled "
         f"{1e3 * out['compiled_step_s']:.3f} ms, eager torch {1e3 * out['torch_step_s']:.2f} ms "
         f"(compiled = {out['ratio']:.3f} x torch) load {_load()}")
    return out


def bench_runtime(system, S, repeats=5, echo=print, system3=None) -> dict:
    """One state, a 200 × 200 grid and 16 × 3000 RK4 rollouts of a planar ``system``, in units of ``S``; one state
    of a 3-D ``system3`` too when given."""
    demo = np.concatenate(system.demonstrations)
    x1 = np.asarray(demo[7], float)
    out = {"velocity_1": _timeit(lambda: system.velocity(x1), repeats, 2000)}
    out["velocity_1_torch"] = _timeit(lambda: system.velocity(x1, backend="torch"), 3, 50)
    lo, hi = demo.min(0), demo.max(0)
    ext = hi - lo
    axes = [np.linspace(lo[k] - 0.25 * ext[k], hi[k] + 0.25 * ext[k], 200) for k in range(2)]
    grid = np.stack(np.meshgrid(*axes), -1).reshape(-1, 2)
    system.velocity(grid)
    out["grid_200"] = _timeit(lambda: system.velocity(grid), repeats)
    rng = np.random.default_rng(0)
    x0 = grid[rng.choice(len(grid), 16, replace=False)]
    out["rollout_16x3000"] = _timeit(lambda: system.rollout(x0, t_max=30.0, dt=0.01), max(2, repeats // 2))
    v1, g, r = out["velocity_1"]["min_s"], out["grid_200"]["min_s"], out["rollout_16x3000"]["min_s"]
    out.update(velocity_1_S_over=S / v1, grid_200_S_multiple=40000 * S / g,
               rollout_state_steps_per_S=16 * 3000 * 4 * S / r)
    echo(f"velocity, 1 state: {1e6 * v1:.1f} µs = S/{S / v1:.0f} (torch reference "
         f"{1e6 * out['velocity_1_torch']['min_s']:.0f} µs); 200 x 200 grid: {1e3 * g:.1f} ms = 40000 S / "
         f"{40000 * S / g:.0f}; 16 x 3000 RK4 steps: {r:.3f} s ({out['rollout_state_steps_per_S']:.0f} field "
         f"evaluations per S) load {_load()}")
    if system3 is not None:
        x3 = np.asarray(system3.demonstrations[0][len(system3.demonstrations[0]) // 2], float)
        out["velocity_1_3d"] = _timeit(lambda: system3.velocity(x3), repeats, 2000)
        out["velocity_1_3d_S_over"] = S / out["velocity_1_3d"]["min_s"]
        echo(f"velocity, 1 state, 3-D model: {1e6 * out['velocity_1_3d']['min_s']:.1f} µs = "
             f"S/{out['velocity_1_3d_S_over']:.0f}")
    return out


def bench_gp(T, repeats=5, echo=print) -> dict:
    """GP of [vx, vy, speed] with hyperparameters on U_shape (1102 points, subsampled to 400), in T."""
    d = datasets.load("U_shape")
    npos, nvel = _normalised(d)
    Y = np.column_stack([nvel, np.linalg.norm(nvel, axis=-1)])
    res = _timeit(lambda: GPVelocityField(random_state=0).fit(npos, Y, center_y=[False, False, True]), repeats)
    res["in_T"] = res["min_s"] / T
    echo(f"GP fit (U_shape, {len(npos)} points -> 400): {1e3 * res['min_s']:.0f} ms = T/{1 / res['in_T']:.0f}")
    return res


def bench_compile(echo=print) -> dict:
    """Cold compile of the numba kernels (empty cache, fresh process) and the cached load, in seconds."""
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
    echo(f"numba run-time kernels: first compile {res['cold_s']:.1f} s, from the cache {res['cached_s']:.2f} s")
    return res


def bench_scale(T, echo=print) -> dict:
    """A 10 000-point demonstration: the default fit, in T."""
    demo = datasets.synthetic("rose", n_loops=50, points_per_loop=200, random_state=0)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(random_state=0).fit(demo)
    out = {"n_points": int(len(demo.positions)), "fit_s": time.perf_counter() - t0, "fit_times": model.fit_times_,
           "load_average": _load()}
    out["in_T"] = out["fit_s"] / T
    echo(f"10 000-point demonstration: default fit {out['fit_s']:.1f} s = {out['in_T']:.2f} T")
    return out


def run(output=None, quick=False, repeats=3, echo=print) -> dict:
    """Time everything (module docstring), print it and, with ``output``, write ``output`` (JSON) and a report
    beside it.  ``quick``: fewer repeats, no cold compile, no 10 000-point fit.  Returns the results."""
    import torch

    torch.set_num_threads(int(os.environ.get("PERIODIC_DS_THREADS", "1")))
    res = {"env": _env()}
    echo(f"cpus {res['env']['cpu_count']}, torch threads {res['env']['torch_threads']}, numba "
         f"{res['env']['numba']} ({res['env']['numba_threads']} threads), load {res['env']['load_average']}")
    reps = 2 if quick else repeats
    res["yardsticks"] = ys = yardsticks(repeats=reps, echo=echo)
    T, S = ys["T_s"], ys["S_s"]
    res["fit"] = bench_fit(T, repeats=reps, echo=echo)
    res["training_step"] = bench_training_step(repeats=reps, echo=echo)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        planar = PeriodicDS(random_state=0).fit(datasets.load("RShape")).system_
        spatial = PeriodicDS(random_state=0).fit(datasets.load("U_shape")).system_
    res["runtime"] = bench_runtime(planar, S, repeats=reps + 2, echo=echo, system3=spatial)
    res["gp_fit"] = bench_gp(T, repeats=reps, echo=echo)
    res["compile"] = None if quick else bench_compile(echo=echo)
    res["scale_10k"] = None if quick else bench_scale(T, echo=echo)
    figures = {"fit_RShape_in_T": res["fit"]["in_T"], "velocity_1_state_S_over": res["runtime"]["velocity_1_S_over"],
               "grid_200_S_multiple": res["runtime"]["grid_200_S_multiple"]}
    res["figures"] = figures
    res["targets"] = {k: list(v) for k, v in TARGETS.items()}
    res["met"] = {k: bool(figures[k] <= t if op == "<=" else figures[k] >= t) for k, (op, t) in TARGETS.items()}
    res["env"]["load_average_end"] = _load()
    echo("summary (target):")
    for k, v in figures.items():
        op, t = TARGETS[k]
        echo(f"  {k:26s} {v:10.4g}  ({op} {t:g})  {'met' if res['met'][k] else 'MISSED'}")
    if output is not None:
        output = Path(output)
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(json.dumps(res, indent=2, default=float))
        (output.parent / "REPORT.md").write_text(report(res, command=" ".join(sys.argv)))
        echo(f"wrote {output} and {output.parent / 'REPORT.md'}")
    return res


def report(res: dict, command: str = "") -> str:
    """The speed report in Markdown (every figure beside its yardstick)."""
    ys, fit, rt, st = res["yardsticks"], res["fit"], res["runtime"], res["training_step"]
    T, S = ys["T_s"], ys["S_s"]
    verdict = lambda k: "met" if res["met"][k] else "**missed**"  # noqa: E731
    lines = [
        "# Speed: the fit and the run-time law against yardsticks timed in the same run",
        "",
        f"Command: `{command}`.  Machine: {res['env']['cpu_count']} cores, torch {res['env']['torch']} "
        f"({res['env']['torch_threads']} thread), numba {res['env']['numba']}; load average "
        f"{res['env']['load_average']} at the start, {res['env'].get('load_average_end')} at the end.  Each figure "
        "is the fastest of repeated runs (the machine is shared; the medians are in `results.json`).",
        "",
        f"Yardsticks: **T = {T:.2f} s**, 2000 Adam steps of the paper's model size in eager torch (width 10, "
        f"RShape's {ys['n_points']} samples, the paper's loss through ∇V with `create_graph`, float32); "
        f"**S = {1e3 * S:.3f} ms**, one eager-torch V and ∇V of that model at one state.",
        "",
        "| figure | measured | in yardsticks | target | verdict |",
        "|---|---|---|---|---|",
        f"| default `PeriodicDS(random_state=0).fit(RShape)` | {fit['min_s']:.2f} s | T/{T / fit['min_s']:.1f} "
        f"| ≤ T/4 | {verdict('fit_RShape_in_T')} |",
        f"| one `velocity(x)` call, one 2-D state | {1e6 * rt['velocity_1']['min_s']:.1f} µs | "
        f"S/{rt['velocity_1_S_over']:.0f} | ≥ S/40 | {verdict('velocity_1_state_S_over')} |",
        f"| 200 × 200 `velocity` grid | {1e3 * rt['grid_200']['min_s']:.1f} ms | 40000·S/"
        f"{rt['grid_200_S_multiple']:.0f} | ≥ 700× | {verdict('grid_200_S_multiple')} |",
        f"| 16 rollouts × 3000 RK4 steps | {rt['rollout_16x3000']['min_s']:.3f} s | "
        f"{rt['rollout_state_steps_per_S']:.0f} field evaluations per S | – | – |",
        "| one `velocity(x)` call, 3-D U_shape model (its tracker's GP has 1500 points) | "
        f"{1e6 * rt['velocity_1_3d']['min_s']:.1f} µs | "
        f"S/{rt['velocity_1_3d_S_over']:.0f} | – | – |",
        f"| one flow training step, compiled / eager torch | {1e3 * st['compiled_step_s']:.3f} ms / "
        f"{1e3 * st['torch_step_s']:.2f} ms | {st['ratio']:.3f} | – | – |",
        f"| GP fit (U_shape, 400 points) | {1e3 * res['gp_fit']['min_s']:.0f} ms | T/{1 / res['gp_fit']['in_T']:.0f} "
        "| – | – |",
    ]
    if res.get("scale_10k"):
        sc = res["scale_10k"]
        lines.append(f"| default fit, 10 000-point demonstration | {sc['fit_s']:.1f} s | {sc['in_T']:.2f} T | – | – |")
    if res.get("compile"):
        c = res["compile"]
        lines.append(f"| numba run-time kernels, cold compile / from the cache | {c['cold_s']:.0f} s / "
                     f"{c['cached_s']:.2f} s | – | – | – |")
    lines += ["", f"The fit's stages (seconds, last repeat): `{fit['fit_times']}`; "
              f"{fit['epochs_run']} training steps; kept energy: {fit['energy']} ({fit['attempts']} training(s)); "
              f"the first fit in a process took {fit['first_fit_s']:.2f} s (numba loads its cached kernels).", ""]
    return "\n".join(lines)
