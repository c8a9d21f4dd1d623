"""The flow energy (periodic_ds.energy.FlowEnergy): a radial energy behind a learned diffeomorphism."""

import warnings

import numpy as np
import pytest
import torch

from periodic_ds import Demonstration, PeriodicDS, PeriodicSystem, runtime
from periodic_ds import _runtime_numba as nb
from periodic_ds.dynamics import resample_loop
from periodic_ds.energy import FlowEnergy, train_flow
from periodic_ds.energy._shared import value_and_gradient
from periodic_ds.fit import geodesic_center, initial_center, inner_point
from periodic_ds.verify import verify
from tolerances import assert_same_formula

U = np.finfo(float).eps


class _ZeroGP:
    X_ = np.zeros((1, 2))
    alpha_ = np.zeros((1, 3))
    y_mean_ = np.zeros(3)
    amplitude_ = 1.0
    length_scale_ = 1.0


@pytest.fixture(scope="module")
def warped():
    """A flow with large random weights: a strongly warping map (every coupling far from the identity)."""
    torch.manual_seed(3)
    e = FlowEnergy(width=12, n_layers=6, center=[0.2, -0.1]).double()
    with torch.no_grad():
        for name, p in e.named_parameters():
            if name != "center":
                p.normal_(std=0.8)
    e.requires_grad_(False)
    return e


def test_gradient_matches_finite_differences(warped, rng):
    x = torch.tensor(rng.uniform(-2, 2, size=(50, 2)))
    v, g = warped.energy_and_gradient(x)

    def central(h):
        steps = torch.eye(2, dtype=x.dtype)
        return torch.stack([(warped(x + h * e) - warped(x - h * e)) / (2 * h) for e in steps], -1).numpy()

    h = 1e-6
    fd, fd2 = central(h), central(2 * h)
    # truncation c·h² is 4 times larger at 2h, so it is |fd2 − fd| / 3 up to rounding; rounding of V (condition
    # below 1e3 for six layers of width 12) over h, twice (once from each step)
    tol = np.abs(fd2 - fd) / 3 + 2 * 1e3 * U * np.abs(v.detach().numpy())[:, None] / h
    assert np.all(np.abs(g.numpy() - fd) <= tol)


def test_forward_mode_gradient_matches_autograd(warped, rng):
    """The closed-form ``∇V = 2 J_Φᵀ z`` against autograd's gradient of ``V``, and so are the training gradients.

    Both are the chain rule of one float64 formula in different orders, so
    they agree to rounding (``KERNEL_RTOL``); so do the gradients of a loss on
    ``∇V`` with respect to the parameters (one backward pass against
    autograd's double backward).
    """
    x = torch.tensor(rng.uniform(-2, 2, size=(64, 2)))
    flow = FlowEnergy(width=12, n_layers=6, center=[0.2, -0.1]).double()
    flow.load_state_dict(warped.state_dict())
    v, g = flow.energy_and_gradient(x, create_graph=True)
    va, ga = value_and_gradient(flow, x, create_graph=True)
    assert_same_formula(v.detach().numpy(), va.detach().numpy())
    assert_same_formula(g.detach().numpy(), ga.detach().numpy())
    grads = []
    for grad_v in (g, ga):
        flow.zero_grad()
        (grad_v[:, 0] ** 2 + torch.sin(grad_v[:, 1])).sum().backward(retain_graph=True)
        grads.append(np.concatenate([p.grad.numpy().ravel() for p in flow.parameters()]))
    assert_same_formula(grads[0], grads[1])


def test_kernel_matches_the_torch_reference(warped, rng):
    state = runtime.export_runtime(warped, _ZeroGP(), orientation=1.0, speed_gain=1.0, rate=1.0, level=1.0,
                                   vmax_n=1.0, tangential="speed")
    x = rng.uniform(-3, 3, size=(500, 2))
    v, g = runtime.energy_and_gradient(state, x)
    vt, gt = warped.energy_and_gradient(torch.tensor(x))
    assert_same_formula(v, vt.detach().numpy())
    assert_same_formula(g, gt.numpy())
    np.testing.assert_array_equal(state.center, warped.center.numpy())


