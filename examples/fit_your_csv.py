"""
Your own data: a CSV file with time stamps
==========================================

A recording as a logger writes it: a header, a time column in seconds and
positions in millimetres at 100 Hz, with some sensor noise.
:func:`periodic_ds.datasets.load_file` finds the time column, converts the
units to metres and estimates velocities robustly; the fit replays the
demonstrated timing along the loop, which the time panel shows.
"""

import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from periodic_ds import PeriodicDS, datasets
from periodic_ds.evaluation import time_course
from periodic_ds.plotting import plot_time

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS = 30 if QUICK else 1000

# %%
# Write the file: three laps of 4 s of a lopsided loop, slower on its left side.
work = Path(tempfile.mkdtemp(prefix="periodic-ds-example-"))
t = np.arange(0, 12.0, 0.01)
phase = 2 * np.pi * t / 4.0 + 0.3 * np.sin(2 * np.pi * t / 4.0)  # uneven speed along the loop
x = 100 * np.cos(phase) + 20 * np.cos(3 * phase)
y = 70 * np.sin(phase)
noise = np.random.default_rng(0).normal(scale=0.3, size=(len(t), 2))  # 0.3 mm of sensor noise
path = work / "recording.csv"
np.savetxt(path, np.column_stack([t, np.column_stack([x, y]) + noise]), delimiter=",",
           header="time,x,y", comments="", fmt="%.4f")
print(path.read_text().splitlines()[:3])

# %%
# Read it: the time column is found by its header, millimetres become metres,
# and Savitzky-Golay velocities do not amplify the noise.
demo = datasets.load_file(path, units="mm", velocity="savgol")
print(f"{demo.n_points} samples, dt = {demo.dt:.4f} s from column {demo.meta['time_column']}, "
      f"{demo.duration:.1f} s, units {demo.meta['units']}")

# %%
# Fit, then compare the reproduction from the first sample with the recording,
# sample by sample: position and phase against time.
# One training of the paper's energy (energy_type="neum"): seconds here.  The default, the flow energy,
# certified by construction, trains longer (the quick start shows it).
model = PeriodicDS(energy_type="neum", epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)
system = model.system_
course = time_course(model, demo)
fig = Figure(figsize=(11, 3.6), layout="constrained")
plot_time(fig.subplots(1, 3), course, labels=("x (m)", "y (m)"), name="recording.csv")

# %%
# The same loop twice as fast, without refitting; then save and read back.
print(f"one lap in {system.lap_time:.2f} s; with_tempo(2): {system.with_tempo(2.0).lap_time:.2f} s")
saved = model.save(work / "model.safetensors")
print(f"saved {saved.name}: the same velocities after loading:",
      np.allclose(PeriodicDS.load(saved).velocity(demo.positions[:5]), model.velocity(demo.positions[:5])))
