"""
The simulated Franka Panda
==========================

A planar loop sized for the arm's workspace is learned in metres in the
robot's base frame and replayed on a simulated Franka Panda (MuJoCo; the
``sim`` extra), from its home pose, at 1 kHz: the learned velocity is
commanded at the measured end-effector position through damped least
squares on the site Jacobian, with the orientation held, the joint limits
and the model's speed bound.  A planar model draws at the home height.
``periodic-ds simulate MODEL -o out/`` does the same from the command line.
"""

import os

import numpy as np
from matplotlib.figure import Figure

from periodic_ds import Demonstration, PeriodicDS, sim

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS, SECONDS = (30, 1.0) if QUICK else (1000, 10.0)

# %%
# Three laps of an 16 cm wide loop around the point below the home pose, 4 s per lap.
a = np.linspace(0, 6 * np.pi, 600, endpoint=False)
loop = sim.HOME_EE[:2] + np.column_stack([0.08 * np.cos(a) + 0.015 * np.cos(2 * a), 0.06 * np.sin(a)])  # m
demo = Demonstration(loop, dt=0.02, name="loop", meta={"units": "m"})
# One training of the paper's energy (energy_type="neum"): seconds here.  The default, the flow energy,
# certified by construction, trains longer (the quick start shows it).
model = PeriodicDS(energy_type="neum", epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)

# %%
# Replay it: the arm starts at rest at its home pose, away from the loop.
result = sim.simulate(model, seconds=SECONDS)
summary = result.summary(loop)
print(f"simulated {SECONDS:g} s in {result.wall_time:.1f} s: mean / worst distance to the demonstration "
      f"{1000 * summary['path_to_demo_mean']:.2f} / {1000 * summary['path_to_demo_max']:.2f} mm (last half), "
      f"largest command {result.max_cmd_speed:.3f} m/s (bound {result.speed_bound:.3f} m/s)")

fig = Figure(figsize=(11, 4), layout="constrained")
ax3d = fig.add_subplot(1, 3, 1, projection="3d")
ax3d.set_box_aspect(None, zoom=0.8)  # room for its z label beside the next panel
sim.plot_path3d(ax3d, result.ee_pos, sim.demonstration_3d(loop, result.z_ref))
ax3d.legend(fontsize=7)
t, error, speed = sim.tracking_data(result)
sim.plot_energy(fig.add_subplot(1, 3, 2), result.t, result.V, level=result.level)
sim.plot_tracking(fig.add_subplot(1, 3, 3), t, error, speed)
