"""Accuracy, timing and convergence measures on cases with known answers.

All cases are analytic and small (a few hundred samples), so the module runs
in well under a second or two.
"""

import numpy as np
import pytest

from periodic_ds.metrics import (
    basin_coverage,
    bounding_box_diagonal,
    dtw,
    estimate_loop_period,
    frechet,
    hausdorff,
    mean_curve_distance,
    min_speed,
    period_error,
    period_slice,
    rmse,
    stall_limit,
    swept_error_area,
    tail,
    time_to_converge,
)


def _circle(n=400, r=1.0, phase=0.0, loops=1.0, closed=True):
    """``n`` samples per loop, counter-clockwise; ``closed`` repeats the first sample at the end."""
    k = int(round(n * loops)) + (1 if closed else 0)
    a = phase + 2 * np.pi * np.arange(k) / n
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


# ---------------------------------------------------------------- concentric circles r = 1 and 1.2


def test_concentric_circles_all_distances_are_the_radial_gap():
    inner, outer = _circle(400, 1.0), _circle(400, 1.2)
    # exact for samples at equal angles: every pair is 0.2 apart
    assert rmse(outer, inner) == pytest.approx(0.2, abs=1e-12)
    assert frechet(outer, inner) == pytest.approx(0.2, abs=1e-12)
    assert dtw(outer, inner) == pytest.approx(0.2, abs=1e-12)  # mean over the (diagonal) path
    assert dtw(outer, inner, normalize=None) == pytest.approx(0.2 * len(inner), abs=1e-9)  # raw sum
    # polyline distances: chords of a 400-gon sag by r(1 − cos(π/400)) ≤ 4e-5, so 1e-4
    assert hausdorff(outer, inner) == pytest.approx(0.2, abs=1e-4)
    assert mean_curve_distance(outer, inner) == pytest.approx(0.2, abs=1e-4)
    assert hausdorff(inner, outer) == hausdorff(outer, inner)  # symmetric


def test_swept_error_area_of_concentric_circles_is_the_annulus():
    inner, outer = _circle(2000, 1.0), _circle(2000, 1.2)
    annulus = np.pi * (1.2**2 - 1.0)
    # sum of 2000 trapezoids: relative error ~ (2π/2000)²/6 ≈ 2e-6; allow 1e-4 relative
    assert swept_error_area(outer, inner) == pytest.approx(annulus, rel=1e-4)
    assert swept_error_area(inner, outer) == pytest.approx(annulus, rel=1e-4)
    # 3-D: the same circles in the plane z = 0.7 give the same area (triangulated quads)
    z = np.full((len(inner), 1), 0.7)
    assert swept_error_area(np.hstack([outer, z]), np.hstack([inner, z])) == pytest.approx(annulus, rel=1e-4)
    with pytest.raises(ValueError):
        swept_error_area(np.zeros((5, 4)), np.zeros((5, 4)))


def test_swept_error_area_crossed_quadrilaterals_add_both_triangles():
    demo = np.array([[0.0, 0.0], [1.0, 0.0]])
    # reproduced segment crosses the demonstrated one at (0.5, 0): two triangles of area 1/4
    assert swept_error_area(np.array([[0.0, 1.0], [1.0, -1.0]]), demo) == pytest.approx(0.5, abs=1e-12)
    # the connecting segments cross at (0.5, 0.5): again 1/4 + 1/4 (the signed shoelace would give 0)
    assert swept_error_area(np.array([[1.0, 1.0], [0.0, 1.0]]), demo) == pytest.approx(0.5, abs=1e-12)
    # a plain unit square
    assert swept_error_area(np.array([[0.0, 1.0], [1.0, 1.0]]), demo) == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------- shifted copies


def test_shifted_copy():
    demo = _circle(300)
    shift = np.array([0.3, -0.4])  # length 0.5
    rep = demo + shift
    assert rmse(rep, demo) == pytest.approx(0.5, abs=1e-12)  # every pair is exactly the shift apart
    assert frechet(rep, demo) == pytest.approx(0.5, abs=1e-12)  # the in-step coupling is optimal here
    assert hausdorff(rep, demo) <= 0.5 + 1e-12
    assert hausdorff(rep, demo) > 0.4  # a shift of 0.5 moves the circle's far side 0.5 away
    assert swept_error_area(rep, demo) > 0


