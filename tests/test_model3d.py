"""The 3-D extension (paper eq. 16): a periodic plane found by PCA plus tracked coordinates."""

import numpy as np
import pytest
import torch

from periodic_ds import Demonstration, ModelFileError, PeriodicDS
from periodic_ds.geometry import point_to_curve_distance
from periodic_ds.metrics import bounding_box_diagonal
from test_transformed import check_equivariance, spatial_rotation
from tolerances import assert_same_formula


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


TILT = _rotation([1.0, 2.0, 0.0], np.deg2rad(35.0))
SHIFT = np.array([0.4, -0.1, 0.5])


def _height(p):
    """Out-of-plane bump of the synthetic curve (in the tilted frame)."""
    return 0.08 * p[..., 0] * p[..., 1] + 0.03 * p[..., 0]


@pytest.fixture(scope="module")
def tilted(rose):
    """The rose loop, bent out of its plane and tilted by 35°, then shifted."""
    p = rose.positions
    local = np.column_stack([p, _height(p)])
    return Demonstration(local @ TILT.T + SHIFT, dt=rose.dt)


@pytest.fixture(scope="module")
def model3d(tilted):
    return PeriodicDS(epochs=300, random_state=0, gp_max_points=150, n_init=1, track_gain=4.0).fit(tilted)


def test_pca_plane_is_the_tilted_plane(model3d):
    normal = model3d.frame_basis_[:, 2]
    assert abs(normal @ TILT[:, 2]) > 0.99
    B = model3d.frame_basis_
    np.testing.assert_allclose(B.T @ B, np.eye(3), atol=1e-12)
    assert np.linalg.det(B) == pytest.approx(1.0)
    assert model3d.n_features_in_ == 3 and model3d.center_.shape == (3,)
    assert model3d.tracker_ is not None


def test_plane_pair_keeps_the_axes(tilted):
    m = PeriodicDS(epochs=5, n_init=1, random_state=0, gp_max_points=60, plane=(0, 2)).fit(tilted)
    np.testing.assert_array_equal(m.frame_basis_, np.eye(3)[:, [0, 2, 1]])
    np.testing.assert_array_equal(m.to_plane(tilted.positions), tilted.positions[:, [0, 2]])


@pytest.mark.parametrize("plane", ["xy", (0, 0), (0, 1, 2), (0, 3), 1.5])
def test_bad_plane(tilted, plane):
    with pytest.raises(ValueError, match="plane"):
        PeriodicDS(epochs=2, n_init=1, plane=plane).fit(tilted)


def test_converges_onto_the_3d_loop(model3d, tilted):
    m = model3d
    demo = tilted.positions
    diag = bounding_box_diagonal(demo)
    rng = np.random.default_rng(3)
    starts = demo.mean(0) + rng.uniform(-0.6, 0.6, size=(6, 3)) * np.ptp(demo, axis=0)
    paths = m.rollout(np.vstack([demo[:1], starts]), t_max=30.0, dt=0.02)
    for p in paths:
        d = point_to_curve_distance(p[-300:], demo)  # the last 6 s
        assert d.mean() < 0.02 * diag and d.max() < 0.06 * diag
        assert abs(m.energy(p[-1]) - m.level_) < 0.02


def test_tracking_error_decays_at_rate_k(model3d, tilted):
    """``e = z − f(p)`` obeys ``ė = −k e`` (eq. 16) while the speed bound is not active.

    RK4 integrates ``p`` and ``z`` apart, so ``e`` follows the exponential up to the integrator's error, which
    grows with how fast ``f(p(t))`` changes (the convergence rate of ``p``, ~14 /s here); at 2 ms steps it is
    below ``1e-5`` of ``e``.
    """
    m = model3d
    start = tilted.positions[5] + 0.02 * m.frame_basis_[:, 2]  # 2 % of the size off the surface
    dt, n = 0.002, 750
    path = m.rollout(start, t_max=n * dt, dt=dt)
    assert np.linalg.norm(m.velocity(path), axis=-1).max() < 0.99 * m.max_speed_
    y = (path - m.frame_origin_) @ m.frame_basis_
    e = y[:, 2] - m.tracker_.predict((y[:, :2] - m.offset_) / m.scale_)[:, 0]
    t = np.arange(n + 1) * dt
    np.testing.assert_allclose(e, e[0] * np.exp(-m.track_gain * t), rtol=1e-5, atol=1e-9)
    assert abs(e[0]) > 0.01


