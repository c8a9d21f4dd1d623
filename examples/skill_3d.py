"""
A 3-D skill: a loop on a tilted plane with a varying height
===========================================================

Paper section III.D, eq. 16.  The periodic pair is the plane of largest
spread (PCA); the third coordinate is tracked as ``z ≈ f(p)``, with
``ż = −k (z − f(p)) + ∇f(p)·ṗ``, so a start off the surface returns to it as
``e^{−k t}`` while it converges onto the loop.
"""

import os

import numpy as np
from matplotlib.figure import Figure

from periodic_ds import Demonstration, PeriodicDS
from periodic_ds.plotting import plot_paths_3d

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS = 30 if QUICK else 1000

# %%
# Three laps of an ellipse whose height wobbles twice per lap, tilted by 25°.
a = np.linspace(0, 6 * np.pi, 600, endpoint=False)
p = np.column_stack([0.12 * np.cos(a), 0.08 * np.sin(a), 0.01 * np.sin(2 * a)])  # metres
tilt = np.deg2rad(25.0)
rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
demo = Demonstration(p @ rot.T + [0.4, 0.0, 0.3], dt=0.02, name="tilted loop", meta={"units": "m"})

# One training of the paper's energy (energy_type="neum"): seconds here.  The default, the flow energy,
# certified by construction, trains longer (the quick start shows it).
model = PeriodicDS(energy_type="neum", epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)
system = model.system_
tilt_found = np.degrees(np.arccos(abs(system.frame_basis[2, 2])))
print(f"plane normal {np.round(system.frame_basis[:, 2], 3).tolist()} ({tilt_found:.1f}° from z), "
      f"learned from the {model.laps_['mode']} lap")

# %%
# Starts 3 cm above and below the surface, and one far away.
surface = system.from_plane(system.to_plane(demo.positions[[0, 150]]), offset=np.array([[0.03], [-0.03]]))
starts = np.vstack([surface, [[0.7, 0.3, 0.6]]])
t_max, dt = 20.0, 0.01
paths = system.rollout(starts, t_max=t_max, dt=dt)
lifted = system.from_plane(system.to_plane(paths))
height = np.linalg.norm(paths - lifted, axis=-1)  # distance to the tracked surface z = f(p)
t = np.arange(paths.shape[1]) * dt
print(f"height error after {t_max:g} s: {1000 * height[:, -1].max():.3f} mm (started at 30 mm)")

fig = Figure(figsize=(11, 4.5), layout="constrained")
ax3d = fig.add_subplot(1, 2, 1, projection="3d")
plot_paths_3d(ax3d, [demo.positions], paths, labels=("x (m)", "y (m)", "z (m)"),
              title="tilted loop: demonstration and rollouts")
ax3d.legend(fontsize=7, loc="upper left")
ax = fig.add_subplot(1, 2, 2)
for k in range(2):
    ax.semilogy(t, 1000 * height[k], label=f"start {k + 1}, 30 mm off the surface")
ax.semilogy(t, 30 * np.exp(-system.track_gain * t), "k--", lw=1, label=f"30 mm · exp(−{system.track_gain:g} t)")
ax.set_ylim(1e-4, 100)
ax.set_xlim(0, 4)
ax.set_xlabel("time t (s)")
ax.set_ylabel("distance to the surface z = f(p) (mm)")
ax.set_title("tracking of the third coordinate (eq. 16)")
ax.legend(fontsize=8)
