"""The flow energy (periodic_ds.energy.FlowEnergy): a radial energy behind a learned diffeomorphism."""

import warnings

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from periodic_ds import Demonstration, PeriodicDS, PeriodicSystem, runtime
from periodic_ds import _runtime_numba as nb
from periodic_ds.dynamics import resample_loop
from periodic_ds.energy import FlowEnergy, curve_loss, train_flow
from periodic_ds.energy._flow import MAX_LOG_SCALE
from periodic_ds.energy._shared import value_and_gradient
from periodic_ds.fit import flow_phases, geodesic_center, initial_center, inner_point, reference_lap
from periodic_ds.geometry import loop_phases, signed_area, turns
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
    """A flow with large random coefficients: a strongly warping map (every coupling far from the identity)."""
    torch.manual_seed(3)
    e = FlowEnergy(knots=12, n_layers=6, center=[0.2, -0.1]).double()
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
    # below 1e3 for six layers with |s| ≤ 2) over h, twice (once from each step)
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
    flow = FlowEnergy(knots=12, n_layers=6, center=[0.2, -0.1]).double()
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
    form = warped.kernel_arrays()
    x = np.vstack([rng.uniform(-4, 4, size=(20000, 2)), warped.center.numpy()[None] + rng.normal(size=(50, 2)) * 1e-3])
    y, jac = nb.flow_transform(form, warped.knots, warped.n_layers, warped.bound, x)
    det = np.linalg.det(jac)
    assert np.all(det > 0)
    _, g = warped.energy_and_gradient(torch.tensor(x))
    z = y - nb.flow_transform(form, warped.knots, warped.n_layers, warped.bound, warped.center.numpy()[None])[0][0]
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


def test_inverse_undoes_the_flow(warped, rng):
    """``Φ(Φ⁻¹(z)) = z`` and ``Φ⁻¹(Φ(x)) = x``: each layer undone exactly, so only rounding remains.

    Each of the 2L steps (rotation, coupling) rounds ``|y|`` by a few ``u``
    and the inverse coupling's ``e^{−s}`` amplifies earlier errors by at most
    ``e^S``; ``(2L · 4u) e^{S L}`` relative to the batch's scale bounds it.
    """
    z = torch.tensor(rng.uniform(-3, 3, size=(400, 2)))
    bound = 2 * warped.n_layers * 4 * U * np.exp(MAX_LOG_SCALE * warped.n_layers)
    for a, b in ((warped.transform(warped.inverse(z)), z), (warped.inverse(warped.transform(z)), z)):
        assert float((a - b).abs().max()) <= bound * float(b.abs().max() + warped.transform(z).abs().max())


def _image_of_circle(flow, theta, level=1.0):
    z0 = flow.transform(flow.center[None])[0]
    return flow.inverse(z0 + np.sqrt(level) * torch.stack([torch.cos(theta), torch.sin(theta)], -1))


def test_curve_loss_vanishes_on_the_image_of_the_circle(warped):
    """Samples placed on ``V = c`` at their phases cost nothing; moved off it, they cost their squared distance."""
    theta = torch.linspace(0, 2 * np.pi, 90, dtype=torch.float64)[:-1]
    x = _image_of_circle(warped, theta, level=2.0).detach()
    np.testing.assert_allclose(warped(x).numpy(), 2.0, rtol=1e-9)  # on the level set
    zero = torch.zeros((), dtype=torch.float64)
    loss, terms = curve_loss(warped, x, theta, zero, level=2.0, spread=0.0)
    assert float(loss) <= 1e-20 and set(terms) == {"J", "curve_rmse"}
    shift = torch.tensor([0.03, -0.04], dtype=torch.float64)  # every sample moved by 0.05
    loss, _ = curve_loss(warped, x + shift, theta, zero, level=2.0, spread=0.0)
    np.testing.assert_allclose(float(loss), 0.05**2, rtol=1e-9)
    loss, _ = curve_loss(warped, x, theta + 0.7, zero - 0.7, level=2.0, spread=0.0)
    assert float(loss) <= 1e-20  # the offset δ undoes a shift of every phase