def test_velocity_is_eq16(model3d, rng):
    """The tracked component is ``−k(z − f) + ∇f·ṗ`` with ``∇f`` checked by finite differences."""
    m = model3d
    x = m.from_plane(m.to_plane(m.demonstrations_[0][::20]), offset=0.01)
    v = m.velocity(x)
    assert np.linalg.norm(v, axis=-1).max() < m.max_speed_  # bound not active: eq. 16 exactly
    y = (x - m.frame_origin_) @ m.frame_basis_
    vy = v @ m.frame_basis_
    f = lambda p: m.tracker_.predict((p - m.offset_) / m.scale_)[..., 0]  # noqa: E731
    h = 1e-4 * m.scale_  # the GP's weights are large: a smaller step loses digits to round-off
    grad = np.stack([(f(y[:, :2] + h * e) - f(y[:, :2] - h * e)) / (2 * h) for e in np.eye(2)], axis=-1)
    expected = -m.track_gain * (y[:, 2] - f(y[:, :2])) + (grad * vy[:, :2]).sum(-1)
    np.testing.assert_allclose(vy[:, 2], expected, rtol=1e-6, atol=1e-9)
    # the periodic pair moves exactly as the planar system of its projection
    xn = torch.as_tensor((y[:, :2] - m.offset_) / m.scale_)
    w, _ = m.system_.plane_field_torch(xn)
    assert_same_formula(vy[:, :2], w.detach().numpy() * m.scale_)  # compiled kernel against torch


