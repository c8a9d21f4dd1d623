"""Command-line interface: ``periodic-ds --help``."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import typer

app = typer.Typer(help="Learn stable dynamical systems that reproduce complex periodic motion.",
                  no_args_is_help=True, add_completion=False)


def _setup():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import torch

    torch.set_num_threads(int(os.environ.get("PERIODIC_DS_THREADS", "1")))


# How a demonstration file is read: the options of datasets.load_file, shared by every command that reads one.
_DT = typer.Option(None, "--dt", help="Sampling period of a file without time stamps (s); default 0.02 with a "
                                      "warning.")
_TIME_COLUMN = typer.Option(None, "--time-column", help="Column of time stamps (s): index from 0 or header name, "
                                                        "'none' for no time column (default: auto-detected from "
                                                        "the header or evenly increasing values).")
_COLUMNS = typer.Option(None, "--columns", help="Position columns, comma separated: indices from 0 or header names, "
                                                "e.g. '1,2,3' or 'x,y'.")
_UNITS = typer.Option(None, "--units", help="Length unit of the file (m, cm, mm, um): positions are scaled to "
                                            "metres.")
_NAN = typer.Option(None, "--nan", help="Lines with missing values: raise (default), drop or interpolate.")
_VELOCITY = typer.Option(None, "--velocity", help="Velocities from positions: 'gradient' (finite differences) or "
                                                  "'savgol' (Savitzky-Golay, for noisy recordings); default: the "
                                                  "file's velocity columns, else finite differences.")


def _index_or_name(token: str):
    token = token.strip()
    return int(token) if token.lstrip("-").isdigit() else token


def _file_options(dt=None, time_column=None, columns=None, units=None, nan=None, velocity=None) -> dict:
    """The load_file keywords the user gave on the command line (none: the defaults)."""
    opts = {}
    if dt is not None:
        opts["dt"] = dt
    if time_column is not None:
        opts["time_column"] = None if time_column.strip().lower() == "none" else _index_or_name(time_column)
    if columns is not None:
        opts["columns"] = [_index_or_name(c) for c in columns.split(",") if c.strip()]
    for key, value in (("units", units), ("nan", nan), ("velocity", velocity)):
        if value is not None:
            opts[key] = value
    return opts


def _load_demo(data: str, data_dir: Path | None, xy_only: bool, options: dict | None = None):
    import warnings

    from . import datasets

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", datasets.DefaultDtWarning)
        demos = datasets.load_spec(data, data_dir=data_dir, **(options or {}))
    for w in caught:
        if issubclass(w.category, datasets.DefaultDtWarning):
            typer.secho(f"warning: {w.message}", fg=typer.colors.YELLOW, err=True)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    if xy_only:
        demos = [d.select([0, 1]) if d.dim > 2 else d for d in demos]
    return demos


def _fail(exc: Exception):
    typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def _load_model(path: Path):
    from .fit import PeriodicDS

    try:
        return PeriodicDS.load(path)
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)


@app.command("datasets")
def datasets_cmd(data_dir: Path | None = typer.Option(None, help="Data folder (default: $PERIODIC_DS_DATA, "
                                                                    "then ../shared/datasets).")):
    """List the bundled demonstration datasets by the paper's names."""
    from . import datasets

    try:
        root = datasets.data_dir(data_dir)
        names = datasets.available(data_dir)
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    typer.echo(f"data folder: {root}")
    for n in names:
        typer.echo(f"  {n}")
    typer.echo("  synthetic  (procedural, built in)")


