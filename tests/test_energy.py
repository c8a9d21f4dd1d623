"""Mathematical properties of the learned energy (eqs. 1-3) and its loss."""

import numpy as np
import pytest
import torch

from periodic_ds.energy import EnergyTrainingSet, NeumEnergy, energy_loss, train_energy


def _random_energy(seed, dtype=torch.float64, center=(0.3, -0.2)):
    torch.manual_seed(seed)
    e = NeumEnergy(2, center=center).to(dtype)
    with torch.no_grad():  # make the rotation and radial scaling far from trivial
        for p in e.parameters():
            if p is not e.center:
                p.mul_(2.0)
    return e


@pytest.mark.parametrize("seed", range(3))
def test_gradient_matches_finite_differences(seed, rng):
    e = _random_energy(seed)
    x = torch.as_tensor(rng.uniform(-2, 2, size=(200, 2)))
    _, g = e.energy_and_gradient(x)
    h = 1e-6
    fd = torch.stack([(e(x + h * torch.eye(2)[k]) - e(x - h * torch.eye(2)[k])) / (2 * h) for k in range(2)], -1)
    np.testing.assert_allclose(g.numpy(), fd.detach().numpy(), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("seed", range(5))
def test_positive_definite_with_zero_at_center(seed, rng):
    e = _random_energy(seed)
    with torch.no_grad():
        assert e(e.center).item() == 0.0
        x = torch.as_tensor(rng.uniform(-5, 5, size=(20000, 2)))
        near = e.center + torch.as_tensor(rng.normal(size=(2000, 2))) * 1e-3
        assert (e(x) > 0).all()
        assert (e(near) > 0).all()
        lam = e.scale(e.rotate(x - e.center))
        assert (lam > 0).all()


def test_radially_unbounded():
    e = _random_energy(0)
    with torch.no_grad():
        d = torch.tensor([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 64)], dtype=torch.float64)
        v_far = e(e.center + 1e3 * d)
        assert (v_far > 1e10).all()  # grows like eta^2 r^6


def test_batched_shapes_and_dtypes(rng):
    for dtype in (torch.float32, torch.float64):
        e = _random_energy(1, dtype=dtype)
        x = torch.as_tensor(rng.normal(size=(4, 5, 2)), dtype=dtype)
        v, g = e.energy_and_gradient(x)
        assert v.shape == (4, 5) and g.shape == (4, 5, 2)
        assert v.dtype == dtype and g.dtype == dtype
        flat = e(x.reshape(-1, 2)).reshape(4, 5)
        torch.testing.assert_close(v.detach(), flat.detach())


def test_rotation_preserves_norm(rng):
    e = _random_energy(2)
    x = torch.as_tensor(rng.normal(size=(100, 2)))
    with torch.no_grad():
        torch.testing.assert_close(e.rotate(x).norm(dim=-1), x.norm(dim=-1))


def test_only_planar():
    with pytest.raises(ValueError, match="dim=2"):
        NeumEnergy(3)


def _circle_data(n=100, dtype=torch.float64):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = np.column_stack([np.cos(a), np.sin(a)])
    v = np.column_stack([-np.sin(a), np.cos(a)])
    return EnergyTrainingSet.build([x], [v], dtype=dtype)


def test_training_set_geometry():
    data = _circle_data()
    assert data.orientation == 1.0
    np.testing.assert_allclose(data.normals.numpy(), data.x.numpy(), atol=1e-12)  # outward on a CCW circle
    r = data.grid.norm(dim=-1)
    assert ((data.grid_sign < 0) == (r < 1)).all() and ((r - 1).abs() > 0.09).all()  # 2 band, less the sampling gap
    assert ((data.band.norm(dim=-1) > 1) == (data.band_sign > 0)).all()
    assert len(data.prev) == 99 and (data.curr - data.prev == 1).all()


def test_training_reduces_loss_and_is_seeded():
    data = _circle_data()
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        e = NeumEnergy(2).double()
        before = energy_loss(e, data)[1]["J"]
        terms = train_energy(e, data, epochs=150)
        runs.append(terms["J"])
        assert terms["J"] < 0.5 * before
    assert runs[0] == runs[1]


def test_paper_loss_has_no_shape_terms():
    _, terms = energy_loss(NeumEnergy(2).double(), _circle_data(), mu3=0.0)
    assert "Js" not in terms and set(terms) == {"J1", "Jc", "Jt", "Jtheta", "J"}


