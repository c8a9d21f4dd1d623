"""Poses from ROS 1 and ROS 2 bags: :func:`load_bag`, :func:`bag_topics` (read with :mod:`rosbags`).

``rosbags`` is a pure-Python reader of ROS 1 ``.bag`` files and ROS 2 bag
folders (``metadata.yaml`` with sqlite3 ``.db3`` or ``.mcap`` storage); no ROS
installation is needed (``pip install 'periodic-ds[ros]'``).  The pose
messages read are ``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped``,
``Pose``, ``TransformStamped``, ``nav_msgs/Odometry`` and the transforms of
``tf2_msgs/TFMessage`` (``/tf``, with ``/tf_static``; a chain of frames is
composed).

Time: the header stamps, ordered; where a message type has no header, or the
stamps are zero or repeated, the bag's receive times, with a
:class:`~periodic_ds.errors.RecordingWarning`.  The poses are then resampled
onto a uniform step (positions linearly, orientations by spherical linear
interpolation), and the step's jitter is reported in ``meta``.  A step longer
than :data:`GAP_STEPS` median steps is a dropped stretch: refused with its
time named, or split at (``gaps="split"``).  docs/design.md, section 2.26.
"""

from __future__ import annotations

import difflib
import os
import shutil
import warnings
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import DemonstrationError, RecordingWarning
from ._demonstration import MIN_POINTS, Demonstration

__all__ = ["GAP_STEPS", "POSE_TYPES", "BagTopic", "is_bag", "bag_topics", "load_bag", "write_bag"]

#: A step between consecutive poses longer than this many median steps is a dropped stretch (a gap).
GAP_STEPS = 5.0

#: Message types that carry a pose, and how each is read.
POSE_TYPES = {
    "geometry_msgs/msg/PoseStamped": "pose",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose_cov",
    "geometry_msgs/msg/Pose": "bare",
    "geometry_msgs/msg/TransformStamped": "transform",
    "nav_msgs/msg/Odometry": "odometry",
    "tf2_msgs/msg/TFMessage": "tf",
}

_NS = 1_000_000_000
_STATIC = ("/tf_static", "tf_static")


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag, as :func:`bag_topics` lists it.

    Attributes
    ----------
    topic : str
    msgtype : str
        ROS message type, e.g. ``"geometry_msgs/msg/PoseStamped"``.
    count : int
        Messages on the topic.
    rate_hz : float
        ``1 / median step`` of the receive times (NaN with fewer than 2 messages).
    duration_s : float
        Last minus first receive time.
    pose : bool
        Whether :func:`load_bag` can read poses from it (:data:`POSE_TYPES`).
    frames : tuple of str
        For ``tf2_msgs/TFMessage`` topics, the transforms it holds, as ``"parent -> child"``.
    """

    topic: str
    msgtype: str
    count: int
    rate_hz: float
    duration_s: float
    pose: bool
    frames: tuple[str, ...] = ()


def _msgtype(name: str) -> str:
    """``pkg/Type`` and ``pkg/msg/Type`` both as ``pkg/msg/Type``."""
    parts = str(name).split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else str(name)


def is_bag(path: Any) -> bool:
    """Whether ``path`` names a ROS bag: a ``.bag`` file, or a ROS 2 bag folder (or its ``.db3``/``.mcap`` file)."""
    p = Path(path).expanduser()
    if p.is_file():
        return p.suffix.lower() in (".bag", ".db3", ".mcap")
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _bag_path(path: Any) -> Path:
    p = Path(path).expanduser()
    if not p.exists():
        raise DemonstrationError(f"no such bag: {p}")
    if p.is_file() and p.suffix.lower() in (".db3", ".mcap"):
        if not (p.parent / "metadata.yaml").is_file():
            raise DemonstrationError(f"{p}: a ROS 2 bag is the folder that holds this {p.suffix} file and its "
                                     "metadata.yaml, which is missing (ros2 bag reindex writes it)")
        return p.parent
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise DemonstrationError(f"{p}: not a ROS 2 bag folder (no metadata.yaml); a ROS 1 bag is a .bag file")
    return p


def _read_errors() -> tuple:
    """The exceptions a damaged bag raises while it is opened or read."""
    import sqlite3
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, sqlite3.Error, struct.error, OSError, EOFError,
            KeyError, IndexError, ValueError, AssertionError, UnicodeDecodeError, TypeError, AttributeError)


def _damaged(path: Path, exc: BaseException) -> DemonstrationError:
    text = " ".join(str(exc).split()) or type(exc).__name__
    tool = "rosbag reindex" if path.suffix.lower() == ".bag" else "ros2 bag reindex"
    return DemonstrationError(f"{path}: cannot read the bag ({text[:200]}): it is truncated or corrupt; a bag whose "
                              f"recording was cut off can often be repaired with `{tool}`")


@contextmanager
def _open(path: Any):
    """An open :class:`rosbags.highlevel.AnyReader`; a damaged bag raises :class:`DemonstrationError`."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise ImportError("reading ROS bags needs the rosbags package: pip install 'periodic-ds[ros]' "
                          "(or pip install rosbags)") from exc
    p = _bag_path(path)
    errors = _read_errors()
    try:  # ROS 2 bags without stored definitions are read with the Humble types
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except errors as exc:
        raise _damaged(p, exc) from None
    try:
        yield reader, p, errors
    except errors as exc:
        if isinstance(exc, DemonstrationError):
            raise
        raise _damaged(p, exc) from None
    finally:
        try:
            reader.close()
        except errors:
            pass


