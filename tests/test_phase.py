"""The phase law (docs/design.md, section 2.9): its pieces against closed forms, and the fitted law on a loop
with a known, uneven speed profile."""

import warnings

import numpy as np
import pytest
from scipy.integrate import quad

from periodic_ds import Demonstration, PeriodicDS, PeriodicSystem
from periodic_ds.dynamics import (
    PhaseRate,
    arc_at_times,
    fit_phase_rate,
    follow_loop,
    loop_geometry,
    loop_lap_time,
    loop_phase,
    loop_point,
    nearest_on_loop,
    node_speeds,
    resample_loop,
)
from periodic_ds.evaluation import timing_oracle
from periodic_ds.fit._steps import bounded_rate, calibrate_phase
from periodic_ds.metrics import estimate_loop_period
from tolerances import rollout_atol

U = np.finfo(float).eps


def _circle(n=64, r=1.0):
    a = 2 * np.pi * np.arange(n) / n
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


# ----------------------------------------------------------- geometry
def test_resample_loop_is_uniform_in_arc_length():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])  # perimeter 6
    nodes = resample_loop(square, 12)
    np.testing.assert_allclose(loop_geometry(nodes).lengths, 0.5, rtol=0, atol=8 * U)
    np.testing.assert_array_equal(nodes[0], square[0])


def test_nearest_on_loop_against_dense_sampling(rng):
    g = loop_geometry(resample_loop(_circle(7, 1.3) * [1.0, 0.6], 40))
    x = rng.uniform(-2, 2, size=(200, 2))
    j, f, d = nearest_on_loop(g, x)
    # the polygon sampled at 4000 points per segment: the nearest sample is within half a spacing of the truth
    fine = np.linspace(0, 1, 4000, endpoint=False)
    dense = (g.nodes[:, None] + fine[None, :, None] * g.edges[:, None]).reshape(-1, 2)
    brute = np.min(np.linalg.norm(x[:, None] - dense[None], axis=-1), axis=1)
    assert np.all(d <= brute + 1e-12) and np.all(brute - d <= 0.5 * g.lengths.max() / 4000)
    on = g.nodes[j] + f[:, None] * g.edges[j]
    np.testing.assert_allclose(np.linalg.norm(x - on, axis=1), d, rtol=1e-12)


def test_phase_is_normalised_arc_length():
    nodes = _circle(200)
    g = loop_geometry(nodes)
    a = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    x = 1.2 * np.stack([np.cos(a), np.sin(a)], 1)  # outside the unit circle, radially above the nodes' arc
    phi = loop_phase(g, x)
    # on a regular polygon the nearest point of a radial ray lies on the chord it crosses: phase error below
    # half a segment's share of the lap
    err = np.angle(np.exp(1j * (phi - a)))
    assert np.abs(err).max() < np.pi / 200


def test_follow_loop_keeps_to_its_branch():
    """A hairpin: the path along one arm must not jump to the other arm, 0.1 away."""
    t = np.linspace(0, 1, 200)
    upper = np.stack([t * 4, np.full_like(t, 0.05)], 1)
    lower = np.stack([4 - t * 4, np.full_like(t, -0.05)], 1)
    loop = np.vstack([upper, lower])
    g = loop_geometry(resample_loop(loop, 256))
    path = np.stack([np.linspace(0.1, 3.9, 300), np.full(300, 0.0)], 1) + [0.0, 0.004]  # nearer the upper arm
    phi = follow_loop(g, path)
    assert np.all(np.diff(phi) > 0)  # runs forward along the upper arm throughout
    assert phi[-1] - phi[0] < np.pi  # ... which is less than half the lap


# --------------------------------------------------------- phase rate
def _true_rate(kappa=0.7, b=(0.1, 0.0, 0.02), c=(0.0, 0.05, 0.0)):
    return PhaseRate(kappa, np.array(b), np.array(c))


