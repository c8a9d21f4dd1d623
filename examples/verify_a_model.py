"""
Verify a model: the guarantees, checked on a grid and by rollouts
=================================================================

:func:`periodic_ds.verify.verify` checks what the method promises, wherever
the state is: ``V > 0`` away from the centre, no spurious critical point of
``V`` near the loop or trapping a start, a feasible correction, a finite and
bounded velocity, every start of a grid settling on the loop, no stall, the
demonstrated direction of travel, and ``V = c`` one closed curve around the
centre, close to the demonstration.  ``periodic-ds verify MODEL`` does the
same from the command line (exit code 1 when a check fails).
"""

import os

from matplotlib.figure import Figure

from periodic_ds import PeriodicDS, datasets
from periodic_ds.plotting import plot_verify
from periodic_ds.verify import verify

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS = 30 if QUICK else 1000

# %%
# A kidney-shaped loop: concave, so a ray from the centre crosses it twice in
# places, where the paper's Proposition 2 does not hold (docs: the method).
demo = datasets.synthetic("bean", random_state=0)
# One training of the paper's energy (energy_type="neum"): seconds here.  The default, the flow energy,
# certified by construction, trains longer (the quick start shows it).
model = PeriodicDS(energy_type="neum", epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)

report = verify(model, grid=100, basin=5)
print(report.table())

# %%
# The figure of the report: ``V`` on the logarithmic colour scale ``plot``
# uses, ``V = c``, where the correction is infeasible (inside the loop the
# field is allowed to saturate), critical points if any, and the starts.
fig = Figure(figsize=(9, 6), layout="constrained")
ax = fig.subplots()
cs = plot_verify(ax, report, xlabel="x (drawing units)", ylabel="y (drawing units)", name=demo.name)
fig.colorbar(cs, ax=ax, location="bottom", shrink=0.6, aspect=40, ticks=[0.01, 0.1, 1, 10, 100], format="%g",
             label="energy V (dimensionless), log scale")