@app.command()
def fit(
    data: str = typer.Argument(..., help="Dataset name (see `datasets`), 'synthetic[:KIND]', or a txt/csv/npy "
                                         "file."),
    output: Path = typer.Option(..., "-o", "--output", help="Model file to write (.safetensors)."),
    epochs: int | None = typer.Option(None, help="Adam epochs for V (default: 2000 for the paper's energy, 1500 "
                                                 "for the flow)."),
    seed: int = typer.Option(0, help="random_state."),
    paper: bool = typer.Option(False, help="The paper's choices: no shape term, no tangential floor."),
    data_dir: Path | None = typer.Option(None, help="Data folder."),
    xy_only: bool = typer.Option(False, help="Keep only x-y of 3-D data (default: learn all coordinates, "
                                             "the periodic plane by PCA and the rest tracked, eq. 16)."),
    track_gain: float = typer.Option(5.0, help="k of eq. 16 for tracked coordinates (1/s)."),
    laps: str = typer.Option("auto", help="Learn from 'all' laps, the 'medoid' lap, or 'auto' (medoid for 3-D "
                                          "data, all for planar)."),
    n_init: int = typer.Option(5, "--n-init", help="Most trainings of V, each checked by rollouts (1: one "
                                                   "training, no rollout check; faster)."),
    quiet: bool = typer.Option(False, help="No progress bar."),
    dt: float | None = _DT,
    time_column: str | None = _TIME_COLUMN,
    columns: str | None = _COLUMNS,
    units: str | None = _UNITS,
    nan: str | None = _NAN,
    velocity: str | None = _VELOCITY,
):
    """Learn a model from a demonstration and save it."""
    _setup()
    from .fit import PeriodicDS

    try:
        demos = _load_demo(data, data_dir, xy_only, _file_options(dt, time_column, columns, units, nan, velocity))
        kw = dict(mu3=0.0, tangential="none", laps="all") if paper else dict(laps=laps)
        model = PeriodicDS(epochs=epochs, random_state=seed, verbose=not quiet, track_gain=track_gain,
                           n_init=n_init, **kw).fit(demos)
        model.save(output)
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    laps = model.laps_
    lap = (f"; learned from the medoid of {laps['n_laps']} laps, samples {laps['start']}-{laps['stop']}"
           if laps["mode"] == "medoid" else "")
    typer.echo(f"wrote {output}  (centre {model.center_.round(4).tolist()}, "
               f"mean |V-c| on demo {model.training_['level_error']:.4f}{lap})")


@app.command()
def rollout(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    start: str = typer.Option(..., help="Start point 'x,y' (or 'x,y,z' for a 3-D model); repeat with ';' for "
                                       "several: '0,0;1,1'."),
    t_max: float = typer.Option(30.0, help="Duration (s)."),
    dt: float = typer.Option(0.02, help="Step (s)."),
    output: Path | None = typer.Option(None, "-o", "--output", help="Write the paths as .npy / .csv."),
):
    """Integrate the learned system from start points."""
    _setup()
    import numpy as np

    model = _load_model(model_path)
    try:
        starts = np.array([[float(v) for v in s.split(",")] for s in start.split(";")])
        paths = model.rollout(starts, t_max=t_max, dt=dt)
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    if output is None:
        for p in paths:
            typer.echo(f"start {p[0].tolist()} -> end {p[-1].round(5).tolist()}  V_end={model.energy(p[-1]):.4f}")
    else:
        from .io import atomic_write

        if output.suffix == ".csv":
            t = np.arange(paths.shape[1]) * dt
            dim = paths.shape[-1]
            rows = np.column_stack([np.repeat(np.arange(len(paths)), paths.shape[1]), np.tile(t, len(paths)),
                                    paths.reshape(-1, dim)])
            names = ["x", "y", "z"] if dim == 3 else [f"x{k + 1}" for k in range(dim)] if dim > 3 else ["x", "y"]
            header = ",".join(["start", "t"] + names)
            atomic_write(output, lambda tmp: np.savetxt(tmp, rows, delimiter=",", header=header, comments=""))
        else:
            atomic_write(output, lambda tmp: np.save(open(tmp, "wb"), paths))
        typer.echo(f"wrote {output} {paths.shape}")