def _t_of_phi(rate, phi):
    k = np.arange(1, len(rate.cos_coef) + 1)
    kp = np.multiply.outer(phi, k)
    return rate.kappa * phi + np.cos(kp) @ rate.cos_coef + np.sin(kp) @ rate.sin_coef


def test_fit_phase_rate_recovers_a_known_profile():
    true = _true_rate()
    phis = [np.linspace(0.3, 0.3 + 6 * np.pi, 900), np.linspace(2.0, 2.0 + 4.5 * np.pi, 500)]
    times = [_t_of_phi(true, p) - _t_of_phi(true, p[0]) + 5.0 * d for d, p in enumerate(phis)]
    got = fit_phase_rate(phis, times, n_harmonics=4, ridge=0.0)
    # exact data: the least-squares solve is exact up to rounding; its error is bounded by
    # cond(A)² · u · |t| with cond(A) < 100 here and |t| < 15 s
    tol = 1e4 * U * 15
    assert abs(got.kappa - true.kappa) < tol
    np.testing.assert_allclose(got.cos_coef, np.r_[true.cos_coef, 0.0], rtol=0, atol=tol)
    np.testing.assert_allclose(got.sin_coef, np.r_[true.sin_coef, 0.0], rtol=0, atol=tol)
    assert got.period == pytest.approx(2 * np.pi * true.kappa, rel=1e-12)


def test_fit_phase_rate_can_hold_the_period():
    true = _true_rate()
    phi = np.linspace(0.3, 0.3 + 6 * np.pi, 900)
    t = _t_of_phi(true, phi) - _t_of_phi(true, phi[0])
    held = fit_phase_rate([phi], [t], n_harmonics=4, ridge=0.0, period=true.period)
    assert held.kappa == true.period / (2 * np.pi)
    np.testing.assert_allclose(held.sin_coef, np.r_[true.sin_coef, 0.0], rtol=0, atol=1e4 * U * 15)
    # a wrong period is kept, and the periodic part absorbs what it can
    assert fit_phase_rate([phi], [t], n_harmonics=4, period=1.1 * true.period).period == 1.1 * true.period
    with pytest.raises(ValueError, match="period"):
        fit_phase_rate([phi], [t], period=-1.0)


def test_phase_rate_is_positive_and_keeps_the_period():
    wild = PhaseRate(1.0, np.array([0.0, 2.0]), np.array([1.5, 0.0]))  # t' dips far below zero
    phi = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    d = wild.derivative(phi)
    raw = wild._raw_derivative(phi)
    assert raw.min() < 0  # the profile needs the clip
    # clipped at min_fraction·κ, scaled by κ / (mean of the clipped profile) to keep the period, and clipped
    # again where the scaling took it below the floor (the floor is the speed bound: it wins over the period)
    floor = wild.min_fraction * wild.kappa
    clipped = np.maximum(raw, floor)
    scaled = clipped * wild.kappa / clipped.mean()
    assert scaled.min() < floor  # this profile needs the second clip
    np.testing.assert_allclose(d, np.maximum(scaled, floor), rtol=1e-3)  # mean on another grid than the normaliser's
    assert d.min() == pytest.approx(floor, rel=1e-9) and np.all(wild.rate(phi) > 0)
    assert wild.kappa <= d.mean() <= wild.kappa + floor  # a lap a little longer than 2πκ, never shorter


def test_fit_phase_rate_rejects_too_little_or_backward_data():
    with pytest.raises(ValueError, match="laps"):
        fit_phase_rate([np.linspace(0, 3, 50)], [np.linspace(0, 1, 50)])
    with pytest.raises(ValueError, match="direction"):
        fit_phase_rate([np.linspace(0, 20, 50)], [np.linspace(1, 0, 50)])