def test_no_critical_point_but_the_centre(warped, rng):
    """det J_Φ = Π e^{s} > 0 everywhere, so ∇V = 2 J_Φᵀ (Φ(x) − Φ(x_c)) vanishes only where Φ(x) = Φ(x_c)."""
    flat = warped.flat()
    x = np.vstack([rng.uniform(-4, 4, size=(20000, 2)), warped.center.numpy()[None] + rng.normal(size=(50, 2)) * 1e-3])
    y, jac = nb.flow_transform(flat, warped.width, warped.n_layers, x)
    det = np.linalg.det(jac)
    assert np.all(det > 0)
    _, g = warped.energy_and_gradient(torch.tensor(x))
    z = y - nb.flow_transform(flat, warped.width, warped.n_layers, warped.center.numpy()[None])[0][0]
    # |∇V| ≥ 2 σ_min(J) |z| > 0: the bound holds to rounding
    smin = np.linalg.svd(jac, compute_uv=False)[:, -1]
    assert np.all(np.linalg.norm(g.numpy(), axis=1) >= 2 * smin * np.linalg.norm(z, axis=1) * (1 - 1e-9))
    assert np.all(np.linalg.norm(g.numpy(), axis=1) > 0)


def test_positive_zero_at_the_centre_and_radially_unbounded(warped, rng):
    """``V(x_c) = 0``, ``V ≥ 0``, and ``V`` far away exceeds ``V`` anywhere near the data."""
    c = warped.center[None]
    assert float(warped(c)[0]) == 0.0
    u = rng.normal(size=(64, 2))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    # each layer shrinks by at most e^S and shifts by a bounded t: ‖Φ(x)‖ ≥ e^{−S L} ‖x‖ − C, so V → ∞
    box = warped(torch.tensor(rng.uniform(-2, 2, size=(2000, 2)))).numpy()
    far = warped(c + torch.tensor(1e8 * u)).numpy()
    assert np.all(box >= 0) and np.all(np.isfinite(far)) and far.min() > box.max()


def test_training_fits_the_level_set():
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    x = np.stack([1.5 * np.cos(t), 0.6 * np.sin(t)], 1)
    xdot = np.stack([-1.5 * np.sin(t), 0.6 * np.cos(t)], 1)
    torch.manual_seed(0)
    e = FlowEnergy(width=16, n_layers=4).double()
    with torch.no_grad():
        before = float(((e(torch.tensor(x)) - 1) ** 2).mean())
    terms = train_flow(e, torch.tensor(x), torch.tensor(xdot), epochs=300)
    assert terms["level_error"] < 0.05 < before and terms["J1"] < 0.05


def _diverging_training(lr=1.0):
    t = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    x = torch.tensor(np.c_[1.3 * np.cos(t), 0.7 * np.sin(t) + 0.2 * np.sin(3 * t)], dtype=torch.float32)
    xdot = torch.tensor(np.gradient(x.numpy(), axis=0), dtype=torch.float32)
    torch.manual_seed(0)
    e = FlowEnergy(width=8, n_layers=4)
    return e, train_flow(e, x, xdot, epochs=300, lr=lr)


def test_a_diverging_training_steps_back(monkeypatch):
    """At a learning rate far too high the loss jumps by orders of magnitude; train_flow restores and slows down."""
    e, terms = _diverging_training()
    h = terms["history"]
    assert terms["rollbacks"] >= 1 and np.isfinite(terms["J"]) and terms["J"] < h[0]
    assert all(torch.isfinite(p).all() for p in e.parameters())
    monkeypatch.setattr("periodic_ds.energy._flow.JUMP", (np.inf, np.inf))  # the same training, never stepping back
    _, plain = _diverging_training()
    assert plain["rollbacks"] == 0 and not plain["J"] < 10 * terms["J"]


@pytest.fixture(scope="module")
def flow_model(rose):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return PeriodicDS(energy_type="flow", epochs=300, n_init=1, random_state=0, gp_max_points=150).fit(rose)


