"""PeriodicDS end to end on a small synthetic loop: safety, convergence, I/O, errors."""

import types
import warnings

import numpy as np
import pytest
import torch

from periodic_ds import Demonstration, ModelFileError, PeriodicDS
from periodic_ds.fit import _parallel as parallel
from periodic_ds.fit._parallel import effective_jobs
from periodic_ds.metrics import bounding_box_diagonal, loop_errors, min_speed, tail
from tolerances import assert_same_formula, rollout_atol


def test_fit_returns_self_and_learned_state(rose):
    m = PeriodicDS(n_init=1, epochs=5, random_state=0, gp_max_points=50)
    assert m.fit(rose) is m
    for name in ("center_", "level_", "max_speed_", "energy_", "gp_", "scale_", "offset_"):
        assert hasattr(m, name)
    assert m.center_.shape == (2,) and m.level_ == 1.0
    assert not hasattr(PeriodicDS(), "center_")  # __init__ stores hyperparameters only


def test_sklearn_params_and_torch_module(small_model):
    from sklearn.base import clone

    c = clone(small_model)
    assert c.get_params() == small_model.get_params() and not hasattr(c, "energy_")
    module = small_model.system_.as_module()
    assert isinstance(module, torch.nn.Module) and not any(p.requires_grad for p in module.parameters())
    x = torch.tensor([[0.3, 0.1], [1.0, -0.5]], dtype=torch.float64)
    out = small_model(0.0, x)
    assert_same_formula(module(0.0, x).detach().numpy(), out.detach().numpy())
    assert_same_formula(out.detach().numpy(), small_model.velocity(x.numpy()))


def test_energy_zero_at_center_positive_elsewhere(small_model, rng):
    m = small_model
    assert m.energy(m.center_) == pytest.approx(0.0, abs=1e-14)
    x = m.center_ + rng.uniform(-3, 3, size=(5000, 2))
    assert (m.energy(x) > 0).all()


def test_energy_gradient_finite_differences_user_units(small_model, rng):
    m = small_model
    x = m.center_ + rng.uniform(-1.5, 1.5, size=(100, 2))
    h = 1e-6
    fd = np.stack([(m.energy(x + h * np.eye(2)[k]) - m.energy(x - h * np.eye(2)[k])) / (2 * h) for k in range(2)], -1)
    np.testing.assert_allclose(m.energy_gradient(x), fd, rtol=1e-5, atol=1e-6)


def test_velocity_finite_and_bounded_everywhere(small_model, rng):
    m = small_model
    size = bounding_box_diagonal(m.demonstrations_[0])
    far = m.center_ + rng.normal(size=(200, 2)) * size * np.array([[1e3], [1e6]]).repeat(100, 0)
    cases = {
        "demo": m.demonstrations_[0],
        "center": m.center_[None] + np.array([[0, 0], [1e-12, 0], [0, -1e-9]]),
        "box": m.center_ + rng.uniform(-2, 2, size=(2000, 2)) * size,
        "far": far,
        "huge": np.array([[1e150, -1e150], [-1e300, 3.0]]),
    }
    for name, x in cases.items():
        v = m.velocity(x)
        assert v.shape == x.shape
        assert np.isfinite(v).all(), name
        assert (np.linalg.norm(v, axis=-1) <= m.max_speed_ * (1 + 1e-9)).all(), name