def test_time_shifted_copy_is_far_in_time_but_on_the_same_curve():
    dt, period = 0.01, 2.0  # 200 samples per loop
    t = np.arange(0, 3 * period + dt / 2, dt)
    demo = np.column_stack([np.cos(np.pi * t), np.sin(np.pi * t)])
    rep = np.column_stack([np.cos(np.pi * t + np.pi / 2), np.sin(np.pi * t + np.pi / 2)])  # a quarter period ahead
    # time-aligned: every pair is the chord of a quarter turn, √2 apart (exact)
    assert rmse(rep, demo) == pytest.approx(np.sqrt(2), abs=1e-12)
    # phase-free: the same set of samples, so 0 up to rounding
    assert hausdorff(rep, demo) < 1e-9
    assert mean_curve_distance(rep, demo) < 1e-9
    one_rep, one_demo = period_slice(rep, dt, period), period_slice(demo, dt, period, start=0.0)
    assert one_rep.shape == one_demo.shape == (201, 2)
    # Fréchet sees the starts: without alignment it is at least |r_0 − d_0| = √2 (here exactly)
    assert frechet(one_rep, one_demo) == pytest.approx(np.sqrt(2), abs=1e-9)
    # with the cyclic alignment the loop is re-started at the matching sample: 0 up to rounding
    assert frechet(one_rep, one_demo, cyclic=True) < 1e-9
    assert dtw(one_rep, one_demo, cyclic=True) < 1e-9
    # DTW warps the offset away except at the ends, where a quarter turn of one curve must be
    # matched to the other's end point: mean matched distance ≈ 2·(n/4)·0.746 / (1.25 n) ≈ 0.30
    # (0.746 = mean chord over a quarter turn; path length ≈ 1.25 n); computed 0.303; ±0.05
    d = dtw(one_rep, one_demo)
    assert 0.25 < d < 0.35
    assert d < 0.25 * rmse(one_rep, one_demo)


