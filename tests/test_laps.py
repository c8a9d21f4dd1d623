"""Laps of a demonstration and the medoid lap (``PeriodicDS(laps=...)``)."""

import numpy as np
import pytest

from periodic_ds import Demonstration, PeriodicDS
from periodic_ds.datasets import DemonstrationError, demonstration_period, medoid_lap, split_laps
from periodic_ds.geometry import point_to_curve_distance

N = 90  # samples per lap


def _circle_laps(heights, radius=None, n=N, extra=0):
    """Consecutive laps of a unit circle, lap k at height heights[k] (a step between laps)."""
    radius = np.ones(len(heights)) if radius is None else np.asarray(radius, float)
    t = np.arange(n) / n * 2 * np.pi
    laps = [np.column_stack([r * np.cos(t), r * np.sin(t), np.full(n, h)]) for h, r in zip(heights, radius)]
    x = np.vstack(laps + [laps[-1][:extra]])
    return x


def test_split_laps_whole_periods():
    x = _circle_laps([0.0, 0.0, 0.0], extra=30)[:, :2]
    laps = split_laps(x)
    assert [(s.start, s.stop) for s in laps] == [(0, N), (N, 2 * N), (2 * N, 3 * N)]  # the partial lap is left out
    # a rough period is enough: the cuts are the returns to the first sample
    assert split_laps(x, period=100) == laps


def test_split_laps_follow_laps_of_different_durations():
    """Laps of 80, 100 and 90 samples: every lap closes, which multiples of one period would not."""
    laps = [np.column_stack([np.cos(t), np.sin(t)]) for t in
            (np.arange(m) / m * 2 * np.pi for m in (80, 100, 90))]
    x = np.vstack(laps + [laps[0][:10]])
    cut = split_laps(x, period=90)
    assert [(s.start, s.stop) for s in cut] == [(0, 80), (80, 180), (180, 270)]
    for s in cut:  # the last sample of each lap is one step from its first
        step = np.linalg.norm(np.diff(x[s], axis=0), axis=1).max()
        assert np.linalg.norm(x[s.stop - 1] - x[s.start]) <= 1.01 * step


def test_split_laps_stop_where_the_trajectory_drifts_away():
    t = np.arange(400) / 100 * 2 * np.pi
    x = np.column_stack([np.cos(t), np.sin(t)])
    x[250:, 0] += np.linspace(0, 3, 150)  # drifts off during the third lap
    assert [(s.start, s.stop) for s in split_laps(x, period=100, anchor=0)] == [(0, 100), (100, 200)]


def test_split_laps_without_repeat_is_empty():
    assert split_laps(np.column_stack([np.linspace(0, 1, 50), np.zeros(50)])) == []


@pytest.mark.parametrize("period", [0, 1, 2.5, True])
def test_split_laps_bad_period(period):
    with pytest.raises(DemonstrationError, match="period"):
        split_laps(np.zeros((30, 2)), period=period)


def test_medoid_of_laps_at_three_heights():
    """Identical curves shifted by h: the lap-to-lap distance is |h_i - h_j| exactly."""
    h = np.array([0.0, 0.01, 0.05])
    x = _circle_laps(h)
    index, cost = medoid_lap([x[s] for s in split_laps(x[:, :2], period=N)])
    expected = np.array([np.mean([abs(a - b) for b in h if b != a]) for a in h])  # 0.03, 0.025, 0.045
    np.testing.assert_allclose(cost, expected, atol=1e-12)
    assert index == 1


def test_medoid_single_lap_and_errors():
    x = _circle_laps([0.0])
    index, cost = medoid_lap([x])
    assert index == 0 and cost.tolist() == [0.0]
    with pytest.raises(DemonstrationError, match="at least one"):
        medoid_lap([])
    with pytest.raises(DemonstrationError, match="dimensions"):
        medoid_lap([x, x[:, :2]])


def test_demonstration_laps_keep_times_and_names():
    demo = Demonstration(_circle_laps([0.0, 0.0], extra=10), dt=0.05, name="c")
    laps = demo.laps()
    assert [len(lap) for lap in laps] == [N, N]
    assert laps[1].name == "c[lap 1]"
    np.testing.assert_allclose(laps[1].times, demo.times[N:2 * N])
    np.testing.assert_allclose(laps[1].velocities, demo.velocities[N:2 * N])


@pytest.fixture(scope="module")
def uneven():
    """Three laps of a circle that meet at angle 0 and part elsewhere: heights up to 0, 0.03 and 0.12,
    radii up to 1, 1.02 and 1.06 (``· sin²(θ/2)``, so the recording is continuous), then a partial lap."""
    t = np.arange(N) / N * 2 * np.pi
    bump = np.sin(t / 2) ** 2
    laps = [np.column_stack([(1 + dr * bump) * np.cos(t), (1 + dr * bump) * np.sin(t), h * bump])
            for h, dr in [(0.0, 0.0), (0.03, 0.02), (0.12, 0.06)]]
    return Demonstration(np.vstack(laps + [laps[-1][:20]]), dt=0.05, name="uneven")


def _fit(demo, laps):
    return PeriodicDS(epochs=300, n_init=1, random_state=0, gp_max_points=150, laps=laps).fit(demo)


def test_auto_learns_the_medoid_lap_of_3d_data(uneven):
    m = _fit(uneven, "auto")
    assert m.laps_["mode"] == "medoid" and m.laps_["n_laps"] == 3
    assert (m.laps_["start"], m.laps_["stop"]) == (N, 2 * N)
    np.testing.assert_array_equal(m.demonstrations_[0], uneven.positions[N:2 * N])
    # the settled loop is the medoid lap, in all three coordinates
    lap = uneven.positions[N:2 * N]
    path = m.rollout(uneven.positions[0] + [0.3, 0.0, 0.05], t_max=40.0, dt=0.02)
    d = point_to_curve_distance(path[-400:], np.vstack([lap, lap[:1]]))
    assert d.mean() < 0.01 and d.max() < 0.03