def test_spread_term_is_the_curve_s_distance_to_the_nearest_sample(warped, rng):
    """The second term against a brute-force nearest-sample search (SciPy's k-d tree) on the same curve."""
    x = torch.tensor(rng.uniform(-1, 1, size=(60, 2)))
    theta, zero = torch.zeros(60, dtype=torch.float64), torch.zeros((), dtype=torch.float64)
    _, terms = curve_loss(warped, x, theta, zero, spread=1.0, n_curve=100)
    phi = torch.arange(100, dtype=torch.float64) * (2 * np.pi / 100)
    d, _ = cKDTree(x.numpy()).query(_image_of_circle(warped, phi).detach().numpy())
    np.testing.assert_allclose(terms["spread_rmse"], np.sqrt((d**2).mean()), rtol=1e-9)


def _ellipse(n=200):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([1.5 * np.cos(t), 0.6 * np.sin(t)], 1)


def test_training_fits_the_level_set():
    """An ellipse is a flow's image of a circle (one coupling's constant scale); 300 steps bring ``V = c`` onto it."""
    x = _ellipse()
    torch.manual_seed(0)
    e = FlowEnergy(knots=16, n_layers=4).double()
    with torch.no_grad():
        before = float(((e(torch.tensor(x)) - 1) ** 2).mean())
    terms = train_flow(e, torch.tensor(x), loop_phases(x, x), epochs=300, stopping={"rtol": None})
    assert terms["level_error"] < 0.05 < before and terms["curve_rmse"] < 0.02  # 1.3 % of the ellipse's width
    assert terms["rollbacks"] == 0 and len(terms["history"]) == 300 and not terms["converged"]


def test_a_clockwise_loop_is_fitted_as_well():
    """``Φ`` keeps orientation; a clockwise demonstration gets decreasing phases (loop_phases) and fits the same."""
    x = _ellipse()[::-1].copy()
    torch.manual_seed(0)
    e = FlowEnergy(knots=16, n_layers=4).double()
    terms = train_flow(e, torch.tensor(x), loop_phases(x, x), epochs=300)
    assert terms["curve_rmse"] < 0.02


def test_train_flow_checks_its_phases():
    x = torch.tensor(_ellipse())
    with pytest.raises(ValueError, match="one phase per position"):
        train_flow(FlowEnergy(knots=4, n_layers=2).double(), x, np.zeros(5), epochs=2)


def _diverging_training(lr=1.0):
    x = _ellipse(100) + np.c_[np.zeros(100), 0.2 * np.sin(3 * np.linspace(0, 2 * np.pi, 100, endpoint=False))]
    torch.manual_seed(0)
    e = FlowEnergy(knots=8, n_layers=4).double()
    return e, train_flow(e, torch.tensor(x), loop_phases(x, x), epochs=300, lr=lr, stopping={"rtol": None})


def test_a_diverging_training_steps_back(monkeypatch):
    """At a learning rate far too high the loss jumps by orders of magnitude; train_flow restores and slows down."""
    e, terms = _diverging_training()
    h = terms["history"]
    assert terms["rollbacks"] >= 1 and np.isfinite(terms["J"]) and terms["J"] < h[0]
    assert all(torch.isfinite(p).all() for p in e.parameters())
    monkeypatch.setattr("periodic_ds.energy._flow_train.JUMP", (np.inf, np.inf))  # the same, never stepping back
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


