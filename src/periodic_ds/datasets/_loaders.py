"""Locating and reading the real demonstration files.

The data are not part of the package: they live in a folder (by default
``../shared/datasets`` next to the project root) with the sub-folders
``shapes2d/``, ``franka_2d/`` and ``franka_zjut/``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DemonstrationError
from ._arrays import _positive_int
from ._demonstration import MIN_POINTS, Demonstration, approach_length
from ._synthetic import synthetic

__all__ = [
    "ENV_VAR",
    "DatasetInfo",
    "DatasetNotFoundError",
    "available",
    "data_dir",
    "info",
    "load",
    "load_file",
    "load_spec",
]

#: Environment variable that names the data folder.
ENV_VAR = "PERIODIC_DS_DATA"


class DatasetNotFoundError(FileNotFoundError):
    """The data folder (or a dataset file inside it) does not exist.

    The message lists every place that was looked at and how to point the
    package at the data (``data_dir=`` or the ``PERIODIC_DS_DATA`` variable).
    """


# --------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetInfo:
    """Description of one dataset file of the shared folder.

    Attributes
    ----------
    name : str
        Name accepted by :func:`load` (the file stem).
    path : str
        Path relative to the data folder.
    paper_name : str
        Name used in the paper (empty when the paper gives none).
    layout : str
        ``"xy"`` (positions only), ``"xyz_v"`` (``x y z vx vy vz``),
        ``"t_xyz_v"`` (``t x y z vx vy vz``) or ``"npy"`` (positions array of
        shape ``(k, n, d)``).
    xy_only : bool
        Default of :func:`load`'s ``xy_only``.
    has_approach : bool
        Whether the recording starts with an approach segment that
        ``drop_approach="auto"`` removes.
    subsample : int
        Default of :func:`load`'s ``subsample``.
    description : str
        One line about the content.
    """

    name: str
    path: str
    paper_name: str
    layout: str
    xy_only: bool
    has_approach: bool
    subsample: int
    description: str
    aliases: tuple[str, ...] = ()


_DATASETS: tuple[DatasetInfo, ...] = (
    DatasetInfo("RShape", "shapes2d/RShape.txt", "RShape", "xy", True, False, 1,
                "hand-drawn R, several loops, 838 x 2", ("R",)),
    DatasetInfo("SShape", "shapes2d/SShape.txt", "SShape", "xy", True, False, 1,
                "hand-drawn S, several loops, 201 x 2", ("S",)),
    DatasetInfo("OShape", "shapes2d/OShape.txt", "", "xy", True, False, 1,
                "hand-drawn O, several loops, 202 x 2", ("O",)),
    DatasetInfo("IShape", "shapes2d/IShape.txt", "", "xy", True, False, 1,
                "hand-drawn I (comma separated), several loops, 638 x 2", ("I",)),
    DatasetInfo("IShape_3demos", "shapes2d/IShape_3demos.npy", "", "npy", True, False, 1,
                "three separate demonstrations of IShape, 3 x 213 x 2"),
    DatasetInfo("circle", "franka_2d/circle.txt", "2-D circle", "xyz_v", True, True, 1,
                "Franka Panda, planar circle, 999 x (x y z vx vy vz)"),
    DatasetInfo("rectangle", "franka_2d/rectangle.txt", "2-D rectangle", "xyz_v", True, True, 1,
                "Franka Panda, planar rectangle, 999 x (x y z vx vy vz)"),
    DatasetInfo("star", "franka_2d/star.txt", "2-D star1", "xyz_v", True, True, 1,
                "Franka Panda, planar star, 999 x (x y z vx vy vz)", ("star1",)),
    DatasetInfo("star2", "franka_2d/star2.npy", "2-D star2", "npy", True, True, 1,
                "Franka Panda, planar star, positions only, 1 x 848 x 2 (starts with an approach "
                "from the home pose; drop_approach=False keeps it, as the paper's Table II does)"),
    DatasetInfo("unregular", "franka_2d/unregular.txt", "", "xyz_v", True, True, 1,
                "Franka Panda, irregular planar closed curve, 999 x 6", ("irregular",)),
    DatasetInfo("tra3d_1", "franka_2d/tra3d_1.txt", "", "xyz_v", False, True, 1,
                "Franka Panda, closed curve moving in z, 1499 x 6", ("3d_1",)),
    DatasetInfo("tra3d_2", "franka_2d/tra3d_2.txt", "", "xyz_v", False, True, 1,
                "Franka Panda, closed curve moving in z, 1499 x 6", ("3d_2",)),
    DatasetInfo("Z_shape", "franka_zjut/Z_shape.txt", "Z", "t_xyz_v", True, True, 5,
                "Franka writing Z, 6000 x (t x y z vx vy vz)", ("Z",)),
    DatasetInfo("J_shape", "franka_zjut/J_shape.txt", "J", "t_xyz_v", True, True, 5,
                "Franka writing J, 6000 x (t x y z vx vy vz)", ("J",)),
    DatasetInfo("U_shape", "franka_zjut/U_shape.txt", "U", "t_xyz_v", False, True, 5,
                "Franka writing U (3-D), 6000 x (t x y z vx vy vz)", ("U",)),
    DatasetInfo("T_shape", "franka_zjut/T_shape.txt", "T", "t_xyz_v", False, True, 5,
                "Franka writing T (3-D), 6000 x (t x y z vx vy vz)", ("T",)),
)


def _key(name: str) -> str:
    """Normalise a dataset name: case-insensitive, ignore spaces, '-', '_', '.'."""
    return re.sub(r"[\s\-_.]+", "", str(name)).casefold()


def _build_index() -> dict[str, DatasetInfo]:
    index: dict[str, DatasetInfo] = {}
    for ds in _DATASETS:
        keys = {_key(ds.name), *(_key(a) for a in ds.aliases)}
        if ds.paper_name:
            keys.add(_key(ds.paper_name))
        for k in keys:
            if k.startswith("2d") and len(k) > 2:
                keys = keys | {k[2:]}
        for k in keys:
            index.setdefault(k, ds)
    return index


_INDEX = _build_index()


def info(name: str) -> DatasetInfo:
    """Describe a dataset of the shared folder without reading it.

    Parameters
    ----------
    name : str
        Dataset name (see :func:`load` for the accepted spellings).

    Returns
    -------
    DatasetInfo

    Raises
    ------
    DemonstrationError
        For an unknown name; the message lists the known names.
    """
    ds = _INDEX.get(_key(name))
    if ds is None:
        names = ", ".join(d.name for d in _DATASETS)
        raise DemonstrationError(f"unknown dataset {name!r}; available datasets: {names}")
    return ds


# --------------------------------------------------------------------------
# data folder
# --------------------------------------------------------------------------


def _default_candidates() -> list[Path]:
    here = Path(__file__).resolve()
    cands = [
        here.parents[3] / ".." / "shared" / "datasets",  # <repo>/../shared/datasets
        Path.cwd() / ".." / "shared" / "datasets",
        here.parent / "data",  # a copy shipped inside the package
    ]
    out: list[Path] = []
    for c in cands:
        c = Path(os.path.normpath(c))
        if c not in out:
            out.append(c)
    return out


def data_dir(data_dir: str | os.PathLike[str] | None = None) -> Path:
    """Locate the folder holding the demonstration files.

    Lookup order: the explicit ``data_dir`` argument; else the environment
    variable ``PERIODIC_DS_DATA``; else the first existing default folder
    among ``<project root>/../shared/datasets`` (computed from this file's
    location), ``<cwd>/../shared/datasets`` and a ``data/`` folder shipped
    inside the package. An explicit argument or a set variable that does not
    exist is an error (no silent fallback).

    Parameters
    ----------
    data_dir : str or path-like, optional
        Folder to use.

    Returns
    -------
    pathlib.Path
        The resolved, existing folder.

    Raises
    ------
    DatasetNotFoundError
        If the folder does not exist; the message lists where it looked.
    """
    how = (
        f"pass data_dir=... or set the environment variable {ENV_VAR} to the folder "
        "that holds shapes2d/, franka_2d/ and franka_zjut/"
    )
    if data_dir is not None:
        path = Path(data_dir).expanduser()
        if path.is_dir():
            return path.resolve()
        raise DatasetNotFoundError(
            f"data folder not found: looked at {path} (the data_dir argument); {how}"
        )
    env = os.environ.get(ENV_VAR)
    if env:
        path = Path(env).expanduser()
        if path.is_dir():
            return path.resolve()
        raise DatasetNotFoundError(
            f"data folder not found: looked at {path} (environment variable {ENV_VAR}); "
            f"fix or unset {ENV_VAR}, or pass data_dir=..."
        )
    cands = _default_candidates()
    for c in cands:
        if c.is_dir():
            return c.resolve()
    looked = "; ".join(str(c) for c in cands)
    raise DatasetNotFoundError(
        f"data folder not found: looked at {looked} (defaults; {ENV_VAR} is not set); {how}"
    )


def available(data_dir: str | os.PathLike[str] | None = None) -> list[str]:
    """Names of the datasets present in the data folder, without reading them.

    Parameters
    ----------
    data_dir : str or path-like, optional
        Data folder (see :func:`data_dir` for the lookup).

    Returns
    -------
    list of str
        Names accepted by :func:`load` whose file exists, sorted
        case-insensitively.

    Raises
    ------
    DatasetNotFoundError
        If the data folder does not exist.
    """
    root = _resolve(data_dir)
    names = [ds.name for ds in _DATASETS if (root / ds.path).is_file()]
    return sorted(names, key=str.casefold)


_resolve = data_dir  # the public name is shadowed by parameters below


# --------------------------------------------------------------------------
# text / npy parsing
# --------------------------------------------------------------------------

_TIME_NAMES = {"t", "time", "times", "timestamp", "timestamps", "time_s", "t_s", "sec", "s"}


def _split_line(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return [tok.strip() for tok in line.split(delimiter)]


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_text(path: Path) -> tuple[np.ndarray, list[str] | None]:
    """Parse a whitespace/comma/semicolon/tab separated numeric table.

    Returns the table, shape (rows, cols), and the header tokens (or None).
    Blank lines and lines starting with ``#`` are ignored; a first non-blank
    line made of non-numeric text is taken as a header.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DemonstrationError(f"{path}: not a text file ({exc})") from exc
    lines = [
        (i + 1, ln.strip())
        for i, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise DemonstrationError(f"{path}: file is empty (no data lines)")
    first = lines[0][1]
    if "," in first:
        delimiter: str | None = ","
    elif ";" in first:
        delimiter = ";"
    elif "\t" in first and len(first.split("\t")) > 1:
        delimiter = "\t"
    else:
        delimiter = None
    header: list[str] | None = None
    tokens0 = _split_line(first, delimiter)
    if not any(_is_number(t) for t in tokens0):
        header = tokens0
        lines = lines[1:]
        if not lines:
            raise DemonstrationError(f"{path}: file has a header line but no data lines")
    rows = [_split_line(ln, delimiter) for _, ln in lines]
    ncols = len(rows[0])
    widths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(widths != ncols)
    if bad.size:
        k = int(bad[0])
        raise DemonstrationError(
            f"{path}: line {lines[k][0]} has {widths[k]} columns, expected {ncols} "
            f"like line {lines[0][0]}"
        )
    if header is not None and len(header) != ncols:
        header = None  # a free-text title line rather than column names
    flat = [tok for r in rows for tok in r]
    try:
        table = np.array(flat, dtype=np.float64).reshape(len(rows), ncols)
    except ValueError:
        for (lineno, ln), r in zip(lines, rows):
            for tok in r:
                if not _is_number(tok):
                    raise DemonstrationError(
                        f"{path}: non-numeric value {tok!r} on line {lineno}: {ln[:80]!r}"
                    ) from None
        raise  # pragma: no cover - float() and numpy disagree
    bad_rows = np.flatnonzero(~np.isfinite(table).all(axis=1))
    if bad_rows.size:
        k = int(bad_rows[0])
        raise DemonstrationError(
            f"{path}: NaN or inf value on line {lines[k][0]} "
            f"({bad_rows.size} such line{'s' if bad_rows.size > 1 else ''})"
        )
    if table.shape[0] == 1:
        raise DemonstrationError(
            f"{path}: file holds a single data line (line {lines[0][0]}); a demonstration "
            f"needs at least {MIN_POINTS} rows"
        )
    return table, header


def _read_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise DemonstrationError(f"{path}: cannot read .npy without pickles ({exc})") from exc
    except OSError as exc:
        raise DemonstrationError(f"{path}: not a valid .npy file ({exc})") from exc
    if arr.dtype.kind not in "iuf":
        raise DemonstrationError(f"{path}: array must be real numeric, got dtype {arr.dtype}")
    if arr.ndim not in (2, 3):
        raise DemonstrationError(
            f"{path}: array must have shape (n, d) or (k, n, d), got {arr.shape}"
        )
    if arr.size == 0:
        raise DemonstrationError(f"{path}: array is empty, shape {arr.shape}")
    arr = arr.astype(np.float64)
    flat = arr.reshape(-1, arr.shape[-1])
    bad = np.flatnonzero(~np.isfinite(flat).all(axis=1))
    if bad.size:
        k = int(bad[0])
        where = f"row {k}" if arr.ndim == 2 else f"demo {k // arr.shape[1]}, row {k % arr.shape[1]}"
        raise DemonstrationError(f"{path}: NaN or inf value at {where}")
    return arr


def _looks_like_time(col: np.ndarray) -> bool:
    """Whether a column looks like time stamps (possibly with a few glitches).

    At least 90 % of the steps are positive, the median step is positive and
    the largest step is at most 10 times the median. Glitches (repeated or
    decreasing stamps) are then reported by :class:`Demonstration` with the
    row, rather than the column being silently taken as a coordinate.
    """
    steps = np.diff(col)
    if steps.size == 0:
        return False
    med = float(np.median(steps))
    return bool(np.mean(steps > 0) >= 0.9 and med > 0 and float(steps.max()) <= 10 * med)


def _looks_like_velocity(pos: np.ndarray, vel: np.ndarray, t: np.ndarray | None) -> bool:
    """Whether ``vel`` agrees with finite differences of ``pos`` (correlation > 0.9)."""
    fd = np.gradient(pos, t if t is not None else 1.0, axis=0)
    a = fd - fd.mean(axis=0)
    b = vel - vel.mean(axis=0)
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return bool(den > 0 and (a * b).sum() / den > 0.9)


def _as_index_list(value: Any, ncols: int, what: str) -> list[int]:
    idx = np.atleast_1d(np.asarray(value))
    if idx.ndim != 1 or idx.size == 0 or idx.dtype.kind not in "iu":
        raise DemonstrationError(f"columns[{what!r}] must be a non-empty list of ints, got {value!r}")
    if np.any(idx >= ncols) or np.any(idx < -ncols):
        raise DemonstrationError(
            f"columns[{what!r}] = {idx.tolist()} out of range for a table with {ncols} columns"
        )
    return [int(i) % ncols for i in idx]


def _split_table(
    table: np.ndarray,
    header: list[str] | None,
    columns: Mapping[str, Any] | Sequence[int] | None,
    time_column: int | str | None,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
    """Split a table (rows, cols) into times (or None), positions, velocities (or None)."""
    ncols = table.shape[1]
    if columns is not None:
        if isinstance(columns, Mapping):
            unknown = set(columns) - {"time", "position", "velocity"}
            if unknown:
                raise DemonstrationError(
                    f"columns has unknown keys {sorted(unknown)}; use 'time', 'position', "
                    "'velocity'"
                )
            if "position" not in columns:
                raise DemonstrationError("columns must give the 'position' column indices")
            pos_idx = _as_index_list(columns["position"], ncols, "position")
            vel = columns.get("velocity")
            vel_idx = None if vel is None else _as_index_list(vel, ncols, "velocity")
            tcol = columns.get("time")
            t_idx = None if tcol is None else _as_index_list(tcol, ncols, "time")
            if t_idx is not None and len(t_idx) != 1:
                raise DemonstrationError("columns['time'] must be a single column index")
        else:
            pos_idx = _as_index_list(columns, ncols, "position")
            vel_idx, t_idx = None, None
        if vel_idx is not None and len(vel_idx) != len(pos_idx):
            raise DemonstrationError(
                f"columns: {len(pos_idx)} position columns but {len(vel_idx)} velocity columns"
            )
        t = None if t_idx is None else table[:, t_idx[0]]
        v = None if vel_idx is None else table[:, vel_idx]
        return t, table[:, pos_idx], v

    # time column
    t_col: int | None
    if time_column == "auto":
        named = header is not None and header[0].strip().casefold() in _TIME_NAMES
        odd = ncols >= 3 and ncols % 2 == 1
        t_col = 0 if named or (odd and _looks_like_time(table[:, 0])) else None
    elif time_column is None or time_column is False:
        t_col = None
    elif isinstance(time_column, (int, np.integer)) and not isinstance(time_column, bool):
        if not -ncols <= int(time_column) < ncols:
            raise DemonstrationError(
                f"time_column {time_column} out of range for a table with {ncols} columns"
            )
        t_col = int(time_column) % ncols
    else:
        raise DemonstrationError(
            f"time_column must be 'auto', None or a column index, got {time_column!r}"
        )
    rest = [c for c in range(ncols) if c != t_col]
    t = None if t_col is None else table[:, t_col]
    m = len(rest)
    if m == 0:
        raise DemonstrationError("the table has no position column besides the time column")
    if m >= 4 and m % 2 == 0:
        half = m // 2
        pos, vel = table[:, rest[:half]], table[:, rest[half:]]
        if t is not None and np.any(np.diff(t) <= 0):
            return t, pos, vel  # let Demonstration report the bad time stamp
        if _looks_like_velocity(pos, vel, t):
            return t, pos, vel
    return t, table[:, rest], None


def load_file(
    path: str | os.PathLike[str],
    *,
    dt: float | None = None,
    columns: Mapping[str, Any] | Sequence[int] | None = None,
    time_column: int | str | None = "auto",
    name: str | None = None,
) -> Demonstration | list[Demonstration]:
    """Read a demonstration from a text (.txt, .csv, ...) or ``.npy`` file.

    Text files: numbers separated by whitespace, commas, semicolons or tabs
    (detected from the first data line); blank lines and ``#`` comments are
    ignored and a first line of non-numeric text is a header. ``.npy`` files
    are read with ``allow_pickle=False``; a 2-D array ``(n, c)`` is one
    table, a 3-D array ``(k, n, c)`` is ``k`` tables (a list of
    demonstrations; a leading axis of length 1 gives a single one).

    Column layout, when ``columns`` is not given:

    * time: with ``time_column="auto"``, column 0 is the time if the header
      names it (``t``, ``time``, ``timestamp``), or if the table has an odd
      number (>= 3) of columns and column 0 increases (at least 90 % positive
      steps, largest step at most 10 times the median; the time stamps must
      then be strictly increasing, else the offending row is reported);
      ``time_column=<int>`` forces a column, ``None`` means no time column;
    * the ``m`` other columns: if ``m >= 4`` is even and the second half
      matches the finite differences of the first half (correlation > 0.9),
      they are ``positions | velocities`` (e.g. ``x y z vx vy vz``);
      otherwise all ``m`` columns are positions and velocities are computed
      by finite differences.

    ``columns`` describes the layout explicitly, either as a list of position
    column indices, or as a mapping
    ``{"time": 0, "position": [1, 2], "velocity": [4, 5]}`` (``"time"`` and
    ``"velocity"`` optional; ``time_column`` is then ignored).

    Parameters
    ----------
    path : str or path-like
        File to read.
    dt : float, optional
        Sampling period; default 0.02 s without a time column, the median
        time step with one.
    columns : list of int or mapping, optional
        Explicit column layout (see above).
    time_column : "auto", int or None, default "auto"
        Which column holds time stamps (see above).
    name : str, optional
        Demonstration name; default the file stem (``"<stem>[i]"`` in a list).

    Returns
    -------
    Demonstration or list of Demonstration
        Positions of shape ``(n, d)``.

    Raises
    ------
    DatasetNotFoundError
        If the file does not exist.
    DemonstrationError
        For an empty file, a single data line, non-numeric text (the line is
        named), NaN/inf values (the line is named), ragged rows, bad
        ``columns`` or any invalid demonstration.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise DatasetNotFoundError(f"demonstration file not found: {p}")
    label = p.stem if name is None else str(name)
    if p.suffix.lower() == ".npy":
        arr = _read_npy(p)
        tables = [arr] if arr.ndim == 2 else list(arr)
        headers: list[list[str] | None] = [None] * len(tables)
    else:
        table, header = _read_text(p)
        tables, headers = [table], [header]
    demos = []
    for k, (table, header) in enumerate(zip(tables, headers)):
        t, pos, vel = _split_table(table, header, columns, time_column)
        nm = label if len(tables) == 1 else f"{label}[{k}]"
        try:
            demos.append(
                Demonstration(pos, vel, dt=dt, name=nm, times=t, meta={"source": str(p)})
            )
        except DemonstrationError as exc:
            raise DemonstrationError(f"{p}: {exc}") from exc
    return demos[0] if len(demos) == 1 else demos


# --------------------------------------------------------------------------
# named datasets
# --------------------------------------------------------------------------


def _prepare(
    demo: Demonstration,
    ds: DatasetInfo,
    drop_approach: Any,
    xy_only: bool,
    step: int,
) -> Demonstration:
    if drop_approach == "auto":
        n_drop = approach_length(demo.positions, name=demo.name) if ds.has_approach else 0
    elif drop_approach is True:
        n_drop = approach_length(demo.positions, name=demo.name)
    elif drop_approach is None or drop_approach is False:
        n_drop = 0
    elif isinstance(drop_approach, (int, np.integer)):
        if drop_approach < 0:
            raise DemonstrationError(f"drop_approach must be >= 0, got {drop_approach}")
        n_drop = int(drop_approach)
    else:
        raise DemonstrationError(
            f"drop_approach must be 'auto', True, False/None or a number of rows, "
            f"got {drop_approach!r}"
        )
    out = demo.drop(n_drop) if n_drop else demo
    if step > 1:
        out = out.subsample(step)
    if xy_only and out.dim > 2:
        out = out.xy()
    return out


def load(
    name: str,
    *,
    data_dir: str | os.PathLike[str] | None = None,
    xy_only: bool | None = None,
    drop_approach: str | bool | int | None = "auto",
    subsample: int | None = None,
) -> Demonstration | list[Demonstration]:
    """Load a named demonstration of the shared data folder.

    Names (case-insensitive; spaces, ``-`` and ``_`` ignored; paper names
    and a few aliases also work, e.g. ``"2-D star1"``/``"star1"`` for
    ``"star"``, ``"Z"`` for ``"Z_shape"``):

    ======================  ============================================  =========
    name                    content                                       default
    ======================  ============================================  =========
    RShape, SShape, OShape  hand-drawn letters, x-y, dt 0.02              as is
    IShape                  same, comma separated                         as is
    IShape_3demos           list of 3 demonstrations, 213 x 2 each        as is
    circle, rectangle,      Franka, ``x y z vx vy vz`` at dt 0.02         x-y, trim
    star, unregular
    tra3d_1, tra3d_2        Franka, closed curves moving in z             3-D, trim
    star2                   Franka, 848 x 2 positions only                trim
    Z_shape, J_shape        Franka, ``t x y z vx vy vz``, dt ~ 0.0076     x-y, trim, 1/5
    U_shape, T_shape        same, 3-D tasks                               3-D, trim, 1/5
    ======================  ============================================  =========

    Given velocities are used when the file has them; otherwise they are
    finite differences. For the ``franka_zjut`` files the time column gives
    the time stamps (``dt`` becomes the median step times ``subsample``).
    Processing order: drop the approach (in raw rows, detected on all
    recorded coordinates x, y, z), then subsample, then keep x-y.

    Parameters
    ----------
    name : str
        Dataset name.
    data_dir : str or path-like, optional
        Data folder (see :func:`data_dir` for the lookup).
    xy_only : bool, optional
        Keep only x and y. Default: True for the planar shapes (circle,
        rectangle, star, unregular, Z, J), False for tra3d_*, U and T.
    drop_approach : "auto", bool, int or None, default "auto"
        ``"auto"``: remove the approach segment of the robot recordings with
        one (franka_2d text files and franka_zjut, not star2), detected with
        :func:`approach_length`; ``True``: detect and remove it for any
        dataset; an int: drop that many leading raw rows; ``None``/``False``:
        keep everything.
    subsample : int, optional
        Keep every ``subsample``-th row after dropping. Default 5 for the
        franka_zjut files (the paper's preparation: it drops 500 rows and
        keeps every 5th), 1 otherwise.

    Returns
    -------
    Demonstration or list of Demonstration
        A list only for ``IShape_3demos``.

    Raises
    ------
    DemonstrationError
        For an unknown name (the message lists the names) or bad options.
    DatasetNotFoundError
        If the data folder or the file is missing.
    """
    ds = info(name)
    root = _resolve(data_dir)
    path = root / ds.path
    if not path.is_file():
        raise DatasetNotFoundError(
            f"dataset {ds.name!r}: file {path} not found in the data folder {root}"
        )
    step = ds.subsample if subsample is None else _positive_int(subsample, "subsample")
    keep_xy = ds.xy_only if xy_only is None else bool(xy_only)
    meta = {"source": str(path), "dataset": ds.name, "paper_name": ds.paper_name}

    if ds.layout == "npy":
        arr = _read_npy(path)
        stack = arr[None] if arr.ndim == 2 else arr
        raws = [
            Demonstration(a, dt=0.02, name=ds.name if len(stack) == 1 else f"{ds.name}[{k}]",
                          meta=meta)
            for k, a in enumerate(stack)
        ]
    else:
        table, _ = _read_text(path)
        if ds.layout == "xy":
            raws = [Demonstration(table[:, :2], dt=0.02, name=ds.name, meta=meta)]
        elif ds.layout == "xyz_v":
            raws = [Demonstration(table[:, 0:3], table[:, 3:6], dt=0.02, name=ds.name,
                                  meta=meta)]
        elif ds.layout == "t_xyz_v":
            raws = [Demonstration(table[:, 1:4], table[:, 4:7], name=ds.name,
                                  times=table[:, 0], meta=meta)]
        else:  # pragma: no cover - registry error
            raise AssertionError(ds.layout)
    out = [_prepare(d, ds, drop_approach, keep_xy, step) for d in raws]
    return out[0] if len(out) == 1 else out


def load_spec(spec: str, *, data_dir: str | os.PathLike[str] | None = None) -> list[Demonstration]:
    """Demonstrations named by one string, as the command line takes them.

    Parameters
    ----------
    spec : str
        A txt/csv/npy file that exists (:func:`load_file`), ``"synthetic"``
        or ``"synthetic:KIND"`` (:func:`~periodic_ds.datasets.synthetic`,
        default kind "rose"), else a dataset name (:func:`load`).
    data_dir : path-like, optional
        Data folder for a dataset name.

    Returns
    -------
    list of Demonstration
    """
    if spec == "synthetic" or spec.startswith("synthetic:"):
        return [synthetic(spec.partition(":")[2] or "rose")]
    path = Path(spec)
    demo = load_file(path) if path.suffix and path.exists() else load(spec, data_dir=data_dir)
    return demo if isinstance(demo, list) else [demo]
