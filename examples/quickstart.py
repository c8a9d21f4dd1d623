"""
Quick start: fit a loop, check it, look at it
=============================================

Learn a stable periodic motion from a synthetic demonstration (three laps of
a three-petalled loop), roll it out from far away, and draw the standard
panel: the energy ``V`` with its level set ``V = c`` (the learned loop), the
vector field with rollouts, ``V(t)`` against the rate eq. 15 prescribes, and
the reproduction beside the demonstration over time.
"""

import os

import numpy as np

from periodic_ds import PeriodicDS, datasets, plot

# The test suite runs the examples at tiny settings; this page at the ones below.
QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))
EPOCHS = 30 if QUICK else 300

# %%
# The demonstration: 600 samples of a closed loop at 50 Hz, in drawing units.
demo = datasets.synthetic("rose")
print(demo)

# %%
# Fit.  The defaults train up to five candidates of 1500 steps each and keep
# the first that passes the fit's checks; one short training is enough here.
model = PeriodicDS(epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)
print(f"energy: {model.training_['energy']}, centre {np.round(model.center_, 3)}, "
      f"one lap in {model.period_:.2f} s, speed bound {model.max_speed_:.2f} units/s")
print("grid checks at the end of the fit:", "pass" if model.training_["quick_check"]["passed"] else "FAIL")

# %%
# Every start converges onto the loop, ``V → c``, and keeps going round it.
starts = np.array([[0.0, 0.0], [1.5, 1.5], [-2.0, 0.5]])
paths = model.rollout(starts, t_max=10.0, dt=0.02)
for start, path in zip(starts, paths):
    print(f"from {start} -> V = {model.energy(path[-1]):.4f} after 10 s (the loop is V = {model.level_:g})")

# %%
# The standard panel, a matplotlib ``Figure`` (``fig.savefig(...)`` writes it).
fig = plot(model, demo)
