"""The GP original system o(x): closed-form prediction and Jacobian."""

import numpy as np
import pytest
import torch

from periodic_ds.dynamics import GPVelocityField
from tolerances import assert_same_formula


def _data(rng, n=120):
    a = np.sort(rng.uniform(0, 4 * np.pi, n))
    x = np.column_stack([np.cos(a), 0.6 * np.sin(a)]) + rng.normal(scale=0.01, size=(n, 2))
    y = np.column_stack([-np.sin(a), 0.6 * np.cos(a), np.hypot(np.sin(a), 0.6 * np.cos(a))])
    return x, y


def test_prediction_matches_sklearn(rng):
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    x, y = _data(rng)
    gp = GPVelocityField(random_state=0).fit(x, y, center_y=[False, False, True])
    kern = ConstantKernel(gp.amplitude_**2, "fixed") * RBF(gp.length_scale_, "fixed") + WhiteKernel(
        gp.noise_**2, "fixed")
    ref = GaussianProcessRegressor(kern, optimizer=None).fit(x, y - gp.y_mean_)
    q = rng.uniform(-1.5, 1.5, size=(50, 2))
    np.testing.assert_allclose(gp.predict(q), ref.predict(q) + gp.y_mean_, rtol=1e-5, atol=1e-6)  # jitter differs
    assert_same_formula(gp.predict_torch(torch.as_tensor(q)).numpy(), gp.predict(q))
    assert gp.predict(q[:3].reshape(3, 1, 2)).shape == (3, 1, 3)


def test_fits_the_data_and_reverts_to_prior_far_away(rng):
    x, y = _data(rng)
    gp = GPVelocityField(random_state=0).fit(x, y, center_y=[False, False, True])
    assert np.sqrt(np.mean((gp.predict(x) - y) ** 2)) < 0.05
    far = gp.predict(np.array([[50.0, 50.0]]))[0]
    np.testing.assert_allclose(far[:2], 0.0, atol=1e-12)
    np.testing.assert_allclose(far[2], y[:, 2].mean(), rtol=1e-9)


def test_jacobian_matches_finite_differences(rng):
    x, y = _data(rng)
    gp = GPVelocityField(random_state=0).fit(x, y)
    q = rng.uniform(-1.2, 1.2, size=(30, 2))
    jac = gp.jacobian(q)
    h = 1e-6
    fd = np.stack([(gp.predict(q + h * np.eye(2)[k]) - gp.predict(q - h * np.eye(2)[k])) / (2 * h)
                   for k in range(2)], axis=-1)
    assert jac.shape == (30, 3, 2)
    np.testing.assert_allclose(jac, fd, rtol=1e-5, atol=1e-7)


def test_subsamples_long_demonstrations(rng):
    x, y = _data(rng, n=500)
    gp = GPVelocityField(max_points=100).fit(x, y)
    assert gp.X_.shape == (100, 2)


def test_single_thread_fit_is_the_same_fit(rng):
    """The fit runs with BLAS limited to one thread (speed); the result is scikit-learn's usual fit."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    x, y = _data(rng, n=200)
    gp = GPVelocityField(random_state=0).fit(x, y, center_y=[False, False, True])
    ym = np.where([False, False, True], y.mean(0), 0.0)
    scale = np.sqrt(np.mean((y - ym) ** 2))
    ext = float(np.ptp(x, axis=0).max())
    kernel = ConstantKernel(1.0, (1e-2, 1e2)) * RBF(0.1 * ext, (1e-3 * ext, 10 * ext)) + WhiteKernel(1e-2, (1e-8, 1.0))
    ref = GaussianProcessRegressor(kernel, random_state=0).fit(x, (y - ym) / scale)
    k = ref.kernel_
    assert gp.length_scale_ == pytest.approx(k.k1.k2.length_scale, rel=1e-6)
    assert gp.amplitude_ == pytest.approx(np.sqrt(k.k1.k1.constant_value) * scale, rel=1e-6)
    assert gp.noise_ == pytest.approx(np.sqrt(k.k2.noise_level) * scale, rel=1e-5)
    q = rng.uniform(-1.2, 1.2, size=(40, 2))
    np.testing.assert_allclose(gp.predict(q), ref.predict(q) * scale + ym, rtol=1e-6, atol=1e-8)


def test_compiled_mean_and_jacobian_match_torch(rng):
    """predict / jacobian (the compiled kernel) against predict_and_jacobian_torch (the reference)."""
    X, Y = _data(rng)
    gp = GPVelocityField(random_state=0).fit(X, Y, center_y=[False, False, True])
    x = np.concatenate([rng.normal(size=(70, 2)), X[:5], [[40.0, -40.0]]])  # > one block, data points, far
    mean, jac = gp.predict_and_jacobian_torch(torch.as_tensor(x))
    assert_same_formula(gp.predict(x), mean.numpy())  # summation order differs
    assert_same_formula(gp.jacobian(x), jac.numpy())
    assert_same_formula(gp.predict(x), gp.predict_torch(torch.as_tensor(x)).numpy())
    lead = x[:12].reshape(3, 4, 2)
    assert gp.predict(lead).shape == (3, 4, 3) and gp.jacobian(lead).shape == (3, 4, 3, 2)
    np.testing.assert_array_equal(gp.jacobian(lead).reshape(12, 3, 2), gp.jacobian(x[:12]))
    assert gp.predict(x[0]).shape == (3,) and gp.jacobian(x[0]).shape == (3, 2)


def test_compiled_mean_takes_planar_inputs(rng):
    X, Y = _data(rng)
    gp = GPVelocityField(random_state=0).fit(X, Y)
    with pytest.raises(ValueError, match="2-D"):
        gp.predict(np.zeros((4, 3)))
    gp3 = GPVelocityField(random_state=0).fit(np.column_stack([X, X[:, 0]]), Y)
    with pytest.raises(ValueError, match="2-D"):
        gp3.jacobian(np.zeros((4, 3)))