def test_lap_time_against_quadrature():
    nodes = resample_loop(_circle(100) * [1.5, 1.0], 64)
    g = loop_geometry(nodes)
    speeds = 1.0 + 0.5 * np.sin(2 * np.pi * g.cum / g.length)
    s1 = np.roll(speeds, -1)

    def segment_time(j):
        return quad(lambda f: g.lengths[j] / ((1 - f) * speeds[j] + f * s1[j]), 0, 1, epsabs=0, epsrel=1e-13)[0]

    exact = sum(segment_time(j) for j in range(len(nodes)))
    assert loop_lap_time(nodes, speeds) == pytest.approx(exact, rel=1e-11)
    rate = _true_rate()
    # node speeds of a rate: the lap takes 2πκ up to the linear interpolation between 64 nodes
    assert loop_lap_time(nodes, node_speeds(g, rate)) == pytest.approx(rate.period, rel=2e-3)


# ----------------------------------------------- the law on a known loop
PERIOD = 4.0


def _uneven_circle(laps=3.0, dt=0.02):
    """A unit circle drawn with ``t(φ) = (T/2π)(φ + 0.6 sin φ)``: three times faster at φ = π than at 0."""
    phi = np.linspace(0, 2 * np.pi * laps, 20001)
    t = PERIOD / (2 * np.pi) * (phi + 0.6 * np.sin(phi))
    ts = np.arange(0, t[-1], dt)
    ph = np.interp(ts, t, phi)
    return Demonstration(np.stack([np.cos(ph), np.sin(ph)], 1), dt=dt), ts, ph


@pytest.fixture(scope="module")
def uneven():
    demo, ts, ph = _uneven_circle()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # the tests below need the loop within 1e-3 of the circle (asserted there); a circle needs no fine spline
        # detail, and with 24 intervals instead of the default 48 the flow's loop is 7e-4 from it (1.3e-3 with 48)
        model = PeriodicDS(n_init=1, random_state=0, gp_max_points=150, flow_knots=24).fit(demo)
    return model.system_, demo, ts, ph


def test_reproduced_phase_follows_the_demonstrated_profile(uneven):
    """From the demonstration's first point, the polar angle of the reproduction follows the demonstrated one.

    Stated tolerance 0.01 rad, 1/600 of a lap.  On a loop ``r(θ) = 1 + ε(θ)``
    the normalised arc length differs from the polar angle by at most
    ``2π max|ε|`` to first order, and ``max|ε|`` is required below 1e-3 here;
    the remaining budget covers the timing fit (ten harmonics of exact data,
    held at one sample), the 256-node interpolation of ``ω`` and the state's
    distance from the loop's chords.  A global gain error of 1 % would
    already exceed it after one lap (0.063 rad).
    """
    system, demo, ts, ph = uneven
    assert system.tangential == "phase"
    path = system.rollout(demo.positions[0], t_max=ts[-1], dt=demo.dt)[: len(ts)]
    eps = np.abs(np.linalg.norm(path, axis=1) - 1).max()
    assert eps < 1e-3
    err = np.unwrap(np.arctan2(path[:, 1], path[:, 0])) - ph
    assert np.abs(err).max() < 0.01, np.abs(err).max()
    assert system.lap_time == pytest.approx(PERIOD, rel=0.01)


