"""
The robot: a 1 kHz controller, modulation while running, and the law in C
=========================================================================

A robot's control loop holds a :class:`~periodic_ds.control.Controller`:
``step(x_measured)`` returns the commanded velocity, finite and within the
speed bound wherever the state is, with an optional bound on the
acceleration.  ``modulate`` changes the tempo, size, rotation or position of
the skill while it runs, without refitting.  For a real-time loop in C
(libfranka, ros2_control), ``export_c`` writes the whole law as one C99 file
that needs only libm.
"""

import ctypes
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from periodic_ds import PeriodicDS, datasets
from periodic_ds.export_c import export_c

QUICK = bool(os.environ.get("PERIODIC_DS_EXAMPLE_QUICK"))  # the test suite's tiny settings
EPOCHS, SECONDS = (30, 1.0) if QUICK else (1000, 12.0)

demo = datasets.synthetic("rose")
# One training of the paper's energy (energy_type="neum"): seconds here.  The default, the flow energy,
# certified by construction, trains longer (the quick start shows it).
model = PeriodicDS(energy_type="neum", epochs=EPOCHS, n_init=1, n_jobs=1, random_state=0).fit(demo)

# %%
# The loop: a perfect robot (the state moves by the command), 1 kHz, from the
# centre.  At 4 s the tempo goes to 1.5; at 8 s the skill moves 0.8 units right.
dt = 0.001
ctl = model.controller(dt=dt, max_acceleration=20.0)  # units/s²
x = np.array(model.center_, float)
t = np.arange(int(SECONDS / dt)) * dt
states, commands, bounds = [], [], []
for tk in t:
    if np.isclose(tk, 4.0):
        ctl.modulate(tempo=1.5)
    if np.isclose(tk, 8.0):
        ctl.modulate(offset=[0.8, 0.0])
    u = ctl.step(x)
    states.append(x.copy())
    commands.append(u)
    bounds.append(ctl.speed_limit)
    x = x + dt * u
states, speed = np.array(states), np.linalg.norm(commands, axis=1)
print(f"largest command {speed.max():.3f} units/s; the bound was at most {max(bounds):.3f}")
print(f"a NaN measurement gives a finite command: {ctl.step([np.nan, 0.0])}")

fig = Figure(figsize=(11, 4.2), layout="constrained")
ax, bx = fig.subplots(1, 2, width_ratios=(1, 1.4))
ax.plot(demo.positions[:, 0], demo.positions[:, 1], ".", ms=2, color="tab:orange", label="demonstration")
for (lo, hi), colour, label in (((0, 4), "black", "0-4 s"), ((4, 8), "tab:blue", "4-8 s: tempo 1.5"),
                                ((8, SECONDS), "tab:green", "from 8 s: moved by (0.8, 0)")):
    sel = (t >= lo) & (t < hi)
    ax.plot(states[sel, 0], states[sel, 1], "-", lw=1, color=colour, label=label)
ax.set_aspect("equal")
ax.set_xlabel("x (drawing units)")
ax.set_ylabel("y (drawing units)")
ax.set_title("the state under the controller")
ax.legend(fontsize=7, loc="lower left")
bx.plot(t, speed, lw=0.8, label="commanded speed |u|")
bx.plot(t, bounds, "r--", lw=1, label="speed bound (rises with the tempo)")
bx.set_xlabel("time t (s)")
bx.set_ylabel("speed (drawing units/s)")
bx.set_title("1 kHz commands: within the bound, acceleration limited")
bx.legend(fontsize=8)

# %%
# The same law in C: write it, compile it, and call it through ctypes.
work = Path(tempfile.mkdtemp(prefix="periodic-ds-c-"))
source = export_c(model, work / "skill.c")
print(f"{source.name}: {len(source.read_text().splitlines())} lines of C99")
cc = shutil.which("cc")
if cc is None:
    print("no C compiler here: compile it with cc -std=c99 -O2 -c skill.c")
else:
    library = work / "libskill.so"
    subprocess.run([cc, "-std=c99", "-O2", "-shared", "-fPIC", str(source), "-o", str(library), "-lm"], check=True)
    velocity_c = ctypes.CDLL(str(library)).periodic_ds_velocity
    velocity_c.argtypes = [ctypes.POINTER(ctypes.c_double)] * 2
    probe = np.vstack([demo.positions[::50], [[3.0, -2.0], model.center_]])
    out, diff = np.zeros(2), 0.0
    as_c = lambda a: a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))  # noqa: E731
    for p in probe:
        xp = np.ascontiguousarray(p, float)
        velocity_c(as_c(xp), as_c(out))
        ref = model.velocity(xp)
        diff = max(diff, np.linalg.norm(out - ref) / max(np.linalg.norm(ref), 1e-12))
    print(f"C against Python over {len(probe)} states: largest relative difference {diff:.1e}")