def _topics(reader) -> dict[str, tuple[str, int, list]]:
    """``topic -> (message type, count, connections)``."""
    out = {}
    for c in reader.connections:
        msgtype, count, conns = out.get(c.topic, (_msgtype(c.msgtype), 0, []))
        out[c.topic] = (msgtype, count + int(c.msgcount), conns + [c])
    return out


def _frame(name: str) -> str:
    return str(name).strip().lstrip("/")


def bag_topics(path: Any) -> list[BagTopic]:
    """The topics of a ROS 1 or ROS 2 bag: type, count, rate, duration and, for ``/tf``, the frames.

    Parameters
    ----------
    path : str or path-like
        A ``.bag`` file or a ROS 2 bag folder.

    Returns
    -------
    list of BagTopic
        Sorted by topic name.

    Raises
    ------
    DemonstrationError
        A missing, truncated or corrupt bag (one line, naming the repair).
    ImportError
        Without ``rosbags``.
    """
    with _open(path) as (reader, _, _):
        topics = _topics(reader)
        stamps: dict[str, list[int]] = {t: [] for t in topics}
        frames: dict[str, set] = {t: set() for t in topics}
        for conn, stamp, raw in reader.messages():
            stamps[conn.topic].append(int(stamp))
            if _msgtype(conn.msgtype) == "tf2_msgs/msg/TFMessage":
                for tr in reader.deserialize(raw, conn.msgtype).transforms:
                    frames[conn.topic].add(f"{_frame(tr.header.frame_id)} -> {_frame(tr.child_frame_id)}")
    out = []
    for topic, (msgtype, count, _) in sorted(topics.items()):
        t = np.sort(np.asarray(stamps[topic], np.int64))
        steps = np.diff(t)
        rate = float(_NS / np.median(steps)) if steps.size and np.median(steps) > 0 else float("nan")
        out.append(BagTopic(topic, msgtype, count, rate, float((t[-1] - t[0]) / _NS) if t.size else 0.0,
                            msgtype in POSE_TYPES, tuple(sorted(frames[topic]))))
    return out


def _listing(topics: dict) -> str:
    return "; ".join(f"{t} ({m}, {n} message{'s' * (n != 1)})" for t, (m, n, _) in sorted(topics.items()))


# --------------------------------------------------------------------------
# reading one series of poses
# --------------------------------------------------------------------------


@dataclass
class _Series:
    """Poses of one frame pair: stamps (ns, or None without headers), receive times (ns), positions, quaternions."""

    header: list | None
    receive: list
    pos: list
    quat: list

    def add(self, header_ns, receive_ns, p, q):
        if self.header is not None:
            self.header.append(header_ns)
        self.receive.append(receive_ns)
        self.pos.append((p.x, p.y, p.z))
        self.quat.append((q.x, q.y, q.z, q.w))


def _stamp(header) -> int:
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