@app.command()
def plot(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    output: Path = typer.Option(..., "-o", "--output", help="Folder for the figures."),
    t_max: float = typer.Option(20.0, help="Rollout duration (s)."),
    data: str | None = typer.Option(None, help="The demonstration to draw (dataset name, 'synthetic[:KIND]' or "
                                                  "file): gives the titles its name and the axes its units; "
                                                  "default: what the model learned from."),
    data_dir: Path | None = typer.Option(None, help="Data folder for --data."),
    name: str | None = typer.Option(None, help="Dataset name for the titles (default: the --data "
                                                  "demonstration's name, else the model file's name)."),
    units: str | None = typer.Option(None, help="Units of the positions for the axis labels, e.g. 'm' "
                                                   "(default: the demonstration's, else 'data units')."),
):
    """The standard panel (panel.png: energy contours, vector field with rollouts, V(t)) and each part alone."""
    _setup()
    from ._progress import Stages
    from .evaluation import reproduce
    from .io import write_json
    from .plotting import plot as plot_panel
    from .plotting import save_figure, write_figures

    model = _load_model(model_path)
    try:
        demo = None if data is None else _load_demo(data, data_dir, False)[0]
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    if name is None and demo is None:
        name = model_path.stem
    with Stages("plot", ["rollouts", "panel", "figures"]) as stages:
        stages.start("rollouts")
        summary, t, paths, energies = reproduce(model, t_max=t_max, dt=0.02)
        stages.start("panel")
        fig = plot_panel(model, demo, rollouts=(t, paths, energies), name=name, units=units)
        files = [save_figure(fig, output / "panel.png")]
        stages.start("figures")
        files += write_figures(model, output, t, paths, energies, name=name, units=units, demo=demo)
        files.append(write_json(output / "metrics.json", summary))
    for f in files:
        typer.echo(f"wrote {f}")


@app.command()
def evaluate(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    output: Path | None = typer.Option(None, "-o", "--output", help="JSON file for the metrics."),
    basin: int = typer.Option(8, help="Basin-coverage grid per axis (0 to skip)."),
    units: str = typer.Option("data units", help="Name of the demonstration's length unit (e.g. m)."),
):
    """Accuracy of a model on its own demonstration: time-aligned and phase-free measures, with a verdict."""
    _setup()
    from .evaluation import describe
    from .evaluation import evaluate as evaluate_method
    from .io import write_json

    model = _load_model(model_path)
    result = evaluate_method(model, model.demonstrations_[0], model.dt_, basin_n=basin, progress=True)
    rows = describe(result, units=units)
    width = max(len(r["measure"]) for r in rows)
    for r in rows:
        typer.echo(f"{r['measure']:<{width}}  {r['value']:>10.4g} {r['unit']:<12} {r['verdict']:<14} "
                   f"{r['definition']}")
    verdicts = [r["verdict"] for r in rows if r["verdict"]]
    failed = [r["measure"] for r in rows if r["verdict"].startswith("fail")]
    typer.echo(f"verdict: {'within' if not failed else 'OUTSIDE'} the core check's phase-free limits"
               + (f" ({', '.join(failed)})" if failed else f" ({len(verdicts)} measures)"))
    if output is not None:
        typer.echo(f"wrote {write_json(output, result)}")


@app.command()
def benchmark(
    output: Path = typer.Option(Path("benchmarks/results/paper"), "-o", "--output", help="Report folder."),
    quick: bool = typer.Option(False, help="Small settings: a smoke test of a few minutes."),
    jobs: int = typer.Option(2, help="Worker processes."),
    speed: bool = typer.Option(False, "--speed", help="Run the speed benchmark instead (writes OUTPUT/speed.json)."),
):
    """Reproduce the paper's experiments (Tables I-II, Figs. 3-6) and write a markdown report."""
    _setup()
    if speed:
        from .benchmark._speed import run as run_speed

        run_speed(output / "speed.json", quick=quick, echo=typer.echo)
        return
    from .benchmark import run

    typer.echo(f"wrote {run(output, quick=quick, jobs=jobs)}")