# ------------------------------------------------------- compiled training tier
from periodic_ds import runtime  # noqa: E402
from periodic_ds._backend import BACKENDS  # noqa: E402
from periodic_ds._runtime_numba import LAYOUT_BLOCKS  # noqa: E402
from periodic_ds.energy import _fast  # noqa: E402
from periodic_ds.energy._fast import FlatEnergy, energy_layout, layout_offsets  # noqa: E402
from periodic_ds.energy._train import _compiled_loss, _numpy_data  # noqa: E402
from tolerances import KERNEL_RTOL, assert_same_formula  # noqa: E402


def _flat_grad(energy):
    return np.concatenate([p.grad.detach().numpy().ravel() if p.grad is not None else np.zeros(p.numel())
                           for p in energy.parameters()])


def _to_flat_layout(energy, vec):
    """A vector in torch's parameter order -> FlatEnergy's layout."""
    tmp = NeumEnergy(2, width=energy.width, eta=energy.eta).double()
    torch.nn.utils.vector_to_parameters(torch.as_tensor(vec), tmp.parameters())
    return FlatEnergy.from_module(tmp).flat


def test_flat_energy_round_trip():
    e = _random_energy(3)
    before = {k: v.clone() for k, v in e.state_dict().items()}
    fe = FlatEnergy.from_module(e)
    assert fe.size == sum(p.numel() for p in e.parameters())
    fe.flat *= 1.0  # same values written back
    fe.to_module(e)
    assert set(e.state_dict()) == set(before)
    for k, v in e.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    mask = fe.trainable_mask(e)
    assert mask.all()
    e.center.requires_grad_(False)
    assert FlatEnergy.from_module(e).trainable_mask(e).sum() == fe.size - 2


@pytest.mark.parametrize("width", [1, 4, 10])
def test_one_layout_for_training_and_runtime(width):
    """energy_layout tiles the flat vector in order; the run-time kernel gets its offsets from it."""
    e = NeumEnergy(2, width=width).double()
    lay = energy_layout(width)
    assert list(lay)[0] == "center" and set(LAYOUT_BLOCKS) == set(lay)
    stop = 0
    for s, shape in lay.values():
        assert s.start == stop and s.stop - s.start == int(np.prod(shape))
        stop = s.stop
    assert stop == sum(p.numel() for p in e.parameters()) == FlatEnergy(width, 0.1).size
    np.testing.assert_array_equal(layout_offsets(width, LAYOUT_BLOCKS), [lay[n][0].start for n in LAYOUT_BLOCKS])


@pytest.mark.parametrize("width", [1, 3, 10])
def test_runtime_energy_matches_autograd_for_any_width(width, rng):
    """The run-time V/∇V kernel (offsets from energy_layout) against the torch reference, at several widths."""
    e = _random_energy(width, center=(0.1, 0.2)) if width == 10 else NeumEnergy(2, width=width, center=(0.1, 0.2))
    e = e.double()
    gp = type("GP", (), dict(X_=np.zeros((1, 2)), alpha_=np.zeros((1, 3)), y_mean_=np.zeros(3), amplitude_=1.0,
                             length_scale_=1.0))()
    state = runtime.export_runtime(e, gp, orientation=1.0, speed_gain=1.0, rate=1.0, level=1.0, vmax_n=1.0,
                                   tangential="speed")
    x = rng.uniform(-3, 3, size=(300, 2))
    V, g = runtime.energy_and_gradient(state, x)
    Vr, gr = e.energy_and_gradient(torch.as_tensor(x))
    assert_same_formula(V, Vr.detach().numpy())
    assert_same_formula(g, gr.numpy())


@pytest.mark.parametrize("seed", range(3))
def test_closed_form_gradient_matches_autograd(seed, rng):
    e = _random_energy(seed)
    fe = FlatEnergy.from_module(e)
    x = torch.as_tensor(np.concatenate([rng.uniform(-3, 3, size=(500, 2)), e.center.detach().numpy()[None] + 1e-4]))
    v_ref, g_ref = e.energy_and_gradient(x)
    v, g, _ = _fast.forward(fe, x.numpy(), len(x))
    assert_same_formula(v, v_ref.detach().numpy())
    assert_same_formula(g, g_ref.numpy())
    nd = 100  # ∇V at the first nd points only, V at all
    v2, g2, _ = _fast.forward(fe, x.numpy(), nd)
    assert_same_formula(v2, v_ref.detach().numpy())
    assert_same_formula(g2, g_ref.numpy()[:nd])


def _rose_data(dtype=torch.float64):
    from periodic_ds import datasets

    d = datasets.synthetic("rose", n_loops=2, points_per_loop=150, noise=0.002, random_state=1)
    x = np.asarray(d.positions)
    off = x.mean(0)
    s = float(np.sqrt(((x - off) ** 2).sum(-1).mean()))
    return EnergyTrainingSet.build([(x - off) / s], [np.asarray(d.velocities) / s], dtype=dtype)


