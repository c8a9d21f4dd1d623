"""Which demonstrations a fit learns from, and which of their samples: the first step of ``PeriodicDS.fit``.

Real recordings start with an approach, may end with the tool moved away,
and some of several demonstrations do not close into a loop.  :func:`screen`
judges each in the periodic plane (docs/design.md, section 2.27):

1. a provisional plane, the one where the demonstrations enclose the most area
   (:func:`~periodic_ds.geometry.area_plane`: a lead-in encloses none);
2. each demonstration's on-loop part (:func:`~periodic_ds.datasets.loop_span`),
   then again in the fit's own frame of those parts;
3. the loop check (:func:`~periodic_ds.datasets.loop_problems`) on what is kept,
   and for a recording of :data:`MIN_LAPS` laps or more, that its laps meet
   (the span was found); a demonstration that fails is left out, named with
   the reason, unless none is left.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..datasets import CLOSURE_TOL, DRIFT_TOL, Demonstration, loop_problems, loop_span
from ..errors import DemonstrationError, RecordingWarning
from ..geometry import area_plane
from ._steps import frame

__all__ = ["MIN_LAPS", "screen"]

#: A recording of at least this many laps whose laps do not meet is left out, even if it ends where it began.
MIN_LAPS = 1.5


def _seconds(demo: Demonstration, rows: int) -> float:
    return float(rows * demo.dt)


def screen(demos: list[Demonstration], plane, trim: bool = True) -> tuple[list[Demonstration], dict]:
    """The demonstrations to learn from, trimmed to their loops, and a record of what was done.

    Parameters
    ----------
    demos : list of Demonstration
        Of one dimension ``D ≥ 2``.
    plane : "pca" or pair of int
        The estimator's ``plane``.
    trim : bool
        Drop off-loop lead-ins and tails (:func:`~periodic_ds.datasets.loop_span`).

    Returns
    -------
    kept : list of Demonstration
    record : dict
        ``trimmed``: one ``{name, lead_in, tail, lead_in_s, tail_s}`` per
        trimmed demonstration; ``left_out``: one ``{name, reason}`` per
        demonstration left out; ``drift``: the largest lap-to-lap drift of the
        tracked coordinates among the kept (fraction of the plane's diagonal).

    Raises
    ------
    DemonstrationError
        When no demonstration can be encoded as a loop (for one, the loop
        check's message; for several, each one's reason).

    Warns
    -----
    RecordingWarning
        Naming what was trimmed and what was left out.
    """
    if not isinstance(trim, (bool, np.bool_)):
        raise ValueError(f"trim must be True or False, got {trim!r}")
    spans = [None] * len(demos)
    if trim:
        dim = demos[0].dim
        origin, basis = (area_plane([d.positions for d in demos]) if isinstance(plane, str) or dim == 2
                         else frame(np.concatenate([d.positions for d in demos]), plane))
        spans = [loop_span((d.positions - origin) @ basis) for d in demos]
        parts = [d.positions[s.start:s.stop] for d, s in zip(demos, spans) if s.closes]
        if parts:  # the fit's frame of the on-loop parts, and the spans again in it
            origin, basis = frame(np.concatenate(parts), plane)
            spans = [loop_span((d.positions - origin) @ basis) for d in demos]
    cropped = [d.crop(s.start, s.stop) if s is not None and s.closes and (s.lead_in or s.tail) else d
               for d, s in zip(demos, spans)]
    origin, basis = frame(np.concatenate([d.positions for d in cropped]), plane)
    kept, left_out, trimmed, drift = [], [], [], 0.0
    for d, c, s in zip(demos, cropped, spans):
        found = s is not None and s.closes  # then its laps meet: closure was judged there, in the plane
        problems = loop_problems(((c.positions - origin) @ basis)[:, :2], closure_tol=np.inf if found else CLOSURE_TOL)
        drifts = s is not None and not s.closes and np.isfinite(s.drift) and s.drift > DRIFT_TOL
        if s is not None and not found and max(s.laps, s.turns) >= MIN_LAPS and (problems or not drifts):
            problems = [s.reason] + problems  # laps that do not meet (though it may end where it began), or drift
        if problems:
            left_out.append({"name": d.name, "reason": "it " + "; it ".join(problems), "problems": problems})
            continue
        kept.append(c)
        if drifts:
            warnings.warn(f"demonstration {d.name!r} {s.reason}; it is learned as recorded, with nothing trimmed",
                          RecordingWarning, stacklevel=3)
        if c is not d:
            trimmed.append({"name": d.name, "lead_in": s.lead_in, "tail": s.tail,
                            "lead_in_s": _seconds(d, s.lead_in), "tail_s": _seconds(d, s.tail)})
        if s is not None and s.closes:
            drift = max(drift, s.drift)
    if not kept:
        if len(demos) == 1:
            label = f"demonstration {demos[0].name!r}" if demos[0].name else "the demonstration"
            raise DemonstrationError(f"{label} cannot be encoded as a periodic loop: {left_out[0]['reason']}")
        raise DemonstrationError(
            f"none of the {len(demos)} demonstrations can be encoded as a periodic loop: "
            + "; ".join(f"{r['name']!r}: {r['reason']}" for r in left_out))
    for r in trimmed:
        what = [f"its first {r['lead_in_s']:.2f} s ({r['lead_in']} samples) before the loop"] if r["lead_in"] else []
        what += [f"its last {r['tail_s']:.2f} s ({r['tail']} samples) after it"] if r["tail"] else []
        warnings.warn(f"demonstration {r['name']!r}: dropped {' and '.join(what)}, which do not run round the loop "
                      "(trim=False keeps them)", RecordingWarning, stacklevel=3)
    if left_out:
        warnings.warn(f"fitted {len(kept)} of {len(demos)} demonstrations; left out "
                      + "; ".join(f"{r['name']!r}: {r['reason']}" for r in left_out), RecordingWarning, stacklevel=3)
    return kept, {"trimmed": trimmed, "left_out": [{k: r[k] for k in ("name", "reason")} for r in left_out],
                  "drift": float(drift)}
