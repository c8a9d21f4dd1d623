"""The paper's experiments, reproduced in one harness (``periodic-ds benchmark``).

Every method is fitted on the same demonstration and measured by
:func:`periodic_ds.evaluation.evaluate` (same start point, same time step,
same number of samples).  :func:`run` writes a markdown report with tables
and figures; ``quick=True`` is a smoke test of a few minutes.
"""

from ._run import PUBLISHED, run

__all__ = ["run", "PUBLISHED"]
