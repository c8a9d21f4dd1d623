"""The package's exception classes, in one place.

This module imports nothing from the package, so every other module may
import from it.

* :class:`DemonstrationError` -- invalid demonstration data or arguments
  (:mod:`periodic_ds.datasets`).
* :class:`ModelFileError` -- a model file that cannot be read
  (:mod:`periodic_ds.io`).
* :class:`NotFittedError` -- a model used before ``fit``.
* :class:`TuningError` -- no trial of a tuning study completed
  (:mod:`periodic_ds.tuning`).
* :class:`DefaultDtWarning` -- positions came without a sampling period and
  the default one was assumed.
* :class:`RecordingWarning` -- a recording was read or fitted with a repair
  (receive times for missing stamps, an off-loop lead-in dropped, a
  demonstration left out); the message says what and how much.
"""

from __future__ import annotations

__all__ = ["DemonstrationError", "ModelFileError", "NotFittedError", "TuningError", "DefaultDtWarning",
           "RecordingWarning"]


class DemonstrationError(ValueError):
    """Invalid demonstration data or arguments.

    Raised for every bad input of the :mod:`periodic_ds.datasets` subpackage
    (wrong shape, NaN values, too few points, non-monotone time stamps, a file
    that cannot be parsed, an unknown dataset name, ...). The message names the
    problem and, where it applies, the offending row or line.
    """


class ModelFileError(ValueError):
    """A model file that cannot be read: missing, truncated, tampered or too new."""


class NotFittedError(ValueError, AttributeError):
    """A model (or baseline) used before its ``fit``."""


class TuningError(RuntimeError):
    """No trial of a study completed (the errors of the failed trials are in the message)."""


class DefaultDtWarning(UserWarning):
    """Positions came without ``dt`` or time stamps, so the default sampling period (0.02 s) was assumed.

    The message says how to pass the real one.  Silence it by passing ``dt``
    (or ``times``), not by filtering it: every speed and the period scale with it.
    """


class RecordingWarning(UserWarning):
    """A recording was read or fitted with a repair, and the message says which and how much.

    Raised as a warning (never an error) when a ROS bag's header stamps are
    missing and the receive times are used instead, when a fit drops a
    demonstration's off-loop lead-in or tail, or when it leaves out a
    demonstration that does not close into a loop and fits the others.
    """