def test_all_laps_settle_between_them(uneven):
    """With every lap (the paper's use of the data) the reference height is neither lap's."""
    m = _fit(uneven, "all")
    assert m.laps_ == {"mode": "all", "n_laps": 3}
    path = m.rollout(uneven.positions[0], t_max=40.0, dt=0.02)
    lap = uneven.positions[N:2 * N]
    assert point_to_curve_distance(path[-400:], np.vstack([lap, lap[:1]])).mean() > 0.01


def test_auto_keeps_every_lap_of_planar_data(uneven):
    planar = uneven.select([0, 1])
    assert _fit(planar, "auto").laps_["mode"] == "all"
    assert _fit(planar, "medoid").laps_["mode"] == "medoid"


def test_medoid_with_one_lap_uses_everything():
    one = Demonstration(_circle_laps([0.0]), dt=0.05)
    m = _fit(one, "medoid")
    assert m.laps_["mode"] == "all" and len(m.demonstrations_[0]) == N


@pytest.mark.parametrize("laps", ["median", None, 2])
def test_bad_laps(uneven, laps):
    with pytest.raises(ValueError, match="laps"):
        PeriodicDS(epochs=2, n_init=1, laps=laps).fit(uneven)


def test_laps_record_survives_save_and_load(uneven, tmp_path):
    m = _fit(uneven, "auto")
    m2 = PeriodicDS.load(m.save(tmp_path / "m.safetensors"))
    assert m2.laps_ == m.laps_


def test_demonstration_period_of_the_medoid_lap(uneven):
    """The medoid lap (samples N..2N, one whole lap: too short to estimate a repeat in) lasts N·dt."""
    lap = uneven.positions[N:2 * N]
    assert demonstration_period([lap], uneven.dt, lap=(N, 2 * N)) == pytest.approx((N * uneven.dt, True))
    # the whole recording repeats every N samples: the same period, measured
    assert demonstration_period([uneven.positions], uneven.dt) == pytest.approx((N * uneven.dt, True))


def test_consistent_anchor_cuts_where_the_laps_meet(uneven):
    x = uneven.positions[N // 2:]  # the recording now starts where the laps are farthest apart
    at_start = split_laps(x, period=N, anchor=0)
    assert at_start[0].start == 0
    cut = split_laps(x, period=N, anchor="consistent")
    assert split_laps(x, period=N) == cut  # the default
    assert cut[0].start == N // 2  # angle 0, where the laps coincide
    for s in cut:
        assert np.linalg.norm(x[s.stop - 1] - x[s.start]) < np.linalg.norm(x[s.start + 1] - x[s.start]) * 1.5
    assert np.linalg.norm(x[at_start[0].stop - 1] - x[0]) > 0.05  # a lap cut at angle π ends beside its start


def test_demonstration_laps_cut_where_the_fit_cuts(uneven):
    """Demonstration.laps() defaults to the fit's cut (anchor="consistent"); the anchor stays selectable."""
    demo = Demonstration(uneven.positions[N // 2:], dt=uneven.dt, name="u")  # starts at angle π
    laps = demo.laps(period=N)
    starts = [int(round(lap.times[0] / demo.dt)) for lap in laps]
    assert starts == [s.start for s in split_laps(demo.positions, period=N, anchor="consistent")]
    assert starts[0] == N // 2  # angle 0, where the three laps meet
    first = np.array([lap.positions[0] for lap in laps])
    assert np.allclose(first, [1.0, 0.0, 0.0], atol=1e-12)  # every lap starts at the same phase
    # consecutive laps tile the recording: each starts where the previous one ended
    for a, b in zip(laps[:-1], laps[1:]):
        assert b.times[0] == pytest.approx(a.times[-1] + demo.dt)
    assert sum(len(lap) for lap in laps) == len(laps) * N
    assert sum(lap.duration + demo.dt for lap in laps) == pytest.approx(len(laps) * N * demo.dt)
    other = demo.laps(period=N, anchor=0)
    assert other[0].times[0] == 0.0 and np.allclose(other[0].positions[0], demo.positions[0])


@pytest.mark.parametrize("anchor", ["best", -1, 10**6, 1.5])
def test_bad_anchor(uneven, anchor):
    with pytest.raises(DemonstrationError, match="anchor"):
        split_laps(uneven.positions, period=N, anchor=anchor)


def test_medoid_of_many_laps_compares_each_with_an_even_subset():
    """Past ``max_others`` laps each lap's cost is its mean distance to that many laps spread evenly through the
    recording (all pairs of 5000 laps take hours); below it, all the others as before."""
    from periodic_ds.geometry import point_to_curve_distance

    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    rng = np.random.default_rng(0)
    laps = [np.c_[np.cos(t), np.sin(t)] * (1 + 0.05 * rng.normal()) for _ in range(60)]
    k, cost = medoid_lap(laps, max_others=10)
    others = np.unique(np.linspace(0, 59, 10).round().astype(int))
    i = int(np.setdiff1d(np.arange(60), others)[3])  # not one of the others
    expected = np.mean([point_to_curve_distance(laps[i], laps[j]).mean() for j in others])
    assert cost[i] == pytest.approx(expected, rel=1e-12) and k == int(np.argmin(cost))
    full_k, full = medoid_lap(laps[:12])  # 12 laps: every pair
    brute = [np.mean([point_to_curve_distance(a, b).mean() for b in laps[:12] if b is not a]) for a in laps[:12]]
    np.testing.assert_allclose(full, brute, rtol=1e-12)
