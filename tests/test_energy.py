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