def test_tempo_scales_time_not_the_path(uneven):
    """``with_tempo(k)``: RK4 with step ``dt/k`` on ``k·f`` takes exactly the steps of ``dt`` on ``f``."""
    system, demo, _, _ = uneven
    x0 = np.vstack([demo.positions[0], [1.6, -0.4], [0.1, 0.2]])
    base = system.rollout(x0, t_max=6.0, dt=0.02)
    for k in (2.0, 0.5, 3.0):
        fast = system.with_tempo(k)
        path = fast.rollout(x0, t_max=6.0 / k, dt=0.02 / k)
        np.testing.assert_allclose(path, base, rtol=0, atol=rollout_atol(6.0, system.max_speed))
        assert fast.lap_time == pytest.approx(system.lap_time / k, rel=1e-12)
        assert fast.period == system.period  # the demonstrated period is a record, not the law
    slow = system.with_tempo(0.5)
    path = slow.rollout(demo.positions[0], t_max=8 * PERIOD, dt=0.02)
    rep = estimate_loop_period(path[len(path) // 2:], 0.02)
    assert rep == pytest.approx(2 * system.lap_time, rel=0.01)


@pytest.mark.parametrize("tempo", [0.5, 3.0])
def test_tempo_keeps_the_speed_bound(uneven, rng, tempo):
    system = uneven[0].with_tempo(tempo)
    x = rng.uniform(-5, 5, size=(4000, 2))
    v = system.velocity(x)
    assert np.all(np.isfinite(v))
    assert np.linalg.norm(v, axis=1).max() <= system.speed_limit * (1 + 8 * U)
    assert system.speed_limit == tempo * system.max_speed
    np.testing.assert_allclose(v, tempo * uneven[0].velocity(x), rtol=0,
                               atol=64 * U * tempo * system.max_speed)


def test_phase_law_survives_save_and_load(uneven, tmp_path):
    system = uneven[0].with_tempo(1.5)
    path = system.save(tmp_path / "m.pds")
    back = PeriodicSystem.load(path)
    assert back.tangential == "phase" and back.tempo == 1.5
    np.testing.assert_array_equal(back.phase_loop, system.phase_loop)
    np.testing.assert_array_equal(back.phase_speed, system.phase_speed)
    x = uneven[1].positions[::50]
    np.testing.assert_array_equal(back.velocity(x), system.velocity(x))
    np.testing.assert_array_equal(back.phase(x), system.phase(x))


def test_phase_needs_the_phase_law(uneven):
    with pytest.raises(ValueError, match="phase"):
        uneven[0].replace(tangential="speed").phase(np.zeros(2))
    with pytest.raises(ValueError, match="phase_loop"):
        uneven[0].replace(tangential="phase", phase_loop=None)


# ----------------------------------------------- calibration against the reproductions
def test_arc_at_times_is_the_exact_motion_along_the_loop(rng):
    """``arc_at_times`` inverts ``t(ℓ) = ∫ dℓ / s(ℓ)``: quadrature to each reached arc length gives back the time.

    ``quad`` is split at the nodes, where ``s`` has kinks, and asked for
    1e-12 relative accuracy; the closed form is exact, so 1e-9 s covers
    the quadrature and the rounding of a 20 s horizon.
    """
    g = loop_geometry(resample_loop(_circle(100) * [1.0, 0.5], 48))
    speeds = 0.5 + rng.random(48)
    speeds[7] = speeds[8]  # one segment of uniform speed
    s1 = np.roll(speeds, -1)

    def s_of(ell):
        e = np.mod(ell, g.length)
        j = min(int(np.searchsorted(g.cum, e, side="right") - 1), len(speeds) - 1)
        f = (e - g.cum[j]) / g.lengths[j]
        return (1 - f) * speeds[j] + f * s1[j]

    times = np.linspace(0.0, 20.0, 7)
    for ell0 in (0.0, 1.234, g.length + 0.5):
        arc = arc_at_times(g, speeds, ell0, times)
        assert arc[0] == pytest.approx(ell0, abs=1e-12)
        assert np.all(np.diff(arc) > 0)
        for t, a in zip(times[1:], arc[1:]):
            knots = np.concatenate([g.cum + k * g.length for k in range(int(a // g.length) + 2)])
            knots = knots[(knots > ell0) & (knots < a)]
            back = quad(lambda e: 1.0 / s_of(e), ell0, a, points=knots, limit=2000, epsabs=0, epsrel=1e-12)[0]
            assert back == pytest.approx(t, abs=1e-9)


def test_loop_point_walks_the_polygon():
    g = loop_geometry(resample_loop(_circle(100), 32))
    assert np.allclose(loop_point(g, g.cum), g.nodes)
    mid = loop_point(g, g.cum + 0.25 * g.lengths + 3 * g.length)
    assert np.allclose(mid, g.nodes + 0.25 * g.edges)


def test_calibration_recovers_the_demonstrated_profile(uneven):
    """From a uniform law 3 % too slow, calibrating against the reproduction recovers ``t(φ) = (T/2π)(φ + 0.6 sin φ)``.

    The least-squares optimum is the demonstrated law up to the 256-node
    interpolation of the loop (relative ``(2π/256)² ≈ 6e-4``) and the RK4
    step error, so five rounds from a 3 % start must come within 0.5 % of
    the period and 2 % of the first harmonic; calibrating the result again
    must not make the reproduction worse.
    """
    system, demo, ts, ph = uneven
    g = loop_geometry(system.phase_loop)
    start = bounded_rate(system, g, PhaseRate(1.03 * PERIOD / (2 * np.pi), np.zeros(10), np.zeros(10)))
    law0 = system.replace(phase_speed=node_speeds(g, start))
    law, rate, record = calibrate_phase(law0, start, [demo.positions], rounds=5)
    assert record["phase_rmse_after"] < 0.1 * record["phase_rmse_before"]
    assert rate.period == pytest.approx(PERIOD, rel=5e-3)
    assert rate.sin_coef[0] == pytest.approx(0.6 * PERIOD / (2 * np.pi), rel=0.02)
    _, _, again = calibrate_phase(law, rate, [demo.positions], rounds=1)
    assert again["phase_rmse_after"] <= again["phase_rmse_before"] == pytest.approx(record["phase_rmse_after"])


def test_timing_oracle_is_the_loop_at_the_floor_timing(uneven):
    """On an exactly periodic recording the floor replays it, so the oracle is the distance from the loop.

    The reproduction test requires the loop within 1e-3 of the unit
    circle; the replay's points are on the loop's chords, within
    ``(2π/256)²/8 ≈ 8e-5`` of it, so the oracle's RMSE is below 1.1e-3.
    """
    system, demo, _, _ = uneven
    oracle = timing_oracle(system, demo.positions, demo.dt)
    assert oracle["replay"].shape == demo.positions.shape
    assert oracle["rmse"] < 1.1e-3
    with pytest.raises(ValueError, match="phase law"):
        timing_oracle(system.replace(tangential="speed", phase_loop=None, phase_speed=None), demo.positions, demo.dt)


def test_drifting_laps_get_a_monotone_phase_rate():
    """Laps that slow down from 1 s to 2 s (a tiring hand) pull the ten harmonics into a ``t'`` that runs
    backwards; the ridge grows until ``t' ≥ 0.3 κ`` over the whole lap.  Laps of one duration keep the first
    ridge's fit, bit for bit."""
    durations = np.linspace(1.0, 2.0, 9)
    t_lap = [np.linspace(0, d, int(100 * d), endpoint=False) for d in durations]
    t = np.concatenate([tl + np.sum(durations[:k]) for k, tl in enumerate(t_lap)])
    profile = lambda u: u + 0.5 * np.sin(u)  # noqa: E731 - uneven within each lap
    phi = np.concatenate([2 * np.pi * k + profile(2 * np.pi * tl / d)
                          for k, (tl, d) in enumerate(zip(t_lap, durations))])
    grid = np.linspace(0, 2 * np.pi, 1024, endpoint=False)
    weights = [np.ones_like(phi)]
    first = fit_phase_rate([phi], [t], weights, max_ridge=1e-6)  # the first ridge only
    rate = fit_phase_rate([phi], [t], weights)
    assert first._raw_derivative(grid).min() < 0.3 * first.kappa  # the plain fit is not usable
    assert rate._raw_derivative(grid).min() >= 0.3 * rate.kappa
    steady = np.concatenate([2 * np.pi * k + profile(2 * np.pi * t_lap[0] / 1.0) for k in range(9)])
    ts = np.concatenate([t_lap[0] + k for k in range(9)])
    a, b = fit_phase_rate([steady], [ts]), fit_phase_rate([steady], [ts], max_ridge=1e-6)
    np.testing.assert_array_equal(np.r_[a.kappa, a.cos_coef, a.sin_coef], np.r_[b.kappa, b.cos_coef, b.sin_coef])