@app.command()
def demo(
    output: Path = typer.Option(Path("periodic-ds-demo"), "-o", "--output", help="Output folder."),
    epochs: int = typer.Option(1000, help="Adam epochs for V."),
    seed: int = typer.Option(0, help="random_state."),
):
    """The main job: fit the built-in synthetic example, write model, figures and metrics."""
    _setup()
    from . import datasets
    from .evaluation import reproduce
    from .fit import PeriodicDS
    from .io import write_json
    from .plotting import plot as plot_panel
    from .plotting import save_figure, write_figures

    d = datasets.synthetic()
    typer.echo(f"fitting {d!r}")
    model = PeriodicDS(epochs=epochs, random_state=seed, verbose=True).fit(d)
    output.mkdir(parents=True, exist_ok=True)
    files = [model.save(output / "model.safetensors")]
    summary, t, paths, energies = reproduce(model, t_max=20.0, dt=0.02)
    summary["training"] = model.training_
    files.append(save_figure(plot_panel(model, d, rollouts=(t, paths, energies)), output / "panel.png"))
    files += write_figures(model, output, t, paths, energies, name=d.name, demo=d)
    files.append(write_json(output / "metrics.json", summary))
    w = summary["worst_over_starts"]
    typer.echo(f"settled loop: mean distance {100 * w['mean']:.2f}% / worst {100 * w['worst']:.2f}% of the "
               f"diagonal; min speed {w['min_speed']:.2f}x the demonstrated one")
    for f in files:
        typer.echo(f"wrote {f}")


