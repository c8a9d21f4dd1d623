"""Command-line interface: ``periodic-ds --help``."""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from pathlib import Path

import numpy as np
import typer

# rich_markup_mode=None: click's plain help, where a flag shows no "<bool>" type tag
app = typer.Typer(help="Learn stable dynamical systems that reproduce complex periodic motion.",
                  no_args_is_help=True, add_completion=False, rich_markup_mode=None)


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


# What a ROS bag or a pose file holds beside the positions: shared by every command that reads a recording.
_TOPIC = typer.Option(None, "--topic", help="ROS bag: the topic to read poses from (default: the only one with "
                                            "poses; `periodic-ds datasets BAG` lists them).")
_FRAME = typer.Option(None, "--frame", help="ROS bag, /tf topic: the frame the poses are in (e.g. base_link).")
_CHILD_FRAME = typer.Option(None, "--child-frame", help="ROS bag, /tf topic: the frame whose pose is read (e.g. the "
                                                        "tool's); a chain of transforms is composed.")
_ORIENTATION = typer.Option(True, "--orientation/--no-orientation", help="Learn the tool orientation a bag or pose "
                                                                         "file holds (a pose skill), or the positions "
                                                                         "only.")
_GAPS = typer.Option(None, "--gaps", help="ROS bag: dropped stretches (a step over 5 median steps) 'raise' an error "
                                          "(default) or 'split' the recording into demonstrations.")
_EULER = typer.Option(None, "--euler", help="Convention of roll,pitch,yaw columns, as scipy's from_euler: 'xyz' "
                                            "(default, ROS's: turns about the fixed x, y, z axes; the same as 'ZYX' "
                                            "about the turning ones), 'XYZ', 'zyx', ...")
_DEGREES = typer.Option(False, "--degrees", help="roll,pitch,yaw columns in degrees (default radians).")
_SCALAR_FIRST = typer.Option(None, "--scalar-first/--scalar-last", help="Quaternion columns q0..q3 or an .npz "
                                                                        "'orientations' array: scalar first (w, x, y, "
                                                                        "z) or last (x, y, z, w; SciPy's and ROS's, "
                                                                        "the default).")


def _pose_options(topic=None, frame=None, child_frame=None, orientation=True, gaps=None, euler=None, degrees=False,
                  scalar_first=None) -> dict:
    """The load_bag / load_file pose keywords the user gave (none: the defaults)."""
    opts = {k: v for k, v in (("topic", topic), ("frame", frame), ("child_frame", child_frame), ("gaps", gaps),
                              ("euler", euler), ("scalar_first", scalar_first)) if v is not None}
    if not orientation:
        opts["orientation"] = False
    if degrees:
        opts["degrees"] = True
    return opts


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


def _one_line(w: warnings.WarningMessage) -> str:
    """A library warning as one line for the console: its message, without the file and source line."""
    text = " ".join(str(w.message).split())
    if w.category.__name__ == "ConvergenceWarning":  # scikit-learn's optimiser of a GP's kernel
        first = text.split(". ")[0].rstrip(".")
        return f"scikit-learn's GP fit: {first} (ConvergenceWarning; the fitted field is still used)"
    return text


def _echo_warnings(caught, seen: set | None = None) -> None:
    """Each recorded warning once, as ``warning: ...`` (a recording's repairs ``note: ...``) on stderr.

    In the API they stay warnings.
    """
    seen = set() if seen is None else seen
    for w in caught:
        line = _one_line(w)
        if line not in seen:
            seen.add(line)
            kind = "note" if w.category.__name__ == "RecordingWarning" else "warning"  # a recording's repairs
            typer.secho(f"{kind}: {line}", fg=typer.colors.YELLOW, err=True)


