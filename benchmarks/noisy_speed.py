"""Speed bound from noisy positions: finite differences against Savitzky-Golay.

The fit's speed bound is ``speed_factor`` (default 2) times the peak
demonstrated speed.  When a recording holds positions only, that peak comes
from a Savitzky-Golay derivative of the positions
(:func:`periodic_ds.datasets.bound_speeds`), whichever velocity estimate the
fit learns from (finite differences by default).  This script measures the
peak of each estimate, and the bound of one default fit, on

1. synthetic data with a known answer: three laps of a loop about 0.1 m across
   (an ellipse with a second harmonic, the phase rate varying along the lap),
   sampled at 100 Hz with uniform jitter of +-0.5 mm on every coordinate, over
   several noise seeds; the true peak speed is computed from the analytic
   velocity;
2. with ``--datasets``, the robot recordings of the shared data folder that hold
   measured velocities (``franka_2d`` and ``franka_zjut``): the velocities
   estimated from the recorded positions are compared with the measured ones
   (relative RMS error over the recording and the estimated peak speed over the
   measured peak), and the position-only letter shapes are listed with the peak
   of each estimate.

Usage::

    python benchmarks/noisy_speed.py [--seeds 20] [--datasets] [--windows 7 11 21] [--no-fit]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402  (the package's fit uses torch; one thread on a shared machine)

torch.set_num_threads(1)

from periodic_ds import PeriodicDS, datasets  # noqa: E402
from periodic_ds.datasets import Demonstration  # noqa: E402

RATE = 100.0  # Hz
JITTER = 0.5e-3  # m, half-width of the uniform jitter
SPEED_FACTOR = 2.0  # PeriodicDS's default


def synthetic_loop(n_laps: int = 3, period: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (n,), positions (n, 2) in metres and their analytic velocities (n, 2) in m/s."""
    t = np.arange(int(round(n_laps * period * RATE))) / RATE
    w = 2 * np.pi / period
    phi = w * t + 0.4 * np.sin(w * t)  # the phase rate varies along the lap: speed from slow to fast
    dphi = w * (1 + 0.4 * np.cos(w * t))
    pos = np.c_[0.05 * np.cos(phi), 0.03 * np.sin(phi) + 0.008 * np.sin(2 * phi)]
    vel = np.c_[-0.05 * np.sin(phi), 0.03 * np.cos(phi) + 0.016 * np.cos(2 * phi)] * dphi[:, None]
    return t, pos, vel


def peak(demo: Demonstration) -> float:
    return float(np.linalg.norm(demo.velocities, axis=1).max())


def methods(windows) -> list[tuple[str, dict]]:
    out = [("finite differences", {"velocity": "gradient"}), ("Savitzky-Golay, default window", {"velocity": "savgol"})]
    out += [(f"Savitzky-Golay, window {w}", {"velocity": "savgol", "window": w}) for w in windows]
    return out


def synthetic_report(seeds: int, windows, fit: bool = True) -> None:
    t, pos, vel = synthetic_loop()
    true_peak = float(np.linalg.norm(vel, axis=1).max())
    size = float(np.linalg.norm(np.ptp(pos, axis=0)))
    print(f"synthetic loop: {pos.shape[0]} samples at {RATE:g} Hz, {100 * size:.1f} cm bounding-box diagonal, "
          f"jitter +-{1e3 * JITTER:g} mm, {seeds} seeds; true peak speed {true_peak:.3f} m/s")
    print(f"{'velocity estimate':34s} {'peak speed (m/s)':>22s} {'peak / true':>12s} {'speed bound (m/s)':>18s}"
          f" {'RMS error (m/s)':>16s}")
    recordings = [pos + np.random.default_rng(seed).uniform(-JITTER, JITTER, pos.shape) for seed in range(seeds)]
    for label, kw in methods(windows):
        peaks, rms = [], []
        for noisy in recordings:
            demo = Demonstration(noisy, dt=1 / RATE, **kw)
            peaks.append(peak(demo))
            rms.append(float(np.sqrt(np.mean(np.sum((demo.velocities - vel) ** 2, axis=1)))))
        p = np.array(peaks)
        if "window" in demo.meta and "window" not in kw:
            label = f"{label} ({demo.meta['window']})"
        print(f"{label:34s} {p.mean():10.3f} (max {p.max():.3f}) {p.mean() / true_peak:12.2f} "
              f"{SPEED_FACTOR * p.mean():18.3f} {np.mean(rms):16.4f}")
    p = np.array([datasets.bound_speeds(Demonstration(noisy, dt=1 / RATE)).max() for noisy in recordings])
    print(f"{'the fit default (bound_speeds)':34s} {p.mean():10.3f} (max {p.max():.3f}) {p.mean() / true_peak:12.2f} "
          f"{SPEED_FACTOR * p.mean():18.3f} {'-':>16s}")
    print(f"(speed bound = speed_factor {SPEED_FACTOR:g} x the peak; true bound {SPEED_FACTOR * true_peak:.3f} m/s)")
    if fit:
        model = PeriodicDS(random_state=0).fit(Demonstration(recordings[0], dt=1 / RATE, name="noisy loop"))
        ratio = model.max_speed_ / (SPEED_FACTOR * true_peak)
        verdict = "within 10 % of the true bound" if abs(ratio - 1) <= 0.1 else "more than 10 % off the true bound"
        print(f"a default PeriodicDS fit on seed 0: max_speed_ {model.max_speed_:.3f} m/s = {ratio:.2f} x the true "
              f"bound ({verdict})")


