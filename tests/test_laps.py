"""Laps of a demonstration and the medoid lap (``PeriodicDS(laps=...)``)."""

import numpy as np
import pytest

from periodic_ds import Demonstration, PeriodicDS
from periodic_ds.datasets import DemonstrationError, medoid_lap, split_laps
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
    assert [(s.start, s.stop) for s in split_laps(x, period=100)] == [(0, 100), (100, 200)]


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
    assert m._demo_period() == pytest.approx((N * uneven.dt, True))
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
    assert m2._demo_period() == m._demo_period()


def test_consistent_anchor_cuts_where_the_laps_meet(uneven):
    x = uneven.positions[N // 2:]  # the recording now starts where the laps are farthest apart
    default = split_laps(x, period=N)
    assert default[0].start == 0
    cut = split_laps(x, period=N, anchor="consistent")
    assert cut[0].start == N // 2  # angle 0, where the laps coincide
    for s in cut:
        assert np.linalg.norm(x[s.stop - 1] - x[s.start]) < np.linalg.norm(x[s.start + 1] - x[s.start]) * 1.5
    assert np.linalg.norm(x[default[0].stop - 1] - x[0]) > 0.05  # a lap cut at angle π ends beside its start


@pytest.mark.parametrize("anchor", ["best", -1, 10**6, 1.5])
def test_bad_anchor(uneven, anchor):
    with pytest.raises(DemonstrationError, match="anchor"):
        split_laps(uneven.positions, period=N, anchor=anchor)