def _collect(reader, conns, kind: str) -> dict:
    """``(frame, child) -> _Series`` of the messages on ``conns`` (one entry unless ``kind == "tf"``)."""
    series: dict = {}
    for conn, receive, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        if kind == "tf":
            for tr in msg.transforms:
                key = (_frame(tr.header.frame_id), _frame(tr.child_frame_id))
                s = series.setdefault(key, _Series([], [], [], []))
                s.add(_stamp(tr.header), receive, tr.transform.translation, tr.transform.rotation)
            continue
        if kind == "bare":
            s = series.setdefault(("", ""), _Series(None, [], [], []))
            s.add(None, receive, msg.position, msg.orientation)
            continue
        if kind == "transform":
            key, p, q = (_frame(msg.header.frame_id), _frame(msg.child_frame_id)), msg.transform.translation, \
                msg.transform.rotation
        elif kind == "odometry":
            key, p, q = (_frame(msg.header.frame_id), _frame(msg.child_frame_id)), msg.pose.pose.position, \
                msg.pose.pose.orientation
        elif kind == "pose_cov":
            key, p, q = (_frame(msg.header.frame_id), ""), msg.pose.pose.position, msg.pose.pose.orientation
        else:
            key, p, q = (_frame(msg.header.frame_id), ""), msg.pose.position, msg.pose.orientation
        series.setdefault(key, _Series([], [], [], [])).add(_stamp(msg.header), receive, p, q)
    if kind != "tf" and len(series) > 1:  # one topic, frame ids that change: still one series, in time order
        merged = _Series([], [], [], [])
        for s in series.values():
            merged.header += s.header
            merged.receive += s.receive
            merged.pos += s.pos
            merged.quat += s.quat
        series = {(next(iter(series))[0], next(iter(series))[1]): merged}
    return series


def _times(s: _Series, label: str) -> tuple[np.ndarray, str, str]:
    """Sample times (ns, sorted order applied by the caller), the source and why it was chosen."""
    receive = np.asarray(s.receive, np.int64)
    if s.header is None:
        return receive, "receive", "the message type has no header"
    header = np.asarray(s.header, np.int64)
    if np.any(header == 0):
        return receive, "receive", f"{int(np.sum(header == 0))} of {header.size} header stamps are zero (not set)"
    if np.unique(header).size < header.size:
        return receive, "receive", f"{header.size - np.unique(header).size} header stamps are repeated"
    return header, "header", ""


@dataclass
class _Timed:
    """One series in time order: times (s, from its first sample), positions, quaternions, and what was done."""

    t: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    source: str
    start_ns: int


def _ordered(s: _Series, label: str) -> _Timed:
    t, source, why = _times(s, label)
    order = np.argsort(t, kind="stable")
    t = t[order]
    if np.any(np.diff(t) == 0):
        k = int(np.flatnonzero(np.diff(t) == 0)[0]) + 1
        raise DemonstrationError(f"{label}: two poses have the same {source} time, {(t[k] - t[0]) / _NS:.6f} s "
                                 f"after the first (message {k}); the recording repeats messages")
    if source == "receive" and why:
        warnings.warn(f"{label}: {why}; the bag's receive times are used instead (they carry the transport's "
                      "delays, so the step jitters more)", RecordingWarning, stacklevel=4)
    pos = np.asarray(s.pos, float)[order]
    quat = np.asarray(s.quat, float)[order]
    bad = np.flatnonzero(~np.isfinite(pos).all(axis=1) | ~np.isfinite(quat).all(axis=1))
    if bad.size:
        raise DemonstrationError(f"{label}: {bad.size} pose(s) hold NaN or infinite values (the first "
                                 f"{(t[bad[0]] - t[0]) / _NS:.3f} s after the first pose)")
    return _Timed((t - t[0]) / _NS, pos, quat, source, int(t[0]))


def _nominal_step(steps: np.ndarray) -> float:
    """The median step (s), snapped to ``1/f`` for a whole rate ``f`` (Hz) within 1 % of it."""
    step = float(np.median(steps))
    if not step > 0:
        raise DemonstrationError("the poses' time stamps do not increase")
    rate = round(1.0 / step)
    return 1.0 / rate if rate >= 1 and abs(1.0 / rate - step) <= 0.01 * step else step


