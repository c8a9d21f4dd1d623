"""Locating and reading the real demonstration files.

The data are not part of the package: they live in a folder (by default
``../shared/datasets`` next to the project root) with the sub-folders
``shapes2d/``, ``franka_2d/`` and ``franka_zjut/``.
"""

from __future__ import annotations

import difflib
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DemonstrationError
from ._arrays import _positive_int
from ._binary import read_npy, read_npz
from ._cleaning import NAN_MODES, rows_text
from ._demonstration import DEFAULT_DT, MIN_POINTS, Demonstration, approach_length, warn_default_dt
from ._synthetic import synthetic

__all__ = [
    "ENV_VAR",
    "UNITS",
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

_TIME_NAMES = {"t", "time", "times", "timestamp", "timestamps", "time_s", "t_s", "sec", "s", "t[s]", "time[s]"}

#: Length units accepted by ``units=``: metres per unit.
UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}

_DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+(?:[eE][+-]?\d+)?|[+-]?\d+")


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


def _sniff(line: str) -> tuple[str | None, bool]:
    """Column separator of a data line and whether its numbers use a decimal comma.

    ``;`` or a tab separates columns whenever present, and then a comma is a
    decimal comma (``0,5;1,25``); a line of whitespace-separated tokens that
    all read as decimal-comma numbers (``0,5 1,25``) has decimal commas too;
    otherwise a comma separates columns.
    """
    if ";" in line:
        return ";", "," in line
    if "\t" in line and len(line.split("\t")) > 1:
        return "\t", "," in line
    if "," in line:
        words = line.split()
        if len(words) > 1 and all(_DECIMAL_COMMA.fullmatch(w) for w in words):
            return None, True
        return ",", False
    return None, False


def _separator_hint(token: str, delimiter: str | None, decimal_comma: bool) -> str:
    if decimal_comma:
        return ("; the file was read with decimal commas (columns separated by "
                f"{'spaces' if delimiter is None else repr(delimiter)}): check that every number is written "
                "the same way")
    if any(c in token for c in ",;") or (delimiter == "," and " " in token):
        return ("; the file seems to mix separators: with decimal commas (0,5), separate the columns with ';' "
                "or tabs, else use decimal points")
    return ""