def test_energy_and_gradient_3d(model3d, rng):
    m = model3d
    x = m.center_ + rng.uniform(-0.8, 0.8, size=(50, 3))
    g = m.energy_gradient(x)
    assert g.shape == (50, 3)
    h = 1e-6
    fd = np.stack([(m.energy(x + h * e) - m.energy(x - h * e)) / (2 * h) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(g @ m.frame_basis_[:, 2], 0.0, atol=1e-12)  # V depends on the plane only
    assert m.energy(m.center_) == pytest.approx(0.0, abs=1e-14)
    assert (m.energy(x) > 0).all()


@pytest.mark.parametrize("scale", [0.0, 1e-9, 1.0, 1e3, 1e6, 1e12, 1e300])
def test_bounded_and_finite_everywhere_3d(model3d, scale, rng):
    m = model3d
    x = m.center_ + scale * rng.standard_normal((200, 3))
    v = m.velocity(x)
    assert np.isfinite(v).all()
    assert (np.linalg.norm(v, axis=-1) <= m.max_speed_ * (1 + 1e-9)).all()
    with pytest.raises(ValueError, match="NaN"):
        m.velocity([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        m.velocity([0.0, 0.0])


def test_forward_matches_velocity_3d(model3d, tilted):
    x = torch.as_tensor(tilted.positions[::30] + 0.01)
    assert_same_formula(model3d(0.0, x).detach().numpy(), model3d.velocity(x.numpy()))


def test_save_load_roundtrip_3d(model3d, tilted, tmp_path):
    path = model3d.save(tmp_path / "m3.safetensors")
    back = PeriodicDS.load(path)
    x = tilted.positions[::10] + 0.02
    np.testing.assert_array_equal(back.velocity(x), model3d.velocity(x))
    np.testing.assert_array_equal(back.center_, model3d.center_)
    assert back.n_features_in_ == 3 and back.track_gain == model3d.track_gain
    data = bytearray(path.read_bytes())
    data[-20] ^= 0xFF
    bad = tmp_path / "edited.safetensors"
    bad.write_bytes(bytes(data))
    with pytest.raises(ModelFileError):
        PeriodicDS.load(bad)


def test_from_plane_lifts_onto_the_tracked_surface(model3d, tilted):
    m = model3d
    p = m.to_plane(tilted.positions)
    lifted = m.from_plane(p)
    np.testing.assert_allclose(m.to_plane(lifted), p, atol=1e-12)
    # the tracker reproduces the demonstrated height within a small fraction of the size
    assert np.abs(lifted - tilted.positions).max() < 0.01 * bounding_box_diagonal(tilted.positions)


def test_fast_velocity_matches_the_torch_reference_3d(model3d, rng):
    m = model3d
    x = m.center_ + rng.uniform(-3, 3, size=(2000, 3)) * m.scale_
    fast, ok_fast = m.system_.velocity_and_feasible(x)
    ref, ok_ref = m.system_.velocity_and_feasible(x, backend="torch")
    assert_same_formula(fast, ref)
    assert (ok_fast == ok_ref).all()


def test_band_samples_copy_heights_across_the_path():
    from periodic_ds.fit import band_samples as _band_samples

    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    p = np.column_stack([np.cos(t), np.sin(t)])
    p = np.vstack([p, p[-1:]])  # a repeated last sample: its (one-sided) difference is zero
    z = np.column_stack([np.sin(3 * np.arange(51)), np.arange(51.0)])
    bp, bz = _band_samples([p], [z], 0.1)
    n, k = len(p), len(p) - 1  # a copy of every sample but the last
    assert bp.shape == (n + k, 2) and bz.shape == (n + k, 2)
    np.testing.assert_array_equal(bp[:n], p)
    copies = bp[n:]
    np.testing.assert_allclose(np.linalg.norm(copies - p[:k], axis=1), 0.1, rtol=1e-12)
    # on a circle the normal is radial (up to the one-sided differences at the ends); sides alternate
    radius = np.linalg.norm(copies, axis=1)
    np.testing.assert_allclose(radius[2:-1:2], 0.9, atol=1e-3)  # n is the tangent turned +90°: inward here
    np.testing.assert_allclose(radius[1:-1:2], 1.1, atol=1e-3)
    np.testing.assert_array_equal(bz[n:], z[:k])
    bp0, bz0 = _band_samples([p], [z], 0.0)
    np.testing.assert_array_equal(bp0, p)
    np.testing.assert_array_equal(bz0, z)


def test_tracker_keeps_the_height_across_the_band(model3d):
    """With ``track_band``, ``f`` at ``p ± band·n`` is the demonstrated height at ``p``."""
    m = model3d
    y = m.system_.frame_coords(m.demonstrations_[0])
    pn = (y[:, :2] - m.offset_) / m.scale_
    t = np.gradient(pn, axis=0)
    n = np.column_stack([-t[:, 1], t[:, 0]]) / np.linalg.norm(t, axis=1, keepdims=True)
    span = np.ptp(y[:, 2])
    for side in (1, -1):
        f = m.tracker_.predict(pn + side * m.track_band * n)[:, 0]
        assert np.abs(f - y[:, 2]).max() < 0.05 * span


@pytest.mark.parametrize("scale, offset, tempo", [(1.8, (0.5, -1.0, 2.0), 1.0), (0.4, (0.0, 0.0, 0.0), 2.5)])
def test_transformed_3d_is_equivariant(model3d, rng, scale, offset, tempo):
    """Rotation, scale, offset and tempo of a tracked skill: the tracked coordinates move with the plane."""
    check_equivariance(model3d.system_, scale, spatial_rotation(), np.array(offset), tempo, rng)
