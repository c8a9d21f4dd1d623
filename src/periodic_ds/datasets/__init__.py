"""Demonstration data: the :class:`Demonstration` container, loaders and synthetic curves.

Real data (hand-drawn letters and Franka Panda recordings) are read from a
data folder that is *not* part of the package: by default
``<project root>/../shared/datasets``, or the folder named by ``data_dir=`` or
the ``PERIODIC_DS_DATA`` environment variable (see :func:`data_dir`).
:func:`synthetic` makes a procedural periodic demonstration that needs no
files.  The period of a looping motion: :func:`estimate_period` (samples),
:func:`estimate_period_seconds` (seconds, sub-sample) and
:func:`demonstration_period` (the rule the fit uses); laps:
:func:`split_laps`, :func:`medoid_lap`.

Examples
--------
>>> from periodic_ds import datasets
>>> demo = datasets.synthetic("rose", n_loops=3)
>>> demo.positions.shape
(600, 2)
>>> circle = datasets.load("circle")   # doctest: +SKIP
"""

from ..errors import DefaultDtWarning, DemonstrationError, RecordingWarning
from ._bags import GAP_STEPS, POSE_TYPES, BagTopic, bag_topics, is_bag, load_bag, write_bag
from ._checks import check_loop, loop_problems, self_intersections
from ._demonstration import (
    MIN_POINTS,
    QUATERNION_NORM_TOL,
    Demonstration,
    approach_length,
    as_demonstrations,
    bound_speeds,
    check_orientations,
    closure_error,
    is_periodic,
)
from ._laps import medoid_lap, split_laps, winding_laps, winding_turns
from ._loaders import (
    BAG_OPTIONS,
    ENV_VAR,
    UNITS,
    DatasetInfo,
    DatasetNotFoundError,
    available,
    data_dir,
    info,
    load,
    load_file,
    load_spec,
)
from ._period import demonstration_period, estimate_loop_period, estimate_period, estimate_period_seconds
from ._synthetic import SYNTHETIC_KINDS, synthetic, synthetic_recordings, synthetic_wiping
from ._trim import CLOSURE_TOL, DRIFT_TOL, LoopSpan, loop_span

__all__ = [
    "GAP_STEPS",
    "POSE_TYPES",
    "BagTopic",
    "RecordingWarning",
    "bag_topics",
    "is_bag",
    "load_bag",
    "write_bag",
    "CLOSURE_TOL",
    "DRIFT_TOL",
    "LoopSpan",
    "loop_span",
    "check_loop",
    "loop_problems",
    "self_intersections",
    "BAG_OPTIONS",
    "ENV_VAR",
    "UNITS",
    "MIN_POINTS",
    "QUATERNION_NORM_TOL",
    "check_orientations",
    "SYNTHETIC_KINDS",
    "synthetic_wiping",
    "synthetic_recordings",
    "DatasetInfo",
    "DatasetNotFoundError",
    "DefaultDtWarning",
    "Demonstration",
    "DemonstrationError",
    "approach_length",
    "as_demonstrations",
    "bound_speeds",
    "available",
    "closure_error",
    "data_dir",
    "demonstration_period",
    "estimate_loop_period",
    "estimate_period",
    "estimate_period_seconds",
    "info",
    "is_periodic",
    "load",
    "load_file",
    "load_spec",
    "medoid_lap",
    "split_laps",
    "winding_laps",
    "winding_turns",
    "synthetic",
]