def test_rmse_truncates_and_batches():
    demo = _circle(100)
    batch = np.stack([demo + [0.1, 0.0], demo + [0.0, 0.3], demo])  # (3, 101, 2)
    long = np.concatenate([batch, np.full((3, 50, 2), 99.0)], axis=1)  # extra samples are ignored
    np.testing.assert_allclose(rmse(long, demo), [0.1, 0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(rmse(batch[None], demo), [[0.1, 0.3, 0.0]], atol=1e-12)
    np.testing.assert_allclose(swept_error_area(batch, demo)[2], 0.0, atol=1e-12)
    assert isinstance(rmse(demo, demo), float)


# ---------------------------------------------------------------- periods


def test_period_of_a_sampled_circle():
    dt, period = 0.01, 1.237  # 123.7 samples: not a whole number
    t = np.arange(0, 5 * period, dt)
    traj = np.column_stack([np.cos(2 * np.pi * t / period), 0.5 * np.sin(2 * np.pi * t / period)])
    est = estimate_loop_period(traj, dt)
    assert abs(est - period) < 0.1 * dt  # sub-sample (parabolic) refinement: within 0.1 step
    # a reproduction 10 % slower than the demonstration, sampled at a different rate
    t2 = np.arange(0, 5 * period, 0.02)
    slow = np.column_stack([np.cos(2 * np.pi * t2 / (1.1 * period)), 0.5 * np.sin(2 * np.pi * t2 / (1.1 * period))])
    assert period_error(slow, traj, 0.02, dt) == pytest.approx(0.1, abs=0.01)
    assert period_error(slow, traj, 0.02, dt, signed=True) > 0
    assert np.isnan(estimate_loop_period(np.zeros((50, 2)) + np.arange(50)[:, None], dt))  # no repeat


def test_period_slice():
    traj = np.arange(20.0)[:, None] * np.ones((1, 2))
    np.testing.assert_array_equal(period_slice(traj, 0.5, 2.0)[:, 0], [15, 16, 17, 18, 19])  # last period
    np.testing.assert_array_equal(period_slice(traj, 0.5, 2.0, start=1.0)[:, 0], [2, 3, 4, 5, 6])
    assert period_slice(np.stack([traj, traj]), 0.5, 2.0).shape == (2, 5, 2)
    with pytest.raises(ValueError):
        period_slice(traj, 0.5, 20.0)


# ---------------------------------------------------------------- convergence


def _spiral(r0, t):
    """Exact solution of r' = r (1 − r²), θ' = 1 from radius r0 at angle 0."""
    r = 1.0 / np.sqrt(1.0 + (1.0 / r0**2 - 1.0) * np.exp(-2 * t))
    return np.column_stack([r * np.cos(t), r * np.sin(t)])


def _analytic_entry_time(r0, tol):
    """Time at which |r − 1| = tol for the spiral from r0."""
    target = 1.0 + tol if r0 > 1 else 1.0 - tol
    return -0.5 * np.log((1.0 / target**2 - 1.0) / (1.0 / r0**2 - 1.0))


def test_time_to_converge_on_spirals():
    dt, tol = 0.01, 0.05
    t = np.arange(0, 8.0, dt)
    demo = _circle(2000)
    paths = np.stack([_spiral(2.0, t), _spiral(0.3, t), np.zeros((len(t), 2))])  # the last never moves
    got = time_to_converge(paths, demo, dt, tol)
    assert got.shape == (3,)
    for k, r0 in enumerate([2.0, 0.3]):
        exact = _analytic_entry_time(r0, tol)
        # the answer is a sample time, at most one step after the exact one; 1e-3 s covers the
        # chord sag of the 2000-gon (≤ 5e-6) divided by the radial speed there (≥ 0.05)
        assert exact - 1e-3 <= got[k] <= exact + dt + 1e-3
    assert got[2] == np.inf
    assert time_to_converge(demo, demo, dt, tol) == 0.0


class _CircleModel:
    """Limit cycle on the unit circle: r' = r (1 − r²), θ' = 1, integrated by explicit Euler."""

    def rollout(self, x0, t_max=20.0, dt=0.02):
        x = np.atleast_2d(np.asarray(x0, float))
        steps = int(round(t_max / dt))
        out = np.empty((len(x), steps + 1, 2))
        out[:, 0] = x
        for s in range(steps):  # a Python loop over time steps, vectorised over starts
            r2 = (x**2).sum(-1, keepdims=True)
            v = np.column_stack([-x[:, 1], x[:, 0]]) + x * (1 - r2)
            x = x + dt * v
            out[:, s + 1] = x
        return out


def test_basin_coverage_of_a_limit_cycle():
    demo = _circle(400)
    res = basin_coverage(_CircleModel(), demo, n=15, t_max=20.0, dt=0.02)
    starts, ok = res["starts"], res["ok"]
    assert starts.shape == (225, 2) and ok.shape == (225,) and ok.dtype == bool
    # box [-1, 1]² enlarged by 0.25 × 2 on each side
    np.testing.assert_allclose(starts.min(0), [-1.5, -1.5])
    np.testing.assert_allclose(starts.max(0), [1.5, 1.5])
    # n = 15 is odd, so the grid holds the centre (0, 0), an equilibrium: exactly that start fails;
    # every other start settles on the circle (Euler biases the radius by ~dt/4 = 0.005 < tol ≈ 0.057)
    centre = np.flatnonzero(np.all(starts == 0.0, axis=1))
    assert centre.size == 1
    assert not ok[centre[0]]
    assert ok.sum() == 224
    assert res["coverage"] == pytest.approx(224 / 225, abs=1e-12)
    assert res["tol"] == pytest.approx(0.02 * bounding_box_diagonal(demo))
    # an even grid misses the centre: full coverage
    assert basin_coverage(_CircleModel(), demo, n=4, t_max=20.0, dt=0.02)["coverage"] == 1.0


def test_existing_helpers_unchanged():
    traj = np.zeros((2, 10, 2))
    assert tail(traj, 0.5).shape == (2, 5, 2)
    line = np.column_stack([np.arange(11.0), np.zeros(11)])
    np.testing.assert_allclose(min_speed(line, 0.5), 2.0)


# ---------------------------------------------------------------- rollouts of the checks


def test_rollout_horizon_is_several_periods_but_at_least_the_minimum():
    from periodic_ds.metrics import rollout_horizon

    assert rollout_horizon(1.0) == 10.0  # 4 periods = 4 s < 10 s
    assert rollout_horizon(3.0) == 12.0  # 4 periods = 12 s
    assert rollout_horizon(3.0, periods=2.0) == 10.0
    assert rollout_horizon(2.0, periods=3.5, minimum=0.0) == 7.0
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="period"):
            rollout_horizon(bad)


def test_check_dt_is_a_hundredth_of_the_period_at_most_0_02():
    from periodic_ds.metrics import check_dt

    assert check_dt(1.0) == 0.01
    assert check_dt(0.5) == 0.005
    assert check_dt(2.0) == 0.02
    assert check_dt(30.0) == 0.02
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="period"):
            check_dt(bad)


def test_estimate_loop_period_is_the_datasets_estimator():
    from periodic_ds import datasets

    assert estimate_loop_period is datasets.estimate_period_seconds


def test_rmse_and_sea_in_the_papers_conventions():
    from periodic_ds.metrics import rmse, swept_error_area

    d = np.array([[0.0, 0.0], [1.0, 0.0]])
    r = np.array([[0.0, 1.0], [1.0, -1.0]])  # the rungs cross: two triangles of area 1/4 each, opposite lobes
    assert rmse(r, d) == pytest.approx(1.0) and rmse(r, d, per_coordinate=True) == pytest.approx(np.sqrt(0.5))
    assert swept_error_area(r, d) == pytest.approx(0.5)
    assert swept_error_area(r, d, split_crossed=False) == pytest.approx(0.0, abs=1e-15)  # the lobes cancel


