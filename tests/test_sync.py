"""Synchronised replay (docs/design.md, section 2.29): the skill's clock entrained to a phase reference.

One small fit of a non-convex loop traced with an uneven, lap-to-lap varying
timing (a three-petalled rose, period 4 s).  The phase error
``e = wrap(ψ_ref − ψ(x))`` obeys ``ė = −K e`` on the loop inside the speed
clip, and otherwise closes at least as fast as the clip allows, which gives
the lock time of :func:`_lock_bound`.
"""

import warnings

import numpy as np
import pytest
import torch

from periodic_ds import Demonstration, PeriodicDS, PeriodicSystem, io, metrics, runtime
from periodic_ds.dynamics import PhaseClock, reference_stages, wrap_phase
from periodic_ds.geometry import point_to_curve_distance
from periodic_ds.integrate import rk4
from tolerances import assert_same_formula, rollout_atol

PERIOD = 4.0
DT = 0.01
#: the phase error at which a start counts as locked (rad): 1/300 of a lap
LOCKED = 0.02


def _uneven_rose(laps=3, dt=0.02):
    """The rose ``r = 1 + 0.3 cos 3θ`` traced with ``t(θ) = (T/2π)(θ + 0.4 sin θ + 0.15 sin(θ/3))``.

    2.3 times faster at ``θ = π`` than at ``θ = 0``; the last term makes the
    three laps last 4.08, 3.83 and 4.08 s (it has a whole cycle over the
    recording, so the laps' mean is ``T``).
    """
    th = np.linspace(0, 2 * np.pi * laps, 60001)
    t = PERIOD / (2 * np.pi) * (th + 0.4 * np.sin(th) + 0.15 * np.sin(th / 3))
    ts = np.arange(0, t[-1], dt)
    q = np.interp(ts, t, th)
    r = 1 + 0.3 * np.cos(3 * q)
    return Demonstration(np.stack([r * np.cos(q), r * np.sin(q)], 1), dt=dt, name="uneven rose")


@pytest.fixture(scope="module")
def fitted():
    demo = _uneven_rose()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        model = PeriodicDS(n_init=1, random_state=0).fit(demo)
    return model, demo


@pytest.fixture(scope="module")
def system(fitted):
    return fitted[0].system_


def _diag(demo):
    return metrics.bounding_box_diagonal(demo.positions)


def _loop_starts(system, k):
    """``k`` states on the loop: its nodes, spread along it."""
    nodes = system.phase_loop[np.linspace(0, len(system.phase_loop), k, endpoint=False).astype(int)]
    return system.from_plane(nodes * system.scale + system.offset)


def _errors(system, paths, reference, dt=DT):
    """``wrap(ψ_ref(t) − ψ(x(t)))`` along paths ``(m, n, D)`` or ``(n, D)``."""
    t = np.arange(paths.shape[-2]) * dt
    return wrap_phase(reference(t) - system.clock_phase(paths))


def _lock_bound(system, e0, rate):
    """Time (s) after which ``|e| ≤ LOCKED`` from an initial error ``e0`` against a reference of rate ``rate``.

    With ``K`` the gain and ``c`` the slowest closing rate in the clip, the
    error closes at least as fast as ``ė = −K min(|e|, c/K)``: linearly at
    ``c`` down to ``c/K``, then exponentially.  Behind the reference
    (``e0 > 0``) the clip is the speed bound, ``c = v̄/r_max − ψ̇_ref``
    (``r_max`` the largest arc length per radian of clock); ahead of it the
    state waits, ``c = ψ̇_ref``.
    """
    K = system.kernel_state.sync_gain
    c = (system.max_speed / system.scale / system.loop_clock.ratio.max() - rate) if e0 > 0 else rate
    assert c > 0
    mag = abs(e0)
    if mag <= LOCKED:
        return 0.0
    return max(0.0, mag - c / K) / c + np.log(min(mag, c / K) / LOCKED) / K