def _pieces(tm: _Timed, dt: float | None, gaps: str, label: str) -> tuple[list, dict]:
    """Split at gaps (or refuse them) and measure the step: ``[(start, stop) index pairs]`` and the timing record."""
    if tm.t.size < 2:
        raise DemonstrationError(f"{label}: holds {tm.t.size} pose(s); a demonstration needs at least {MIN_POINTS}")
    steps = np.diff(tm.t)
    step = _nominal_step(steps) if dt is None else float(dt)
    gap = np.flatnonzero(steps > GAP_STEPS * float(np.median(steps)))
    if gap.size and gaps == "raise":
        k = int(gap[0])
        more = f" (and {gap.size - 1} more)" if gap.size > 1 else ""
        raise DemonstrationError(
            f"{label}: no pose from t = {tm.t[k]:.3f} s to {tm.t[k + 1]:.3f} s after the first one ({steps[k]:.3f} s, "
            f"about {round(steps[k] / step) - 1} samples missing at {1 / step:.4g} Hz){more}: a dropped stretch "
            f"(a step over {GAP_STEPS:g} median steps) cannot be bridged; pass gaps='split' (command line: --gaps "
            "split) to learn from the parts as separate demonstrations, or record again")
    cuts = np.r_[0, gap + 1, tm.t.size]
    inner = np.delete(steps, gap)
    record = {"time_source": tm.source, "dt": step, "n_messages": int(tm.t.size),
              "rate_hz": float(1.0 / np.median(steps)),
              "jitter_rms_s": float(np.sqrt(np.mean((inner - step) ** 2))) if inner.size else 0.0,
              "jitter_max_s": float(np.max(np.abs(inner - step))) if inner.size else 0.0,
              "gaps_s": [[float(tm.t[k]), float(tm.t[k + 1])] for k in gap]}
    return [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:])], record


# --------------------------------------------------------------------------
# choosing the series: a topic, and for /tf a chain of frames
# --------------------------------------------------------------------------


def _choose_topic(topics: dict, topic: str | None, path: Path) -> str:
    poses = {t: v for t, v in topics.items() if v[0] in POSE_TYPES and t not in _STATIC}
    if topic is None:
        if len(poses) == 1:
            return next(iter(poses))
        if not poses:
            raise DemonstrationError(f"{path}: no topic holds poses (types {', '.join(sorted(POSE_TYPES))}); its "
                                     f"topics: {_listing(topics) or 'none'}")
        raise DemonstrationError(f"{path}: several topics hold poses: {_listing(poses)}; choose one with "
                                 "topic= (command line: --topic)")
    if topic not in topics:
        near = difflib.get_close_matches(topic, list(topics), n=2, cutoff=0.5)
        hint = f" (did you mean {', '.join(near)}?)" if near else ""
        raise DemonstrationError(f"{path}: no topic {topic!r}{hint}; its topics: {_listing(topics) or 'none'}")
    if topics[topic][0] not in POSE_TYPES:
        others = f"; topics with poses: {_listing(poses)}" if poses else "; no topic of this bag holds poses"
        raise DemonstrationError(f"{path}: topic {topic} holds {topics[topic][0]} messages, which carry no pose "
                                 f"(readable types: {', '.join(sorted(POSE_TYPES))}){others}")
    return topic


def _chain(edges: dict, frame: str | None, child: str | None, label: str) -> list:
    """The hops ``[(key, inverted)]`` from ``frame`` to ``child`` through the tf tree (a breadth-first search)."""
    pairs = ", ".join(f"{a} -> {b}" for a, b in sorted(edges)) or "none"
    if frame is None or child is None:
        match = [k for k in edges if (frame is None or k[0] == frame) and (child is None or k[1] == child)]
        if len(match) == 1:
            return [(match[0], False)]
        what = "no transform" if not match else "several transforms"
        raise DemonstrationError(f"{label}: {what} to choose from ({pairs}); name the frames with frame= and "
                                 "child_frame= (command line: --frame and --child-frame)")
    graph: dict = {}
    for a, b in edges:
        graph.setdefault(a, []).append((b, (a, b), False))
        graph.setdefault(b, []).append((a, (a, b), True))
    if frame not in graph or child not in graph:
        missing = [f for f in (frame, child) if f not in graph]
        raise DemonstrationError(f"{label}: no frame {' or '.join(map(repr, missing))}; its transforms: {pairs}")
    prev, queue = {frame: None}, deque([frame])
    while queue:
        node = queue.popleft()
        for nxt, key, inv in graph[node]:
            if nxt not in prev:
                prev[nxt] = (node, key, inv)
                queue.append(nxt)
    if child not in prev:
        raise DemonstrationError(f"{label}: frames {frame!r} and {child!r} are not connected; its transforms: {pairs}")
    hops, node = [], child
    while prev[node] is not None:
        node, key, inv = prev[node]
        hops.append((key, inv))
    return hops[::-1]


