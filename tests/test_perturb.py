"""The perturbation benchmark's pieces (periodic_ds.benchmark._perturb) against closed forms."""

import numpy as np
import pytest

from periodic_ds import Demonstration
from periodic_ds.baselines import RhythmicDMP
from periodic_ds.benchmark._perturb import perturbation, recovery, simulate_dmp, simulate_system

DIAG = 2 * np.sqrt(2)  # bounding-box diagonal of the unit circle


def _circle(n, laps=1.0, ccw=True):
    a = 2 * np.pi * laps * np.arange(n) / n * (1 if ccw else -1)
    return np.stack([np.cos(a), np.sin(a)], 1)


@pytest.mark.parametrize("ccw", [True, False])
def test_pushes_point_outward_and_forward(ccw):
    lap = _circle(400, ccw=ccw)
    x = np.array([1.0, 0.0])
    tol = 0.1 * DIAG * 2 * np.pi / 512  # the direction of the nearest of 512 segments: within one segment's angle
    np.testing.assert_allclose(perturbation(lap, x, "normal", 0.1, DIAG), [0.1 * DIAG, 0.0], atol=tol)
    np.testing.assert_allclose(perturbation(lap, x, "tangent", 0.1, DIAG), [0.0, 0.1 * DIAG * (1 if ccw else -1)],
                               atol=tol)
    np.testing.assert_array_equal(perturbation(lap, x, "hold", 1.0, DIAG), [0.0, 0.0])
    with pytest.raises(ValueError, match="kind"):
        perturbation(lap, x, "sideways", 0.1, DIAG)


def test_recovery_of_an_exponential_return():
    """Pushed out to r = 1 + h at angle 0, back as ``r = 1 + h e^{−t/τ}`` while turning at ``ω``: the return
    time is ``τ ln(h / (0.02 · diag))`` (to one step), the largest distance ``h / diag``, and the arc covered
    while farther than 2 % is skipped: ``ω t_ret / 2π`` of the loop."""
    dt, omega, tau, h = 0.001, 1.0, 0.3, 0.4
    demo = _circle(2000, laps=2.0)
    before_t = np.arange(-1.0, 0.0, dt)
    after_t = np.arange(0.0, 4.0, dt)
    a_before = omega * before_t
    before = np.stack([np.cos(a_before), np.sin(a_before)], 1)
    r = 1 + h * np.exp(-after_t / tau)
    after = r[:, None] * np.stack([np.cos(omega * after_t), np.sin(omega * after_t)], 1)
    path = np.vstack([before, after])
    release = len(before)
    m = recovery(path, release, release, demo, _circle(4000), dt)
    t_ret = tau * np.log(h / (0.02 * DIAG))
    assert m["return_time"] == pytest.approx(t_ret, abs=2 * dt)
    assert m["max_distance"] == pytest.approx(h / DIAG, rel=1e-6)
    assert m["skipped"] == pytest.approx(omega * t_ret / (2 * np.pi), abs=0.01)


def test_recovery_never_returns():
    demo = _circle(500)
    path = np.vstack([_circle(100), 1.5 * _circle(100)])
    m = recovery(path, 100, 100, demo, demo, 0.01)
    assert m["return_time"] == float("inf") and m["return_index"] is None
    assert m["max_distance"] == pytest.approx(0.5 / DIAG, rel=1e-6)


def test_a_held_system_resumes_where_it_stopped(small_model, rose):
    system = small_model.system_
    x = rose.positions
    diag = float(np.linalg.norm(np.ptp(x, axis=0)))
    t, path, p, r = simulate_system(system, x[0], t_p=1.0, kind="hold", size=0.5, diag=diag, lap=x[:200],
                                    t_after=1.0, dt=0.01)
    assert r - p == 50 and np.all(path[p:r + 1] == path[p]) and len(path) == p + 50 + 101
    np.testing.assert_array_equal(path[r:], system.rollout(path[p], t_max=1.0, dt=0.01))
    np.testing.assert_allclose(np.diff(t), 0.01)


