"""Pose skills: orientations in demonstrations, the orientation law (docs/design.md, "Pose skills"), the arm.

The wiping demonstration tilts the tool ±15° about the world x axis as
``15° sin θ`` along a horizontal ellipse within the Panda's reach.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from periodic_ds import PeriodicDS, PeriodicSystem
from periodic_ds.datasets import Demonstration, synthetic_wiping
from periodic_ds.dynamics import OrientationTracker
from periodic_ds.errors import DemonstrationError
from tolerances import KERNEL_RTOL

U = np.finfo(float).eps
K = 5.0  # the law's gain, 1/s
TILT = np.radians(15.0)


@pytest.fixture(scope="module")
def wiping():
    return synthetic_wiping(n_laps=3, n_per_lap=150, period=4.0)


@pytest.fixture(scope="module")
def pose_model(wiping):
    return PeriodicDS(epochs=200, n_init=1, random_state=0, gp_max_points=150, track_max_points=300,
                      track_gain=K).fit(wiping)


@pytest.fixture(scope="module")
def circle_tracker():
    """``r(p)`` of a tool tilting by ``TILT · sin θ`` about x while ``p = (cos θ, sin θ)``, about a tool facing down."""
    th = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    p = np.column_stack([np.cos(th), np.sin(th)])
    rots = Rotation.from_rotvec(TILT * np.sin(th)[:, None] * [1.0, 0.0, 0.0]) * Rotation.from_quat([1.0, 0, 0, 0])
    return OrientationTracker.fit(p, rots, gain=K, max_angular_speed=50.0, max_points=120, random_state=0)


# ------------------------------------------------------------ demonstrations
def test_orientations_are_normalised_made_sign_continuous_and_bad_ones_refused():
    th = np.linspace(0, 4 * np.pi, 100)
    pos = np.column_stack([np.cos(th), np.sin(th)])
    q = Rotation.from_rotvec(0.3 * np.sin(th)[:, None] * [0.0, 1.0, 0.0]).as_quat()
    flipped = q * np.where(np.arange(100) % 3 == 0, -1.0, 1.0)[:, None] * (1 + 5e-4)
    demo = Demonstration(pos, dt=0.02, orientations=flipped)
    assert np.allclose(np.linalg.norm(demo.orientations, axis=1), 1.0, atol=4 * U)
    assert np.all(np.einsum("ij,ij->i", demo.orientations[1:], demo.orientations[:-1]) > 0)
    assert np.allclose(Rotation.from_quat(demo.orientations).as_matrix(), Rotation.from_quat(q).as_matrix(),
                       atol=8 * U)
    assert demo.subsample(2).orientations.shape == (50, 4) and demo.drop(10).orientations.shape == (90, 4)
    for bad, match in [(q[:, :3], r"shape \(100, 4\)"), (q.T, "transposed"), (0 * q, "zero"),
                       (1.01 * q, "not unit"), (np.where(np.arange(100)[:, None] == 7, np.nan, q), "row 7")]:
        with pytest.raises(DemonstrationError, match=match):
            Demonstration(pos, dt=0.02, orientations=bad)


def test_rows_dropped_for_nan_positions_are_dropped_from_the_orientations_too():
    th = np.linspace(0, 4 * np.pi, 100)
    pos = np.column_stack([np.cos(th), np.sin(th)])
    pos[[10, 11, 50]] = np.nan
    q = Rotation.from_rotvec(0.3 * np.sin(th)[:, None] * [1.0, 0.0, 0.0]).as_quat()
    demo = Demonstration(pos, dt=0.02, orientations=q, nan="drop")
    keep = np.setdiff1d(np.arange(100), [10, 11, 50])
    assert np.allclose(demo.orientations, q[keep], rtol=0, atol=4 * U)  # renormalised: a rounding


# ------------------------------------------------------------------ the law
def test_log_map_about_the_mean_and_exp_back_round_trip(rng):
    mean = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
    rots = mean * Rotation.from_rotvec(rng.uniform(-1, 1, (200, 3)))
    r = (mean.inv() * rots).as_rotvec()
    back = mean * Rotation.from_rotvec(r)
    # each composition rounds by a few u; the angle of a near-identity rotation is then ~sqrt(u) at worst
    assert np.all((back.inv() * rots).magnitude() < 1e-7)
    assert np.allclose(Rotation.from_rotvec(r).as_rotvec(), r, atol=64 * U)


def test_the_target_reproduces_the_demonstrated_orientations(circle_tracker):
    th = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    p = np.column_stack([np.cos(th), np.sin(th)])
    want = Rotation.from_rotvec(TILT * np.sin(th)[:, None] * [1.0, 0, 0]) * Rotation.from_quat([1.0, 0, 0, 0])
    # the GP interpolates noise-free data up to its fitted noise level: 0.01° of a 15° tilt
    assert np.degrees((circle_tracker.target(p).inv() * want).magnitude()).max() < 0.01


def test_feed_forward_is_the_angular_velocity_of_the_target(circle_tracker):
    """``ω*`` (central difference on the group) against a finite difference of ``R*(p(t))`` itself."""
    w_rate, h = 1.3, 1e-6
    th = np.linspace(0.1, 6.0, 7)
    p = lambda t: np.column_stack([np.cos(th + w_rate * t), np.sin(th + w_rate * t)])  # noqa: E731
    pdot = w_rate * np.column_stack([-np.sin(th), np.cos(th)])
    numeric = (circle_tracker.target(p(h)) * circle_tracker.target(p(-h)).inv()).as_rotvec() / (2 * h)
    # the reference's own error: h² |ω⃛| ~ 1e-12 truncation, u / h ~ 1e-10 rounding
    assert np.allclose(circle_tracker.target_rate(p(0.0), pdot), numeric, atol=1e-8)


def test_the_orientation_error_decays_as_exp_minus_k_t(circle_tracker):
    """Rollout with the exact law: ``R ← exp(ω dt) R`` while ``p`` moves round the circle at 1.3 rad/s.

    The law gives ``‖e(t)‖ = ‖e₀‖ e^{−kt}`` exactly in continuous time.  The
    group Euler step with ``ω`` held over ``dt`` multiplies ``‖e‖`` by
    ``1 − k dt`` instead of ``e^{−k dt}`` (relative drift ``k² dt t / 2`` after
    ``t``), and holding ``ω*`` over the step while the target turns on adds at
    most ``dt |ω̇*| / (2k)`` (rad) in the decayed steady state.
    """
    dt, t_end, w_rate = 1e-3, 1.0, 1.3
    n = int(round(t_end / dt))
    th0 = np.array([0.0, 2.0, 4.0])
    rot = circle_tracker.target(np.column_stack([np.cos(th0), np.sin(th0)])) * Rotation.from_rotvec(
        np.radians(40.0) * np.array([[0.0, 0.6, 0.8], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    e0 = np.radians(40.0)
    norms = []
    for i in range(n + 1):
        th = th0 + w_rate * i * dt
        p = np.column_stack([np.cos(th), np.sin(th)])
        pdot = w_rate * np.column_stack([-np.sin(th), np.cos(th)])
        norms.append(np.linalg.norm(circle_tracker.error(p, rot), axis=-1))
        rot = Rotation.from_rotvec(circle_tracker.angular_velocity(p, pdot, rot) * dt) * rot
    t = dt * np.arange(n + 1)[:, None]
    exact = e0 * np.exp(-K * t)
    w_dot = TILT * w_rate**2 + (TILT * w_rate) ** 2  # |ω̇*| of a tilt TILT·sin(θ), θ̇ = w_rate (and cross terms)
    tol = e0 * np.exp(-K * t) * K**2 * dt * t / 2 * 1.1 + dt * w_dot / (2 * K) + 1e-9
    assert np.all(np.abs(np.array(norms) - exact) <= tol)


def test_angular_velocity_is_bounded_and_finite_far_away_and_for_any_orientation(circle_tracker, rng):
    p = rng.uniform(-1e6, 1e6, (50, 2))
    w = circle_tracker.angular_velocity(p, rng.uniform(-1e3, 1e3, (50, 2)), Rotation.random(50, random_state=1))
    assert np.all(np.isfinite(w)) and np.all(np.linalg.norm(w, axis=-1) <= 50.0 * (1 + 4 * U))


# ------------------------------------------------------------ fitted system
def test_fit_learns_the_orientation_and_save_load_round_trips(pose_model, wiping, tmp_path):
    system = pose_model.system_
    assert system.attitude is not None
    err = np.degrees((system.orientation_target(wiping.positions).inv()
                      * Rotation.from_quat(wiping.orientations)).magnitude())
    assert err.max() < 0.1  # a noise-free 15° tilt, learned from one lap
    path = system.save(tmp_path / "pose.safetensors")
    loaded = PeriodicSystem.load(path)
    x = wiping.positions[::7]
    rot = Rotation.from_quat(wiping.orientations[::7]) * Rotation.from_rotvec([0.1, -0.2, 0.05])
    assert np.array_equal(loaded.orientation_target(x).as_quat(), system.orientation_target(x).as_quat())
    assert np.array_equal(loaded.angular_velocity(x, rot), system.angular_velocity(x, rot))
    assert loaded.attitude.gain == system.attitude.gain == K


def test_transformed_rotates_the_tool_orientation_and_scales_its_rate(pose_model, wiping):
    system = pose_model.system_
    turn = Rotation.from_rotvec([0.2, -0.4, 0.9])
    s, o, k = 1.3, np.array([0.1, -0.2, 0.05]), 1.7
    moved = system.transformed(scale=s, rotation=turn.as_matrix(), offset=o, tempo=k)
    x = np.array(wiping.positions[::11])  # SciPy's apply refuses read-only arrays
    rot = Rotation.from_quat(wiping.orientations[::11]) * Rotation.from_rotvec([0.2, 0.1, -0.3])
    x2 = s * turn.apply(x) + o
    target = moved.orientation_target(x2)
    # the GP sums of r(p_n) round like any kernel sum (KERNEL_RTOL of their size, |r| <= the 15° tilt)
    assert np.all((target.inv() * turn * system.orientation_target(x)).magnitude() < KERNEL_RTOL * TILT)
    # ω' = k R ω at the image state and orientation (feedback gain k·tempo, ṗ' = k s R ṗ); ω* comes from a
    # central difference with step 1e-5 rad, whose rounding (u / 1e-5 relative) dominates
    w = moved.angular_velocity(x2, turn * rot)
    scale = float(np.abs(w).max())
    assert np.allclose(w, k * turn.apply(system.angular_velocity(x, rot)), rtol=0,
                       atol=(KERNEL_RTOL + 1e3 * U / 1e-5) * scale)
    with pytest.raises(ValueError, match="mirrored"):
        system.transformed(rotation=np.diag([1.0, 1.0, -1.0]))


def test_controller_step_pose_is_finite_and_bounded_for_bad_inputs(pose_model):
    ctl = pose_model.controller()
    bound = ctl.angular_speed_limit
    ok = ctl.step_pose(pose_model.system_.demonstrations[0][0], [1.0, 0.0, 0.0, 0.0])
    assert ok.velocity.shape == (3,) and ok.angular_velocity.shape == (3,) and ok.twist.shape == (6,)
    for x, q in [([np.nan, 0.0, 0.0], [1.0, 0, 0, 0]), ([0.4, 0.0, 0.4], [np.nan, 0, 0, 1.0]),
                 ([1e300, -1e300, 1e300], [0.0, 0, 0, 1.0]), ([0.4, 0.0, 0.4], [0.0, 1.0, 0, 0])]:
        cmd = ctl.step_pose(x, q)
        assert np.all(np.isfinite(cmd.twist))
        assert np.linalg.norm(cmd.angular_velocity) <= bound * (1 + 4 * U)
        assert np.linalg.norm(cmd.velocity) <= ctl.speed_limit * (1 + 4 * U)
        if not np.all(np.isfinite(x + q)):
            assert not ctl.last_state_ok and not cmd.angular_velocity.any()
    with pytest.raises(ValueError, match="no orientation"):
        PeriodicSystem.replace(pose_model.system_, attitude=None).controller().step_pose([0.4, 0, 0.4], [0, 0, 0, 1.0])


def test_controller_holds_its_angular_acceleration_limit(pose_model):
    """``max_angular_acceleration``: ``‖ω_k − ω_{k−1}‖ ≤ a·dt`` every step, through a start 90° off, a sensor
    fault (ω → 0 within the limit) and a tempo change; ``‖ω‖`` stays within its bound throughout."""
    dt, a = 0.001, 2.0
    ctl = pose_model.controller(dt=dt, max_angular_acceleration=a)
    x = np.asarray(pose_model.system_.demonstrations[0][0], float)
    far = [np.sin(np.pi / 4), 0.0, 0.0, np.cos(np.pi / 4)]  # 90° about x from the identity
    inputs = [(x, far)] * 300 + [(x, [np.nan, 0, 0, 1.0])] * 50 + [(x, far)] * 100
    last, steps = np.zeros(3), []
    for k, (xk, qk) in enumerate(inputs):
        if k == 400:
            ctl.modulate(tempo=0.5)  # the angular speed bound halves
        w = ctl.step_pose(xk, qk).angular_velocity
        steps.append(np.linalg.norm(w - last))
        assert np.linalg.norm(w) <= ctl.angular_speed_limit * (1 + 4 * U)
        last = w
    # the speed bound may cut deeper than a·dt only at the step where the tempo lowered it
    assert max(steps[:400] + steps[401:]) <= a * dt * (1 + 4 * U)
    assert max(steps) > 0.5 * a * dt  # the limit was reached: the commands were not all small
    with pytest.raises(ValueError, match="max_angular_acceleration must be positive"):
        pose_model.controller(max_angular_acceleration=-1.0)


# ------------------------------------------------------------ simulated arm
def test_the_simulated_tool_stays_within_3_degrees_of_the_demonstration(pose_model, wiping):
    sim = pytest.importorskip("periodic_ds.sim")
    pytest.importorskip("mujoco")
    res = sim.simulate(pose_model, seconds=8.0, record_every=10)
    summary = res.summary(wiping.positions, orientations=wiping.orientations)
    assert summary["orientation_to_demo_deg_max"] < 3.0
    assert summary["orientation_error_deg_max"] < 3.0
    assert np.all(np.abs(res.qdot) <= sim.JOINT_VELOCITY_LIMITS)
