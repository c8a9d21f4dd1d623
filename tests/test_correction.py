"""The closed-form correction (eqs. 10-11) against a general convex solver."""

import numpy as np
import pytest
import torch

from periodic_ds.dynamics import project_velocity, tangent_directions, tangential_floor

cp = pytest.importorskip("cvxpy", reason="cvxpy is a test dependency (pip install .[test])")


def _instances(rng, n, dim):
    o = rng.normal(scale=2.0, size=(n, dim))
    g = rng.normal(size=(n, dim)) * rng.choice([1e-2, 1.0, 10.0], size=(n, 1))
    b = rng.normal(scale=2.0, size=n)
    vmax = rng.uniform(0.2, 3.0, size=n)
    return o, g, b, vmax


def _solver(dim):
    w = cp.Variable(dim)
    o, g = cp.Parameter(dim), cp.Parameter(dim)
    b, vmax, slack = cp.Parameter(), cp.Parameter(nonneg=True), cp.Parameter(nonneg=True)
    # stage 1: smallest achievable violation of (i) within the speed bound
    s1 = cp.Problem(cp.Minimize(cp.abs(g @ w - b)), [cp.norm(w) <= vmax])
    # stage 2: minimum-norm correction among the best-violation velocities
    s2 = cp.Problem(cp.Minimize(cp.sum_squares(w - o)), [cp.norm(w) <= vmax, cp.abs(g @ w - b) <= slack])
    return w, o, g, b, vmax, slack, s1, s2


@pytest.mark.parametrize("dim", [2, 3])
def test_matches_convex_solver(dim):
    rng = np.random.default_rng(dim)
    n = 600
    O, G, B, VM = _instances(rng, n, dim)
    w_cf, feas = project_velocity(*(torch.as_tensor(a) for a in (O, G, B, VM)))
    w_cf, feas = w_cf.numpy(), feas.numpy()
    w, o, g, b, vmax, slack, s1, s2 = _solver(dim)
    n_infeasible = 0
    for i in range(n):
        o.value, g.value, b.value, vmax.value = O[i], G[i], B[i], VM[i]
        s1.solve(solver=cp.CLARABEL)
        viol = max(float(s1.value), 0.0)
        slack.value = viol + 1e-7 * (1 + abs(B[i]))
        s2.solve(solver=cp.CLARABEL)
        ref = w.value
        feasible_ref = viol <= 1e-6 * (1 + abs(B[i]))
        assert feas[i] == feasible_ref, (i, viol)
        n_infeasible += not feasible_ref
        if feasible_ref:
            tol = 1e-4 * (1 + np.linalg.norm(O[i]))
        else:
            # the closed form attains the smallest violation ...
            assert abs(G[i] @ w_cf[i] - B[i]) <= viol + 1e-6 * (1 + abs(B[i])), i
            # ... and the solver's stage 2 may move within the slack cap of the ball,
            # whose diameter is about 2 sqrt(2 vmax slack / |g|)
            tol = 2 * np.sqrt(2 * VM[i] * slack.value / np.linalg.norm(G[i])) + 1e-4 * (1 + VM[i])
        assert np.linalg.norm(w_cf[i] - ref) < tol, i
        assert np.linalg.norm(w_cf[i]) <= VM[i] * (1 + 1e-12)
    assert 0.2 * n < n_infeasible < 0.8 * n  # both regimes were exercised


def test_degenerate_gradient_clips_nominal():
    o = torch.tensor([[3.0, 4.0], [0.1, 0.0]], dtype=torch.float64)
    g = torch.zeros(2, 2, dtype=torch.float64)
    w, feas = project_velocity(o, g, torch.tensor([1.0, -1.0], dtype=torch.float64), 1.0)
    assert not feas.any()
    np.testing.assert_allclose(w.numpy(), [[0.6, 0.8], [0.1, 0.0]])


def test_feasible_solution_meets_constraint(rng):
    o, g, b, vmax = (torch.as_tensor(a) for a in _instances(rng, 2000, 2))
    w, feas = project_velocity(o, g, b, vmax)
    lhs = (g * w).sum(-1)
    np.testing.assert_allclose(lhs[feas].numpy(), b[feas].numpy(), rtol=1e-9, atol=1e-9)
    assert torch.isfinite(w).all()
    assert (w.norm(dim=-1) <= vmax * (1 + 1e-12)).all()


def test_tangential_floor_keeps_normal_component(rng):
    o = torch.as_tensor(rng.normal(size=(500, 2)))
    g = torch.as_tensor(rng.normal(size=(500, 2)))
    t = tangent_directions(g, -1.0)
    speed = torch.as_tensor(rng.uniform(0, 2, size=500))
    o2 = tangential_floor(o, t, speed)
    np.testing.assert_allclose((o2 * g).sum(-1).numpy(), (o * g).sum(-1).numpy(), atol=1e-12)
    assert ((o2 * t).sum(-1) >= speed - 1e-12).all()
    np.testing.assert_allclose((t * g).sum(-1).numpy(), 0, atol=1e-12)


def test_exact_tangential_speed(rng):
    o = torch.as_tensor(rng.normal(size=(300, 2)))
    g = torch.as_tensor(rng.normal(size=(300, 2)))
    t = tangent_directions(g, 1.0)
    speed = torch.as_tensor(rng.uniform(0, 2, size=300))
    o2 = tangential_floor(o, t, speed, exact=True)
    np.testing.assert_allclose((o2 * t).sum(-1).numpy(), speed.numpy(), atol=1e-12)
    np.testing.assert_allclose((o2 * g).sum(-1).numpy(), (o * g).sum(-1).numpy(), atol=1e-12)