def test_velocity_rejects_nan_and_bad_shapes(small_model):
    with pytest.raises(ValueError, match="NaN"):
        small_model.velocity([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="shape"):
        small_model.velocity(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="not fitted"):
        PeriodicDS().velocity([[0.0, 0.0]])


def test_energy_follows_eq15_where_feasible(small_model):
    m = small_model
    x0 = m.demonstrations_[0][::40] * 1.1 + 0.01
    dt = 0.002
    traj = m.rollout(x0, t_max=1.0, dt=dt)
    feas = m.feasible(traj)
    V = m.energy(traj)
    t = np.arange(traj.shape[1]) * dt
    rate = m.system_.rate / m.level_
    for k in range(len(x0)):
        if feas[k].all():
            pred = m.level_ + np.exp(-rate * t) * (V[k, 0] - m.level_)
            np.testing.assert_allclose(V[k], pred, atol=2e-3 * abs(V[k, 0] - m.level_) + 1e-6)


def test_converges_onto_the_loop_and_keeps_moving(small_model, rose):
    m = small_model
    demo = rose.positions
    diag = bounding_box_diagonal(demo)
    lo, hi = demo.min(0), demo.max(0)
    ext = hi - lo
    starts = np.array([lo - 0.25 * ext, hi + 0.25 * ext, [lo[0] - 0.25 * ext[0], hi[1]], demo[0], m.center_ + 0.01])
    traj = m.rollout(starts, t_max=15.0, dt=0.02)
    for loop in tail(traj, 0.3):
        e = loop_errors(loop, demo)
        assert e["mean"] < 0.02 * diag and e["worst"] < 0.06 * diag, e
        assert e["coverage_worst"] < 0.06 * diag, e
    demo_speed = np.median(rose.speed)
    assert (min_speed(tail(traj, 0.3), 0.02) > 0.3 * demo_speed).all()


def test_paper_mode_is_selectable(rose):
    m = PeriodicDS(n_init=1, epochs=5, mu3=0.0, tangential="none", random_state=0, gp_max_points=50).fit(rose)
    assert np.isfinite(m.velocity(rose.positions)).all()


def test_seeded(rose):
    a = PeriodicDS(n_init=1, epochs=30, random_state=3, gp_max_points=60).fit(rose)
    b = PeriodicDS(n_init=1, epochs=30, random_state=3, gp_max_points=60).fit(rose)
    x = rose.positions[::10]
    np.testing.assert_array_equal(a.velocity(x), b.velocity(x))


def test_scale_invariance(rose):
    kw = dict(n_init=1, epochs=60, random_state=1, gp_max_points=80)
    a = PeriodicDS(**kw).fit(rose)
    big = Demonstration(rose.positions * 10 + 3.0, rose.velocities * 10, dt=rose.dt)
    b = PeriodicDS(**kw).fit(big)
    x = rose.positions[::7] * 1.2
    np.testing.assert_allclose(b.energy(x * 10 + 3.0), a.energy(x), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.velocity(x * 10 + 3.0), 10 * a.velocity(x), rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(b.center_, a.center_ * 10 + 3.0, rtol=1e-8)
    assert b.max_speed_ == pytest.approx(10 * a.max_speed_)


def test_several_demonstrations(rose):
    d2 = Demonstration(rose.positions[::-1].copy() * 0 + rose.positions * 1.01, dt=rose.dt)
    m = PeriodicDS(n_init=1, epochs=20, random_state=0, gp_max_points=80).fit([rose, d2])
    assert len(m.demonstrations_) == 2


def test_save_load_round_trip(small_model, tmp_path, rng):
    path = small_model.save(tmp_path / "m.safetensors")
    m2 = PeriodicDS.load(path)
    x = small_model.center_ + rng.uniform(-1, 1, size=(300, 2))
    np.testing.assert_array_equal(m2.velocity(x), small_model.velocity(x))
    np.testing.assert_array_equal(m2.energy(x), small_model.energy(x))
    assert m2.get_params() == small_model.get_params()
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary files left behind


def test_load_rejects_bad_files(small_model, tmp_path):
    good = small_model.save(tmp_path / "m.safetensors").read_bytes()
    cases = {
        "missing": None,
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "garbage": b"not a model at all" * 10,
    }
    for name, content in cases.items():
        p = tmp_path / f"{name}.safetensors"
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(ModelFileError):
            PeriodicDS.load(p)
    # flip one byte in the array data (after the JSON header): checksum catches it
    tampered = bytearray(good)
    tampered[-20] ^= 0xFF
    p = tmp_path / "tampered.safetensors"
    p.write_bytes(bytes(tampered))
    with pytest.raises(ModelFileError, match="checksum"):
        PeriodicDS.load(p)


def test_load_rejects_newer_format(small_model, tmp_path, monkeypatch):
    import periodic_ds.io as pio

    monkeypatch.setattr(pio, "FORMAT_VERSION", 99)
    p = small_model.save(tmp_path / "new.safetensors")
    monkeypatch.setattr(pio, "FORMAT_VERSION", 1)
    with pytest.raises(ModelFileError, match="newer"):
        PeriodicDS.load(p)


def test_no_pickle_in_model_file(small_model, tmp_path):
    raw = small_model.save(tmp_path / "m.safetensors").read_bytes()
    assert b"\x80\x04\x95" not in raw and b"cnumpy" not in raw  # no pickle opcodes/classes


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full((50, 2), np.nan), "NaN"),
        (np.zeros(50), "2-D|shape|dimension"),
        (np.random.default_rng(0).normal(size=(7, 2)), "20"),
        (np.ones((50, 2)), "constant|identical|extent"),
    ],
)
def test_bad_demonstrations(bad, match):
    with pytest.raises(ValueError, match=match):
        PeriodicDS(epochs=2).fit(bad)