@contextlib.contextmanager
def _plain_warnings():
    """Record the library's warnings while a command runs and print them as one line each when it ends."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            yield
        finally:
            _echo_warnings(caught)


def _bag_summary(demo) -> str | None:
    """One line on how a demonstration was read from a ROS bag (None for other sources)."""
    m = demo.meta
    if "topic" not in m:
        return None
    stamps = "header stamps" if m["time_source"] == "header" else "the bag's receive times (no usable header stamps)"
    part = f", part {m['part'] + 1} of {m['n_parts']} (split at gaps)" if m["n_parts"] > 1 else ""
    pose = "poses" if demo.orientations is not None else "positions (orientation left out)"
    return (f"read {m['n_messages']} {pose} of {m['topic']} ({m['msgtype']}) from {m['source']}: "
            f"{m['rate_hz']:.4g} Hz by {stamps}, step jitter {1e3 * m['jitter_rms_s']:.3f} ms RMS (max "
            f"{1e3 * m['jitter_max_s']:.3f} ms); resampled every {m['dt']:g} s to {demo.n_points} samples{part}")


def _load_demo(data: str, data_dir: Path | None, xy_only: bool, options: dict | None = None):
    from . import datasets

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        demos = datasets.load_spec(data, data_dir=data_dir, **(options or {}))
    _echo_warnings(caught)  # now, before a long fit: an assumed dt, say
    name = demos[0].meta.get("dataset") if demos and demos[0].meta else None
    if name is not None and name != data:
        typer.secho(f"note: {data!r} read as the dataset {name!r} (names are matched ignoring case, spaces, '-', "
                    "'_' and '.')", err=True)
    for d in demos:
        line = _bag_summary(d)
        if line:
            typer.echo(line)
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
def datasets_cmd(bag: Path | None = typer.Argument(None, metavar="[BAG]", help="A ROS bag (.bag file or ROS 2 bag "
                                                                              "folder): list its topics instead."),
                 data_dir: Path | None = typer.Option(None, help="Data folder (default: $PERIODIC_DS_DATA, "
                                                                    "then ../shared/datasets).")):
    """List the bundled demonstration datasets (dimension, samples, sampling, duration and units of each), or a
    ROS bag's topics (types, messages, rates, durations, whether they hold poses).

    The datasets' figures are those of the demonstration `fit NAME` learns
    from (the robot recordings' approach from the home pose dropped,
    subsampled as the paper does).
    """
    from . import datasets

    if bag is not None:
        try:
            topics = datasets.bag_topics(bag)
        except (FileNotFoundError, ValueError, ImportError) as exc:
            _fail(exc)
        typer.echo(f"{bag}: {len(topics)} topic{'s' * (len(topics) != 1)}")
        width = max([len(t.topic) for t in topics] + [5])
        kind = max([len(t.msgtype) for t in topics] + [4])
        typer.echo(f"  {'topic':<{width}}  {'type':<{kind}}  {'messages':>8}  {'rate (Hz)':>9}  {'duration (s)':>12}  "
                   "poses")
        for t in topics:
            rate = f"{t.rate_hz:9.4g}" if np.isfinite(t.rate_hz) else f"{'-':>9}"
            typer.echo(f"  {t.topic:<{width}}  {t.msgtype:<{kind}}  {t.count:>8}  {rate}  {t.duration_s:>12.3f}  "
                       + ("yes" if t.pose else "no") + (f" ({', '.join(t.frames)})" if t.frames else ""))
        return
    try:
        root = datasets.data_dir(data_dir)
        names = datasets.available(data_dir)
        rows = [("name", "dim", "samples", "dt (s)", "duration", "units", "the file")]
        for n in names:
            loaded = datasets.load(n, data_dir=data_dir)
            demos = loaded if isinstance(loaded, list) else [loaded]
            samples = (str(demos[0].n_points) if len(demos) == 1 else
                       f"{len(demos)} x {round(np.mean([d.n_points for d in demos]))}")
            rows.append((n, f"{demos[0].dim}-D", samples, f"{demos[0].dt:.4g}",
                         f"{sum(d.duration for d in demos):.1f} s", datasets.info(n).units,
                         datasets.info(n).description))
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    typer.echo(f"data folder: {root}")
    widths = [max(len(r[k]) for r in rows) for k in range(6)]
    for r in rows:
        typer.echo("  " + "  ".join(r[k].ljust(widths[k]) for k in range(6)) + "  " + r[6])
    typer.echo("  synthetic[:KIND]  procedural, built in: 2-D, drawing units (kinds: "
               f"{', '.join(datasets.SYNTHETIC_KINDS)})")


def _read_line(spec: str, demos: list, options: dict) -> str:
    """What ``fit`` read: the source, the samples, where the timing came from, the duration and the units."""
    from . import datasets

    d, meta = demos[0], dict(demos[0].meta or {})
    n = sum(x.n_points for x in demos)
    count = f"{n} samples" if len(demos) == 1 else f"{len(demos)} demonstrations, {n} samples"
    step = f"dt {d.dt:.4g} s"
    if "dataset" in meta:
        what = f"dataset {meta['dataset']} ({meta['source']})"
        stamped = datasets.info(meta["dataset"]).layout.startswith("t_")
        timing = (f"time stamps from its first column, median step {d.dt:.4g} s" if stamped
                  else f"{step}, the dataset's sampling period")
    elif spec == "synthetic" or spec.startswith("synthetic:"):
        what, timing = f"the synthetic demonstration {d.name!r}", step
    elif "topic" in meta:  # a ROS bag: its stamps and resampling are on the line above
        what, timing = f"{meta['topic']} of {meta['source']}", f"{step} (resampled from the bag's time stamps)"
    else:
        what = meta.get("source", spec)
        column = options.get("time_column", meta.get("time_column"))
        if column is not None:
            timing = f"time stamps from column {column!r}, median step {d.dt:.4g} s"
        elif "dt" in options:
            timing = f"{step} (--dt)"
        else:
            timing = f"no time column: {step} assumed (give --dt)"
        if "index_column" in meta:
            timing += f"; column {meta['index_column']} counts the samples and was left out"
    units = meta.get("units") or "data units"
    duration = sum(x.duration for x in demos)
    return f"read {what}: {count} of {d.dim}-D positions ({units}), {timing}, {duration:.1f} s"


_ENERGY_NAMES = {"flow": "the flow energy (V = |Φ(x) − Φ(x_c)|², no spurious critical point by construction)",
                 "neum": "the paper's energy (NEUM, eqs. 1-3)"}


def _fit_report(model, n_init: int, settled: bool = True) -> list[str]:
    """The end of ``fit``: the kept energy and why earlier candidates were dropped, the verdict, the settled loop."""
    from .evaluation import CORE_LIMITS
    from .fit import missed_checks, rollout_check

    tr = model.training_
    kinds, kept = list(tr.get("attempt_energies", [tr.get("energy", "neum")])), int(tr.get("kept_attempt", 0))
    misses = list(tr.get("attempt_misses", [""] * len(kinds)))
    lines = []
    if len(kinds) == 1:
        lines.append(f"energy: {_ENERGY_NAMES[kinds[0]]}, one training" +
                     (" (--n-init 1: not checked by rollouts during the fit)" if n_init == 1 else ""))
    else:
        passed = not misses[kept]
        lines.append(f"energy: {_ENERGY_NAMES[kinds[kept]]}, candidate {kept + 1} of the {len(kinds)} trained"
                     + ("" if passed else ": none passed the fit's checks, and it came closest"))
        for j, why in enumerate(misses):
            if j != kept and why:
                short = "flow energy" if kinds[j] == "flow" else "paper's energy"
                lines.append(f"  candidate {j + 1} ({short}) was dropped: it missed the {why}")
    check = tr if "check_mean" in tr else rollout_check(model.system_)  # --n-init 1: the same check, here
    grid = tr.get("quick_check", {})
    why = misses[kept] or missed_checks(check)  # the second: the check run here
    if not grid.get("passed", True) and "grid checks" not in why:
        why = " and the ".join([w for w in (why, f"grid checks of quick_check ({', '.join(grid['failed'])})") if w])
    if not why:
        lines.append("verdict: pass (the settled loop is within the core check's limits, and the grid checks of "
                     "quick_check pass); `periodic-ds verify MODEL` runs every check")
    else:
        lines.append(f"verdict: FAIL: it misses the {why}; `periodic-ds verify MODEL` shows where")
    if settled:
        limits = f"{100 * CORE_LIMITS['loop_mean_rel']:g}% / {100 * CORE_LIMITS['loop_worst_rel']:g}%"
        lines.append(f"settled loop: mean distance {100 * check['check_mean']:.2f}% / worst "
                     f"{100 * check['check_worst']:.2f}% of the diagonal (limits {limits}), demonstration covered "
                     "within "
                     f"{100 * check['check_coverage']:.2f}%; rollouts from the first sample and 24 starts around it")
    return lines


@app.command()
def fit(
    data: str = typer.Argument(..., metavar="DATA", help="Dataset name (see `datasets`), 'synthetic[:KIND]', or a "
                                                         "txt/csv/npy file."),
    output: Path = typer.Option(..., "-o", "--output", help="Model file to write (.safetensors)."),
    epochs: int | None = typer.Option(None, help="Adam epochs for V (default: 2000 for the paper's energy, 1500 "
                                                 "for the flow)."),
    seed: int = typer.Option(0, help="random_state."),
    paper: bool = typer.Option(False, "--paper", help="The paper's choices: no shape term, no tangential floor."),
    data_dir: Path | None = typer.Option(None, help="Data folder."),
    xy_only: bool = typer.Option(False, "--xy-only", help="Keep only x-y of 3-D data (default: learn all "
                                                          "coordinates, the periodic plane by PCA and the rest "
                                                          "tracked, eq. 16)."),
    track_gain: float = typer.Option(5.0, help="k of eq. 16 for tracked coordinates (1/s)."),
    laps: str = typer.Option("auto", help="Learn from 'all' laps, the 'medoid' lap, or 'auto' (medoid for 3-D "
                                          "data, all for planar)."),
    n_init: int = typer.Option(5, "--n-init", help="Most trainings of V, each checked by rollouts (1: one "
                                                   "training, no rollout check; faster)."),
    trim: bool = typer.Option(True, "--trim/--no-trim", help="Drop each demonstration's off-loop lead-in and tail "
                                                             "(default), or learn from every sample."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars (the summary at the end is printed)."),
    dt: float | None = _DT,
    time_column: str | None = _TIME_COLUMN,
    columns: str | None = _COLUMNS,
    units: str | None = _UNITS,
    nan: str | None = _NAN,
    velocity: str | None = _VELOCITY,
    topic: str | None = _TOPIC,
    frame: str | None = _FRAME,
    child_frame: str | None = _CHILD_FRAME,
    orientation: bool = _ORIENTATION,
    gaps: str | None = _GAPS,
    euler: str | None = _EULER,
    degrees: bool = _DEGREES,
    scalar_first: bool | None = _SCALAR_FIRST,
):
    """Learn a model from a demonstration (a dataset, a text/NumPy file or a ROS bag) and save it; say what was
    read, what was kept, and the verdict."""
    _setup()
    from .fit import PeriodicDS

    try:
        options = {**_file_options(dt, time_column, columns, units, nan, velocity),
                   **_pose_options(topic, frame, child_frame, orientation, gaps, euler, degrees, scalar_first)}
        demos = _load_demo(data, data_dir, xy_only, options)
        typer.echo(_read_line(data, demos, options))
        kw = dict(mu3=0.0, tangential="none", laps="all", trim=False) if paper else dict(laps=laps, trim=trim)
        with _plain_warnings():
            model = PeriodicDS(epochs=epochs, random_state=seed, verbose=not quiet, track_gain=track_gain,
                               n_init=n_init, **kw).fit(demos)
            model.save(output)
    except (FileNotFoundError, ValueError, ImportError) as exc:
        _fail(exc)
    laps = model.laps_
    typer.echo(f"laps: {laps['n_laps']} whole lap(s) found" +
               (f"; learned from the medoid of {laps['n_laps']} laps, samples {laps['start']}-{laps['stop']}"
                if laps["mode"] == "medoid" else "; learned from every sample"))
    with _plain_warnings():
        for line in _fit_report(model, n_init):
            typer.echo(line)
    attitude = model.system_.attitude
    if attitude is not None:
        typer.echo(f"learned the tool orientation: a pose skill (R*(p) about the mean orientation "
                   f"{np.round(attitude.mean, 4).tolist()} (x, y, z, w); errors decay as exp(-{track_gain:g} t); "
                   f"angular speed bound {attitude.max_angular_speed:.3g} rad/s)")
    elif not orientation:
        typer.echo("positions only: a recorded orientation was left out (--no-orientation)")
    typer.echo(f"wrote {output}  (centre {model.center_.round(4).tolist()}, one lap in {model.period_:.2f} s)")


def _starts(text: str, dim: int) -> np.ndarray:
    """``--start``: points separated by ';', coordinates by commas or spaces; ``ValueError`` naming the form."""
    form = "'x,y'" if dim == 2 else "'x,y,z'" if dim == 3 else f"{dim} numbers"
    points = []
    for part in (p for p in text.split(";") if p.strip()):
        tokens = [t for t in part.replace(",", " ").split() if t]
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ValueError(f"--start {text!r}: {part.strip()!r} is not a point; give {form} (commas or spaces "
                             "between the coordinates, ';' between points, e.g. '0,0;1,1')") from None
        if len(values) != dim:
            raise ValueError(f"--start {text!r}: the point {part.strip()!r} has {len(values)} coordinate(s), but "
                             f"the model is {dim}-D: give {form}")
        points.append(values)
    if not points:
        raise ValueError(f"--start {text!r} holds no point; give {form}")
    return np.array(points)


@app.command()
def rollout(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    start: str = typer.Option(..., help="Start point 'x,y' (or 'x,y,z' for a 3-D model; commas or spaces between "
                                       "the coordinates); several separated by ';': '0,0;1,1'."),
    t_max: float = typer.Option(30.0, help="Duration (s)."),
    dt: float = typer.Option(0.02, help="Step (s)."),
    start_orientation: str | None = typer.Option(None, help="Pose skill: the tool's start orientation qx,qy,qz,qw "
                                                            "(scalar last), one for all starts (default: the skill's "
                                                            "own R*(x) at each start)."),
    output: Path | None = typer.Option(None, "-o", "--output", help="Write the paths as .npy / .npz / .csv (a pose "
                                                                    "skill's with the tool orientation)."),
):
    """Integrate the learned system from start points (a pose skill: the tool orientation too)."""
    _setup()
    model = _load_model(model_path)
    pose = model.system_.attitude is not None
    try:
        starts = _starts(start, model.n_features_in_)
        if start_orientation is not None and not pose:
            raise ValueError("--start-orientation applies to a pose skill (a model fitted on orientations)")
        q0 = None if start_orientation is None else _disturbance(start_orientation, 4, "--start-orientation "
                                                                                          "QX,QY,QZ,QW")
        if pose:
            paths, quats = model.system_.pose_rollout(starts, q0, t_max=t_max, dt=dt)
        else:
            paths, quats = model.rollout(starts, t_max=t_max, dt=dt), None
    except (FileNotFoundError, ValueError) as exc:
        _fail(exc)
    if output is None:
        for k, p in enumerate(paths):
            tool = "" if quats is None else f"  tool {quats[k, -1].round(4).tolist()} (x, y, z, w)"
            typer.echo(f"start {p[0].tolist()} -> end {p[-1].round(5).tolist()}  V_end={model.energy(p[-1]):.4f}{tool}")
    else:
        from .io import atomic_write

        t = np.arange(paths.shape[1]) * dt
        dim = paths.shape[-1]
        names = ["x", "y", "z"] if dim == 3 else [f"x{k + 1}" for k in range(dim)] if dim > 3 else ["x", "y"]
        if output.suffix == ".csv":
            cols = [np.repeat(np.arange(len(paths)), paths.shape[1]), np.tile(t, len(paths)), paths.reshape(-1, dim)]
            cols += [] if quats is None else [quats.reshape(-1, 4)]
            rows = np.column_stack(cols)
            header = ",".join(["start", "t"] + names + ([] if quats is None else ["qx", "qy", "qz", "qw"]))
            atomic_write(output, lambda tmp: np.savetxt(tmp, rows, delimiter=",", header=header, comments=""))
        elif output.suffix == ".npz":
            arrays = {"t": t, "positions": paths, **({} if quats is None else {"orientations": quats})}
            atomic_write(output, lambda tmp: np.savez(open(tmp, "wb"), **arrays))
        else:  # .npy: one array; a pose skill's holds the quaternion after the position
            data = paths if quats is None else np.concatenate([paths, quats], axis=-1)
            atomic_write(output, lambda tmp: np.save(open(tmp, "wb"), data))
        shape = paths.shape if quats is None else f"{paths.shape} positions and {quats.shape} orientations"
        typer.echo(f"wrote {output} {shape}")


@app.command()
def plot(
    model_path: Path = typer.Argument(..., metavar="MODEL"),
    output: Path | None = typer.Option(None, "-o", "--output", help="Folder for the figures (default: MODEL's "
                                                                      "name without its suffix, beside it, plus "
                                                                      "'-plot': r.safetensors -> r-plot/)."),
    t_max: float = typer.Option(20.0, help="Rollout duration (s)."),
    data: str | None = typer.Option(None, help="The demonstration to draw (dataset name, 'synthetic[:KIND]' or "
                                                  "file): gives the titles its name and the axes its units; "
                                                  "default: what the model learned from."),
    data_dir: Path | None = typer.Option(None, help="Data folder for --data."),
    name: str | None = typer.Option(None, help="Dataset name for the titles (default: the --data "
                                                  "demonstration's name, else the model file's name)."),
    units: str | None = typer.Option(None, help="Units of the positions for the axis labels, e.g. 'm' "
                                                   "(default: the demonstration's, else 'data units')."),
    topic: str | None = _TOPIC,
    frame: str | None = _FRAME,
    child_frame: str | None = _CHILD_FRAME,
):
    """The standard panel (panel.png: energy contours, vector field with rollouts, V(t)) and each part alone.

    A pose skill adds orientation.png: the tool's angle to its target R*(x) against time from starts tilted by
    30°, with the law's exponential decay, and with --data holding orientations, its angle to the recorded one.
    """
    _setup()
    from matplotlib.figure import Figure

    from ._progress import Stages
    from .evaluation import orientation_errors, reproduce
    from .io import write_json
    from .plotting import plot as plot_panel
    from .plotting import plot_orientation_error, save_figure, write_figures

    model = _load_model(model_path)
    try:
        demo = None if data is None else _load_demo(data, data_dir, False,
                                                    _pose_options(topic, frame, child_frame))[0]
    except (FileNotFoundError, ValueError, ImportError) as exc:
        _fail(exc)
    if name is None and demo is None:
        name = model_path.stem
    output = model_path.with_name(f"{model_path.stem}-plot") if output is None else output
    pose = model.system_.attitude is not None
    names = ["rollouts", "panel", "figures"] + (["orientation"] if pose else [])
    with _plain_warnings(), Stages("plot", names) as stages:
        stages.start("rollouts")
        summary, t, paths, energies = reproduce(model, t_max=t_max, dt=0.02)
        stages.start("panel")
        fig = plot_panel(model, demo, rollouts=(t, paths, energies), name=name, units=units)
        files = [save_figure(fig, output / "panel.png")]
        stages.start("figures")
        files += write_figures(model, output, t, paths, energies, name=name, units=units, demo=demo)
        if pose:
            stages.start("orientation")
            err = orientation_errors(model, paths[:3, 0], t_max=t_max, dt=0.02,
                                     recordings=None if demo is None else [demo])
            series = {f"to the target R*(x), from starts tilted {err['tilt_deg']:g}°": err["to_target"]}
            if "to_recorded" in err:
                series["to the recorded orientation nearest in position"] = err["to_recorded"]
            fig = Figure(figsize=(8, 4.5), layout="constrained")
            plot_orientation_error(fig.subplots(), err["t"], series, gain=err["gain"],
                                   title=f"{name or (demo.name if demo is not None else '')}: tool orientation "
                                         "of the pose skill")
            files.append(save_figure(fig, output / "orientation.png"))
            late = err["t"] >= 0.5 * err["t"][-1]
            summary["orientation"] = {"tilt_deg": err["tilt_deg"], "gain_per_s": err["gain"],
                                      "to_target_deg_final_max": float(err["to_target"][:, -1].max()),
                                      **({"to_recorded_deg_mean_last_half": float(err["to_recorded"][:, late].mean())}
                                         if "to_recorded" in err else {})}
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
    with _plain_warnings():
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
    quick: bool = typer.Option(False, "--quick", help="Small settings: a smoke test of a few minutes."),
    jobs: int = typer.Option(2, help="Worker processes."),
    speed: bool = typer.Option(False, "--speed", help="Run the speed benchmark instead (writes OUTPUT/speed.json)."),
    modes: bool = typer.Option(False, "--modes", help="Only Table II and every 2-D dataset by replay mode "
                               "(autonomous phase-aligned, synchronised, the floor, the DMP)."),
    models: Path | None = typer.Option(None, "--models", help="With --modes: a folder of fitted models to read or "
                                       "fill (DIR/<dataset>/seed0.safetensors)."),
):
    """Reproduce the paper's experiments (Tables I-II, Figs. 3-6) and write a markdown report."""
    _setup()
    if speed:
        from .benchmark._speed import run as run_speed

        run_speed(output / "speed.json", quick=quick, echo=typer.echo)
        return
    from .benchmark import run

    typer.echo(f"wrote {run(output, quick=quick, jobs=jobs, modes=modes, models=models)}")


