"""Tests of the baselines: rhythmic DMP and polar GP limit cycle (small and fast)."""

import warnings

import numpy as np
import pytest
from sklearn.base import clone

from periodic_ds import Demonstration, datasets
from periodic_ds.baselines import GPPeriodic, RhythmicDMP, StarShapeWarning
from periodic_ds.datasets._period import _autocorrelation_period
from periodic_ds.errors import NotFittedError
from periodic_ds.geometry import point_to_curve_distance

PERIOD_SAMPLES = 200
DT = 0.02
PERIOD = PERIOD_SAMPLES * DT  # 4 s


@pytest.fixture(scope="module")
def ellipse():
    return datasets.synthetic("ellipse", n_loops=3, points_per_loop=PERIOD_SAMPLES, noise=0.0, dt=DT)


@pytest.fixture(scope="module")
def dmp(ellipse):
    return RhythmicDMP().fit(ellipse)


@pytest.fixture(scope="module")
def gp(ellipse):
    with warnings.catch_warnings():
        warnings.simplefilter("error", StarShapeWarning)
        return GPPeriodic(max_points=100, random_state=0).fit(ellipse)


def _diag(points):
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def _last_period_error(paths, demo, n_last):
    """Mean point-to-curve distance over the last ``n_last`` samples, / diagonal."""
    pos = demo.positions
    curve = np.vstack([pos, pos[:1]])
    return point_to_curve_distance(paths[..., -n_last:, :], curve).mean(axis=-1) / _diag(pos)


def c_shape(n=240, loops=2):
    """A thick 'C' (annular sector of 280 degrees with round ends), traced ``loops`` times.

    Its opening faces -x; seen from the middle of its back, (1, 0), rays towards
    the arms cross the outline several times.
    """
    a = np.deg2rad(140.0)
    t = np.linspace(-a, a, 200)
    s = np.linspace(0.0, np.pi, 60)[:, None]

    def cap(angle, start):
        e = np.array([np.cos(angle), np.sin(angle)])
        return e + 0.25 * (np.cos(s + start) * e + np.sin(s + start) * np.array([-e[1], e[0]]))

    poly = np.vstack([1.25 * np.c_[np.cos(t), np.sin(t)], cap(a, 0.0),
                      0.75 * np.c_[np.cos(t[::-1]), np.sin(t[::-1])], cap(-a, np.pi)])
    poly = np.vstack([poly, poly[:1]])
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]
    u = np.linspace(0.0, arc[-1], n, endpoint=False)
    pts = np.c_[np.interp(u, arc, poly[:, 0]), np.interp(u, arc, poly[:, 1])]
    return Demonstration(np.tile(pts, (loops, 1)), dt=DT, name="C")


# ----------------------------------------------------------------------------- DMP


def test_dmp_period_estimate(dmp):
    assert abs(dmp.period_ - PERIOD) / PERIOD < 0.02
    assert dmp.omega_ == pytest.approx(2 * np.pi / dmp.period_)
    assert dmp.tau_ == pytest.approx(1 / dmp.omega_)


def test_dmp_period_other_sampling():
    demo = datasets.synthetic("rose", n_loops=2, points_per_loop=137, noise=0.0, dt=0.01)
    dmp = RhythmicDMP(n_basis=30).fit(demo)
    assert abs(dmp.period_ - 1.37) / 1.37 < 0.02


def test_autocorrelation_fallback(ellipse):
    lag = _autocorrelation_period(np.asarray(ellipse.positions))
    assert lag is not None and abs(lag - PERIOD_SAMPLES) <= 2
    t = np.linspace(0, 1, 300)
    assert _autocorrelation_period(np.c_[t, 2 * t]) is None


def test_dmp_fitted_attributes(dmp, ellipse):
    d = ellipse.dim
    assert dmp.weights_.shape == (dmp.n_basis, d)
    assert dmp.centers_.shape == (dmp.n_basis,)
    assert dmp.beta_z_ == pytest.approx(dmp.alpha_z / 4)
    assert dmp.h_ == pytest.approx(2.5 * dmp.n_basis)
    np.testing.assert_allclose(dmp.goal_, ellipse.positions.mean(axis=0))
    np.testing.assert_array_equal(dmp.amplitude_, np.ones(d))
    assert dmp.forcing_rmse_ < 0.01
    assert dmp.forcing(np.zeros((3, 4))).shape == (3, 4, d)
    np.testing.assert_allclose(dmp.forcing(0.3), dmp.forcing(0.3 + 2 * np.pi), atol=1e-9)