def test_rejects_1d_and_mixed(rose):
    d3 = Demonstration(np.column_stack([rose.positions, rose.positions[:, 0]]), dt=rose.dt)
    with pytest.raises(ValueError, match="mixed"):
        PeriodicDS(epochs=2).fit([rose, d3])
    d1 = Demonstration(rose.positions[:, :1], dt=rose.dt)
    with pytest.raises(ValueError, match="at least 2 dimensions"):
        PeriodicDS(epochs=2).fit(d1)


def test_bad_hyperparameters(rose):
    with pytest.raises(ValueError, match="tangential"):
        PeriodicDS(tangential="sideways").fit(rose)
    with pytest.raises(ValueError, match="rate"):
        PeriodicDS(rate=-1).fit(rose)
    with pytest.raises(ValueError, match="lr must be positive or None"):
        PeriodicDS(lr=0.0).fit(rose)


def test_restarts_are_validated_by_rollouts(rose):
    m = PeriodicDS(n_init=2, epochs=150, random_state=0, gp_max_points=100).fit(rose)
    t = m.training_
    assert 1 <= t["attempts"] <= 2
    assert {"check_mean", "check_worst", "check_coverage", "check_min_speed", "passed"} <= set(t)
    assert t["passed"] == (t["score"] == 0)


class _FakeReport(types.SimpleNamespace):
    """Stands in for a quick_check report."""

    def __init__(self, passed=True):  # a default, so that a forked candidate's report unpickles in the parent
        super().__init__(passed=passed, checks=[])

    def summary(self):
        return {"passed": self.passed}


@pytest.mark.parametrize("qualities, kept, attempts", [
    ([0.9, 0.5, None], 0.9, 1),   # the first candidate that passes both validations ends the restarts
    ([None, 0.2, 0.1], 0.2, 2),
    ([None, None, None], None, 3),  # none passes: the smallest excess
])
def test_restart_selection(rose, monkeypatch, qualities, kept, attempts):
    script = iter(qualities)
    scores = iter([3.0, 1.0, 2.0])

    def check(system, *args, **kwargs):
        q, s = next(script), next(scores)
        return {"check_mean": 0.0, "check_worst": 0.0, "check_coverage": 0.0, "check_min_speed": 1.0,
                "passed": q is not None, "score": 0.0 if q is not None else s, "quality": q or 2.0}

    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", check)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: _FakeReport(True))
    expect = pytest.warns(RuntimeWarning, match="none of 3") if kept is None else warnings.catch_warnings()
    with expect:
        warnings.simplefilter("ignore") if kept is not None else None
        m = PeriodicDS(n_init=3, epochs=5, random_state=0, gp_max_points=60, tangential="none",
                       n_jobs=1).fit(rose)  # the scripted checks keep state: one process
    t = m.training_
    assert t["attempts"] == attempts
    if kept is None:
        assert t["score"] == 1.0 and not t["passed"]
    else:
        assert t["passed"] and t["quality"] == kept


def test_restart_selection_prefers_candidates_that_pass_the_grid_checks(rose, monkeypatch):
    quality = iter([0.1, 0.6, 0.5])
    grid_ok = iter([False, True, True])

    def check(system, *args, **kwargs):
        return {"check_mean": 0.0, "check_worst": 0.0, "check_coverage": 0.0, "check_min_speed": 1.0,
                "passed": True, "score": 0.0, "quality": next(quality)}

    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", check)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: _FakeReport(next(grid_ok, True)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = PeriodicDS(n_init=3, epochs=5, random_state=0, gp_max_points=60, tangential="none",
                       energy_type="auto", n_jobs=1).fit(rose)  # the scripted checks keep state: one process
    t = m.training_
    # the first passes the rollouts but not the grid checks; the second passes both and ends the restarts
    assert t["attempts"] == 2 and t["quick_check_passed"] and t["quality"] == 0.6
    assert t["attempt_energies"] == ["flow", "neum"] and t["kept_attempt"] == 1 and t["energy"] == "neum"
    assert getattr(m.system_.energy_model, "kind", "neum") == "neum"