def test_a_file_of_the_network_flow_is_refused_with_a_remedy(flow_model, tmp_path):
    """A model file of the first flow (network couplings, no spline range in its header) is refused: the message
    names the versions and says to refit; nothing else is tried."""
    from periodic_ds import ModelFileError, io

    arrays, fitted = flow_model.system_.to_arrays()
    arrays = {k: v for k, v in arrays.items() if not k.startswith("energy.")}
    arrays.update({"energy.center": np.zeros(2), "energy.angles": np.zeros(8),
                   "energy.couplings.0.l1.weight": np.zeros((32, 1))})
    fitted.pop("flow_bound")
    path = io.save_arrays(tmp_path / "old.safetensors", arrays, {"library_version": "0.2.0", "fitted": fitted,
                                                                  "class": "PeriodicSystem"})
    with pytest.raises(ModelFileError, match="0.2.0 with the flow energy of neural-network couplings.*refit"):
        PeriodicSystem.load(path)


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


def test_geodesic_center_is_the_all_pairs_answer():
    """The rim's Dijkstra with the exactness check returns the all-pairs eccentricity's answer (recomputed here
    with SciPy on the same graph) on a horseshoe, a crescent and a rose."""
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    from periodic_ds.fit._steps import _interior_graph, _interior_grid

    t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    rose = np.c_[np.cos(t), np.sin(t)] * (1 + 0.3 * np.cos(3 * t))[:, None]
    for loop in (_band(0.7, 1.0, 0.0, np.pi), _band(0.8, 1.0, -0.3, np.pi + 0.3), rose):
        n = 48
        x, _, grid, inside = _interior_grid([loop], n, 400, "ij")
        pts, graph, part = _interior_graph(grid, inside)
        ecc = dijkstra(graph, directed=False, indices=part)[:, part].max(axis=1)
        score = np.round((ecc - cKDTree(x).query(pts[part])[0]) / (1e-9 * np.linalg.norm(np.ptp(x, 0))))
        np.testing.assert_array_equal(geodesic_center([loop]), pts[part][np.argmin(score)])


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


def test_flow_phases_are_measured_on_one_lap():
    """Three laps of a circle drawn from angle 0.3: the reference is one whole lap, and a sample's phase is its angle
    from the reference's first sample (up to the polygon's chord: 200 samples a lap, error below 1e-3 rad)."""
    t = 0.3 + np.linspace(0, 6 * np.pi, 600, endpoint=False)
    demo = np.c_[np.cos(t), np.sin(t)]
    lap = reference_lap([demo])
    assert 190 <= len(lap) <= 210  # one lap, cut at a sample of it (split_laps)
    start = np.arctan2(lap[0, 1], lap[0, 0])
    q = np.random.default_rng(0).uniform(0, 2 * np.pi, 50)
    pts = 1.05 * np.c_[np.cos(q), np.sin(q)]
    expected = np.mod(q - start, 2 * np.pi)
    err = np.angle(np.exp(1j * (flow_phases([demo], pts) - expected)))
    assert np.abs(err).max() < 1e-3


def test_reference_lap_is_one_whole_lap_when_the_laps_differ_in_duration():
    """Laps of 40, 90 and 60 samples (no common period): the reference still turns once about the loop's interior."""
    t = np.concatenate([2 * np.pi * (k + np.arange(n) / n) for k, n in enumerate((40, 90, 60))])
    demo = np.c_[1.4 * np.cos(t), 0.5 * np.sin(t)]
    lap = reference_lap([demo])
    # a winding number is an integer; its sum of len(lap) angles (each |θ| ≤ π) rounds by at most len(lap)·π·eps
    assert abs(turns(lap) - 1) <= len(lap) * np.pi * np.finfo(float).eps and 35 <= len(lap) <= 95
    np.testing.assert_allclose(np.abs(signed_area(lap)), np.pi * 1.4 * 0.5, rtol=0.02)  # the ellipse's area


# ---------------------------------------------------------------- the compiled training tier


def _curve_problem(flow, rng, n=70, n_curve=40):
    x = torch.tensor(rng.uniform(-1.5, 1.5, size=(n, 2)))
    theta = torch.tensor(rng.uniform(0, 2 * np.pi, n), requires_grad=True)
    offset = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    return x, theta, offset, n_curve