def test_periodic_floor_is_the_lap_to_lap_variation():
    """Laps alternately shifted by ±δ in both coordinates: the mean lap is the unshifted one and the floor
    is exactly ``δ√2`` (the shift's frequency, half the lap rate, is orthogonal to the lap harmonics over
    whole pairs of laps); a strictly periodic signal has floor 0 up to rounding."""
    from periodic_ds.metrics import periodic_floor

    dt, per_lap, laps, delta = 0.02, 100, 4, 0.03
    t = np.arange(per_lap * laps) * dt
    T = per_lap * dt
    w = 2 * np.pi * t / T
    clean = np.stack([np.cos(w) + 0.3 * np.cos(3 * w), np.sin(w) - 0.2 * np.sin(2 * w)], 1)
    exact = periodic_floor(clean, dt, period=T, n_harmonics=5)
    assert exact["rmse"] < 1e-12 and exact["period"] == pytest.approx(T, rel=1e-12)
    shift = delta * np.where((np.arange(len(t)) // per_lap) % 2 == 0, 1.0, -1.0)
    floor = periodic_floor(clean + shift[:, None], dt, period=T, n_harmonics=5)
    assert floor["rmse"] == pytest.approx(delta * np.sqrt(2), rel=1e-9)
    assert floor["rmse_paper"] == pytest.approx(delta, rel=1e-9)
    np.testing.assert_allclose(floor["replay"], clean, rtol=0, atol=1e-9)


def test_periodic_floor_needs_a_period():
    from periodic_ds.metrics import periodic_floor

    line = np.stack([np.linspace(0, 1, 200), np.zeros(200)], 1)
    with pytest.raises(ValueError, match="no period"):
        periodic_floor(line, 0.02)


def _circle_with_slow_stretch(slow, n_fast=900, n_slow=300, dt=0.01):
    """A unit circle at speed 1, with one stretch of ``n_slow`` samples at speed ``slow``."""
    speed = np.r_[np.ones(n_fast // 2), np.full(n_slow, slow), np.ones(n_fast - n_fast // 2)]
    theta = np.concatenate([[0.0], np.cumsum(speed[:-1]) * dt])
    return np.c_[np.cos(theta), np.sin(theta)], dt


@pytest.mark.parametrize("slow, expected", [(1.0, 0.3), (0.4, 0.2), (0.3, 0.15), (0.02, 0.075)])
def test_stall_limit_follows_the_demonstrations_slowest_stretch(slow, expected):
    """Limit ``min(0.3, max(own / 2, 0.075))``, ``own`` the slowest windowed speed over the median (1).

    The window (1 s = 100 samples) fits inside the slow stretch (300 samples),
    so the demonstration's own slowest stretch is ``slow`` up to the chord
    of a 0.01 rad step (relative 4e-6).
    """
    x, dt = _circle_with_slow_stretch(slow)
    limit, own = stall_limit(x, dt, window_s=1.0)
    assert own == pytest.approx(slow, rel=1e-4)
    assert limit == pytest.approx(expected, rel=1e-4)


def test_phase_aligned_finds_the_constant_offset_of_a_periodic_replay():
    """A replay on the demonstrated circle but ``k0`` samples ahead: time-aligned it is a chord away everywhere,
    phase-aligned it is exact at the shift ``per_lap − k0`` (the replay has gone round once more by then)."""
    from periodic_ds.metrics import phase_aligned, rmse

    per_lap, k0 = 100, 23
    w = 2 * np.pi * np.arange(4 * per_lap) / per_lap
    demo = np.stack([np.cos(w), np.sin(w)], 1)[:300]
    ahead = np.stack([np.cos(w + 2 * np.pi * k0 / per_lap), np.sin(w + 2 * np.pi * k0 / per_lap)], 1)
    assert rmse(ahead, demo) == pytest.approx(2 * np.sin(np.pi * k0 / per_lap), rel=1e-12)
    out = phase_aligned(ahead, demo, max_shift=per_lap)
    assert out["shift"] == per_lap - k0 and out["rmse"] < 1e-12 and out["sea"] < 1e-12
    same = phase_aligned(demo, demo, max_shift=0)
    assert same["shift"] == 0 and same["rmse"] == 0.0
    with pytest.raises(ValueError, match="at least"):
        phase_aligned(demo[:310], demo, max_shift=per_lap)