def _compose(hops: list) -> tuple[np.ndarray, Rotation]:
    """``T = T_1 T_2 …`` of ``[(positions (n, 3), Rotation, inverted)]`` (each hop the child's pose in its parent)."""
    p_total, r_total = None, None
    for p, r, inverted in hops:
        if inverted:
            r = r.inv()
            p = -r.apply(p)
        if p_total is None:
            p_total, r_total = p, r
        else:
            p_total, r_total = p_total + r_total.apply(p), r_total * r
    return p_total, r_total


# --------------------------------------------------------------------------
# the public reader
# --------------------------------------------------------------------------


def load_bag(
    path: Any,
    topic: str | None = None,
    *,
    frame: str | None = None,
    child_frame: str | None = None,
    orientation: bool = True,
    gaps: str = "raise",
    dt: float | None = None,
    name: str | None = None,
) -> Demonstration | list[Demonstration]:
    """A pose demonstration from a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP).

    Parameters
    ----------
    path : str or path-like
        The ``.bag`` file, or the ROS 2 bag folder (its ``.db3``/``.mcap``
        file works too).
    topic : str, optional
        The topic to read.  Default: the only topic whose type carries a pose
        (:data:`POSE_TYPES`); with none or several, the error lists them.
    frame, child_frame : str, optional
        For ``tf2_msgs/TFMessage`` topics (``/tf``): the pose of
        ``child_frame`` in ``frame``.  A chain of transforms between them,
        through ``/tf`` and ``/tf_static``, is composed (each transform
        resampled first).  Either may be left out when it leaves one transform
        to choose.
    orientation : bool, default True
        Keep the orientation (``Demonstration.orientations``, unit
        quaternions scalar-last, as ROS stores them); ``False``: positions only.
    gaps : {"raise", "split"}, default "raise"
        A step longer than :data:`GAP_STEPS` median steps (dropped messages):
        refused with the time named, or split at, each part a demonstration
        (parts shorter than 20 samples are left out).
    dt : float, optional
        Step of the uniform resampling (s).  Default: the median step of the
        stamps, snapped to ``1/f`` for a whole rate ``f`` within 1 % of it
        (only the grid moves: the poses are interpolated at their true times).
    name : str, optional
        Default ``"<bag>:<topic>"`` (``"[k]"`` appended for split parts).

    Returns
    -------
    Demonstration or list of Demonstration
        Positions in metres (``meta["units"] == "m"``), time from the first
        pose.  ``meta`` records the topic, type, frames, ``time_source``
        (``"header"`` or ``"receive"``), ``rate_hz`` (1 / median step),
        ``dt``, ``jitter_rms_s`` and ``jitter_max_s`` (the steps' deviation
        from ``dt``), ``n_messages``, ``gaps_s`` and ``t_start_s`` of the part.
        A list only with ``gaps="split"`` and more than one part.

    Raises
    ------
    DemonstrationError
        A missing, truncated or corrupt bag; a missing topic, several pose
        topics or none (listing topics and types); a topic without poses;
        unset (zero) orientations with ``orientation=True``; a gap with
        ``gaps="raise"``; too few poses.  Every message is one line.
    ImportError
        Without ``rosbags`` (``pip install 'periodic-ds[ros]'``).
    """
    if gaps not in ("raise", "split"):
        raise DemonstrationError(f"gaps must be 'raise' or 'split', got {gaps!r}")
    if dt is not None and not (np.isfinite(float(dt)) and float(dt) > 0):
        raise DemonstrationError(f"dt must be a positive number of seconds, got {dt!r}")
    with _open(path) as (reader, p, _):
        topics = _topics(reader)
        chosen = _choose_topic(topics, topic, p)
        msgtype, _, conns = topics[chosen]
        kind = POSE_TYPES[msgtype]
        label = f"{p.name}:{chosen}"
        series = _collect(reader, conns, kind)
        statics = {}
        if kind == "tf":
            for t in _STATIC:
                if t in topics:
                    statics.update(_collect(reader, topics[t][2], "tf"))
    if kind == "tf":
        edges = {**{k: s for k, s in statics.items()}, **series}
        hops = _chain(edges if frame is not None and child_frame is not None else series, frame, child_frame, label)
    else:
        if frame is not None or child_frame is not None:
            raise DemonstrationError(f"{label}: frame= and child_frame= choose transforms of a tf2_msgs/TFMessage "
                                     f"topic; {chosen} holds {msgtype}")
        hops = [(next(iter(series)), False)] if series else []
        statics = {}
    if not hops or not series:
        raise DemonstrationError(f"{label}: the topic holds no messages")
    start = hops[0][0][1] if hops[0][1] else hops[0][0][0]
    end = hops[-1][0][0] if hops[-1][1] else hops[-1][0][1]
    if kind == "tf":
        label = f"{label} {start} -> {end}"
    need_rotation = orientation or len(hops) > 1  # a chain's positions depend on its rotations
    timed = {k: _ordered(series[k], label) for k, _ in hops if k in series}
    lead = max(timed, key=lambda k: timed[k].t.size)  # the grid: the densest transform's
    ranges, record = _pieces(timed[lead], dt, gaps, label)
    for k in timed:
        if k != lead:  # split only at the gaps of the densest transform; a gap in another is refused
            _pieces(timed[k], dt, "raise", label)
    step, base = record["dt"], timed[lead]
    offset = {k: (s.start_ns - base.start_ns) / _NS for k, s in timed.items()}  # each series' clock on the lead's
    demos = []
    for i, (a, b) in enumerate(ranges):
        t0 = max([base.t[a]] + [s.t[0] + offset[k] for k, s in timed.items()])
        t1 = min([base.t[b - 1]] + [s.t[-1] + offset[k] for k, s in timed.items()])
        if t1 - t0 < (MIN_POINTS - 1) * step:
            continue
        grid = t0 + step * np.arange(int(np.floor((t1 - t0) / step * (1 + 1e-12))) + 1)
        parts = []
        for k, inv in hops:
            if k in timed:  # positions linearly, orientations by slerp, at the grid's times
                s = timed[k]
                local = s.t + offset[k]
                pk = np.column_stack([np.interp(grid, local, s.pos[:, c]) for c in range(3)])
                qk = (Slerp(local, Rotation.from_quat(_unit(s.quat, label)))(np.clip(grid, local[0], local[-1]))
                      if need_rotation else Rotation.identity(grid.size))
            else:  # a static transform: its last value
                st = statics[k]
                pk = np.repeat(np.asarray(st.pos[-1:], float), grid.size, axis=0)
                qk = Rotation.from_quat(np.repeat(_unit(np.asarray(st.quat[-1:], float), label), grid.size, axis=0))
            parts.append((pk, qk, inv))
        pos, rot = _compose(parts)
        meta = {"source": str(p), "topic": chosen, "msgtype": msgtype, "units": "m", "frame": start,
                "child_frame": end, **record, "t_start_s": float(grid[0]),
                "stamp_start_s": float(base.start_ns / _NS + grid[0]), "part": i, "n_parts": len(ranges)}
        nm = (name or label) + (f"[{i}]" if len(ranges) > 1 else "")
        demos.append(Demonstration(pos, dt=step, name=nm, meta=meta,
                                   orientations=rot.as_quat() if orientation else None))
    if not demos:
        raise DemonstrationError(f"{label}: no part between gaps holds {MIN_POINTS} samples at {1 / step:.4g} Hz")
    if len(demos) < len(ranges):
        warnings.warn(f"{label}: {len(ranges) - len(demos)} of {len(ranges)} parts between gaps are shorter than "
                      f"{MIN_POINTS} samples and were left out", RecordingWarning, stacklevel=2)
    return demos[0] if len(demos) == 1 else demos


