"""How a state comes back to the loop: the rate from the period, the fade off the loop, no detours."""

import warnings

import numpy as np
import pytest
import torch

from periodic_ds import PeriodicDS, datasets
from periodic_ds.dynamics import loop_geometry, nearest_on_loop, tangent_directions
from periodic_ds.metrics import detours, ring_starts
from periodic_ds.verify import verify

U = np.finfo(float).eps


def test_default_rate_is_convergence_per_radian_of_phase(small_model, rose):
    """``rate=None``: ``d = c · max(convergence · 2π / T, min_rate)``; a number overrides it; tempo scales it with
    every rate."""
    s = small_model.system_
    assert small_model.rate is None and small_model.convergence == 12.0 and small_model.min_rate == 0.0
    assert s.rate == pytest.approx(12.0 * 2 * np.pi / s.period * s.level, rel=1e-12)
    slow = PeriodicDS(convergence=1.0, min_rate=12.0, epochs=20, n_init=1, random_state=0,
                      tangential="none").fit(rose)
    assert slow.system_.rate == pytest.approx(12.0 * slow.system_.level, rel=1e-12)  # 2π/T < 12 /s: the floor
    assert slow.system_.period > 2 * np.pi / 12.0
    fixed = PeriodicDS(rate=5.0, epochs=20, n_init=1, random_state=0, tangential="none").fit(rose)
    assert fixed.system_.rate == 5.0
    fast = s.with_tempo(2.0)
    x = s.demonstrations[0][::30] * 1.3  # off the loop: the normal part carries the rate
    np.testing.assert_allclose(fast.velocity(x), 2.0 * s.velocity(x), rtol=0, atol=64 * U * fast.speed_limit)
    with pytest.raises(ValueError, match="rate"):
        PeriodicDS(rate=-1.0).fit(rose)
    with pytest.raises(ValueError, match="convergence"):
        PeriodicDS(convergence=0.0).fit(rose)
    with pytest.raises(ValueError, match="min_rate"):
        PeriodicDS(min_rate=-1.0).fit(rose)


def _tangential_speed(system, x):
    """The velocity's component along the level set (in the direction of travel), normalised units."""
    xn = system.normalised_plane(x)
    _, g = system.energy_model.energy_and_gradient(torch.as_tensor(xn))
    t = tangent_directions(g, system.orientation).numpy()
    return (system.velocity(x) / system.scale * t).sum(-1)


def test_the_loop_speed_fades_with_the_distance_to_the_loop(small_model):
    """Off the loop the speed along the level set is the loop's speed times ``δ² / (δ² + d²)`` (where the bound
    leaves it alone), and with ``tangent_band = 0`` it is the loop's speed itself: the normal part is the same."""
    s = small_model.system_
    g = loop_geometry(s.phase_loop)
    demo = s.demonstrations[0]
    center = demo.mean(0)
    x = center + (demo[::12] - center) * 1.08  # a little outside the loop
    d = nearest_on_loop(g, s.normalised_plane(x))[2]
    delta = s.tangent_band_normalised
    assert delta > 0 and 0.2 * delta < np.median(d) < 5 * delta  # the fade is well measurable here
    plain = s.replace(tangent_band=0.0)
    faded, full = _tangential_speed(s, x), _tangential_speed(plain, x)
    below = np.linalg.norm(plain.velocity(x), axis=1) < 0.99 * s.max_speed  # the bound does not shrink them
    assert below.sum() >= 5
    expected = full * delta**2 / (delta**2 + d**2)
    np.testing.assert_allclose(faded[below], expected[below], rtol=1e-9, atol=1e-12 * np.abs(full).max())
    # only the tangential part changes: the correction's normal part (eq. 15) is the same
    xn = torch.as_tensor(s.normalised_plane(x))
    _, grad = s.energy_model.energy_and_gradient(xn)
    normal = lambda sys: (sys.velocity(x) / sys.scale * grad.numpy()).sum(-1)  # noqa: E731
    np.testing.assert_allclose(normal(s)[below], normal(plain)[below], rtol=1e-9, atol=1e-12)


def test_detours_of_known_paths():
    """The measure against hand-made paths: a straight approach has none, an excursion has its height, and the
    allowance of the loop forgives a loop that runs farther from the demonstration than the start did."""
    demo = np.c_[np.linspace(0, 1, 101), np.zeros(101)]  # a straight demonstration, diagonal 1
    t = np.linspace(0, 1, 50)
    straight = np.c_[0.5 + 0 * t, 0.3 * (1 - t)]  # from 0.3 above the path straight down to it
    bump = np.c_[0.5 + 0 * t, 0.1 + 0.2 * np.sin(np.pi * t)]  # starts 0.1 away, climbs to 0.3, back to 0.1
    out = detours(np.stack([straight, bump]), [demo])
    np.testing.assert_allclose(out["growth"], [0.0, 0.2], atol=1e-3)  # resampling: within half a step
    assert out["worst_index"] == 1
    loop = np.c_[np.linspace(0.4, 0.6, 20), np.full(20, 0.3)]  # a settled loop 0.3 above the path
    onto = np.c_[0.5 + 0 * t, 0.3 * t]  # from the path up onto that loop
    assert detours(onto[None], [demo])["worst"] == pytest.approx(0.3, abs=1e-3)
    assert detours(onto[None], [demo], loop=loop)["worst"] == pytest.approx(0.0, abs=1e-3)


def test_ring_starts_lie_on_the_ellipse():
    demo = np.c_[np.cos(np.linspace(0, 6, 50)) * 2 + 1, np.sin(np.linspace(0, 6, 50)) - 3]
    lo, hi = demo.min(0), demo.max(0)
    r = ring_starts(demo, 16, 1.5)
    q = (r - (lo + hi) / 2) / (1.5 * (hi - lo) / 2)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=1e-12)
    assert len(r) == 16


@pytest.fixture(scope="module")
def j_shape():
    try:
        return datasets.load("J_shape")
    except FileNotFoundError:
        pytest.skip("shared data folder not present: J_shape is one of its recordings")


def test_the_detour_check_catches_the_gradient_paths_of_a_notch(j_shape):
    """J_shape's notch: without the shape term, at the last release's rate and without the fade, a start in
    the notch follows ∇V to the hook's far side, over 2 % of the diagonal farther from the demonstration;
    the default passes."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        default = PeriodicDS(random_state=0).fit(j_shape)
        bare = PeriodicDS(random_state=0, flow_shape=0.0, rate=3.0, tangent_band=0.0).fit(j_shape)
    assert default.training_["energy"] == bare.training_["energy"] == "flow"
    assert verify(default, checks=("detour",))["detour"].passed
    check = verify(bare, checks=("detour",))["detour"]
    assert not check.passed and check.value > 0.02, check.message