def _fails_on_flow(system, *args, **kwargs):
    """A rollout check that depends on the candidate only: the flow candidates fail, the paper's pass."""
    ok = getattr(system.energy_model, "kind", "neum") == "neum"
    return {"check_mean": 0.0, "check_worst": 0.0, "check_coverage": 0.0, "check_min_speed": 1.0,
            "passed": ok, "score": 0.0 if ok else 1.0, "quality": 0.5}


@pytest.mark.skipif(effective_jobs(2, 2) < 2, reason="needs two cores and the fork start method (Linux)")
def test_parallel_restarts_keep_what_the_sequential_loop_keeps(rose, monkeypatch):
    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", _fails_on_flow)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: _FakeReport(True))
    kw = dict(n_init=4, epochs=5, random_state=3, gp_max_points=60, tangential="none")
    fits = {1: PeriodicDS(n_jobs=1, **kw).fit(rose)}
    here, run = [], parallel._outcome  # from now on, a candidate computed in this process (not in a child) is counted
    monkeypatch.setattr(parallel, "_outcome", lambda make, k: here.append(k) or run(make, k))
    fits[2] = PeriodicDS(n_jobs=2, **kw).fit(rose)
    assert here == []  # every child handed its candidate back: none was computed again here
    one, two = fits[1].training_, fits[2].training_
    assert one["attempt_energies"] == two["attempt_energies"] == ["flow", "neum"]
    assert one["kept_attempt"] == two["kept_attempt"] == 1 and one["attempt_scores"] == two["attempt_scores"]
    # the same seed for the same candidate: the same weights, bit for bit, from a child process
    for p, q in zip(fits[1].system_.energy_model.parameters(), fits[2].system_.energy_model.parameters()):
        assert torch.equal(p, q)
    x = np.random.default_rng(0).normal(size=(50, 2))
    np.testing.assert_array_equal(fits[1].velocity(x), fits[2].velocity(x))
    assert len(fits[2].fit_times_["energy_s"]) == 2


@pytest.mark.parametrize("within_core", [True, False])
def test_rollout_warning_only_outside_the_core_limits(rose, monkeypatch, within_core):
    """A candidate that misses the restarts' limits but keeps within the core check's ends the restarts, unwarned.

    Outside the core limits, every candidate is trained and the fit warns."""
    def check(system, *args, **kwargs):
        return {"check_mean": 0.01, "check_worst": 0.02, "check_coverage": 0.055, "check_min_speed": 1.0,
                "passed": False, "score": 0.1, "quality": 0.7, "within_core": within_core}

    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", check)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: _FakeReport(True))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = PeriodicDS(n_init=2, epochs=5, random_state=0, gp_max_points=60, tangential="none", n_jobs=1).fit(rose)
    rollout = [w for w in caught if "passed the rollout check" in str(w.message)]
    assert m.training_["attempts"] == (1 if within_core else 2) and len(rollout) == (0 if within_core else 1)


@pytest.mark.parametrize("energy_type, remedy", [
    ("neum", "energy_type='flow' has no spurious critical point by construction"),
    ("auto", "the 1 flow candidate(s) tried here"),  # the flow was tried and missed: say so, not "use the flow"
])
def test_critical_point_warning_names_a_remedy_that_was_not_tried(rose, monkeypatch, energy_type, remedy):
    failing = types.SimpleNamespace(name="critical_points", passed=False, message="2 spurious critical point(s)")
    report = types.SimpleNamespace(passed=False, checks=[failing], summary=lambda: {"passed": False})
    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", _fails_on_flow)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: report)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = PeriodicDS(n_init=2, epochs=5, random_state=0, gp_max_points=60, tangential="none", n_jobs=1,
                       energy_type=energy_type).fit(rose)
    assert m.training_["energy"] == "neum"
    messages = [str(w.message) for w in caught if "critical_points" in str(w.message)]
    assert len(messages) == 1 and remedy in messages[0]