def dataset_report(windows) -> None:
    root = datasets.data_dir()
    print(f"\nshared datasets ({root}): velocities estimated from the recorded positions against the measured ones")
    print(f"{'dataset':10s} {'rows':>5s} {'dt (s)':>8s} {'measured peak':>14s}   "
          + "   ".join(f"{label.replace('Savitzky-Golay, ', 'SG ')[:22]:>22s}" for label, _ in methods(windows)))
    print(f"{'':10s} {'':5s} {'':8s} {'(m/s)':>14s}   "
          + "   ".join(f"{'rel. RMS  peak/meas.':>22s}" for _ in methods(windows)))
    for name in ["circle", "rectangle", "star", "unregular", "tra3d_1", "tra3d_2",
                 "Z_shape", "J_shape", "U_shape", "T_shape"]:
        raw = datasets.load(name, drop_approach=None, subsample=1, xy_only=False)
        measured = raw.velocities
        mpeak = float(np.linalg.norm(measured, axis=1).max())
        scale = float(np.sqrt(np.mean(np.sum(measured ** 2, axis=1))))
        cells = []
        for _, kw in methods(windows):
            est = Demonstration(raw.positions, dt=raw.dt, times=raw.times, **kw)
            err = float(np.sqrt(np.mean(np.sum((est.velocities - measured) ** 2, axis=1)))) / scale
            cells.append(f"{err:9.3f}  {peak(est) / mpeak:10.3f}")
        print(f"{name:10s} {raw.n_points:5d} {raw.dt:8.4f} {mpeak:14.3f}   " + "   ".join(f"{c:>22s}" for c in cells))
    probe = synthetic_loop()[1]
    used = {dt: Demonstration(probe, dt=dt, velocity="savgol").meta["window"] for dt in (0.02, 0.0076)}
    print("(default Savitzky-Golay window: about 0.15 s, at least 7 samples: "
          + ", ".join(f"{w} at dt {dt:g} s" for dt, w in used.items()) + ")")
    print("\nposition-only recordings (drawing units per second; no measured velocity to compare with)")
    for name in ["RShape", "SShape", "OShape", "IShape", "star2"]:
        raw = datasets.load(name, drop_approach=False)
        cells = [f"{peak(Demonstration(raw.positions, dt=raw.dt, **kw)):.3f}" for _, kw in methods(windows)]
        print(f"{name:10s} {raw.n_points:5d} {raw.dt:8.4f}  peaks: " + ", ".join(cells))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="noise seeds of the synthetic loop")
    ap.add_argument("--windows", type=int, nargs="*", default=[7, 21], help="extra Savitzky-Golay windows (samples)")
    ap.add_argument("--datasets", action="store_true", help="also measure on the shared datasets")
    ap.add_argument("--no-fit", action="store_true", help="skip the one default fit (about one training)")
    args = ap.parse_args(argv)
    synthetic_report(args.seeds, args.windows, fit=not args.no_fit)
    if args.datasets:
        dataset_report(args.windows)


if __name__ == "__main__":
    main()