def test_dmp_rollout_reproduces(dmp, ellipse):
    x0 = ellipse.positions[0]
    path = dmp.rollout(x0, t_max=3 * dmp.period_, dt=DT)
    assert path.shape == (int(round(3 * dmp.period_ / DT)) + 1, 2)
    np.testing.assert_array_equal(path[0], x0)
    assert _last_period_error(path, ellipse, PERIOD_SAMPLES) < 0.02


def test_dmp_phase_alignment(dmp, ellipse):
    # starting on the demonstration continues it in time (after the short z(0) = 0 transient)
    k0 = 57
    path = dmp.rollout(ellipse.positions[k0], t_max=2 * PERIOD, dt=DT)
    assert dmp.phase_of(ellipse.positions[k0]) == pytest.approx(2 * np.pi * k0 / PERIOD_SAMPLES, abs=1e-6)
    later = np.arange(100, 2 * PERIOD_SAMPLES)
    expected = ellipse.positions[(k0 + later) % len(ellipse.positions)]
    assert np.abs(path[later] - expected).max() / _diag(ellipse.positions) < 0.01


def test_dmp_batched_and_variants(ellipse):
    starts = ellipse.positions[[0, 50, 120]] * np.array([[1.0], [1.3], [0.5]])
    for kw in ({"regression": "lwr"}, {"amplitude": "demo"}):
        model = RhythmicDMP(**kw).fit(ellipse)
        paths = model.rollout(starts, t_max=3 * PERIOD, dt=DT)
        assert paths.shape == (3, 601, 2)
        assert np.all(_last_period_error(paths, ellipse, PERIOD_SAMPLES) < 0.02)
    euler = RhythmicDMP().fit(ellipse).rollout(starts, t_max=3 * PERIOD, dt=DT, method="euler")
    assert np.all(_last_period_error(euler, ellipse, PERIOD_SAMPLES) < 0.02)


def test_dmp_3d_and_deterministic():
    demo = datasets.synthetic("saddle", n_loops=2, points_per_loop=100, noise=0.01, random_state=3)
    a = RhythmicDMP(n_basis=20).fit(demo).rollout(demo.positions[:2], t_max=2.0, dt=DT)
    b = RhythmicDMP(n_basis=20).fit(demo).rollout(demo.positions[:2], t_max=2.0, dt=DT)
    assert a.shape == (2, 101, 3)
    np.testing.assert_array_equal(a, b)


def test_dmp_is_not_autonomous():
    assert not hasattr(RhythmicDMP(), "velocity")


def test_dmp_errors(dmp):
    with pytest.raises(ValueError, match="at least 20 points"):
        RhythmicDMP().fit(np.random.default_rng(0).normal(size=(5, 2)))
    t = np.linspace(0.0, 1.0, 200)
    with pytest.raises(ValueError, match="period"):
        RhythmicDMP().fit(Demonstration(np.c_[t, 2 * t], dt=DT))
    with pytest.raises(ValueError, match="n_basis"):
        RhythmicDMP(n_basis=1).fit(np.c_[np.cos(t * 20), np.sin(t * 20)])
    with pytest.raises(ValueError, match="regression"):
        RhythmicDMP(regression="gmr").fit(np.c_[np.cos(t * 20), np.sin(t * 20)])
    with pytest.raises(ValueError, match="mixed dimensions"):
        RhythmicDMP().fit([np.c_[t, t], np.c_[t, t, t]])
    with pytest.raises(NotFittedError):
        RhythmicDMP().rollout(np.zeros(2), t_max=1.0)
    with pytest.raises(ValueError, match="shape"):
        dmp.rollout(np.zeros(3), t_max=1.0)
    with pytest.raises(ValueError, match="positive"):
        dmp.rollout(np.zeros(2), t_max=-1.0)


def test_dmp_user_period_and_clone(ellipse):
    model = RhythmicDMP(period=PERIOD, n_basis=40)
    assert clone(model).get_params()["n_basis"] == 40
    assert model.fit(ellipse).period_ == PERIOD


# ------------------------------------------------------------------------------ GP


def test_gp_reproduces(gp, ellipse):
    assert gp.backtracking_ == pytest.approx(0.0, abs=1e-9)
    assert gp.star_shaped_violation() == gp.backtracking_
    assert gp.period_ == pytest.approx(PERIOD, rel=0.02)
    path = gp.rollout(ellipse.positions[0], t_max=3 * PERIOD, dt=DT)
    assert path.shape == (601, 2)
    assert _last_period_error(path, ellipse, PERIOD_SAMPLES) < 0.02