def test_the_candidate_that_ends_the_restarts_is_kept(rose, monkeypatch):
    """An earlier candidate with a smaller rollout excess but failing grid checks does not displace the accepted one."""
    def check(system, *args, **kwargs):
        flow = getattr(system.energy_model, "kind", "neum") == "flow"
        return {"check_mean": 0.01, "check_worst": 0.02, "check_coverage": 0.055, "check_min_speed": 1.0,
                "passed": False, "score": 0.05 if flow else 0.1, "quality": 0.7, "within_core": not flow}

    def grid_checks(model):
        return _FakeReport(getattr(model.energy_model, "kind", "neum") != "flow")

    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", check)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", grid_checks)
    m = PeriodicDS(n_init=3, epochs=5, random_state=0, gp_max_points=60, tangential="none", n_jobs=1).fit(rose)
    assert m.training_["attempt_energies"] == ["flow", "neum"] and m.training_["kept_attempt"] == 1


def test_rollout_check_s_core_verdict_uses_the_core_limits():
    from periodic_ds.evaluation import CORE_LIMITS
    from periodic_ds.fit._steps import CHECK_LIMITS

    # the restarts' limits are the stricter ones: passing them implies passing the core's
    assert CHECK_LIMITS["mean"] <= CORE_LIMITS["loop_mean_rel"] and CHECK_LIMITS["worst"] <= CORE_LIMITS[
        "loop_worst_rel"] and CHECK_LIMITS["coverage"] <= CORE_LIMITS["loop_coverage_worst_rel"]


@pytest.mark.skipif(effective_jobs(2, 2) < 2, reason="needs two cores and the fork start method (Linux)")
def test_parallel_restarts_show_progress(rose, monkeypatch, capsys):
    monkeypatch.setattr("periodic_ds.fit._steps.rollout_check", _fails_on_flow)
    monkeypatch.setattr("periodic_ds.fit._estimator.quick_check", lambda model: _FakeReport(True))
    PeriodicDS(n_init=3, epochs=5, random_state=3, gp_max_points=60, tangential="none", n_jobs=2,
               verbose=True).fit(rose)
    err = capsys.readouterr().err
    assert "candidate 1/3 (flow energy) missed the fit's checks; the next is training" in err
    assert "candidate 2/3" not in err  # the second passed: nothing more to say


def test_n_jobs_is_checked(rose):
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ValueError, match="n_jobs must be a positive integer or -1"):
            PeriodicDS(n_jobs=bad).fit(rose)


def test_rhythm_is_calibrated_to_the_demonstrated_period(small_model, rose):
    """The default phase law settles on the demonstrated period; so does the speed law once calibrated."""
    from periodic_ds.datasets import estimate_period
    from periodic_ds.fit._steps import calibrate_rhythm
    from periodic_ds.metrics import estimate_loop_period

    period = estimate_period(rose.positions) * rose.dt
    phase = small_model.system_
    speed = phase.replace(tangential="speed")
    speed = speed.replace(speed_gain=calibrate_rhythm(speed))
    assert phase.tangential == "phase" and 0.5 <= speed.speed_gain <= 2.0
    for system in (phase, speed):
        path = system.rollout(rose.positions[0], t_max=6 * period, dt=0.02)
        rep = estimate_loop_period(path[len(path) // 3:], 0.02)
        assert abs(rep / period - 1) < 0.03, system.tangential


def test_fast_velocity_matches_the_torch_reference(small_model, rng):
    """The run-time kernel (numba or NumPy) against the autograd formulation, feasible and infeasible states."""
    m = small_model
    x = m.center_ + rng.uniform(-4, 4, size=(3000, 2)) * m.scale_
    x = np.vstack([x, m.center_[None], m.demonstrations_[0][::7]])
    fast, ok_fast = m.system_.velocity_and_feasible(x)
    ref, ok_ref = m.system_.velocity_and_feasible(x, backend="torch")
    assert_same_formula(fast, ref)
    assert (ok_fast == ok_ref).all() and (~ok_ref).any() and ok_ref.any()
    # rollouts integrate the same field with the same RK4 steps
    from periodic_ds.integrate import rk4

    starts = m.demonstrations_[0][:3] + 0.2
    ref_paths = rk4(lambda z: m.velocity(z, backend="torch"), starts, 0.02, 200)
    np.testing.assert_allclose(m.rollout(starts, t_max=4.0, dt=0.02), ref_paths, rtol=0,
                               atol=rollout_atol(4.0, m.max_speed_))