def _compiled_curve_loss(flow, x, theta, offset, n_curve, level, spread, smoothing, shape=None, shape_weight=0.0):
    """The compiled kernel's curve loss, its gradient (flat layout), and the phases' gradient."""
    from periodic_ds.energy import _flow_numba as K
    from periodic_ds.energy._flow import MAX_LOG_SCALE, kernel_arrays

    flat = flow.flat()
    E = kernel_arrays(flat, flow.knots, flow.n_layers)
    phi = np.arange(n_curve) * (2 * np.pi / n_curve)
    angle = np.concatenate([theta.detach().numpy() + float(offset.detach()), phi])
    m = len(angle)
    gE, g_angle = np.empty_like(E), np.empty(m)
    points, target = (np.zeros((0, 2)), np.zeros(0)) if shape is None else shape
    out = K.curve_loss_grad(E, flow.knots, flow.bound, flow.n_layers, x.numpy(), angle, len(x), np.sqrt(level),
                            spread, smoothing, points, target, shape_weight, True, gE, g_angle,
                            np.empty((flow.n_layers, m, 2)), np.empty((flow.n_layers, m)), *K.sample_grid(x.numpy()))
    grad = np.empty_like(flat)
    K.gradient_to_flat(flat, gE, flow.knots, flow.n_layers, MAX_LOG_SCALE, grad)
    return out, grad, g_angle[:len(x)]


def test_compiled_curve_loss_and_gradient_match_autograd(warped, rng):
    """The kernel's loss, its hand-written reverse pass and autograd's agree to rounding on a warping flow
    (with and without the roughness and the shape term).

    Both evaluate one float64 formula (the same spline cells, the same nearest samples) in different orders: a
    chain of ``~10 L`` operations per point, summed over ``~100`` points, each step amplifying by at most ``e^S``;
    KERNEL_RTOL (1e7 u) against the batch's scale covers it by orders of magnitude.
    """
    flow = FlowEnergy(knots=12, n_layers=6, center=[0.2, -0.1]).double()
    flow.load_state_dict(warped.state_dict())
    x, theta, offset, n_curve = _curve_problem(flow, rng)
    points = rng.uniform(-2.5, 2.5, size=(90, 2))
    target = rng.uniform(0.5, 3.0, size=90)
    for level, spread, smoothing, weight in ((1.0, 1.0, 0.0, 0.0), (1.7, 0.4, 1e-3, 0.0), (1.2, 0.8, 1e-3, 0.7)):
        flow.zero_grad()
        theta.grad = offset.grad = None
        loss, terms = curve_loss(flow, x, theta, offset, level=level, spread=spread, smoothing=smoothing,
                                 n_curve=n_curve, shape_points=torch.tensor(points), shape_target=torch.tensor(target),
                                 shape_weight=weight)
        loss.backward()
        ref = np.concatenate([p.grad.numpy().ravel() for p in (flow.center, flow.angles, flow.scale, flow.shift)])
        (J, on, near, rough, shape), grad, g_theta = _compiled_curve_loss(flow, x, theta, offset, n_curve, level,
                                                                          spread, smoothing, (points, target), weight)
        assert_same_formula(J, float(loss.detach()))
        assert_same_formula([np.sqrt(on), np.sqrt(near)], [terms["curve_rmse"], terms["spread_rmse"]])
        if weight:
            assert_same_formula(np.sqrt(shape), terms["shape_rmse"])
        assert_same_formula(grad, ref)
        assert_same_formula(g_theta, theta.grad.numpy())
        assert_same_formula(g_theta.sum(), float(offset.grad))


