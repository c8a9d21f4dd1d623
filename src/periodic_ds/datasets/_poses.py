"""Pose files: the orientation columns of a table (quaternions or roll-pitch-yaw) and ``.npz`` files.

A file's header names its orientation columns:

* quaternions ``qx, qy, qz, qw`` (also ``quat_x``, ``orientation.x``, …), in
  any order: read by name, stored scalar-last as SciPy's ``Rotation.as_quat()``
  and ROS write them.  Names that do not say which is the scalar (``q0 … q3``)
  need ``scalar_first`` to be given;
* Euler angles ``roll, pitch, yaw``: ``roll`` turns about x, ``pitch`` about y,
  ``yaw`` about z, composed in the order ``euler`` names, in SciPy's
  convention (:meth:`scipy.spatial.transform.Rotation.from_euler`: lower case
  about the fixed axes, upper case about the turning ones).  The default
  ``"xyz"`` is ROS's (REP 103) and URDF's roll-pitch-yaw:
  ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``, the same rotation as ``"ZYX"``.
  Radians unless ``degrees=True``.

docs/design.md, section 2.26, says why.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import DemonstrationError

__all__ = ["EULER_DEFAULT", "orientation_columns", "pose_npz_table"]

#: Roll-pitch-yaw convention of files and of ``--euler``: about the fixed x, y, z axes in turn (ROS's, REP 103).
EULER_DEFAULT = "xyz"

_QUAT = re.compile(r"^(?:.*[._\s])?(?:q|quat|quaternion|orientation)[._\s]?([xyzw])$")
_NUMBERED = re.compile(r"^(?:.*[._\s])?(?:q|quat|quaternion)[._\s]?([0-4])$")
_EULER = {"roll": "x", "pitch": "y", "yaw": "z"}


def _names(header: list[str] | None) -> list[str]:
    return [] if header is None else [h.strip().casefold() for h in header]


def _quaternion_index(names: list[str], scalar_first: bool | None, what: str) -> list[int] | None:
    """Column indices of ``x, y, z, w``, or None when the header names no quaternion."""
    found: dict[str, list[int]] = {}
    for c, name in enumerate(names):
        m = _QUAT.match(name)
        if m:
            found.setdefault(m.group(1), []).append(c)
    if found:
        twice = [k for k, v in found.items() if len(v) > 1]
        missing = [k for k in "xyzw" if k not in found]
        if twice or missing:
            raise DemonstrationError(
                f"{what}: the header names quaternion columns {', '.join(names[c] for v in found.values() for c in v)}"
                + (f", with {', '.join(twice)} twice" if twice else "")
                + (f", without a {', '.join(missing)} component" if missing else "")
                + "; a pose file needs each of qx, qy, qz, qw once")
        return [found[k][0] for k in "xyzw"]
    numbered = [c for c, name in enumerate(names) if _NUMBERED.match(name)]
    if not numbered:
        return None
    if len(numbered) != 4:
        raise DemonstrationError(f"{what}: {len(numbered)} numbered quaternion columns "
                                 f"({', '.join(names[c] for c in numbered)}); a quaternion has 4")
    if scalar_first is None:
        raise DemonstrationError(
            f"{what}: the quaternion columns {', '.join(names[c] for c in numbered)} do not say which is the scalar "
            "(q0 is the scalar in many texts, scalar-first (w, x, y, z); SciPy and ROS put it last); pass "
            "scalar_first=True or False (command line: --scalar-first / --scalar-last), or name the columns "
            "qx, qy, qz, qw")
    return numbered[1:] + numbered[:1] if scalar_first else numbered


def _euler_index(names: list[str], what: str) -> list[int] | None:
    found = {axis: [c for c, n in enumerate(names) if n == key] for key, axis in _EULER.items()}
    given = {a: v for a, v in found.items() if v}
    if not given:
        return None
    if len(given) < 3 or any(len(v) > 1 for v in given.values()):
        raise DemonstrationError(f"{what}: Euler angle columns need each of roll, pitch and yaw once; the header has "
                                 + ", ".join(names[c] for v in given.values() for c in v))
    return [given[a][0] for a in "xyz"]


def _check_sequence(euler: str) -> str:
    seq = str(euler).strip()
    if len(seq) != 3 or sorted(seq.lower()) != ["x", "y", "z"] or not (seq.islower() or seq.isupper()):
        raise DemonstrationError(
            f"euler must name the axes x, y, z once each, in the order the turns are made: lower case about the fixed "
            f"axes (ROS's roll-pitch-yaw is 'xyz'), upper case about the turning ones ('ZYX' is the same rotation, "
            f"'XYZ' another), as scipy's Rotation.from_euler; got {euler!r}")
    return seq


def orientation_columns(table: np.ndarray, header: list[str] | None, *, euler: str = EULER_DEFAULT,
                        degrees: bool = False, scalar_first: bool | None = None,
                        what: str = "the file") -> tuple[np.ndarray | None, list[int], str]:
    """The orientation a header names: quaternions ``(n, 4)`` scalar-last, the columns used and how they were read.

    Parameters
    ----------
    table : ndarray (n, c)
    header : list of str or None
        Column names (case-insensitive); without names there is no orientation.
    euler : str, default "xyz"
        Order of the roll (x), pitch (y) and yaw (z) turns, SciPy's convention.
    degrees : bool, default False
        Euler angles in degrees.
    scalar_first : bool, optional
        For numbered quaternion columns (``q0 … q3``): whether the first is the scalar.

    Returns
    -------
    quaternions : ndarray (n, 4) or None
        Not yet normalised (:class:`~periodic_ds.datasets.Demonstration` does that, and refuses non-unit ones).
    used : list of int
        The orientation columns (to leave out of the positions).
    how : str
        E.g. ``"quaternions (qx, qy, qz, qw)"`` or ``"roll-pitch-yaw, euler='xyz', radians"``.
    """
    names = _names(header)
    quat = _quaternion_index(names, scalar_first, what)
    angles = _euler_index(names, what)
    if quat is not None and angles is not None:
        raise DemonstrationError(f"{what}: the header names both quaternion and roll-pitch-yaw columns; keep one "
                                 "(or give the position columns with columns=)")
    if quat is not None:
        return table[:, quat], quat, f"quaternions ({', '.join(names[c] for c in quat)})"
    if angles is None:
        return None, [], ""
    seq = _check_sequence(euler)
    rpy = table[:, angles]
    finite = rpy[np.isfinite(rpy).all(axis=1)]
    if not degrees and finite.size and np.abs(finite).max() > 2 * np.pi * (1 + 1e-9):
        raise DemonstrationError(
            f"{what}: roll-pitch-yaw values reach {np.abs(finite).max():.4g}, beyond 2π: they look like degrees; "
            "pass degrees=True (command line: --degrees)")
    order = [angles["xyz".index(a)] for a in seq.lower()]
    quats = np.full((len(table), 4), np.nan)
    ok = np.isfinite(table[:, order]).all(axis=1)
    quats[ok] = Rotation.from_euler(seq, table[ok][:, order], degrees=bool(degrees)).as_quat()
    return quats, angles, f"roll-pitch-yaw, euler={seq!r}, {'degrees' if degrees else 'radians'}"


def pose_npz_table(arrays: dict, path: Path, scalar_first: bool | None = None) -> tuple[np.ndarray, list[str]]:
    """A pose ``.npz``'s arrays (name -> array, as the safe reader returns them) as a table and its column names.

    ``positions (n, d)`` with optional ``orientations`` (or ``quaternions``)
    ``(n, 4)``, ``euler`` ``(n, 3)`` (roll, pitch, yaw), ``velocities (n, d)``
    and ``times`` (or ``t``) ``(n,)``.  ``orientations`` are scalar-last
    unless ``scalar_first=True``.  (An archive of 1-D columns named like a
    header is a table already.)
    """
    arrays = dict(arrays)
    pos = np.asarray(arrays.pop("positions"), float)
    pos = pos[:, None] if pos.ndim == 1 else pos
    if pos.ndim != 2:
        raise DemonstrationError(f"{path}: positions must have shape (n, d), got {pos.shape}")
    n, d = pos.shape
    names = ["x", "y", "z"][:d] if d <= 3 else [f"x{k + 1}" for k in range(d)]
    columns = list(pos.T)
    for key, cols in (("velocities", None), ("orientations", 4), ("quaternions", 4), ("euler", 3)):
        if key not in arrays:
            continue
        a = np.asarray(arrays.pop(key), float)
        want = (n, d if cols is None else cols)
        if a.shape != want:
            raise DemonstrationError(f"{path}: {key} must have shape {want} like positions, got {a.shape}")
        if key == "velocities":
            names += [f"v{nm}" for nm in names[:d]]
        elif key == "euler":
            names += ["roll", "pitch", "yaw"]
        else:
            names += ["qw", "qx", "qy", "qz"] if scalar_first else ["qx", "qy", "qz", "qw"]
        columns += list(a.T)
    for key in ("times", "t"):
        if key in arrays:
            t = np.asarray(arrays.pop(key), float).reshape(-1)
            if t.shape != (n,):
                raise DemonstrationError(f"{path}: {key} must have shape ({n},) like positions, got {t.shape}")
            names.append("t")
            columns.append(t)
            break
    if arrays:
        raise DemonstrationError(f"{path}: unknown arrays {', '.join(sorted(arrays))} beside positions; a pose "
                                 "file holds positions, velocities, orientations (or euler) and times")
    return np.column_stack(columns), names