@pytest.mark.parametrize("loss_kw", [{}, {"mu3": 0.0}, {"use_trend": False, "gamma": 2.0, "mu2": 0.01},
                                     {"margin": 0.2, "radial_step": 0.1, "level": 1.5}])
def test_compiled_loss_and_gradient_match_autograd(loss_kw):
    data = _rose_data()
    e = _random_energy(4, center=data.x.mean(0).numpy() + 0.05)
    gen = torch.Generator().manual_seed(0)
    gi = torch.randperm(len(data.grid), generator=gen)[:300]
    bi = torch.randperm(len(data.band), generator=gen)[:200]
    loss, terms = energy_loss(e, data, grid_index=gi, band_index=bi, **loss_kw)
    loss.backward()
    ref = _to_flat_layout(e, _flat_grad(e))
    fe = FlatEnergy.from_module(e)
    grad = np.zeros(fe.size)
    value = _compiled_loss(fe, _numpy_data(data, np.float64), grid_index=gi.numpy(), band_index=bi.numpy(), grad=grad,
                       **loss_kw)
    assert value == pytest.approx(float(terms["J"]), rel=KERNEL_RTOL)
    assert_same_formula(grad, ref)


@pytest.mark.parametrize("learn_center", [True, False])
def test_compiled_training_follows_the_reference_trajectory(learn_center):
    """float64: same subsets, same Adam steps -> the same loss history and weights up to rounding."""
    data = _rose_data()
    runs = {}
    for backend in ("torch", "compiled"):
        torch.manual_seed(5)
        e = NeumEnergy(2, center=data.x.mean(0).numpy()).double()
        e.center.requires_grad_(learn_center)
        terms = train_energy(e, data, epochs=25, backend=backend, grid_batch=400, band_batch=300)
        runs[backend] = (terms, torch.nn.utils.parameters_to_vector(e.parameters()).detach().numpy())
    (t_ref, p_ref), (t_fast, p_fast) = runs["torch"], runs["compiled"]
    assert_same_formula(t_fast["history"], t_ref["history"])
    assert_same_formula(p_fast, p_ref)
    for k in ("J", "J1", "Jc", "Jt", "Js"):
        assert t_fast[k] == pytest.approx(t_ref[k], rel=KERNEL_RTOL)
    if not learn_center:  # the frozen centre is left untouched by both
        np.testing.assert_array_equal(p_fast[:2], p_ref[:2])
        torch.manual_seed(5)
        np.testing.assert_array_equal(p_fast[:2], NeumEnergy(2, center=data.x.mean(0).numpy()).center.detach().numpy())


def test_compiled_training_float32_stays_close():
    data = _rose_data(torch.float32)
    hist = {}
    for backend in ("torch", "compiled"):
        torch.manual_seed(6)
        e = NeumEnergy(2).float()
        hist[backend] = train_energy(e, data, epochs=10, backend=backend)["history"]
    np.testing.assert_allclose(hist["compiled"], hist["torch"], rtol=2e-5)


def test_backend_choice():
    """One vocabulary (periodic_ds._backend): "compiled" (default) or "torch"; the old names are refused."""
    data = _circle_data()
    assert BACKENDS == ("compiled", "torch")
    for bad in ("jax", "fast", "numpy", None):
        with pytest.raises(ValueError, match="backend"):
            train_energy(NeumEnergy(2).double(), data, epochs=1, backend=bad)
    hist = {}
    for backend in (None, *BACKENDS):
        torch.manual_seed(0)
        kw = {} if backend is None else {"backend": backend}
        hist[backend] = train_energy(NeumEnergy(2).double(), data, epochs=3, **kw)["history"]
    np.testing.assert_array_equal(hist[None], hist["compiled"])
    assert_same_formula(hist["compiled"], hist["torch"])


def test_training_set_subsamples_long_demonstrations():
    a = np.linspace(0, 2 * np.pi * 20, 6000, endpoint=False)
    x = np.column_stack([np.cos(a), np.sin(a)])
    v = np.column_stack([-np.sin(a), np.cos(a)])
    full = EnergyTrainingSet.build([x[:500]], [v[:500]], max_points=2000)
    assert len(full.x) == 500  # below the cap: unchanged
    capped = EnergyTrainingSet.build([x[:4000], x[4000:]], [v[:4000], v[4000:]], max_points=1500)
    assert len(capped.x) == 1500 and len(capped.prev) == 1500 - 2  # pairs stay within each demonstration
    np.testing.assert_allclose(capped.x[0].numpy(), x[0])
    assert len(EnergyTrainingSet.build([x], [v], max_points=None).x) == 6000
