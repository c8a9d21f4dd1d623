"""Fitting: the :class:`PeriodicDS` estimator and the steps of its pipeline (:mod:`periodic_ds.fit._steps`)."""

from ._estimator import PeriodicDS, missed_checks
from ._steps import (
    CHECK_LIMITS,
    band_samples,
    calibrate_rhythm,
    fit_attitude,
    fit_fields,
    flow_phases,
    frame,
    geodesic_center,
    initial_center,
    inner_point,
    normalise,
    reference_lap,
    rollout_check,
    select_laps,
    validation_score,
)

__all__ = ["PeriodicDS", "CHECK_LIMITS", "band_samples", "calibrate_rhythm", "fit_attitude", "fit_fields",
           "flow_phases", "frame", "geodesic_center", "initial_center", "inner_point", "missed_checks", "normalise",
           "reference_lap", "rollout_check", "select_laps", "validation_score"]
