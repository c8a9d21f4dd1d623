"""Property-based checks: the controller is finite and within its bound for any finite state.

``PeriodicDS.velocity`` promises a finite velocity with ``‖v‖ ≤ max_speed_``
for every finite state, and a ``ValueError`` for NaN or infinite input.  The
states drawn here include the centre (where ``∇V = 0``), critical points of
``V`` found by :func:`periodic_ds.verify.critical_points`, points 10⁶ times
the demonstration's size away, and huge (up to the largest float) and tiny
magnitudes; the models are a few tiny fits on synthetic loops, made once per
module.
"""

import warnings

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from periodic_ds import PeriodicDS, datasets
from periodic_ds.dynamics import project_velocity
from tolerances import assert_same_formula

finite = st.floats(min_value=-1e300, max_value=1e300, allow_nan=False, allow_infinity=False)
any_finite = st.floats(allow_nan=False, allow_infinity=False)  # up to ±1.797e308
moderate = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
REL = 1e-9  # relative tolerance on the speed bound (rounding)
MODELS = [("rose", 0), ("ellipse", 1), ("rectangle", 2)]


@pytest.fixture(scope="module", params=MODELS, ids=[f"{k}-{s}" for k, s in MODELS])
def tiny(request):
    """A tiny fit and the special states of its field (centre, critical points)."""
    from periodic_ds.verify import quick_check

    kind, seed = request.param
    demo = datasets.synthetic(kind, n_loops=2, points_per_loop=100, noise=0.003, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PeriodicDS(epochs=50, n_init=1, gp_max_points=80, random_state=seed).fit(demo)
    report = quick_check(model, grid=40)
    special = np.vstack([model.center_[None], report.critical["points"], model.demonstrations_[0][::25]])
    return model, special


def _check(model, x):
    x = np.asarray(x, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in user-unit normalisation is expected
        v = model.velocity(x)
    assert v.shape == x.shape
    assert np.isfinite(v).all(), (x[~np.isfinite(v).all(-1)], v)
    speed = np.linalg.norm(v, axis=-1)
    assert (speed <= model.max_speed_ * (1 + REL)).all(), (x, speed / model.max_speed_)
    return v


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=finite, y=finite)
def test_velocity_finite_and_bounded_for_any_finite_state(small_model, x, y):
    v = small_model.velocity(np.array([[x, y]]))
    assert np.isfinite(v).all()
    assert np.linalg.norm(v) <= small_model.max_speed_ * (1 + REL)


@settings(max_examples=60, deadline=None)
@given(x=any_finite, y=any_finite)
def test_tiny_models_bounded_anywhere(tiny, x, y):
    model, _ = tiny
    _check(model, [[x, y]])


@settings(max_examples=60, deadline=None)
@given(k=st.integers(0, 10**6), exponent=st.floats(-300, 300), angle=st.floats(0, 2 * np.pi),
       jitter=st.floats(-1.0, 1.0))
def test_bounded_around_special_points_at_every_scale(tiny, k, exponent, angle, jitter):
    """Centre, critical points and demonstration samples, offset by 10^exponent × the model's scale."""
    model, special = tiny
    base = special[k % len(special)]
    r = model.scale_ * 10.0 ** exponent * (1 + 0.5 * jitter)
    x = base + r * np.array([np.cos(angle), np.sin(angle)])
    assume(np.isfinite(x).all())
    _check(model, x[None])


@settings(max_examples=30, deadline=None)
@given(factor=st.sampled_from([1e3, 1e6, 1e9, 1e12]), angle=st.floats(0, 2 * np.pi))
def test_far_beyond_the_data_heads_back(tiny, factor, angle):
    """10⁶× the demonstration's size away: full speed, pointing back towards the data."""
    model, _ = tiny
    d = np.array([np.cos(angle), np.sin(angle)])
    x = model.center_ + factor * model.scale_ * d
    v = _check(model, x[None])[0]
    assert np.linalg.norm(v) > 0.5 * model.max_speed_
    assert v @ d < 0


def test_exact_special_points_and_batches(tiny):
    model, special = tiny
    c = model.center_
    ulp = np.spacing(np.abs(c) + 1e-300)
    pts = np.vstack([special, c + ulp, c - ulp, [[0.0, 0.0], [5e-324, -5e-324], [1e-300, 1e-300]]])
    _check(model, pts)
    batch = np.random.default_rng(0).normal(size=(3, 4, 2)) * model.scale_ + c
    v = _check(model, batch)
    assert_same_formula(v.reshape(-1, 2), model.velocity(batch.reshape(-1, 2)))  # batch shapes may take another kernel


@settings(max_examples=40, deadline=None)
@given(bad=st.sampled_from([np.nan, np.inf, -np.inf]), where=st.integers(0, 5), n=st.integers(1, 3))
def test_non_finite_input_raises_clear_value_error(tiny, bad, where, n):
    model, _ = tiny
    x = np.zeros((n, 3, 2)) + model.center_
    x.reshape(-1)[where % x.size] = bad
    for fn in (model.velocity, model.energy, model.energy_gradient, model.feasible):
        with pytest.raises(ValueError, match="NaN or infinite"):
            fn(x)
    with pytest.raises(ValueError, match="NaN or infinite"):
        model.rollout(x.reshape(-1, 2), t_max=0.1, dt=0.05)


@settings(max_examples=300, deadline=None)
@given(o=st.tuples(moderate, moderate), g=st.tuples(moderate, moderate), b=moderate,
       vmax=st.floats(min_value=1e-6, max_value=1e6))
def test_correction_finite_and_bounded(o, g, b, vmax):
    w, feasible = project_velocity(torch.tensor([o], dtype=torch.float64), torch.tensor([g], dtype=torch.float64),
                                   torch.tensor([b], dtype=torch.float64), vmax)
    assert torch.isfinite(w).all()
    assert float(w.norm()) <= vmax * (1 + 1e-9)
    if bool(feasible):
        # rounding of the projection scales with |o| |g| (cancellation in o - (o.g/|g|^2) g)
        scale = 1 + abs(b) + float(np.hypot(*o) * np.hypot(*g))
        assert abs(float((w * torch.tensor([g], dtype=torch.float64)).sum()) - b) <= 1e-12 * scale


def test_far_beyond_float_range_of_the_squared_norm_heads_back(tiny):
    model, _ = tiny
    v = _check(model, (model.center_ + np.array([1e200, 0.0]))[None])[0]
    assert v[0] < -0.5 * model.max_speed_
