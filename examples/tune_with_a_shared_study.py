"""
Tuning with a shared study
==========================

:func:`periodic_ds.tuning.tune` searches ``γ``, ``μ1``, the convergence rate,
the network width and the initial centre with Optuna, scoring each trial on a
held-out loop of the demonstration (phase-free distances plus the verify
checks).  A study lives in a storage: an SQLite file here; a PostgreSQL URL
lets workers on several machines add to one study at once (``periodic-ds tune
... --storage postgresql+psycopg://...``, see the user guide).  Two workers
with their own seeds share one file below, run one after the other.
"""

import os
import tempfile
from pathlib import Path

import numpy as np
import optuna
from matplotlib.figure import Figure

from periodic_ds import datasets
from periodic_ds.tuning import tune

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS, TRIALS = (20, 1) if QUICK else (100, 3)
optuna.logging.set_verbosity(optuna.logging.WARNING)

demo = datasets.synthetic("rose", random_state=0)
storage = Path(tempfile.mkdtemp(prefix="periodic-ds-tune-")) / "study.db"
base = {"n_init": 1, "n_jobs": 1}  # each trial: one training, in this process

# %%
# Worker 1, then worker 2 on the same file and study name: the second one's
# sampler sees the first one's trials.
ran_by = {}  # trial number -> worker
for seed in (1, 2):
    result = tune(demo, n_trials=TRIALS, storage=storage, study_name="rose", epochs=EPOCHS, base_params=base,
                  random_state=seed)
    ran_by.update({t["number"]: seed for t in result.trials if t["number"] not in ran_by})
    print(f"worker {seed}: the study now has {result.n_complete} complete trial(s); best held-out score "
          f"{result.best_value:.4f} (trial {result.best_trial})")

# %%
# The best trial's values (``result.best_params`` holds every ``PeriodicDS``
# keyword argument with them, and ``result.model()`` is that estimator).
best = min((t for t in result.trials if t["state"] == "COMPLETE"), key=lambda t: t["value"])
print({k: round(v, 3) if isinstance(v, float) else v for k, v in best["params"].items()})

# %%
# Every trial of the study, by the worker that ran it.
fig = Figure(figsize=(7, 3.8), layout="constrained")
ax = fig.subplots()
done = [t for t in result.trials if t["state"] == "COMPLETE"]
for seed in (1, 2):
    mine = [t for t in done if ran_by[t["number"]] == seed]
    ax.plot([t["number"] for t in mine], [t["value"] for t in mine], "o", ms=7, label=f"worker {seed}")
ax.plot(best["number"], best["value"], "*", ms=16, mfc="none", mec="k", label="best")
ax.set_xlabel("trial number")
ax.set_ylabel("held-out score (lower is better)")
ax.set_xticks(np.arange(len(result.trials)))
ax.set_title("one study, two workers (pruned trials have no score)")
ax.legend(fontsize=8)