def test_gp_converges_from_off_curve(gp, ellipse):
    c = gp.center_
    p = ellipse.positions
    starts = np.array([c + 0.3 * (p[0] - c), c + 0.05 * (p[70] - c), c + 1.8 * (p[30] - c),
                       c + 3.0 * (p[150] - c)])
    paths = gp.rollout(starts, t_max=3 * PERIOD, dt=DT)
    err = _last_period_error(paths, ellipse, PERIOD_SAMPLES)
    assert np.all(err < 0.02), err
    # it keeps cycling in the demonstrated direction and covers the loop
    turn = np.unwrap(np.arctan2(paths[..., 1] - c[1], paths[..., 0] - c[0]), axis=1)
    assert np.all((turn[:, -1] - turn[:, -1 - PERIOD_SAMPLES]) * gp.direction_ > 1.8 * np.pi)


def test_gp_velocity(gp, ellipse):
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(3, 4, 2))
    v = gp.velocity(x)
    assert v.shape == (3, 4, 2) and np.all(np.isfinite(v))
    assert gp.velocity(np.zeros(2)).shape == (2,)
    assert np.all(np.isfinite(gp.velocity(gp.center_)))
    # on the curve it reproduces the demonstrated velocity (direction and timing)
    vd = ellipse.velocities
    rel = np.linalg.norm(gp.velocity(ellipse.positions) - vd, axis=1) / np.linalg.norm(vd, axis=1)
    assert rel.mean() < 0.02
    with pytest.raises(ValueError, match="NaN"):
        gp.velocity([[np.nan, 0.0]])
    with pytest.raises(ValueError, match="shape"):
        gp.velocity(np.zeros((4, 3)))


def test_gp_closed_form_matches_sklearn(gp):
    phi = np.linspace(-np.pi, np.pi, 9)
    r = gp._radius
    np.testing.assert_allclose(r.predict(phi), r.mean + r.scale * gp.radius_gp_.predict(phi[:, None]),
                               atol=1e-10)
    value, slope = r.predict(phi, derivative=True)
    eps = 1e-6
    np.testing.assert_allclose(slope, (r.predict(phi + eps) - r.predict(phi - eps)) / (2 * eps), atol=1e-5)


def test_gp_non_star_shaped_warns():
    demo = c_shape()
    with pytest.warns(StarShapeWarning, match=r"backtracks by 0\.2\d* of a turn"):
        model = GPPeriodic(center=[1.0, 0.0], max_points=80).fit(demo)
    assert model.backtracking_ > 0.1
    assert np.isfinite(model.rollout(demo.positions[0], t_max=2.0)).all()
    # its area centroid lies in the opening: the loop does not go around it
    with pytest.raises(ValueError, match="do not go around the centre"):
        GPPeriodic(max_points=80).fit(demo)


def test_gp_bean_off_centre_warns():
    demo = datasets.synthetic("bean", n_loops=2, points_per_loop=150, noise=0.0)
    with pytest.warns(StarShapeWarning):
        model = GPPeriodic(center=[-0.269, 0.222], max_points=80, backtracking_tol=0.01).fit(demo)
    assert model.backtracking_ > 0.01
    assert model.star_shaped_violation(center=[0.0, 0.0]) < model.backtracking_


def test_gp_deterministic(ellipse):
    kw = dict(max_points=60, n_restarts_optimizer=1, random_state=0, angular_speed="mean")
    a = GPPeriodic(**kw).fit(ellipse).rollout(ellipse.positions[:2], t_max=2.0)
    b = GPPeriodic(**kw).fit(ellipse).rollout(ellipse.positions[:2], t_max=2.0)
    np.testing.assert_array_equal(a, b)


def test_gp_errors(ellipse):
    with pytest.raises(ValueError, match="2-D"):
        GPPeriodic().fit(datasets.synthetic("saddle", n_loops=2, points_per_loop=50))
    with pytest.raises(ValueError, match="at least 20 points"):
        GPPeriodic().fit(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="gain"):
        GPPeriodic(gain=0.0).fit(ellipse)
    with pytest.raises(ValueError, match="center"):
        GPPeriodic(center=[0.0, 0.0, 1.0]).fit(ellipse)
    with pytest.raises(ValueError, match="angular_speed"):
        GPPeriodic(angular_speed="fast").fit(ellipse)
    with pytest.raises(NotFittedError):
        GPPeriodic().velocity(np.zeros(2))


def test_gp_noisy_star_shaped_does_not_warn():
    demo = datasets.synthetic("ellipse", n_loops=2, points_per_loop=150, noise=0.005, random_state=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", StarShapeWarning)
        model = GPPeriodic(max_points=60).fit(demo)
    assert 0.0 < model.backtracking_ < model.backtracking_tol