@app.command()
def demo(
    output: Path = typer.Option(Path("periodic-ds-demo"), "-o", "--output", help="Output folder."),
    epochs: int = typer.Option(1000, help="Adam epochs for V."),
    seed: int = typer.Option(0, help="random_state."),
):
    """The main job: fit the built-in synthetic example, write model, figures and metrics."""
    _setup()
    from . import datasets
    from .evaluation import CORE_LIMITS, reproduce
    from .fit import PeriodicDS
    from .io import write_json
    from .plotting import plot as plot_panel
    from .plotting import save_figure, write_figures

    d = datasets.synthetic()
    typer.echo(f"fitting {d!r}")
    with _plain_warnings():
        model = PeriodicDS(epochs=epochs, random_state=seed, verbose=True).fit(d)
        output.mkdir(parents=True, exist_ok=True)
        files = [model.save(output / "model.safetensors")]
        summary, t, paths, energies = reproduce(model, t_max=20.0, dt=0.02)
        summary["training"] = model.training_
        files.append(save_figure(plot_panel(model, d, rollouts=(t, paths, energies)), output / "panel.png"))
        files += write_figures(model, output, t, paths, energies, name=d.name, demo=d)
        files.append(write_json(output / "metrics.json", summary))
        for line in _fit_report(model, model.n_init, settled=False):
            typer.echo(line)
    w = summary["worst_over_starts"]
    typer.echo(f"settled loop: mean distance {100 * w['mean']:.2f}% / worst {100 * w['worst']:.2f}% of the "
               f"diagonal (limits {100 * CORE_LIMITS['loop_mean_rel']:g}% / {100 * CORE_LIMITS['loop_worst_rel']:g}%) "
               f"after 20 s from {len(paths)} starts; min speed {w['min_speed']:.2f}x the demonstrated one")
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
    render: bool = typer.Option(False, "--render", help="Also render frames offscreen (MUJOCO_GL=egl)."),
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
    topic: str | None = _TOPIC,
    frame: str | None = _FRAME,
    child_frame: str | None = _CHILD_FRAME,
    euler: str | None = _EULER,
    degrees: bool = _DEGREES,
):
    """Replay a model on a simulated Franka Panda (MuJoCo and pybullet: the `sim` extra).

    The model must be in metres in the robot base frame, or be brought there
    by --scale and --offset (``x' = scale·x + offset``, the model's
    ``transformed``: every guarantee carries over); a planar model draws at
    the home-pose height.  --data is measured as given.  A pose skill's
    tool follows its learned orientation (orientation.png; with --data
    holding orientations, also against the recorded one).
    """
    _setup()
    if render:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless; read when mujoco is first imported
    model = _load_model(model_path)
    try:
        from . import sim

        options = {**_file_options(dt, time_column, columns, units, nan, velocity),
                   **_pose_options(topic, frame, child_frame, euler=euler, degrees=degrees)}
        if data is None and options:
            raise ValueError("--dt, --time-column, --columns, --units, --nan, --velocity, --topic, --frame, "
                             "--child-frame, --euler and --degrees describe the --data recording; give --data as well")
        if (scale, offset, tempo) != (1.0, None, 1.0):
            model = _modulated(model, scale, offset, tempo)
        learned = np.asarray(model.demonstrations[0] if hasattr(model, "demonstrations") else model.demonstrations_[0])
        recorded = None if data is None else _load_demo(data, data_dir, False, options)[0]
        demo = learned if recorded is None else recorded.positions
        if getattr(getattr(model, "system_", model), "attitude", None) is not None:
            typer.echo("pose skill: the arm follows the learned tool orientation R*(x)")
        sim.check_reachable(learned, z=sim.HOME_EE[2])
        pushes = [_disturbance(p, 5, "--push T,DURATION,FX,FY,FZ") for p in push]
        holds = [_disturbance(h, 2, "--hold T,DURATION") for h in hold]
        with _plain_warnings():
            result = sim.simulate(model, seconds, max_speed=max_speed, field_every=field_every,
                                  pushes=[{"t": p[0], "duration": p[1], "force": tuple(p[2:])} for p in pushes] or None,
                                  holds=[{"t": h[0], "duration": h[1]} for h in holds] or None, progress=True)
            files = sim.write_outputs(result, output, demonstration=demo,
                                      orientations=None if recorded is None else recorded.orientations)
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
        with _plain_warnings():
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
        with _plain_warnings():
            res = tune(demos, n_trials=trials, storage=storage if storage else output / "tune.db", study_name=study,
                       timeout=timeout, random_state=seed, epochs=epochs, base_params=fixed,
                       verify_basin=verify_basin, until_complete=until_complete, stale_after=stale_after)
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
    Needs the `app` extra: pip install "periodic-ds[app]".  Stop with Ctrl-C.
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
