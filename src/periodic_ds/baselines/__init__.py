"""Baseline methods to compare :class:`periodic_ds.PeriodicDS` against.

Both follow the library's small estimator interface: ``__init__`` only
stores hyperparameters, ``fit(demonstration_or_list)`` returns ``self`` and
sets attributes ending in ``_``, ``rollout(x0, t_max, dt)`` maps starts of
shape ``(m, d)`` to trajectories ``(m, n_steps + 1, d)`` (``(d,)`` to
``(n_steps + 1, d)``), and bad input raises ``ValueError``.

* :class:`RhythmicDMP` -- rhythmic dynamic movement primitive (Ijspeert et
  al., 2013): phase oscillator plus learned forcing term, any dimension.  It
  is not autonomous in ``x`` (it has a phase), so it has no ``velocity``.
* :class:`GPPeriodic` -- autonomous planar limit cycle in polar coordinates
  about a fixed centre, with a Gaussian-process radius profile ``ρ*(φ)``;
  offers ``velocity(x)``.  Only for loops that are star-shaped about the
  centre (warns with :class:`StarShapeWarning` otherwise).

>>> from periodic_ds import datasets
>>> from periodic_ds.baselines import GPPeriodic, RhythmicDMP
>>> demo = datasets.synthetic("ellipse", noise=0.0)
>>> paths = RhythmicDMP().fit(demo).rollout(demo.positions[:1], t_max=4.0)
>>> paths.shape
(1, 201, 2)
"""

from ._dmp import RhythmicDMP, estimate_period_seconds
from ._gp_polar import GPPeriodic, StarShapeWarning

__all__ = ["RhythmicDMP", "GPPeriodic", "StarShapeWarning", "estimate_period_seconds"]