def test_flow_models_have_no_spurious_critical_point(flow_model):
    """Whatever the training reached, verify's critical-point search finds nothing but the centre."""
    assert flow_model.system_.energy_model.kind == "flow"
    rep = verify(flow_model, grid=80, basin=3, checks=("critical_points", "positive", "bounded"))
    assert rep["critical_points"].passed, rep["critical_points"].message
    assert rep["positive"].passed and rep["bounded"].passed


def test_flow_model_survives_save_and_load(flow_model, tmp_path):
    path = flow_model.system_.save(tmp_path / "flow.pds")
    back = PeriodicSystem.load(path)
    assert back.energy_model.kind == "flow"
    x = flow_model.demonstrations_[0][::20]
    np.testing.assert_array_equal(back.velocity(x), flow_model.system_.velocity(x))
    assert_same_formula(back.velocity(x, backend="torch"), back.velocity(x))


def test_energy_option_is_validated(rose):
    with pytest.raises(ValueError, match="energy_type"):
        PeriodicDS(energy_type="spline").fit(rose)


def _band(r0, r1, a0, a1, n=200):
    """The boundary (2n, 2) of the annular sector r0 ≤ r ≤ r1, a0 ≤ angle ≤ a1: a band bent along an arc."""
    a = np.linspace(a0, a1, n)
    outer = np.stack([np.cos(a), np.sin(a)], 1) * r1
    return np.concatenate([outer, outer[::-1] * (r0 / r1)])


def test_geodesic_center_is_the_middle_of_a_bent_band():
    # a horseshoe (half annulus): its middle is at angle π/2, radius 0.85, and the set is mirror-symmetric in x
    band = _band(0.7, 1.0, 0.0, np.pi)
    c = geodesic_center([band])
    h = 2.0 / 47  # the 48-point grid's spacing in x; the argmin is a grid point
    assert abs(c[0]) <= h and 0.7 < np.hypot(*c) < 1.0
    # a crescent bent past a half ring: the straight-line middle is outside it, the geodesic one is not
    crescent = _band(0.8, 1.0, -0.3, np.pi + 0.3)
    c = geodesic_center([crescent])
    assert 0.8 < np.hypot(*c) < 1.0 and abs(np.arctan2(c[1], c[0]) - np.pi / 2) < 2 * h / 0.8


def test_geodesic_center_of_an_ellipse_and_its_translation():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ellipse = np.stack([np.cos(t), 0.5 * np.sin(t)], 1) + [0.3, -0.2]
    c = geodesic_center([ellipse])
    assert np.all(np.abs(c - [0.3, -0.2]) <= [2.0 / 47, 1.0 / 47])  # one grid spacing per axis
    shift = np.array([2.5, -1.75])  # the grid follows the samples' box, so the result moves with them
    np.testing.assert_allclose(geodesic_center([ellipse + shift]), c + shift, rtol=0, atol=1e-12)


def test_auto_center_starts_the_flow_at_the_geodesic_middle():
    crescent = resample_loop(_band(0.8, 1.0, -0.3, np.pi + 0.3), 150)
    assert np.array_equal(initial_center("auto", [crescent], None, "flow"), geodesic_center([crescent]))
    assert np.array_equal(initial_center("auto", [crescent], None, "neum"), inner_point([crescent]))
    with pytest.raises(ValueError, match="'auto', 'inner', 'geodesic'"):
        initial_center("middle", [crescent], None)
    demo = Demonstration(np.tile(crescent, (2, 1)), dt=0.02)
    fixed = dict(n_init=1, epochs=5, learn_center=False, tangential="none", random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # five epochs: a model that fails its checks, which is not the point
        flow = PeriodicDS(energy_type="flow", **fixed).fit(demo)
        flow_geodesic = PeriodicDS(energy_type="flow", center_init="geodesic", **fixed).fit(demo)
        flow_inner = PeriodicDS(energy_type="flow", center_init="inner", **fixed).fit(demo)
        neum = PeriodicDS(energy_type="neum", **fixed).fit(demo)
    np.testing.assert_array_equal(flow.center_, flow_geodesic.center_)
    np.testing.assert_array_equal(flow_inner.center_, neum.center_)
    assert np.linalg.norm(flow.center_ - neum.center_) > 0.05  # on this band the two starts differ