def _lock_time(err, dt=DT):
    """First time from which ``|err| ≤ LOCKED`` for good (``inf`` if the last sample is not locked)."""
    bad = np.flatnonzero(np.abs(err) > LOCKED)
    if len(bad) == 0:
        return 0.0
    return np.inf if bad[-1] == len(err) - 1 else (bad[-1] + 1) * dt


# ---------------------------------------------------------------------- the default is unchanged
def test_without_a_reference_the_rollout_is_the_autonomous_one_bit_for_bit(system, fitted):
    """``phase_reference=None`` runs the very kernel path of the autonomous law: RK4 of ``field_full``, bit for bit."""
    x0 = np.vstack([fitted[1].positions[:1], _loop_starts(system, 3) * 1.05])
    auto = system.rollout(x0, t_max=2.0, dt=DT)
    np.testing.assert_array_equal(system.rollout(x0, t_max=2.0, dt=DT, phase_reference=None), auto)
    np.testing.assert_array_equal(fitted[0].rollout(x0, t_max=2.0, dt=DT), auto)
    state = system.kernel_state
    ref = rk4(lambda y: runtime.field_full(state, y)[0], x0, DT, 200)
    np.testing.assert_array_equal(auto, ref)


def test_a_synchronised_rollout_reads_the_reference_at_the_rk4_stage_times(system, fitted):
    """The kernel's synchronised RK4 equals RK4 in Python with the reference at ``t``, ``t + dt/2``, ``t + dt``."""
    clock = PhaseClock(1.3 * system.loop_clock.omega, 0.7)
    x0 = np.vstack([fitted[1].positions[:1], _loop_starts(system, 2)])
    n = 150
    path = system.rollout(x0, t_max=n * DT, dt=DT, phase_reference=clock)
    stages = reference_stages(clock, DT, n, system.max_phase_rate)
    state, x, out = system.kernel_state, x0.copy(), [x0.copy()]
    for i in range(n):  # the arithmetic of integrate.rk4, one stage time per evaluation
        k1 = runtime.field_full(state, x, reference=stages[2 * i])[0]
        k2 = runtime.field_full(state, x + 0.5 * DT * k1, reference=stages[2 * i + 1])[0]
        k3 = runtime.field_full(state, x + 0.5 * DT * k2, reference=stages[2 * i + 1])[0]
        k4 = runtime.field_full(state, x + DT * k3, reference=stages[2 * i + 2])[0]
        x = x + (DT / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out.append(x)
    np.testing.assert_array_equal(path, np.stack(out, 1))
    assert np.abs(path - system.rollout(x0, t_max=n * DT, dt=DT)).max() > 1e-3 * _diag(fitted[1])


# ---------------------------------------------------------------------- the two tiers, and eq. 15
def _probe(system, demo, rng, n=300):
    near = demo.positions[rng.choice(len(demo.positions), n)] + rng.normal(scale=0.01, size=(n, 2))
    x = np.vstack([near, rng.uniform(-2, 2, size=(n // 3, 2))])
    phase = rng.uniform(-10, 10, len(x))  # unwrapped references, several laps either way
    rate = rng.uniform(-2, 3, len(x)) * system.loop_clock.omega
    away = np.abs(np.abs(wrap_phase(phase - system.clock_phase(x))) - np.pi) > 1e-6  # off the wrap's jump
    return x[away], phase[away], rate[away]


def test_the_compiled_synchronised_field_is_the_torch_reference(system, fitted, rng):
    x, phase, rate = _probe(system, fitted[1], rng)
    for s in (system, system.with_tempo(1.7)):
        v = s.velocity(x, reference=(phase, rate))
        ref = s.velocity(x, backend="torch", reference=(phase, rate))
        assert_same_formula(v, ref)
        assert np.abs(v - s.velocity(x)).max() > 0.1 * s.speed_limit  # the reference is felt


def test_the_compiled_synchronised_rollout_is_rk4_of_the_torch_reference(system, fitted):
    clock = PhaseClock(0.8 * system.loop_clock.omega, 2.0)
    x0 = np.vstack([fitted[1].positions[:1], _loop_starts(system, 2) * 1.04])
    n, t_max = 100, 1.0
    stages = torch.as_tensor(reference_stages(clock, DT, n, system.max_phase_rate))
    state = {"k": 0}

    def torch_field(y):  # rk4 evaluates stages 2i, 2i+1, 2i+1, 2i+2 in that order
        k = state["k"]
        row = stages[2 * (k // 4) + (0, 1, 1, 2)[k % 4]]
        state["k"] += 1
        v, _ = system.torch_field(torch.as_tensor(y), reference=(row[0], row[1]))
        return v.numpy()

    ref = rk4(torch_field, x0, DT, n)
    path = system.rollout(x0, t_max=t_max, dt=DT, phase_reference=clock)
    np.testing.assert_allclose(path, ref, rtol=0, atol=rollout_atol(t_max, system.speed_limit))


def test_synchronisation_changes_only_the_motion_along_the_level_set(system, fitted, rng):
    """Eq. 15: ``∇V · v`` is the autonomous law's wherever eq. 11 is feasible; the speed bound holds."""
    x, phase, rate = _probe(system, fitted[1], rng)
    v_sync, ok_sync = system.velocity_and_feasible(x, reference=(phase, rate))
    v_auto, ok_auto = system.velocity_and_feasible(x)
    np.testing.assert_array_equal(ok_sync, ok_auto)
    g = system.energy_gradient(x)
    ok = ok_auto
    assert ok.sum() > 100
    assert_same_formula((g * v_sync).sum(-1)[ok], (g * v_auto).sum(-1)[ok])
    assert np.linalg.norm(v_sync, axis=-1).max() <= system.speed_limit * (1 + 1e-12)


# ---------------------------------------------------------------------- lock, hold, jump, stop
@pytest.mark.parametrize("ratio", [1.2, 0.8])
def test_locks_onto_a_faster_or_slower_reference_from_any_offset(system, ratio):
    """Eight starts on the loop, against one reference: initial errors spread over the whole lap."""
    omega = ratio * system.loop_clock.omega
    starts = _loop_starts(system, 8)
    clock = PhaseClock(omega, float(system.clock_phase(starts[0])) + 0.3)
    e0 = wrap_phase(clock(0.0) - system.clock_phase(starts))
    assert e0.min() < -2.0 and e0.max() > 2.0  # behind and ahead by up to a third of a lap and more
    bounds = np.array([_lock_bound(system, e, omega) for e in e0])
    paths = system.rollout(starts, t_max=bounds.max() + 1.0, dt=DT, phase_reference=clock)
    err = _errors(system, paths, clock)
    for k in range(len(starts)):
        # 2 %: the state moves along V = c, within about 1e-3 of the loop's polygon, so its clock advances at
        # the law's rate to about 1e-3; one step: the sampling of the crossing
        assert _lock_time(err[k]) <= 1.02 * bounds[k] + DT, (k, e0[k], _lock_time(err[k]), bounds[k])


def test_after_a_hold_it_catches_up_along_the_loop_never_across_it(system, fitted):
    demo = fitted[1]
    clock = fitted[0].demonstration_clock
    t_hold, held = 2.0, 1.0
    before = system.rollout(demo.positions[0], t_max=t_hold, dt=DT, phase_reference=clock)
    after_clock = clock.shifted(t_hold + held)  # the reference ran on while the robot was held
    e0 = float(wrap_phase(after_clock(0.0) - system.clock_phase(before[-1])))
    assert 1.0 < e0 < np.pi  # a quarter of a lap behind
    bound = _lock_bound(system, e0, clock.omega)
    after = system.rollout(before[-1], t_max=bound + 1.0, dt=DT, phase_reference=after_clock)
    err = _errors(system, after, after_clock)
    locked = _lock_time(err)
    assert locked <= 1.02 * bound + DT
    catching = after[: int(round(locked / DT)) + 1]
    dist = point_to_curve_distance(catching, demo.positions) / _diag(demo)
    assert dist.max() <= 0.02  # along the loop, never across it
    speed = np.linalg.norm(np.diff(catching, axis=0), axis=1) / DT
    assert speed.max() >= 0.9 * system.speed_limit  # at up to the speed bound
    assert speed.max() <= system.speed_limit * (1 + 1e-9)
    assert np.diff(np.unwrap(system.clock_phase(catching))).min() > -1e-6  # never backwards


def _locked_start(system, fitted, seconds=3.0):
    """The state after ``seconds`` in step with the demonstration clock, and that clock read from then on."""
    clock = fitted[0].demonstration_clock
    path = system.rollout(fitted[1].positions[0], t_max=seconds, dt=DT, phase_reference=clock)
    assert abs(float(wrap_phase(clock(seconds) - system.clock_phase(path[-1])))) <= LOCKED
    return path[-1], clock.shifted(seconds)


def test_a_reference_that_jumps_forward_is_caught_up_at_up_to_the_speed_bound(system, fitted):
    x0, clock = _locked_start(system, fitted)
    jump, at = 2.0, 0.5

    def reference(t):  # a plain function: its rate comes from differences, the jump as one clipped spike
        return clock(t) + jump * (t >= at)

    path = system.rollout(x0, t_max=at + _lock_bound(system, jump, clock.omega) + 1.0, dt=DT,
                          phase_reference=reference)
    err = _errors(system, path, reference)
    k = int(round(at / DT))
    assert np.abs(err[:k]).max() <= LOCKED  # locked before the jump
    assert _lock_time(err[k:]) <= 1.02 * _lock_bound(system, float(err[k]), clock.omega) + DT
    dist = point_to_curve_distance(path, fitted[1].positions) / _diag(fitted[1])
    assert dist.max() <= 0.02
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT
    assert speed[k:].max() >= 0.9 * system.speed_limit
    assert np.diff(np.unwrap(system.clock_phase(path))).min() > -1e-6


def test_a_reference_that_jumps_back_is_waited_for_never_reversed(system, fitted):
    x0, clock = _locked_start(system, fitted)
    jump, at = -2.0, 0.5
    K = system.kernel_state.sync_gain

    def reference(t):
        return clock(t) + jump * (t >= at)

    # the state waits while ψ̇_ref + K e ≤ 0, i.e. until the reference is within ψ̇_ref / K of it
    wait = (abs(jump) - clock.omega / K) / clock.omega
    path = system.rollout(x0, t_max=at + wait + _lock_bound(system, -clock.omega / K, clock.omega) + 1.0, dt=DT,
                          phase_reference=reference)
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT
    k = int(round(at / DT))
    assert speed[k + 2: k + int(wait / DT) - 2].max() <= 0.01 * system.speed_limit  # waits
    assert np.diff(np.unwrap(system.clock_phase(path))).min() > -1e-6  # never reverses
    err = _errors(system, path, reference)
    assert _lock_time(err[k:]) <= 1.02 * (wait + _lock_bound(system, -clock.omega / K, clock.omega)) + DT


def test_a_reference_that_stops_is_reached_and_held(system, fitted):
    x0, clock = _locked_start(system, fitted)
    stop = 0.5

    def reference(t):
        return clock(np.minimum(t, stop))

    path = system.rollout(x0, t_max=stop + 3.0, dt=DT, phase_reference=reference)
    err = _errors(system, path, reference)
    assert np.abs(err).max() <= 2 * LOCKED  # it never runs ahead: the error decays from the stop on
    assert abs(err[-1]) <= 1e-3
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT
    assert speed[-100:].max() <= 1e-3 * system.speed_limit  # held there


# ---------------------------------------------------------------------- the reference's forms
def test_wrapped_and_unwrapped_references_give_the_same_rollout(system, fitted):
    omega = 1.1 * system.loop_clock.omega
    x0 = fitted[1].positions[0]
    a = system.rollout(x0, t_max=3.0, dt=DT, phase_reference=lambda t: omega * t + 1.0)
    b = system.rollout(x0, t_max=3.0, dt=DT, phase_reference=lambda t: np.mod(omega * t + 1.0, 2 * np.pi))
    c = system.rollout(x0, t_max=3.0, dt=DT, phase_reference=PhaseClock(omega, 1.0))  # analytic rate
    # the differences of a linear reference are exact up to rounding of the phases (|ψ| < 40 rad: 1e-14)
    np.testing.assert_allclose(a, b, rtol=0, atol=rollout_atol(3.0, system.speed_limit))
    np.testing.assert_allclose(a, c, rtol=0, atol=rollout_atol(3.0, system.speed_limit))


def test_bad_references_are_refused_with_the_problem_named(system, fitted):
    x0 = fitted[1].positions[0]
    with pytest.raises(ValueError, match="callable"):
        system.rollout(x0, t_max=1.0, phase_reference=0.5)
    with pytest.raises(ValueError, match="one phase per time"):
        system.rollout(x0, t_max=1.0, phase_reference=lambda t: np.zeros((len(t), 2)))
    with pytest.raises(ValueError, match="NaN"):
        system.rollout(x0, t_max=1.0, phase_reference=lambda t: np.full_like(t, np.nan))
    with pytest.raises(ValueError, match='tangential="phase"'):
        system.replace(tangential="speed").rollout(x0, t_max=1.0, phase_reference=PhaseClock(1.0))


# ---------------------------------------------------------------------- the demonstration's clock
def test_demonstration_clock_replays_the_recording_in_step(fitted):
    model, demo = fitted
    clock = model.demonstration_clock
    assert isinstance(clock, PhaseClock) and clock is not None
    floor = metrics.periodic_floor(demo.positions, demo.dt)
    # laps of 4.08, 3.83 and 4.08 s: the best strictly periodic replay has a period of 3.93 s, and so has the clock
    # (both least squares on the positions, the floor's with its own harmonics: they agree to 0.2 %)
    assert floor["period"] == pytest.approx(3.93, abs=0.01)
    assert clock.period == pytest.approx(floor["period"], rel=0.002)
    n = len(demo.positions)
    synced = model.rollout(demo.positions[0], t_max=(n - 1) * demo.dt, dt=demo.dt, phase_reference=clock)
    auto = model.rollout(demo.positions[0], t_max=(n - 1) * demo.dt, dt=demo.dt)
    assert metrics.rmse(synced, demo.positions) <= 1.05 * floor["rmse"]  # the target
    assert metrics.rmse(synced, demo.positions) < metrics.rmse(auto, demo.positions)


def test_the_clock_and_the_gain_survive_save_and_load(system, fitted, tmp_path):
    s = system.replace(sync_gain=3.0).with_tempo(1.25)
    back = PeriodicSystem.load(s.save(tmp_path / "m.pds"))
    assert back.sync_gain == 3.0 and back.demonstration_clock == s.demonstration_clock
    np.testing.assert_array_equal(back.loop_clock.start, s.loop_clock.start)
    x0 = fitted[1].positions[0]
    np.testing.assert_array_equal(back.rollout(x0, t_max=1.0, phase_reference=s.demonstration_clock),
                                  s.rollout(x0, t_max=1.0, phase_reference=s.demonstration_clock))


def test_a_file_without_a_clock_still_loads_and_says_what_to_do(system, fitted, tmp_path):
    arrays, fitted_record = system.to_arrays()
    arrays.pop("clock.phases")
    for key in ("recording_clock", "sync_gain"):  # as files written before synchronised replay
        fitted_record.pop(key)
    path = io.save_arrays(tmp_path / "old.pds", arrays, {"library_version": "0.1.0", "class": "PeriodicSystem",
                                                         "fitted": fitted_record, "params": {}, "training": {}})
    old = PeriodicSystem.load(path)
    x0 = fitted[1].positions[:2]
    np.testing.assert_array_equal(old.rollout(x0, t_max=1.0), system.rollout(x0, t_max=1.0))
    with pytest.raises(ValueError, match="refit"):
        _ = old.demonstration_clock
    old.rollout(x0, t_max=0.5, phase_reference=PhaseClock(1.0))  # its law's own clock phases still serve


def test_tempo_runs_a_synchronised_rollout_faster_on_the_same_path(system, fitted):
    """``with_tempo(k)`` with its clock (``ω`` times ``k``): RK4 with ``dt/k`` takes the steps of ``dt``."""
    x0 = fitted[1].positions[0]
    base = system.rollout(x0, t_max=3.0, dt=DT, phase_reference=system.demonstration_clock)
    for k in (2.0, 0.5):
        fast = system.with_tempo(k)
        assert fast.demonstration_clock.omega == pytest.approx(k * system.demonstration_clock.omega, rel=1e-15)
        path = fast.rollout(x0, t_max=3.0 / k, dt=DT / k, phase_reference=fast.demonstration_clock)
        np.testing.assert_allclose(path, base, rtol=0, atol=rollout_atol(3.0, system.speed_limit))


# ---------------------------------------------------------------------- the controller
def test_the_controller_locks_per_tick_within_its_limits(system, fitted):
    dt, a_max = 0.002, 20.0 * system.speed_limit
    ctl = system.controller(dt=dt, max_acceleration=a_max)
    clock = PhaseClock(1.2 * system.loop_clock.omega, float(system.clock_phase(fitted[1].positions[0])) + 1.0)
    x = fitted[1].positions[0].copy()
    n = int(round((_lock_bound(system, 1.0, clock.omega) + 1.0) / dt))
    xs, us = [x.copy()], []
    for i in range(n):  # wrapped phases, as a sensor gives them
        u = ctl.step(x, phase_reference=np.mod(clock(i * dt), 2 * np.pi))
        us.append(u)
        x = x + dt * u
        xs.append(x.copy())
    us, xs = np.array(us), np.array(xs)
    assert np.linalg.norm(us, axis=1).max() <= ctl.speed_limit * (1 + 1e-12)
    assert (np.linalg.norm(np.diff(us, axis=0), axis=1) / dt).max() <= a_max * (1 + 1e-9)
    err = _errors(system, xs, clock, dt)
    # the acceleration limit and Euler at 2 ms add a lag below the 1/50 s it takes to reach the bound
    assert _lock_time(err, dt) <= 1.02 * _lock_bound(system, 1.0, clock.omega) + 0.05
    assert ctl.last_reference_ok


def test_the_controller_runs_on_the_autonomous_law_when_the_reference_fails(system, fitted):
    ctl = system.controller(dt=0.002)
    x = fitted[1].positions[3]
    auto = system.velocity(x[None])[0]
    ctl.step(x, phase_reference=0.3)
    u = ctl.step(x, phase_reference=np.nan)
    assert not ctl.last_reference_ok and ctl.last_state_ok
    np.testing.assert_array_equal(u, auto)
    ctl.step(x, phase_reference=0.4)  # back: the rate restarts at the skill's own clock rate
    assert ctl.last_reference_ok
    u = ctl.step(np.full(2, np.nan), phase_reference=0.5)  # a sensor fault still commands a stop
    assert not ctl.last_state_ok and np.all(np.isfinite(u))


def test_evaluate_measures_the_synchronised_replay(fitted):
    from periodic_ds.evaluation import evaluate

    model, demo = fitted
    res = evaluate(model, demo.positions, demo.dt, basin_n=0, min_duration=0.0)
    n = len(demo.positions)
    synced = model.rollout(demo.positions[0], t_max=(n - 1) * demo.dt, dt=demo.dt,
                           phase_reference=model.demonstration_clock)
    assert res["rmse_sync"] == metrics.rmse(synced, demo.positions)
    assert res["sea_sync"] == metrics.swept_error_area(synced, demo.positions)
    assert res["rmse_phase"] <= res["rmse"]  # the shift 0 is among those tried
