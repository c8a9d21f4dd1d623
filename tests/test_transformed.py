"""``PeriodicSystem.transformed``: the skill moved, rescaled, rotated and sped up: ``x'(t) = s R x(k t) + o``."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tolerances import KERNEL_RTOL, assert_same_formula, rollout_atol


def _rot2(angle, reflect=False):
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s], [s, c]])
    return r @ np.diag([1.0, -1.0]) if reflect else r


def check_equivariance(system, scale, rotation, offset, tempo, rng):
    """Velocities, energies, speed limit and RK4 rollouts of the transformed system against the original's image.

    The velocity of the image is ``k s R v(x)`` up to the rounding of one
    evaluation (``KERNEL_RTOL`` relative to the largest velocity); RK4 with
    step ``h/k`` on the transformed field takes the image of each step of
    ``h`` on the original (RK4 is equivariant under affine maps of the state
    and a rescaling of time), so rollouts agree to ``rollout_atol`` scaled by
    ``s``.
    """
    new = system.transformed(scale=scale, rotation=rotation, offset=offset, tempo=tempo)
    demo = np.concatenate(system.demonstrations)
    lo, hi = demo.min(0), demo.max(0)
    x = lo + (hi - lo) * rng.uniform(-1.0, 2.0, size=(400, system.n_features))
    x = np.vstack([x, system.center, demo[::25]])
    image = scale * x @ rotation.T + offset
    v, v_new = system.velocity(x), new.velocity(image)
    assert_same_formula(v_new, tempo * scale * v @ rotation.T)
    assert_same_formula(new.energy(image), system.energy(x))
    assert new.speed_limit == pytest.approx(tempo * scale * system.speed_limit, rel=1e-15)
    assert np.all(np.linalg.norm(v_new, axis=-1) <= new.speed_limit * (1 + KERNEL_RTOL))
    assert_same_formula(new.center, scale * rotation @ system.center + offset)
    h, t_max = 0.02, 3.0
    starts = x[::80]
    base = system.rollout(starts, t_max=t_max, dt=h)
    moved = new.rollout(scale * starts @ rotation.T + offset, t_max=t_max / tempo, dt=h / tempo)
    atol = scale * rollout_atol(t_max, system.speed_limit) + KERNEL_RTOL * np.abs(offset).max(initial=0.0)
    np.testing.assert_allclose(moved, scale * base @ rotation.T + offset, rtol=0, atol=atol)
    return new


@pytest.mark.parametrize("scale, angle, reflect, offset, tempo", [
    (1.0, 0.0, False, (0.0, 0.0), 1.0),
    (2.5, 0.7, False, (3.0, -1.0), 1.0),
    (0.3, -2.0, False, (0.0, 5.0), 2.0),
    (1.7, 1.1, True, (-2.0, 0.5), 0.5),   # a mirror image runs the other way round, still exactly
])
def test_planar_transformed_is_equivariant(small_model, rng, scale, angle, reflect, offset, tempo):
    check_equivariance(small_model.system_, scale, _rot2(angle, reflect), np.array(offset), tempo, rng)


def test_transformed_keeps_the_phase_and_survives_save_and_load(small_model, rng, tmp_path):
    system = small_model.system_
    rot, o = _rot2(0.4), np.array([1.0, 2.0])
    new = system.transformed(scale=2.0, rotation=rot, offset=o, tempo=1.5)
    x = system.demonstrations[0][::40]
    if system.phase_loop is not None:
        # the same phase, up to the rounding of the moved coordinates (compared on the circle: 2π ≡ 0)
        gap = np.angle(np.exp(1j * (new.phase(2.0 * x @ rot.T + o) - system.phase(x))))
        assert np.abs(gap).max() <= KERNEL_RTOL * 2 * np.pi
        assert new.lap_time == pytest.approx(system.lap_time / 1.5, rel=1e-12)
    back = type(system).load(new.save(tmp_path / "moved.pds"))
    np.testing.assert_array_equal(back.velocity(x), new.velocity(x))
    # transforms compose: undoing one gives the original field back, to rounding
    undo = new.transformed(scale=0.5, rotation=rot.T, offset=-0.5 * rot.T @ o, tempo=1 / 1.5)
    assert_same_formula(undo.velocity(x), system.velocity(x))


def test_transformed_refuses_bad_arguments(small_model):
    system = small_model.system_
    with pytest.raises(ValueError, match="positive"):
        system.transformed(scale=0.0)
    with pytest.raises(ValueError, match="positive"):
        system.transformed(tempo=-1.0)
    with pytest.raises(ValueError, match="orthogonal"):
        system.transformed(rotation=[[1.0, 0.2], [0.0, 1.0]])
    with pytest.raises(ValueError, match="shape"):
        system.transformed(rotation=np.eye(3))
    with pytest.raises(ValueError, match="offset"):
        system.transformed(offset=[1.0, 2.0, 3.0])


def spatial_rotation():
    """A generic 3-D rotation (scipy's ``Rotation``)."""
    return Rotation.from_euler("zyx", [0.6, -0.4, 1.1]).as_matrix()
