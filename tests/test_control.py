"""The real-time controller (``system.controller(dt)``): bounded, finite commands, modulation while running."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from periodic_ds.control import Controller
from tolerances import KERNEL_RTOL, assert_same_formula


def _states(system, rng, n=300):
    """States over and far beyond the demonstration's box, the centre, and a few absurd ones."""
    demo = np.concatenate(system.demonstrations)
    lo, hi = demo.min(0), demo.max(0)
    x = lo + (hi - lo) * rng.uniform(-3.0, 4.0, size=(n, system.n_features))
    return np.vstack([x, system.center, demo[::30], 1e6 * np.ones(system.n_features), -1e300 * np.ones(2)])


def test_without_limits_the_command_is_the_velocity(small_model, rng):
    system = small_model.system_
    ctl = small_model.controller(dt=0.002)
    for x in _states(system, rng, 50):
        assert_same_formula(ctl.step(x), system.velocity(x))


def test_commands_respect_the_speed_and_acceleration_limits_for_any_input(small_model, rng):
    """Over a random sequence of measured states (NaN included), ``‖u‖ ≤ v̄`` and ``‖Δu‖ ≤ a·dt``, to rounding."""
    system = small_model.system_
    a, dt = 0.5 * system.speed_limit / 0.01, 0.001
    ctl = Controller(system, dt=dt, max_acceleration=a)
    xs = _states(system, rng)
    xs[rng.integers(len(xs), size=20)] = np.nan
    rng.shuffle(xs)
    prev = ctl.command
    for x in xs:
        u = ctl.step(x)
        assert np.all(np.isfinite(u))
        assert np.linalg.norm(u) <= ctl.speed_limit * (1 + KERNEL_RTOL)
        assert np.linalg.norm(u - prev) <= a * dt * (1 + KERNEL_RTOL)
        assert ctl.last_state_ok == bool(np.all(np.isfinite(x)))
        prev = u


def test_a_sensor_fault_commands_a_stop_within_the_acceleration_limit(small_model):
    system = small_model.system_
    ctl = system.controller(dt=0.01, max_acceleration=system.speed_limit)  # a full stop takes 1 s = 100 steps
    x0 = system.demonstrations[0][0]
    for _ in range(300):
        ctl.step(x0)
    moving = np.linalg.norm(ctl.command)
    assert moving > 0
    speeds = [np.linalg.norm(ctl.step([np.nan, 0.0])) for _ in range(150)]
    assert not ctl.last_state_ok
    assert np.all(np.diff(speeds) < 0) or speeds[-1] == 0.0
    assert speeds[-1] == 0.0 and speeds[0] == pytest.approx(moving - system.speed_limit * 0.01, abs=1e-12)


def test_closed_loop_follows_the_rollout(small_model):
    """Euler steps ``x ← x + u dt`` under the controller are the system's Euler rollout (no limit active)."""
    system = small_model.system_
    ctl = system.controller(dt=0.01)
    x = system.demonstrations[0][0].copy()
    path = [x.copy()]
    for _ in range(200):
        x = x + ctl.step(x) * ctl.dt
        path.append(x.copy())
    ref = system.rollout(path[0], t_max=2.0, dt=0.01, method="euler")
    np.testing.assert_allclose(np.array(path), ref, rtol=0, atol=200 * 0.01 * system.speed_limit * KERNEL_RTOL)


def test_modulation_while_running_keeps_the_new_speed_bound(small_model, rng):
    """Tempo 3 then 0.25 while running: from the step after each change, the command obeys the bound in force."""
    system = small_model.system_
    ctl = system.controller(dt=0.005, max_acceleration=10 * system.speed_limit)
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    x = system.demonstrations[0][0].copy()
    for tempo, scale in ((3.0, 1.0), (0.25, 2.0), (1.0, 0.5)):
        ctl.modulate(tempo=tempo, scale=scale, rotation=rot, offset=[1.0, -2.0])
        assert ctl.speed_limit == pytest.approx(tempo * scale * system.speed_limit)
        for _ in range(100):
            u = ctl.step(x)
            assert np.linalg.norm(u) <= ctl.speed_limit * (1 + KERNEL_RTOL)
            x = x + u * ctl.dt
    assert ctl.modulation["tempo"] == 1.0 and ctl.modulation["scale"] == 0.5
    with pytest.raises(ValueError, match="positive"):
        ctl.modulate(tempo=0.0)
    assert ctl.modulation["tempo"] == 1.0  # a refused modulation leaves the one in force


def test_controller_refuses_bad_arguments(small_model):
    system = small_model.system_
    with pytest.raises(ValueError, match="dt"):
        Controller(system, dt=0.0)
    with pytest.raises(ValueError, match="max_acceleration"):
        Controller(system, max_acceleration=-1.0)
    ctl = Controller(system)
    with pytest.raises(ValueError, match="shape"):
        ctl.step([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        ctl.reset([np.inf, 0.0])


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(log_tempo=st.floats(-300, 308), log_scale=st.floats(-300, 300), acc=st.sampled_from([None, 1e-3, 10.0, 1e300]),
       xs=st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True,
                                                                                      allow_infinity=True)),
                   min_size=1, max_size=8))
def test_any_modulation_is_refused_or_keeps_every_command_finite_and_bounded(small_model, log_tempo, log_scale, acc,
                                                                           xs):
    """A modulation whose speed bound would overflow is refused; any other keeps ``u`` finite, ``‖u‖ ≤ v̄``, and
    ``‖Δu‖ ≤ a·dt``, for any measured state (found by the soak run's review: ``tempo=1e308`` gave NaN commands)."""
    ctl = small_model.controller(dt=0.001, max_acceleration=acc)
    tempo, scale = 10.0 ** log_tempo, 10.0 ** log_scale
    try:
        ctl.modulate(tempo=tempo, scale=scale)
    except ValueError:
        assert ctl.modulation["tempo"] == 1.0 and ctl.modulation["scale"] == 1.0  # the old one stays
        return
    limit = ctl.speed_limit
    assert np.isfinite(limit) and limit > 0
    prev = ctl.command
    for x in [*xs, tuple(scale * np.asarray(small_model.system_.demonstrations[0][0])), (0.0, 0.0)]:
        u = ctl.step(np.asarray(x, float))
        assert np.all(np.isfinite(u))
        assert np.linalg.norm(u) <= limit * (1 + KERNEL_RTOL)
        if acc is not None:
            assert np.linalg.norm(u - prev) <= acc * ctl.dt * (1 + KERNEL_RTOL) + 8 * np.finfo(float).eps * limit
        prev = u