def _unit(quat: np.ndarray, label: str) -> np.ndarray:
    """Quaternions normalised; zero ones (an orientation that was never set) are refused with the fix."""
    norm = np.linalg.norm(quat, axis=1)
    zero = int(np.sum(norm < 1e-9))
    if zero:
        raise DemonstrationError(f"{label}: {zero} of {len(quat)} orientations are zero quaternions (never set): "
                                 "pass orientation=False (command line: --no-orientation) to learn the positions only")
    return quat / norm[:, None]


def write_bag(path: Any, topics: Any, *, ros: int = 2, storage: str = "sqlite3", frame: str = "base",
              start: float = 1.7e9) -> Path:
    """Write demonstrations as ``geometry_msgs/PoseStamped`` topics of a ROS 1 or ROS 2 bag (the inverse of
    :func:`load_bag`), e.g. to share a recording or to replay a rollout in RViz.

    Parameters
    ----------
    path : str or path-like
        The ``.bag`` file (ROS 1) or bag folder (ROS 2) to create; it must not exist.  Written under a temporary
        name and moved into place, so an interrupted write leaves nothing.
    topics : Demonstration or mapping of str to Demonstration
        One demonstration (topic ``/ee_pose``) or ``{topic: demonstration}``; each needs 3-D positions (m).  Header
        stamps and receive times are ``start`` plus its ``times`` (s, written as ns); without orientations the
        identity is written.
    ros : {1, 2}, default 2
    storage : {"sqlite3", "mcap"}, default "sqlite3"
        ROS 2 storage.
    frame : str, default "base"
        ``header.frame_id``.
    start : float, default 1.7e9
        The stamp (s since the epoch) of ``times == 0``.

    Returns
    -------
    pathlib.Path
    """
    from rosbags.typesys import Stores, get_typestore

    items = {"/ee_pose": topics} if isinstance(topics, Demonstration) else dict(topics)
    if ros not in (1, 2) or storage not in ("sqlite3", "mcap"):
        raise DemonstrationError(f"ros must be 1 or 2 and storage 'sqlite3' or 'mcap', got {ros!r} and {storage!r}")
    for topic, demo in items.items():
        if not isinstance(demo, Demonstration) or demo.dim != 3:
            raise DemonstrationError(f"write_bag: topic {topic} needs a 3-D Demonstration (positions in m)")
    target = Path(path).expanduser()
    if target.exists():
        raise DemonstrationError(f"{target} exists already; remove it or choose another path")
    folder = target.with_name(f".{target.name}.tmp-{os.getpid()}")  # the storage file is named after the bag
    folder.mkdir()
    tmp = folder / target.name
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    ty = store.types
    msgtype = "geometry_msgs/msg/PoseStamped"
    if ros == 1:
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(tmp), store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer(tmp, version=9, storage_plugin=plugin), store.serialize_cdr
    try:
        with writer:
            for topic, demo in items.items():
                conn = writer.add_connection(topic, msgtype, typestore=store)
                quat = demo.orientations if demo.orientations is not None else np.tile([0.0, 0, 0, 1.0],
                                                                                        (demo.n_points, 1))
                for k, (t, p, q) in enumerate(zip(demo.times, demo.positions, quat)):
                    ns = int(round(float(start) * _NS)) + int(round(float(t) * _NS))
                    stamp = ty["builtin_interfaces/msg/Time"](sec=ns // _NS, nanosec=ns % _NS)
                    header = (ty["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id=frame) if ros == 1 else
                              ty["std_msgs/msg/Header"](stamp=stamp, frame_id=frame))
                    pose = ty["geometry_msgs/msg/Pose"](position=ty["geometry_msgs/msg/Point"](*map(float, p)),
                                                        orientation=ty["geometry_msgs/msg/Quaternion"](*map(float, q)))
                    writer.write(conn, ns, serialize(ty[msgtype](header=header, pose=pose), msgtype))
        os.replace(tmp, target)
    finally:
        shutil.rmtree(folder)
    return target
