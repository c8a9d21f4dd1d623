"""The common evaluation harness, on an analytic limit cycle with known answers."""

import numpy as np
import pytest

from periodic_ds.evaluation import CORE_LIMITS, describe, evaluate


class _Circle:
    """Exact flow of r' = r (1 − r²), θ' = ω (closed form, no integration error)."""

    omega = 2 * np.pi / 4.0  # period 4 s

    def rollout(self, x0, t_max=20.0, dt=0.02):
        x = np.atleast_2d(np.asarray(x0, float))
        t = np.arange(int(round(t_max / dt)) + 1) * dt
        r0 = np.linalg.norm(x, axis=1, keepdims=True)
        th0 = np.arctan2(x[:, 1], x[:, 0])[:, None]
        r = np.where(r0 > 0, 1 / np.sqrt(1 + (1 / np.maximum(r0, 1e-300) ** 2 - 1) * np.exp(-2 * t)), 0.0)
        th = th0 + self.omega * t
        out = np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)
        return out[0] if np.ndim(x0) == 1 else out


def test_perfect_reproduction_scores_zero():
    dt = 0.02
    t = np.arange(600) * dt
    demo = np.column_stack([np.cos(_Circle.omega * t), np.sin(_Circle.omega * t)])
    res = evaluate(_Circle(), demo, dt, basin_n=4, return_aligned=True)
    assert res["rmse"] < 1e-9 and res["sea"] < 1e-9
    assert res["loop_mean_rel"] < 1e-4 and res["loop_coverage_worst_rel"] < 1e-3
    assert res["frechet"] < 1e-2 and res["dtw"] < 1e-2  # one period, cyclically aligned
    assert res["period_error"] < 0.01
    assert res["time_to_converge"] == 0.0
    assert res["basin_coverage"] == 1.0  # the 4x4 grid misses the centre
    assert res["aligned"].shape == demo.shape


def test_slower_demonstration_shows_in_time_aligned_measures_only():
    dt = 0.02
    t = np.arange(600) * dt
    w = 0.8 * _Circle.omega  # the demonstration is 25% slower than the model
    demo = np.column_stack([np.cos(w * t), np.sin(w * t)])
    res = evaluate(_Circle(), demo, dt, basin_n=0)
    assert res["rmse"] > 0.3  # drifts out of phase
    assert res["loop_mean_rel"] < 1e-4  # but the loop is the same
    assert abs(res["period_error"] - 0.2) < 0.02  # 4 s vs 5 s
    assert "basin_coverage" not in res


def test_describe_gives_units_definitions_and_verdicts():
    result = {"rmse": 0.5, "sea": 2.0, "loop_mean_rel": 0.01, "loop_worst_rel": 0.07, "basin_coverage": 0.95,
              "period_demo": 4.0, "loop_mean": 123.0}
    rows = {r["measure"]: r for r in describe(result, units="m")}
    assert "loop_mean" not in rows  # raw distances: their relative forms are listed
    assert rows["rmse"]["unit"] == "m" and rows["sea"]["unit"] == "m²" and rows["period_demo"]["unit"] == "s"
    assert rows["loop_mean_rel"]["unit"] == "%" and rows["loop_mean_rel"]["value"] == 1.0
    assert rows["loop_mean_rel"]["verdict"].startswith("pass")  # 1 % ≤ 2 %
    assert rows["loop_worst_rel"]["verdict"].startswith("fail")  # 7 % > 6 %
    assert rows["basin_coverage"]["verdict"].startswith("pass")  # 95 % ≥ 90 %
    assert rows["rmse"]["verdict"] == ""  # no core limit on the time-aligned measures
    assert all(r["definition"] for r in rows.values())
    assert CORE_LIMITS["loop_worst_rel"] == 0.06


def test_a_late_start_costs_time_aligned_accuracy_but_not_phase_aligned():
    """The demonstration stays 0.4 rad behind the model's phase after its first second: time-aligned the model is
    a chord of 0.4 rad off from then on; phase-aligned (the replay read 0.4 rad later in its next lap, a shift of
    T − 0.4/ω: shifts only go forward in time) only that first second is off."""
    dt = 0.02
    t = np.arange(600) * dt
    phase = _Circle.omega * t - 0.4 * np.clip(t, 0.0, 1.0)  # slows down during the first second
    demo = np.column_stack([np.cos(phase), np.sin(phase)])
    res = evaluate(_Circle(), demo, dt, basin_n=0)
    chord = 2 * np.sin(0.2 * np.clip(t, 0.0, 1.0))  # the exact flow's distance to the demonstration
    assert res["rmse"] == pytest.approx(np.sqrt(np.mean(chord**2)), rel=1e-9)
    # a whole number of samples: within ω dt / 2 = 0.016 rad after the first second, up to 0.41 rad during it
    assert res["rmse_phase"] < 0.25 * res["rmse"]
    assert res["phase_shift"] == pytest.approx(4.0 - 0.4 / _Circle.omega, abs=dt)
    assert "rmse_sync" not in res  # no demonstration clock: no synchronised replay