def _read_text(path: Path) -> tuple[np.ndarray, list[str] | None, np.ndarray]:
    """Parse a whitespace/comma/semicolon/tab separated numeric table.

    Returns the table, shape (rows, cols), which may hold NaN (written
    ``nan``, or an empty field between separators), the header tokens (or
    None) and the 1-based file line number of each row, shape (rows,).
    Blank lines and lines starting with ``#`` are ignored; a first non-blank
    line made of non-numeric text is taken as a header.  Decimal commas are
    read when ``;``, tabs or spaces separate the columns (see :func:`_sniff`).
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
    delimiter, decimal_comma = _sniff(lines[1][1] if len(lines) > 1 else lines[0][1])

    def tokens(line: str) -> list[str]:
        out = _split_line(line, delimiter)
        if delimiter is not None:
            out = [tok if tok else "nan" for tok in out]  # an empty field is a missing value
        return [tok.replace(",", ".") for tok in out] if decimal_comma else out

    header: list[str] | None = None
    tokens0 = tokens(lines[0][1])
    if not any(_is_number(t) for t in tokens0):
        header = _split_line(lines[0][1], delimiter)
        lines = lines[1:]
        if not lines:
            raise DemonstrationError(f"{path}: file has a header line but no data lines")
    rows = [tokens(ln) for _, ln in lines]
    ncols = len(rows[0])
    widths = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(widths != ncols)
    if bad.size:
        k = int(bad[0])
        hint = (" (if the numbers have decimal commas, separate the columns with ';' or tabs)"
                if delimiter == "," else "")
        raise DemonstrationError(
            f"{path}: line {lines[k][0]} has {widths[k]} columns, expected {ncols} "
            f"like line {lines[0][0]}{hint}"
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
                        + _separator_hint(tok, delimiter, decimal_comma)
                    ) from None
        raise  # pragma: no cover - float() and numpy disagree
    if table.shape[0] == 1:
        raise DemonstrationError(
            f"{path}: file holds a single data line (line {lines[0][0]}); a demonstration "
            f"needs at least {MIN_POINTS} rows"
        )
    return table, header, np.array([ln for ln, _ in lines])


def _check_table(path: Path, table: np.ndarray, where: Any, nan: str) -> None:
    """Refuse inf anywhere and NaN unless ``nan`` accepts it, naming the lines (``where(rows) -> str``)."""
    flat = table.reshape(-1, table.shape[-1])
    inf = np.flatnonzero(np.isinf(flat).any(axis=1))
    if inf.size:
        raise DemonstrationError(f"{path}: inf value on {where(inf)}: inf is not a missing value; fix the file")
    if nan not in NAN_MODES:
        raise DemonstrationError(f"nan must be one of {', '.join(map(repr, NAN_MODES))}, got {nan!r}")
    missing = np.flatnonzero(np.isnan(flat).any(axis=1))
    if missing.size and nan == "raise":
        raise DemonstrationError(
            f"{path}: NaN (missing) value on {where(missing)}; pass nan='drop' to remove those lines or "
            "nan='interpolate' to fill them in time (command line: --nan drop / --nan interpolate)")


def _read_npy(path: Path) -> np.ndarray:
    arr = read_npy(path)
    _check_array_shape(path, arr)
    return arr


def _check_array_shape(path: Path, arr: np.ndarray, what: str = "array") -> None:
    if arr.ndim not in (2, 3):
        raise DemonstrationError(
            f"{path}: {what} must have shape (n, d) or (k, n, d), got {arr.shape}"
        )
    if arr.size == 0:
        raise DemonstrationError(f"{path}: {what} is empty, shape {arr.shape}")


def _read_npz_table(path: Path) -> tuple[np.ndarray, list[str] | None]:
    """An ``.npz``: one (n, d) or (k, n, d) array (as a ``.npy``), or 1-D columns named like a CSV header."""
    arrays = read_npz(path)
    if len(arrays) == 1:
        (name, arr), = arrays.items()
        _check_array_shape(path, arr, f"array {name!r}")
        return arr, None
    lengths = {a.shape[0] if a.ndim == 1 else -1 for a in arrays.values()}
    if len(lengths) != 1 or -1 in lengths:
        shapes = ", ".join(f"{k} {a.shape}" for k, a in list(arrays.items())[:8])
        raise DemonstrationError(
            f"{path}: an .npz demonstration holds one (n, d) or (k, n, d) array, or 1-D columns of one length "
            f"named like a CSV header (np.savez(path, t=t, x=x, y=y)); this one holds {shapes}")
    n = lengths.pop()
    if n < 2:
        raise DemonstrationError(f"{path}: the columns hold {n} value(s); a demonstration needs at least "
                                 f"{MIN_POINTS} rows")
    return np.column_stack(list(arrays.values())), list(arrays)


def _npy_rows(arr: np.ndarray):
    """``where(rows)`` naming flat rows of an (n, c) or (k, n, c) array."""
    def where(rows):
        if arr.ndim == 2:
            return rows_text(rows)
        k = int(rows[0])
        return f"demo {k // arr.shape[1]}, row {k % arr.shape[1]} ({rows.size} bad row{'s' * (rows.size > 1)})"
    return where


def _looks_like_time(col: np.ndarray) -> bool:
    """Whether a column looks like time stamps: increasing in even steps (possibly with a few glitches).

    The median step is positive and at least 90 % of the steps are within
    25 % of it (NaN entries are ignored).  A coordinate of a looping motion
    goes back and forth and never passes.  Glitches (repeated or decreasing
    stamps) are then reported by :class:`Demonstration` with the row, rather
    than the column being silently taken as a coordinate.
    """
    steps = np.diff(col[np.isfinite(col)])
    if steps.size < 2:
        return False
    med = float(np.median(steps))
    return bool(med > 0 and np.mean(np.abs(steps - med) <= 0.25 * med) >= 0.9)


def _looks_like_velocity(pos: np.ndarray, vel: np.ndarray, t: np.ndarray | None) -> bool:
    """Whether ``vel`` agrees with finite differences of ``pos`` (correlation > 0.9; rows with NaN left out)."""
    fd = np.gradient(pos, t if t is not None else 1.0, axis=0)
    ok = np.isfinite(fd).all(axis=1) & np.isfinite(vel).all(axis=1)
    if ok.sum() < 3:
        return False
    a = fd[ok] - fd[ok].mean(axis=0)
    b = vel[ok] - vel[ok].mean(axis=0)
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return bool(den > 0 and (a * b).sum() / den > 0.9)


def _column(value: Any, header: list[str] | None, ncols: int, what: str) -> int:
    """One column index from an int (negative allowed) or a header name."""
    if isinstance(value, str):
        if header is None:
            raise DemonstrationError(
                f"{what}: column {value!r} is named, but the file has no header line; give column indices "
                f"instead (0 is the first of its {ncols} columns)")
        names = [h.strip().casefold() for h in header]
        if value.strip().casefold() not in names:
            raise DemonstrationError(f"{what}: no column named {value!r}; the header names {', '.join(header)}")
        return names.index(value.strip().casefold())
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DemonstrationError(f"{what}: a column is an index or a header name, got {value!r}")
    if not -ncols <= int(value) < ncols:
        raise DemonstrationError(f"{what}: column {value} out of range for a table with {ncols} columns")
    return int(value) % ncols


def _columns(value: Any, header: list[str] | None, ncols: int, what: str) -> list[int]:
    items = [value] if isinstance(value, (str, int, np.integer)) else list(np.atleast_1d(np.asarray(value, object)))
    if not items:
        raise DemonstrationError(f"{what} must name at least one column, got {value!r}")
    return [_column(v.item() if isinstance(v, np.generic) else v, header, ncols, what) for v in items]


def _is_row_index(col: np.ndarray, header: list[str] | None, c: int) -> bool:
    """Whether an evenly increasing column counts samples (integers in steps of 1) rather than naming seconds."""
    if header is not None and header[c].strip().casefold() in _TIME_NAMES:
        return False
    ok = col[np.isfinite(col)]
    return bool(np.all(ok == np.round(ok)) and np.median(np.diff(ok)) == 1)


def _find_time(table: np.ndarray, header: list[str] | None, candidates: list[int]) -> int | None:
    """The time column among ``candidates``: named by the header, else the first or last if evenly increasing."""
    if header is not None:
        for c in candidates:
            if header[c].strip().casefold() in _TIME_NAMES:
                return c
    if len(candidates) < 2:
        return None
    for c in (candidates[0], candidates[-1]):
        if _looks_like_time(table[:, c]):
            return c
    return None


def _split_table(
    table: np.ndarray,
    header: list[str] | None,
    columns: Mapping[str, Any] | Sequence[int | str] | None,
    time_column: int | str | None,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None, int | None]:
    """Split a table (rows, cols) into times (or None), positions, velocities (or None) and the time column."""
    ncols = table.shape[1]
    if isinstance(columns, Mapping):
        unknown = set(columns) - {"time", "position", "velocity"}
        if unknown:
            raise DemonstrationError(
                f"columns has unknown keys {sorted(unknown)}; use 'time', 'position', 'velocity'")
        if "position" not in columns:
            raise DemonstrationError("columns must give the 'position' columns")
        pos_idx = _columns(columns["position"], header, ncols, "columns['position']")
        vel = columns.get("velocity")
        vel_idx = None if vel is None else _columns(vel, header, ncols, "columns['velocity']")
        tcol = columns.get("time")
        t_col = None if tcol is None else _columns(tcol, header, ncols, "columns['time']")
        if t_col is not None and len(t_col) != 1:
            raise DemonstrationError("columns['time'] must be a single column")
        if vel_idx is not None and len(vel_idx) != len(pos_idx):
            raise DemonstrationError(
                f"columns: {len(pos_idx)} position columns but {len(vel_idx)} velocity columns")
        t_idx = None if t_col is None else t_col[0]
        return (None if t_idx is None else table[:, t_idx], table[:, pos_idx],
                None if vel_idx is None else table[:, vel_idx], t_idx)
    pos_idx = None if columns is None else _columns(columns, header, ncols, "columns")
    if time_column == "auto":
        t_col = _find_time(table, header, list(range(ncols))) if pos_idx is None else None
    elif time_column is None or time_column is False:
        t_col = None
    else:
        t_col = _column(time_column, header, ncols, "time_column")
        if pos_idx is not None and t_col in pos_idx:
            raise DemonstrationError(f"time_column {time_column!r} is also one of the position columns")
    t = None if t_col is None else table[:, t_col]
    if pos_idx is not None:
        return t, table[:, pos_idx], None, t_col
    rest = [c for c in range(ncols) if c != t_col]
    if time_column == "auto" and t is not None and _is_row_index(t, header, t_col):
        t = None  # 0, 1, 2, ... (e.g. pandas' index column): a sample count, not seconds, and not a coordinate
    m = len(rest)
    if m == 0:
        raise DemonstrationError("the table has no position column besides the time column")
    if m >= 4 and m % 2 == 0:
        half = m // 2
        pos, vel = table[:, rest[:half]], table[:, rest[half:]]
        if t is not None and np.any(np.diff(t) <= 0):
            return t, pos, vel, t_col  # let Demonstration report the bad time stamp
        if _looks_like_velocity(pos, vel, t):
            return t, pos, vel, t_col
    return t, table[:, rest], None, t_col


def _units_factor(units: str | None) -> float | None:
    if units is None:
        return None
    key = str(units).strip()
    if key not in UNITS:
        raise DemonstrationError(
            f"units must be one of {', '.join(map(repr, UNITS))} (the file's length unit; positions are scaled "
            f"to metres), got {units!r}")
    return UNITS[key]


def _no_such_file(p: Path) -> str:
    """``"no such file: <path>"``, with the near names of its folder when there are some."""
    msg = f"no such file: {p}"
    folder = p.parent if str(p.parent) else Path(".")
    try:
        names = [c.name for c in folder.iterdir() if c.is_file()] if folder.is_dir() else []
    except OSError:
        names = []
    near = difflib.get_close_matches(p.name, names, n=3, cutoff=0.6)
    if near:
        msg += f" (did you mean {', '.join(repr(str(folder / n)) for n in near)}?)"
    elif not folder.is_dir():
        msg += f" (the folder {folder} does not exist either)"
    return msg


def load_file(
    path: str | os.PathLike[str],
    *,
    dt: float | None = None,
    columns: Mapping[str, Any] | Sequence[int | str] | None = None,
    time_column: int | str | None = "auto",
    units: str | None = None,
    nan: str = "raise",
    velocity: str | None = None,
    window: int | None = None,
    name: str | None = None,
) -> Demonstration | list[Demonstration]:
    """Read a demonstration from a text (.txt, .csv, ...), ``.npy`` or ``.npz`` file.

    Text files: numbers separated by whitespace, commas, semicolons or tabs
    (detected from the first data line); blank lines and ``#`` comments are
    ignored and a first line of non-numeric text is a header (its names can
    then be used in ``columns`` and ``time_column``). With ``;`` or tab
    separators a comma is a decimal comma (``0,5;1,25`` reads 0.5 and 1.25),
    and so are commas inside space-separated numbers (``0,5 1,25``). An
    empty field between separators is a missing value (NaN). ``.npy`` files
    are read with ``allow_pickle=False``; a 2-D array ``(n, c)`` is one
    table, a 3-D array ``(k, n, c)`` is ``k`` tables (a list of
    demonstrations; a leading axis of length 1 gives a single one).  An
    ``.npz`` archive holds either one such array, or 1-D arrays of one
    length that are the columns of a table, named like a CSV header
    (``np.savez(path, t=t, x=x, y=y)``).  A binary file's header is checked
    against the bytes really there before anything is allocated.

    Column layout, when ``columns`` is not given:

    * time: with ``time_column="auto"``, a column the header names ``t``,
      ``time`` or ``timestamp``, else the first or the last column if its
      values increase in even steps (median step positive, at least 90 % of
      the steps within 25 % of it; the time stamps must then be strictly
      increasing, else the offending row is reported). ``time_column=<int or
      name>`` forces a column, ``None`` means no time column. Time stamps
      are in seconds; an unnamed column of consecutive integers (a row
      index, as pandas writes one) is left out and gives no time;
    * the ``m`` other columns: if ``m >= 4`` is even and the second half
      matches the finite differences of the first half (correlation > 0.9),
      they are ``positions | velocities`` (e.g. ``x y z vx vy vz``);
      otherwise all ``m`` columns are positions and velocities are computed
      from them.

    ``columns`` describes the layout explicitly: a list of position columns
    (indices from 0, or header names; there is then no time column unless
    ``time_column`` names one), or a mapping
    ``{"time": 0, "position": [1, 2], "velocity": [4, 5]}`` (``"time"`` and
    ``"velocity"`` optional; ``time_column`` is then ignored).

    Parameters
    ----------
    path : str or path-like
        File to read.
    dt : float, optional
        Sampling period in seconds, for a file without time stamps. Without
        it (and without a time column) 0.02 s is assumed and a
        :class:`~periodic_ds.errors.DefaultDtWarning` says so. Given together
        with a time column, it must agree with the median time step (within
        1 %); pass ``time_column=None`` to ignore the time stamps.
    columns : list of int or str, or mapping, optional
        Explicit column layout (see above).
    time_column : "auto", int, str or None, default "auto"
        Which column holds time stamps (see above).
    units : {"m", "cm", "mm", "um"}, optional
        Length unit of the file's positions (and velocities, per second):
        they are scaled to metres and ``meta["units"]`` is ``"m"``
        (``meta["file_units"]`` keeps the file's). Default: the values are
        kept as they are and no unit is recorded. Give it for robot data in
        millimetres: the simulation and the speed bounds read metres.
    nan : {"raise", "drop", "interpolate"}, default "raise"
        Lines with a missing value (``nan`` or an empty field): refused with
        the line numbers named, dropped, or interpolated in time (see
        :class:`Demonstration`).
    velocity : {"gradient", "savgol"}, optional
        Compute velocities from the positions by finite differences or a
        Savitzky-Golay derivative (see :class:`Demonstration`), ignoring any
        velocity columns. Default: the file's velocity columns when it has
        them, else finite differences.
    window : int, optional
        Savitzky-Golay window in samples (with ``velocity="savgol"``).
    name : str, optional
        Demonstration name; default the file stem (``"<stem>[i]"`` in a list).

    Returns
    -------
    Demonstration or list of Demonstration
        Positions of shape ``(n, d)``.

    Raises
    ------
    DatasetNotFoundError
        If the file does not exist ("no such file: ...", with near names of
        its folder).
    DemonstrationError
        For an empty file, a single data line, non-numeric text (the line is
        named), inf values or NaN with ``nan="raise"`` (the lines are named,
        and the option), ragged rows, bad ``columns``, ``units`` or ``dt``,
        or any invalid demonstration.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise DatasetNotFoundError(_no_such_file(p) if not p.exists() else f"{p} is a folder, not a file")
    factor = _units_factor(units)
    label = p.stem if name is None else str(name)
    suffix = p.suffix.lower()
    if suffix in (".npy", ".npz"):
        arr, names = (_read_npy(p), None) if suffix == ".npy" else _read_npz_table(p)
        _check_table(p, arr, _npy_rows(arr) if names is None else (lambda rows: rows_text(rows)), nan)
        tables = [arr] if arr.ndim == 2 else list(arr)
        headers: list[list[str] | None] = [names] * len(tables)
    else:
        table, header, lineno = _read_text(p)
        _check_table(p, table, lambda rows: rows_text(lineno[rows], word="line"), nan)
        tables, headers = [table], [header]
    meta: dict[str, Any] = {"source": str(p)}
    if factor is not None:
        meta.update(units="m", file_units=str(units).strip())
    demos = []
    for k, (table, header) in enumerate(zip(tables, headers)):
        t, pos, vel, t_col = _split_table(table, header, columns, time_column)
        if velocity is not None:
            vel = None
        if factor is not None:
            pos, vel = pos * factor, None if vel is None else vel * factor
        if t is not None and dt is not None:
            step = float(np.nanmedian(np.diff(t)))
            if not abs(step - float(dt)) <= 0.01 * float(dt):
                raise DemonstrationError(
                    f"{p}: column {t_col} holds time stamps (median step {step:.6g} s) but dt={dt!r} was given; "
                    "pass time_column=None (command line: --time-column none) to use dt instead, or leave dt out")
        if t is None and dt is None:
            what = (f"{p} has no time column (column {t_col} counts the samples 0, 1, 2, ...: it is left out) "
                    if t_col is not None else f"{p} has no time column ")
            warn_default_dt(what + "and no dt was given",
                            "pass load_file(path, dt=<seconds>) (command line: --dt), or time_column= if a column "
                            "holds the time stamps")
        nm = label if len(tables) == 1 else f"{label}[{k}]"
        auto = t_col is not None and columns is None and time_column == "auto"
        extra = {} if not auto else {"time_column": t_col} if t is not None else {"index_column": t_col}
        try:
            demos.append(
                Demonstration(pos, vel, dt=DEFAULT_DT if dt is None and t is None else dt, name=nm, times=t,
                              meta={**meta, **extra}, nan=nan, velocity=velocity or "gradient", window=window)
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
        _check_table(path, arr, _npy_rows(arr), "raise")
        stack = arr[None] if arr.ndim == 2 else arr
        raws = [
            Demonstration(a, dt=0.02, name=ds.name if len(stack) == 1 else f"{ds.name}[{k}]",
                          meta=meta)
            for k, a in enumerate(stack)
        ]
    else:
        table, _, lineno = _read_text(path)
        _check_table(path, table, lambda rows: rows_text(lineno[rows], word="line"), "raise")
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


def load_spec(spec: str, *, data_dir: str | os.PathLike[str] | None = None,
              **file_options: Any) -> list[Demonstration]:
    """Demonstrations named by one string, as the command line takes them.

    Parameters
    ----------
    spec : str
        A file that exists (:func:`load_file`), ``"synthetic"`` or
        ``"synthetic:KIND"`` (:func:`~periodic_ds.datasets.synthetic`,
        default kind "rose"), else a dataset name (:func:`load`). A spec
        that looks like a path (it has a suffix or a folder) but names no
        file is reported as a missing file; a bare name that is neither a
        file nor a dataset says both.
    data_dir : path-like, optional
        Data folder for a dataset name.
    **file_options
        Keyword arguments of :func:`load_file` (``dt``, ``columns``,
        ``time_column``, ``units``, ``nan``, ``velocity``, ``window``); they
        apply to files only (a dataset's layout is known).

    Returns
    -------
    list of Demonstration

    Raises
    ------
    DatasetNotFoundError
        For a path that names no file.
    DemonstrationError
        For a name that is neither a file nor a dataset, or file options
        given with a dataset name.
    """
    path = Path(spec).expanduser()
    if path.is_file():
        demo = load_file(path, **file_options)
        return demo if isinstance(demo, list) else [demo]
    is_synthetic = spec == "synthetic" or spec.startswith("synthetic:")
    if not is_synthetic and (path.suffix or len(path.parts) > 1):
        msg = _no_such_file(path)
        ds = _INDEX.get(_key(path.stem))
        if ds is not None:
            msg += f"; {ds.name!r} (without the suffix) is a bundled dataset"
        raise DatasetNotFoundError(msg)
    if not is_synthetic and _key(spec) not in _INDEX:
        names = ", ".join(d.name for d in _DATASETS)
        raise DemonstrationError(
            f"{spec!r} is neither a file (no such file: {path.absolute()}) nor a bundled dataset (unknown dataset "
            f"{spec!r}; available: {names}, synthetic, synthetic:KIND)")
    if file_options:
        given = ", ".join(f"{k}= (--{k.replace('_', '-')})" for k in file_options)
        raise DemonstrationError(
            f"the file options {given} apply only to demonstration files; {spec!r} is a bundled dataset, read "
            "with its known layout and sampling period")
    if is_synthetic:
        return [synthetic(spec.partition(":")[2] or "rose")]
    demo = load(spec, data_dir=data_dir)
    return demo if isinstance(demo, list) else [demo]