def test_a_held_dmp_keeps_its_clock_running():
    """While held, the DMP's phase advances; once released it is where its clock says, so it catches up."""
    demo = Demonstration(_circle(400, laps=3.0), dt=0.03)  # three laps of 4 s
    dmp = RhythmicDMP().fit(demo)
    lap = _circle(400)
    kw = dict(t_p=4.0, diag=DIAG, lap=lap, t_after=6.0, dt=0.01)
    _, held, p, r = simulate_dmp(dmp, demo.positions[0], kind="hold", size=1.0, **kw)
    _, free, _, _ = simulate_dmp(dmp, demo.positions[0], kind="hold", size=0.0, **kw)
    assert np.all(held[p:r + 1] == held[p])
    # the clock ran through the 1 s hold: 1 s before its end the held run is where the free run ends
    np.testing.assert_allclose(held[-1 - 100], free[-1], atol=0.05)


def test_a_held_synchronised_system_reads_its_clock_on_from_the_release(small_model, rose):
    """The clock runs through the hold: after the release the rollout is the one started there with the clock
    read from the release's time on (bit for bit), and the phase error it starts with is what the hold cost."""
    from periodic_ds.benchmark._perturb import phase_error

    system = small_model.system_
    clock = system.demonstration_clock
    x = rose.positions
    diag = float(np.linalg.norm(np.ptp(x, axis=0)))
    kw = dict(t_p=1.0, kind="hold", size=0.5, diag=diag, lap=x[:200], t_after=1.0, dt=0.01)
    _, path, p, r = simulate_system(system, x[0], reference=clock, **kw)
    assert r - p == 50 and np.all(path[p:r + 1] == path[p])
    np.testing.assert_array_equal(path[r:], system.rollout(path[p], t_max=1.0, dt=0.01,
                                                           phase_reference=clock.shifted(1.5)))
    err = phase_error(system, clock, path, 0.01)
    lost = clock.omega * 0.5  # the reference ran on for 0.5 s while the state stood still
    assert err[r] - err[p] == pytest.approx(lost, abs=1e-6)
    _, free, _, _ = simulate_system(system, x[0], **kw)  # autonomous: the hold's lag stays
    assert abs(phase_error(system, clock, free, 0.01)[-1]) > abs(err[-1]) + 0.5 * lost


def test_catch_up_of_an_exponentially_closing_phase_error():
    """On the demonstrated circle with ``e = e0 exp(−t)`` from the release: in step (|e| ≤ 0.02) from the first
    sample after ``ln(e0/0.02)``; the path's distance is the radial offset it is given, over the diagonal."""
    from periodic_ds.benchmark._perturb import catch_up

    dt, release, e0 = 0.01, 30, 1.0
    n = 600
    demo = np.vstack([_circle(400, laps=1.0), [[1.0, 0.0]]])  # closed
    a = np.linspace(0, 4 * np.pi, n)
    t = np.maximum(np.arange(n) - release, 0) * dt
    err = np.where(np.arange(n) < release, 0.0, e0 * np.exp(-t))
    radius = np.where(np.arange(n) < release + 100, 1.0, 1.05)  # 5 % out from 1 s after the release on
    path = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    out = catch_up(path, release, err, demo, dt)
    assert out["catch_up_time"] == pytest.approx(np.ceil(np.log(e0 / 0.02) / dt) * dt, abs=1e-12)
    # ln 50 = 3.9 s > 1 s: the radial offset 0.05 is inside the span; the polyline's chords sag 1 − cos(π/400) =
    # 3.1e-5 of the radius inwards, 1.1e-5 of the diagonal
    chord = (1 - np.cos(np.pi / 400)) / DIAG
    assert 0.05 / DIAG <= out["catch_up_distance"] <= 0.05 / DIAG + chord + 1e-12
    never = catch_up(path, release, np.full(n, 0.1), demo, dt)
    assert never["catch_up_time"] == np.inf and never["catch_up_distance"] == out["catch_up_distance"]
    early = catch_up(path, release, np.zeros(n), demo, dt)  # in step at the release: only its own sample counts
    assert early["catch_up_time"] == 0.0 and early["catch_up_distance"] <= chord + 1e-12