def test_nearest_sample_search_is_exact(rng):
    """The spread term's grid search returns brute force's nearest sample (lowest index among equals), for queries
    inside the samples' box, beyond it, far away, on a sample and between duplicated samples."""
    from periodic_ds.energy import _flow_numba as K

    t = rng.uniform(0, 2 * np.pi, 300)
    x = np.c_[np.cos(t), 0.3 * np.sin(t)] + rng.normal(scale=0.02, size=(300, 2))
    x = np.vstack([x, x[:5]])  # exact duplicates: ties
    grid = K.sample_grid(x)
    queries = np.vstack([rng.uniform(-1.5, 1.5, size=(400, 2)), rng.normal(scale=50.0, size=(50, 2)), x[::17],
                         [[1e6, -1e6], [0.0, 0.0]]])
    for q in queries:
        d2 = ((x - q) ** 2).sum(1)
        j, best = K.nearest_sample(q[0], q[1], x, *grid)
        assert j == int(np.argmin(d2)) and best == d2[j]


def test_shape_targets_are_the_signed_distance_and_a_circle_meets_them():
    """The shape term's points carry their signed distance to the demonstration's polyline, which a circle's
    identity flow meets at slope 1 whatever the level (``‖x‖ = √c (1 + s/√c)`` on a circle of radius ``√c``), so
    the term then costs nothing but the polyline's sagitta."""
    from periodic_ds.energy import shape_targets

    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    circle = np.c_[np.cos(t), np.sin(t)]
    pts, signed = shape_targets([np.vstack([circle, circle[:1]])])
    r = np.linalg.norm(pts, axis=1)
    sagitta = (2 * np.pi / 2000) ** 2 / 8  # the polygon lies inside the circle by at most this
    assert np.all(np.abs(signed - (r - 1)) <= sagitta * (1 + 1e-6))
    assert r.min() > 0.7 - 1e-9 and np.abs(r - 1).min() > 0.02  # not deeper than 0.3 inside, not on the loop
    assert (signed > 0).sum() > 0 and (signed < 0).sum() > 0
    flow = FlowEnergy(knots=8, n_layers=2).double()  # all coefficients zero: the identity
    zero = torch.zeros((), dtype=torch.float64)
    for level in (1.0, 2.0):
        # a circle of radius √c about the origin: its signed distances scale with √c
        _, terms = curve_loss(flow, torch.tensor(np.sqrt(level) * circle), torch.tensor(t), zero, level=level,
                              spread=0.0, shape_points=torch.tensor(np.sqrt(level) * pts),
                              shape_target=torch.tensor(np.sqrt(level) * signed), shape_weight=1.0)
        assert terms["shape_rmse"] <= 2 * np.sqrt(level) * sagitta


def test_roughness_is_the_integral_of_the_squared_second_derivative():
    """A B-spline with quadratic coefficients ``c_j = a j²`` is the quadratic itself, ``f'' = 2a/h²``: each of the
    ``K − 1`` interior second differences is its exact ``∫ f''² du`` over one cell; the two end terms see the
    padded end copy (``c₁ − c₀`` and ``c_{K−1} − c_K``)."""
    flow = FlowEnergy(knots=10, n_layers=2).double()
    a = 0.01
    q = a * np.arange(11.0) ** 2
    with torch.no_grad():
        flow.shift[0] = torch.tensor(q)
        flow.scale.zero_()
    h = 2 * flow.bound / flow.knots
    ends = (q[1] - q[0]) ** 2 + (q[-2] - q[-1]) ** 2
    np.testing.assert_allclose(float(flow.roughness()), (9 * (2 * a) ** 2 + ends) / h**3, rtol=1e-12)
    with torch.no_grad():
        flow.shift[0] = 0.7  # a constant: no curvature anywhere, the ends included
    assert float(flow.roughness()) == 0.0