def _disturbance(text: str, n: int, form: str) -> list[float]:
    """``n`` comma-separated numbers from ``text``; ``ValueError`` naming the expected form otherwise."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise ValueError(f"{text!r} is not of the form {form} ({n} numbers separated by commas)")
    return values


def _modulated(model, scale: float, offset: str | None, tempo: float):
    """The fitted system of ``model`` moved by ``--scale``, ``--offset`` and ``--tempo`` (``transformed``)."""
    from .system import PeriodicSystem

    system = getattr(model, "system_", model)
    if not isinstance(system, PeriodicSystem):
        raise ValueError("--scale, --offset and --tempo apply to a fitted periodic-ds model")
    if not (scale > 0 and tempo > 0 and np.isfinite(scale) and np.isfinite(tempo)):
        raise ValueError(f"--scale and --tempo must be positive and finite, got {scale:g} and {tempo:g}")
    dim = system.n_features
    shift = None if offset is None else _disturbance(offset, dim, "--offset X,Y" + (",Z" if dim == 3 else ""))
    return system.transformed(scale=scale, offset=shift, tempo=tempo)


@app.command()
def simulate(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    seconds: float = typer.Option(30.0, help="Simulated duration (s)."),
    output: Path = typer.Option(..., "-o", "--output", help="Folder for trajectory.npz, summary.json, figures."),
    render: bool = typer.Option(False, "--render/--no-render", help="Also render frames offscreen (MUJOCO_GL=egl)."),
    field_every: int = typer.Option(1, help="Evaluate the model every N physics steps of 1 ms (held between)."),
    max_speed: float | None = typer.Option(None, help="Speed bound (m/s); default the model's."),
    data: str | None = typer.Option(None, help="Demonstration to measure the path against (dataset name or "
                                                  "file); default: what the model learned from, which is one "
                                                  "lap for a 3-D model with laps='auto'."),
    data_dir: Path | None = typer.Option(None, help="Data folder for --data."),
    dt: float | None = _DT,
    time_column: str | None = _TIME_COLUMN,
    columns: str | None = _COLUMNS,
    units: str | None = _UNITS,
    nan: str | None = _NAN,
    velocity: str | None = _VELOCITY,
    push: list[str] = typer.Option([], "--push", help="A push T,DURATION,FX,FY,FZ (s, s, N in the base frame); "
                                                      "repeat for more."),
    hold: list[str] = typer.Option([], "--hold", help="The arm held still: T,DURATION (s); repeat for more."),
    scale: float = typer.Option(1.0, "--scale", help="Resize the skill by this factor before replaying it, without "
                                                     "refitting (e.g. 0.001 for a model fitted in millimetres)."),
    offset: str | None = typer.Option(None, "--offset", help="Then move it by X,Y (planar) or X,Y,Z (m, base "
                                                             "frame)."),
    tempo: float = typer.Option(1.0, "--tempo", help="Run it this many times faster (the period divided by it)."),
):
    """Replay a model on a simulated Franka Panda (MuJoCo and pybullet: the `sim` extra).

    The model must be in metres in the robot base frame, or be brought there
    by --scale and --offset (``x' = scale·x + offset``, the model's
    ``transformed``: every guarantee carries over); a planar model draws at
    the home-pose height.  --data is measured as given.
    """
    _setup()
    if render:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; read when mujoco is first imported
    model = _load_model(model_path)
    try:
        from . import sim

        options = _file_options(dt, time_column, columns, units, nan, velocity)
        if data is None and options:
            raise ValueError("--dt, --time-column, --columns, --units, --nan and --velocity describe the --data file; "
                             "give --data as well")
        if (scale, offset, tempo) != (1.0, None, 1.0):
            model = _modulated(model, scale, offset, tempo)
        learned = np.asarray(model.demonstrations[0] if hasattr(model, "demonstrations") else model.demonstrations_[0])
        demo = learned if data is None else _load_demo(data, data_dir, False, options)[0].positions
        sim.check_reachable(learned, z=sim.HOME_EE[2])
        pushes = [_disturbance(p, 5, "--push T,DURATION,FX,FY,FZ") for p in push]
        holds = [_disturbance(h, 2, "--hold T,DURATION") for h in hold]
        result = sim.simulate(model, seconds, max_speed=max_speed, field_every=field_every,
                              pushes=[{"t": p[0], "duration": p[1], "force": tuple(p[2:])} for p in pushes] or None,
                              holds=[{"t": h[0], "duration": h[1]} for h in holds] or None, progress=True)
        files = sim.write_outputs(result, output, demonstration=demo)
        if render:
            try:
                files.update(sim.render_frames(result, output))
            except RuntimeError as exc:
                typer.secho(f"warning: not rendered: {exc}", fg=typer.colors.YELLOW, err=True)
    except (ImportError, FileNotFoundError, ValueError) as exc:
        _fail(exc)
    typer.echo(files["summary"].read_text().rstrip())  # the summary write_outputs computed, not a second one
    for text in sim.tracking_warnings(json.loads(files["summary"].read_text()), demo):
        typer.secho(f"warning: {text}", fg=typer.colors.YELLOW, err=True)
    for f in files.values():
        typer.echo(f"wrote {f}")

@app.command("verify")
def verify_cmd(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    output: Path | None = typer.Option(None, "-o", "--output", help="Folder for verify.json and verify.png "
                                                                      "(default: next to MODEL)."),
    grid: int = typer.Option(160, help="Grid points per axis."),
    basin: int = typer.Option(8, help="Basin starts per axis (0: grid checks only, no rollouts)."),
):
    """Check a model's guarantees: V > 0, critical points, feasibility, speed bound, basin, stall, level set.

    Prints the verdict table and writes verify.json and verify.png.  Exit code 0
    when every check passes, 1 when a check fails, 2 on an error (unreadable model).
    """
    _setup()
    from .plotting import write_verify
    from .verify import verify

    model = _load_model(model_path)
    try:
        report = verify(model, grid=grid, basin=basin, progress=True)
    except ValueError as exc:
        _fail(exc)
    out = model_path.parent if output is None else output
    typer.echo(report.table())
    for f in write_verify(report, out, model=model):
        typer.echo(f"wrote {f}")
    if not report.passed:
        raise typer.Exit(code=1)


@app.command("tune")
def tune_cmd(
    data: str = typer.Argument(..., help="Dataset name, 'synthetic[:KIND]', or a txt/csv/npy file."),
    trials: int = typer.Option(30, "--trials", help="Trials run by this process (others may add theirs)."),
    storage: str | None = typer.Option(None, help="Optuna storage URL or SQLite path "
                                                     "(default: sqlite file tune.db in the output folder)."),
    study: str = typer.Option("periodic-ds", help="Study name: processes with the same storage and name cooperate."),
    output: Path = typer.Option(Path("periodic-ds-tune"), "-o", "--output", help="Folder for best_params.json."),
    epochs: int = typer.Option(1000, help="Adam epochs per trial."),
    seed: int | None = typer.Option(None, help="Sampler seed (give each parallel worker its own)."),
    timeout: float | None = typer.Option(None, help="Stop starting trials after this many seconds."),
    base: str = typer.Option("{}", help="JSON of fixed PeriodicDS parameters, e.g. '{\"gp_max_points\": 150}'."),
    verify_basin: int = typer.Option(4, help="Basin starts per axis of each trial's verify run (0: no rollouts)."),
    until_complete: int | None = typer.Option(None, help="Stop once the study (all workers) has this many complete "
                                                         "trials: run the same command again to resume to it."),
    stale_after: float = typer.Option(600.0, help="Seconds without a heartbeat after which another worker's RUNNING "
                                                  "trial is failed and its parameters retried (database storages; at "
                                                  "least the 60 s heartbeat)."),
    data_dir: Path | None = typer.Option(None, help="Data folder."),
    dt: float | None = _DT,
    time_column: str | None = _TIME_COLUMN,
    columns: str | None = _COLUMNS,
    units: str | None = _UNITS,
    nan: str | None = _NAN,
    velocity: str | None = _VELOCITY,
):
    """Tune gamma, mu1, convergence, width and center_init with Optuna on a held-out loop.

    Writes best_params.json (PeriodicDS keyword arguments) and tune_result.json
    (every trial).  Exit code 0 when the study has a completed trial, 2 otherwise.
    """
    _setup()
    import json

    from .io import write_json
    from .tuning import TuningError, tune

    try:
        demos = [d.select([0, 1]) if d.dim > 2 else d
                 for d in _load_demo(data, data_dir, False, _file_options(dt, time_column, columns, units, nan,
                                                                           velocity))]
        fixed = json.loads(base)
        output.mkdir(parents=True, exist_ok=True)
        res = tune(demos, n_trials=trials, storage=storage if storage else output / "tune.db", study_name=study,
                   timeout=timeout, random_state=seed, epochs=epochs, base_params=fixed, verify_basin=verify_basin,
                   until_complete=until_complete, stale_after=stale_after)
    except (FileNotFoundError, ValueError, TuningError, ImportError) as exc:
        _fail(exc)
    path = write_json(output / "best_params.json", res.best_params)
    res.save(output / "tune_result.json")
    typer.echo(f"study {res.study_name!r} ({res.storage}): {res.n_complete} complete, {res.n_pruned} pruned, "
               f"{res.n_failed} failed; best score {res.best_value:.4g} (trial {res.best_trial})")
    for k, v in res.best_params.items():
        typer.echo(f"  {k} = {v!r}")
    typer.echo(f"wrote {path}")


@app.command("app")
def app_cmd(
    host: str = typer.Option("127.0.0.1", help="Address to listen on (0.0.0.0: every interface; every request "
                                               "then still needs the printed token)."),
    port: int = typer.Option(8000, help="Port to listen on."),
    open_browser: bool = typer.Option(True, "--open/--no-open", help="Open the page in the web browser."),
    no_token: bool = typer.Option(False, "--no-token", help="Ask for no token (anyone who can reach the port "
                                                            "can use the page)."),
    max_waiting: int = typer.Option(3, help="Fits that may wait behind the running one (then 429)."),
    max_fit_seconds: float = typer.Option(600.0, help="Wall-time limit of one fit (s)."),
):
    """Serve the drawing page: draw a loop (or upload a CSV), fit it, drop start points, drag it, download it.

    The printed address carries a token (?token=...): every request needs it.
    Needs the `app` extra: pip install "periodic-ds\\[app]".  Stop with Ctrl-C.
    """
    _setup()
    try:
        from .app import serve
    except ImportError as exc:
        _fail(exc)
    serve(host=host, port=port, open_browser=open_browser, token=None if no_token else "",
          max_waiting=max_waiting, max_fit_seconds=max_fit_seconds)


if __name__ == "__main__":  # pragma: no cover
    app()