def test_compiled_adam_is_torch_adam(rng):
    """The flat Adam of the compiled training takes torch.optim.Adam's steps (same formulas, float64)."""
    from periodic_ds.energy import _flow_numba as K

    w0 = rng.normal(size=30)
    grads = rng.normal(size=(12, 30))
    ref = torch.nn.Parameter(torch.tensor(w0))
    opt = torch.optim.Adam([ref], lr=0.02)
    flat, m, v = w0.copy(), np.zeros(30), np.zeros(30)
    mask = np.ones(30, np.bool_)
    mask[:4] = False  # frozen entries keep their value and their moments
    for step, g in enumerate(grads, start=1):
        opt.zero_grad()
        ref.grad = torch.tensor(np.where(mask, g, 0.0))
        opt.step()
        K.adam_step(flat, g, m, v, step, 0.02, mask, 0.9, 0.999, 1e-8)
    np.testing.assert_array_equal(flat[:4], w0[:4])
    assert_same_formula(flat[4:], ref.detach().numpy()[4:])


def test_both_backends_train_alike():
    """train_flow on each backend from the same start fits the same ellipse equally well.

    The two backends take the same first step to rounding (their loss and gradient agree, and so does Adam), but a
    training is not a smooth function of its gradients: Adam divides by ``√v`` (a gradient of rounding size
    still takes a step of ``~lr``) and the spread term's nearest sample can switch between two at equal distance,
    so trajectories part after a few steps.  What must agree is the outcome: both fit the ellipse to 2 % of its
    width, their final losses within 20 % of each other, and both stop by the same rule.
    """
    x = _ellipse(120) + np.c_[np.zeros(120), 0.1 * np.sin(3 * np.linspace(0, 2 * np.pi, 120, endpoint=False))]
    terms = []
    for backend in ("compiled", "torch"):
        e = FlowEnergy(knots=12, n_layers=4, center=[0.05, 0.0]).double()
        terms.append(train_flow(e, torch.tensor(x), loop_phases(x, x), epochs=400, backend=backend))
    assert all(t["curve_rmse"] < 0.02 * 3.0 for t in terms)
    assert abs(terms[0]["J"] - terms[1]["J"]) <= 0.2 * max(terms[0]["J"], terms[1]["J"])
    assert all(t["epochs_run"] == len(t["history"]) and t["free_from"] is not None for t in terms)


def test_stopping_rule_ends_each_stage_when_it_has_converged():
    """A stage ends once its lowest loss fell by less than rtol over the last window steps (then the phases free)."""
    from periodic_ds.energy._flow_train import _Stages

    stages = _Stages(1000, 1 / 3, {"window": 100, "rtol": 0.01, "every": 25, "anneal": 0})
    events = []
    for i in range(1000):
        best = 1.0 + 100.0 / (i + 1) if i < 400 else 1.0 + 100.0 / 401  # falls fast, then stays flat
        state = stages.step(i, best)
        if state != "go":
            events.append((i, state))
        if state == "stop":
            break
    (free_at, first), (stop_at, second) = events
    assert first == "free" and second == "stop"
    # flat from step 400: the first test at a multiple of 25 steps with a window of flat values ends stage 1
    assert 400 <= free_at < 400 + 100 + 25
    assert stop_at == free_at + 100  # the second stage is flat from its start: it ends after one window
    budget = _Stages(300, 1 / 3, {"rtol": None})
    states = [budget.step(i, 1.0) for i in range(300)]
    assert states.index("free") == 199 and states[-1] == "stop" and states.count("free") == 1
    # annealing: each convergence of the last stage halves the rate and starts a new window, twice, then stops
    annealed = _Stages(2000, 0.5, {"window": 100, "rtol": 0.01, "every": 25, "anneal": 2})
    marks = []
    for i in range(2000):
        state = annealed.step(i, 1.0)
        if state != "go":
            marks.append((i, state))
        if state == "stop":
            break
    assert [st for _, st in marks] == ["free", "anneal", "anneal", "stop"]
    assert [i for i, _ in marks] == [99, 199, 299, 399]
