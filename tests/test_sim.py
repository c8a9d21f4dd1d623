"""The simulated Panda (periodic_ds.sim): model, controller, outputs, CLI.

Needs MuJoCo and pybullet (``pip install 'periodic-ds[sim]'``); skipped otherwise.
Every run is a few simulated seconds (about 50 µs of wall time per 1 ms step).
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'periodic-ds[sim]'")
pytest.importorskip("pybullet_data", reason="pybullet (the Panda URDF and meshes) is not installed: "
                                            "pip install 'periodic-ds[sim]'")

import mujoco  # noqa: E402

from periodic_ds import sim  # noqa: E402

CENTER = np.array([0.45, 0.0, 0.59])
RADIUS, SPEED, GAIN = 0.05, 0.1, 5.0
TOL = 2e-3  # m: how close the settled end effector must stay to the commanded circle


def circle_xy(x):
    """Limit cycle in x-y: ``(..., 2) -> (..., 2)``, a 5 cm circle around CENTER at 0.1 m/s."""
    d = np.asarray(x, float) - CENTER[:2]
    r = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(r, 1e-9)
    tangent = np.concatenate([-u[..., 1:], u[..., :1]], axis=-1)
    return -GAIN * (r - RADIUS) * u + SPEED * tangent


def circle_3d(x):
    """The same circle in the plane z = 0.59, ``(3,) -> (3,)``."""
    v = np.empty(3)
    v[:2] = circle_xy(x[:2])
    v[2] = -GAIN * (x[2] - CENTER[2])
    return v


class FakePlanarModel:
    """What simulate() needs from a fitted 2-D model, with an analytic V (= 1 on the circle)."""

    n_features_in_ = 2
    level_ = 1.0
    max_speed_ = 0.2

    def velocity(self, x):
        return circle_xy(x)

    def energy(self, x):
        return (np.linalg.norm(np.asarray(x, float) - CENTER[:2], axis=-1) / RADIUS) ** 2


def circle_polyline(n=400):
    th = np.linspace(0.0, 2 * np.pi, n)
    return np.column_stack([CENTER[0] + RADIUS * np.cos(th), CENTER[1] + RADIUS * np.sin(th)])


@pytest.fixture(scope="module")
def controller():
    return sim.PandaVelocityController()


@pytest.fixture(scope="module")
def circle_run(controller):
    return sim.simulate(circle_3d, 6.0, controller=controller)


def test_model_structure_and_home_pose():
    m = sim.load_panda()
    assert (m.nq, m.nv, m.nu) == (7, 7, 7)
    assert m.opt.timestep == pytest.approx(1e-3)
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], sim.JOINT_VELOCITY_LIMITS)
    assert np.all(m.body_gravcomp[1:] == 1.0)
    assert np.all(m.dof_damping > 0)
    ee = sim.site_position(m, sim.Q_HOME)
    # Measured residual: 0.30 mm (site at (0.30689, 0, 0.59028)).
    assert np.linalg.norm(ee - sim.HOME_EE) < 1e-3, ee


def test_circle_is_followed(circle_run):
    res = circle_run
    late = res.t >= 3.0
    d = res.ee_pos[late] - CENTER
    radial = np.abs(np.hypot(d[:, 0], d[:, 1]) - RADIUS)
    assert radial.max() < TOL, radial.max()
    assert np.abs(d[:, 2]).max() < TOL
    speed = np.linalg.norm(res.ee_vel[late], axis=1)
    assert np.abs(speed - SPEED).max() < 0.1 * SPEED
    summary = res.summary(np.column_stack([circle_polyline(), np.full(400, CENTER[2])]))
    assert summary["path_to_demo_space"] == "xyz"
    assert summary["path_to_demo_max"] < TOL
    assert summary["tracking_error_relative"] < 0.05
    assert "V_rel_dev_mean" not in summary  # no energy for a plain callable
    assert np.all(np.isnan(res.V))


def test_recorded_shapes(circle_run):
    res = circle_run
    n = len(res.t)
    assert n == res.n_steps == 6000
    assert res.ee_pos.shape == res.ee_cmd_vel.shape == res.ee_vel.shape == (n, 3)
    assert res.q.shape == res.qdot.shape == (n, 7)
    assert res.V.shape == (n,)
    np.testing.assert_allclose(np.diff(res.t), 1e-3)


def test_orientation_held(controller, circle_run):
    m, data = controller.model, mujoco.MjData(controller.model)
    mats = []
    for q in (circle_run.q[0], circle_run.q[-1]):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        mats.append(data.site(sim.EE_SITE).xmat.reshape(3, 3).copy())
    cos = (np.trace(mats[0].T @ mats[1]) - 1) / 2
    assert np.arccos(np.clip(cos, -1, 1)) < 0.01  # rad


def test_speed_bound_never_exceeded(controller):
    bound = 0.05
    res = sim.simulate(lambda x: np.array([0.0, 1.0, 0.0]), 1.0, max_speed=bound, controller=controller)
    cmd = np.linalg.norm(res.ee_cmd_vel, axis=1)
    assert cmd.max() <= bound * (1 + 1e-12)
    assert res.max_cmd_speed <= bound * (1 + 1e-12) and res.speed_bound == bound
    assert cmd.max() == pytest.approx(bound)
    assert np.linalg.norm(res.ee_vel[res.t > 0.2], axis=1).max() < 1.05 * bound
    assert res.summary()["speed_bound_respected"]


def test_joint_limits_respected(controller):
    # Pushes out of reach and down: the arm stretches into its joint limits.
    res = sim.simulate(lambda x: np.array([0.4, 0.1, -0.4]), 4.0, controller=controller, record_every=5)
    assert not res.joint_limit_violation
    assert res.worst_joint_margin > 0
    lo, hi = controller.q_lo, controller.q_hi
    assert np.all(res.q >= lo) and np.all(res.q <= hi)
    assert np.all(np.abs(res.qdot) <= 1.05 * sim.JOINT_VELOCITY_LIMITS)
    assert np.all(np.isfinite(res.ee_pos))


def test_planar_model_holds_height(controller):
    model = FakePlanarModel()
    res = sim.simulate(model, 5.0, controller=controller, record_every=2)
    assert res.planar and res.z_ref == pytest.approx(sim.site_position(controller.model, sim.Q_HOME)[2])
    assert res.speed_bound == model.max_speed_ and res.max_cmd_speed <= model.max_speed_
    summary = res.summary(circle_polyline())
    assert summary["path_to_demo_space"] == "xy"
    assert summary["path_to_demo_max"] < TOL
    assert summary["z_deviation_max"] < 1e-3
    assert summary["V_rel_dev_max"] < 0.1
    np.testing.assert_allclose(res.V, model.energy(res.ee_pos[:, :2]))
    assert res.level == 1.0


def test_planar_z_ref(controller):
    res = sim.simulate(FakePlanarModel(), 3.0, z_ref=0.55, controller=controller, record_every=10)
    assert abs(res.ee_pos[-1, 2] - 0.55) < 1e-3


def test_bad_fields_raise(controller):
    with pytest.raises(ValueError, match="returned"):
        sim.simulate(lambda x: np.full(3, np.nan), 0.01, controller=controller)
    with pytest.raises(ValueError, match="shape"):
        sim.simulate(lambda x: np.zeros(2), 0.01, controller=controller)
    with pytest.raises(TypeError):
        sim.simulate(object(), 0.01, controller=controller)
    with pytest.raises(ValueError, match="joint limits"):
        sim.simulate(circle_3d, 0.01, q0=np.full(7, 3.5), controller=controller)


def test_write_outputs(tmp_path, controller):
    res = sim.simulate(FakePlanarModel(), 0.5, controller=controller, record_every=10)
    files = sim.write_outputs(res, tmp_path / "out", demonstration=circle_polyline())
    assert set(files) == {"trajectory", "summary", "path3d", "energy", "tracking"}
    with np.load(files["trajectory"]) as z:
        assert set(sim.TRAJECTORY_KEYS) <= set(z.files)
        n = len(res.t)
        assert z["t"].shape == (n,) and z["V"].shape == (n,)
        assert z["ee_pos"].shape == z["ee_cmd_vel"].shape == (n, 3)
        assert z["q"].shape == (n, 7)
        np.testing.assert_array_equal(z["ee_pos"], res.ee_pos)
    summary = json.loads(files["summary"].read_text())
    assert summary["planar"] is True and "path_to_demo_mean" in summary
    for key in ("path3d", "energy", "tracking"):
        assert files[key].name == f"{key}.png" and files[key].read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(f.name for f in files.values())


def test_check_reachable():
    sim.check_reachable(circle_polyline())
    with pytest.raises(ValueError, match="workspace"):
        sim.check_reachable(np.array([[-1.3, -1.2], [1.0, 1.0]]))  # drawing units, not metres


def test_cli_simulate(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from periodic_ds import cli

    model = FakePlanarModel()
    model.demonstrations_ = [circle_polyline()]
    monkeypatch.setattr(cli, "_load_model", lambda path: model)
    out = tmp_path / "cli"
    r = CliRunner().invoke(cli.app, ["simulate", "fake.safetensors", "--seconds", "0.3", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "path_to_demo_mean" in r.output
    assert (out / "trajectory.npz").is_file() and (out / "summary.json").is_file()

    model.demonstrations_ = [np.array([[-1.3, -1.2], [1.0, 1.0]])]
    r = CliRunner().invoke(cli.app, ["simulate", "fake.safetensors", "--seconds", "0.3", "-o", str(out)])
    assert r.exit_code == 2 and "workspace" in r.output


def test_cli_simulate_measures_against_given_data(tmp_path, monkeypatch):
    """``--data``: the distances are to that demonstration, not to what the model learned from."""
    from typer.testing import CliRunner

    from periodic_ds import cli

    model = FakePlanarModel()
    model.demonstrations_ = [circle_polyline()]
    monkeypatch.setattr(cli, "_load_model", lambda path: model)
    wider = CENTER[:2] + (circle_polyline() - CENTER[:2]) * (RADIUS + 0.005) / RADIUS  # 5 mm outside
    np.save(tmp_path / "wider.npy", wider)
    means = {}
    for label, extra in [("own", []), ("wider", ["--data", str(tmp_path / "wider.npy")])]:
        out = tmp_path / label
        r = CliRunner().invoke(cli.app, ["simulate", "m.safetensors", "--seconds", "2", "-o", str(out)] + extra)
        assert r.exit_code == 0, r.output
        means[label] = json.loads((out / "summary.json").read_text())["path_to_demo_mean"]
    assert means["own"] < 0.002
    assert 0.003 < means["wider"] < 0.007


def test_render_frames_offscreen(tmp_path):
    """Rendering runs in a child process: MUJOCO_GL must be set before mujoco is imported."""
    script = textwrap.dedent(f"""
        import sys, numpy as np
        from periodic_ds import sim
        res = sim.simulate(lambda x: np.array([0.0, 0.05, 0.0]), 0.05, record_every=10)
        try:
            files = sim.render_frames(res, {str(tmp_path)!r}, n_frames=2, width=64, height=48)
        except RuntimeError as exc:
            print("NO-GL", exc)
            sys.exit(0)
        print("OK", files["frames"])
    """)
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=os.pathsep.join(
        [str(Path(sim.__file__).parents[2])] + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    if proc.stdout.startswith("NO-GL"):
        pytest.skip(f"no offscreen OpenGL (EGL) here: {proc.stdout.strip()}")
    frames = tmp_path / "frames.png"
    assert frames.read_bytes()[:4] == b"\x89PNG"


def test_tracking_warnings_name_the_scale_and_the_speed():
    """A path 20 mm off a 100 mm loop (20 % > 2 %) and a 50 % velocity miss warn; a close run does not."""
    demo = 0.05 * np.c_[np.cos(np.linspace(0, 2 * np.pi, 100)), np.sin(np.linspace(0, 2 * np.pi, 100))]
    diag = float(np.linalg.norm(demo.max(0) - demo.min(0)))
    good = {"path_to_demo_mean": 0.01 * diag, "tracking_error_relative": 0.05}
    assert sim.tracking_warnings(good, demo) == []
    bad = {"path_to_demo_mean": 0.02, "tracking_error_relative": 0.5}
    texts = sim.tracking_warnings(bad, demo)
    assert len(texts) == 2
    assert "wrong scale" in texts[0] and "units" in texts[0] and "20.0 mm" in texts[0]
    assert "50%" in texts[1]


# ------------------------------------------------------------------ disturbances
LAP_S = 4.0  # s per lap of the synthetic circle below


def _synthetic_circle(theta, radius, n=None):
    """Points at angles ``theta`` (rad) and radii ``radius`` (m) about CENTER in x-y, shape (n, 2)."""
    return np.column_stack([CENTER[0] + radius * np.cos(theta), CENTER[1] + radius * np.sin(theta)])


def test_recovery_measures_closed_form_exponential_return():
    """r = R + a e^{−k (t − t₁)} after a push over [t₀, t₁]: max deviation a, return ln(a / tol) / k, no skip."""
    t = np.arange(0.0, 12.0, 1e-3)
    omega = 2 * np.pi / LAP_S
    a, k, t0, t1 = 0.01, 3.0, 5.0, 5.2
    r = np.full_like(t, RADIUS)
    push = (t >= t0) & (t < t1)
    r[push] += a * (t[push] - t0) / (t1 - t0)
    r[t >= t1] += a * np.exp(-k * (t[t >= t1] - t1))
    path = _synthetic_circle(omega * t, r)
    loop = circle_polyline(2000)[:-1]  # one lap, open: the measures close it
    m = sim.recovery_measures(t, path, loop, t0, t1)
    assert m["max_deviation"] == pytest.approx(a, abs=1e-5)
    assert m["return_time"] == pytest.approx(np.log(a / 2e-3) / k, abs=2e-3)
    assert m["returned_at"] == pytest.approx(t1 + m["return_time"])
    assert m["undisturbed_progress"] == pytest.approx(m["progress"], abs=1e-3)  # rate estimated: 1/4 lap per s
    assert abs(m["phase_shift"]) < 1e-3 and m["skipped_share"] < 1e-3 and not m["skipped"]
    assert sim.phase_rate(t, path, loop, t0) == pytest.approx(1 / LAP_S, rel=1e-3)
    # never back: the radius stays 5 mm out
    r2 = np.where(t >= t1, RADIUS + 0.005, RADIUS)
    never = sim.recovery_measures(t, _synthetic_circle(omega * t, r2), loop, t0, t1)
    assert never["return_time"] is None and never["returned_at"] is None
    assert never["max_deviation"] == pytest.approx(0.005, abs=1e-5)
    # a small push that stays within 2 mm has returned at once
    r3 = RADIUS + 1e-3 * push
    assert sim.recovery_measures(t, _synthetic_circle(omega * t, r3), loop, t0, t1)["return_time"] == 0.0


def test_recovery_measures_hold_resume_or_skip():
    """Held for 1 s of a 4 s lap: resuming where it stopped is 1/4 lap behind, skips nothing; a clock jumps 1/4."""
    t = np.arange(0.0, 10.0, 1e-3)
    omega = 2 * np.pi / LAP_S
    t0, t1 = 5.0, 6.0
    loop = circle_polyline(2000)
    resume = omega * (t - np.clip(t - t0, 0.0, t1 - t0))
    clock = np.where((t >= t0) & (t < t1), omega * t0, omega * t)  # frozen, then where the clock is
    m = sim.recovery_measures(t, _synthetic_circle(resume, RADIUS), loop, t0, t1, held=True, rate=1 / LAP_S)
    assert m["return_time"] == 0.0 and m["skipped_share"] < 1e-3 and not m["skipped"]
    assert m["phase_shift"] == pytest.approx(-0.25, abs=2e-3)
    m = sim.recovery_measures(t, _synthetic_circle(clock, RADIUS), loop, t0, t1, held=True, rate=1 / LAP_S)
    assert m["skipped_share"] == pytest.approx(0.25, abs=2e-3) and m["skipped"]
    assert abs(m["phase_shift"]) < 2e-3
    # the undisturbed run as the reference instead of a rate: the same answer
    und = _synthetic_circle(omega * t, RADIUS)
    m2 = sim.recovery_measures(t, _synthetic_circle(clock, RADIUS), loop, t0, t1, held=True, undisturbed=und)
    assert m2["skipped_share"] == pytest.approx(0.25, abs=2e-3)
    np.testing.assert_allclose(sim.loop_phase(loop[:-1], loop), np.linspace(0, 1, 2000)[:-1], atol=1e-9)


def _outward_push(res, t_push, force):
    """A push of ``force`` N along the circle's outward radius at the arm's position at ``t_push``."""
    d = res.ee_pos[int(np.argmin(np.abs(res.t - t_push)))] - CENTER
    d[2] = 0.0
    return [{"t": t_push, "duration": 0.2, "force": tuple(force * d / np.linalg.norm(d))}]


def test_push_displaces_the_end_effector_within_the_speed_bound(controller, circle_run):
    t_push, bound, seconds = 3.0, 0.2, 4.0
    demo = np.column_stack([circle_polyline(), np.full(400, CENTER[2])])
    undisturbed = sim.simulate(circle_3d, seconds, controller=controller, max_speed=bound)
    base = undisturbed.ee_pos
    shift, dev = {}, {}
    for force in (30.0, 120.0):
        res = sim.simulate(circle_3d, seconds, controller=controller, max_speed=bound,
                           pushes=_outward_push(circle_run, t_push, force))
        assert np.linalg.norm(res.ee_cmd_vel, axis=1).max() <= bound * (1 + 1e-12)
        assert res.max_cmd_speed <= bound * (1 + 1e-12)
        before = res.t < t_push
        np.testing.assert_allclose(res.ee_pos[before], base[before], atol=1e-9)  # nothing before the push
        shift[force] = np.linalg.norm(res.ee_pos - base, axis=1).max()
        summary = res.summary(demo)
        assert summary["speed_bound_respected"]
        (d,) = summary["disturbances"]
        assert d["kind"] == "push" and d["force"] == pytest.approx(res.pushes[0]["force"])
        dev[force] = d["max_deviation"]
        assert d["max_deviation_mm"] == pytest.approx(1e3 * d["max_deviation"])
        assert d["return_time"] is not None and d["return_time"] < 1.0
    assert shift[120.0] > 2 * shift[30.0] > 0
    still = sim.recovery_measures(undisturbed.t, base, demo, t_push, t_push + 0.2)["max_deviation"]
    assert dev[120.0] > dev[30.0] > still, (dev, still)


def test_hold_keeps_the_end_effector_still(controller):
    t_hold, duration = 2.5, 0.5
    res = sim.simulate(circle_3d, 3.5, controller=controller, holds=[{"t": t_hold, "duration": duration}])
    held = (res.t >= t_hold) & (res.t < t_hold + duration)
    assert held.sum() == 500
    assert np.ptp(res.ee_pos[held], axis=0).max() < 1e-12
    assert np.ptp(res.q[held], axis=0).max() < 1e-12
    assert np.abs(res.qdot[held]).max() == 0.0 and np.abs(res.ee_vel[held]).max() == 0.0
    assert np.linalg.norm(res.ee_cmd_vel[held], axis=1).min() > 0.05  # the controller runs on, unaware
    after = res.t >= t_hold + duration + 0.1
    assert np.linalg.norm(res.ee_vel[after], axis=1).min() > 0.05  # released, it moves again
    assert res.holds == ({"t": t_hold, "duration": duration},)
    # an autonomous field resumes where it was held: nothing skipped, behind an undisturbed run by the hold
    (d,) = res.summary(np.column_stack([circle_polyline(), np.full(400, CENTER[2])]))["disturbances"]
    assert d["kind"] == "hold" and d["return_time"] == 0.0 and not d["skipped"]
    lap_s = 2 * np.pi * RADIUS / SPEED
    assert d["phase_shift"] == pytest.approx(-duration / lap_s, abs=0.02)


@pytest.mark.parametrize("kwargs, match", [
    ({"pushes": {"t": 0.1, "duration": 0.1, "force": (1, 0, 0)}}, "list of dicts"),
    ({"pushes": [{"t": 0.1, "duration": 0.1}]}, "missing"),
    ({"pushes": [{"t": 0.1, "duration": 0.1, "force": (1, 0, 0), "torque": 0}]}, "unknown"),
    ({"pushes": [{"t": 0.1, "duration": 0.1, "force": (1, 0)}]}, "3 finite numbers"),
    ({"pushes": [{"t": 0.1, "duration": 0.1, "force": (np.nan, 0, 0)}]}, "3 finite numbers"),
    ({"pushes": [{"t": 0.1, "duration": 0.1, "force": "east"}]}, "3 finite numbers"),
    ({"pushes": [{"t": -0.1, "duration": 0.1, "force": (1, 0, 0)}]}, "t >= 0"),
    ({"holds": [{"t": 0.1, "duration": 0.0}]}, "duration > 0"),
    ({"holds": [{"t": "soon", "duration": 0.1}]}, "must be a number"),
    ({"holds": [{"t": 0.2, "duration": 0.5}]}, "after the end of the run"),
    ({"holds": [{"t": 0.1, "duration": 0.1}, {"t": 0.15, "duration": 0.1}]}, "overlap"),
    ({"holds": [{"t": 0.1, "duration": 0.2}], "pushes": [{"t": 0.2, "duration": 0.05, "force": (1, 0, 0)}]},
     "cannot be pushed"),
])
def test_bad_disturbances_are_refused(controller, kwargs, match):
    with pytest.raises(ValueError, match=match):
        sim.simulate(circle_3d, 0.5, controller=controller, **kwargs)


def test_time_varying_field_gets_the_time_and_a_reference_is_tracked(controller):
    seen = []

    def field(x, t):
        seen.append(t)
        return np.zeros(3)

    field.time_varying = True
    sim.simulate(field, 0.01, controller=controller)
    np.testing.assert_allclose(seen, np.arange(10) * 1e-3, atol=1e-12)
    # a reference moving at 2 cm/s along y from the start, tracked with gain 10/s
    start = controller.reset()
    tt = np.arange(0.0, 3.001, 0.002)
    ref = sim.TrackedReference(tt, start + np.outer(tt, [0.0, 0.02, 0.0]), gain=10.0)
    np.testing.assert_allclose(ref.at(1.001)[0], start + [0.0, 0.02002, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.at(1.001)[1], [0.0, 0.02, 0.0], atol=1e-12)
    res = sim.simulate(ref, 2.0, controller=controller, record_every=10)
    err = np.linalg.norm(res.ee_pos[-1] - ref.at(res.t[-1])[0])
    assert err < 5e-4, err


def test_dmp_field_follows_the_dmp_rollout():
    from periodic_ds import datasets
    from periodic_ds.baselines import RhythmicDMP

    demo = datasets.synthetic("ellipse", noise=0.0)
    dmp = RhythmicDMP().fit(demo)
    x0 = demo.positions[0]
    field = sim.dmp_field(dmp, x0, 2.0, gain=5.0, dt=0.01)
    path = dmp.rollout(x0, t_max=2.0, dt=0.01)
    np.testing.assert_allclose(field.positions, path)
    r, rdot = field.at(1.0)
    np.testing.assert_allclose(field(r, 1.0), rdot)  # on the reference: its velocity alone
    np.testing.assert_allclose(field(r - 0.1, 1.0), rdot + 0.5)


def test_cli_simulate_takes_pushes_and_holds(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from periodic_ds import cli

    model = FakePlanarModel()
    model.demonstrations_ = [circle_polyline()]
    monkeypatch.setattr(cli, "_load_model", lambda path: model)
    out = tmp_path / "cli"
    r = CliRunner().invoke(cli.app, ["simulate", "fake.safetensors", "--seconds", "0.6", "-o", str(out),
                                     "--push", "0.1,0.1,30,0,0", "--hold", "0.3,0.1"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["disturbances"]) == 2
    r = CliRunner().invoke(cli.app, ["simulate", "fake.safetensors", "--seconds", "0.6", "-o", str(out),
                                     "--push", "0.1,0.1,30"])
    assert r.exit_code == 2 and "T,DURATION,FX,FY,FZ" in r.output


@pytest.mark.parametrize("field, max_speed", [(lambda x: np.array([0.0, 3.0, 0.0]), 3.0),
                                              (lambda x: np.array([0.4, 0.1, -0.4]), None)])
def test_measured_joint_speeds_never_exceed_the_velocity_limits(controller, field, max_speed):
    """A command far beyond what the joints can do: some joints saturate, none exceeds its limit.

    The command is capped at ``q̇̄ᵢ − δᵢ``, ``δᵢ = Σ_{j≠i} |Mᵢⱼ| aⱼ / (kvᵢ + bᵢ)`` the most the other joints'
    accelerations (at most ``aⱼ``, the rate limit) can push a velocity servo past its command; the servo's own
    first-order response does not overshoot and the joint damping only lowers the speed, so the measured
    speeds stay at or below the limits with no tolerance beyond rounding.  (Before the rate limit and the
    caps, commanded steps drove them 2.5 % past the limits.)
    """
    res = sim.simulate(field, 3.0, max_speed=max_speed, controller=controller)
    assert np.all(np.abs(res.qdot_cmd) <= sim.JOINT_VELOCITY_LIMITS)
    assert np.abs(res.qdot).max(0).max() > 0.5 * sim.JOINT_VELOCITY_LIMITS.min()  # the test does drive the joints
    assert np.all(np.abs(res.qdot) <= sim.JOINT_VELOCITY_LIMITS * (1 + 1e-12))


def test_cli_simulate_brings_a_model_in_drawing_units_onto_the_arm(tmp_path, small_model):
    """``--scale``/``--offset``: a model fitted on a loop 1 unit across, replayed 0.1 m across at (0.45, 0) m.

    Moved, the arm draws it: the settled end effector runs within 5 mm of the moved demonstration, whose
    centre is 0.45 m from the unmoved one's and which is a tenth of its size, so a scale or offset that was
    not applied cannot pass.
    """
    from typer.testing import CliRunner

    from periodic_ds import cli

    path = tmp_path / "rose.safetensors"
    small_model.save(path)
    out = tmp_path / "moved"
    r = CliRunner().invoke(cli.app, ["simulate", str(path), "--seconds", "6", "-o", str(out), "--scale", "0.1",
                                     "--offset", "0.45,0.0"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["path_to_demo_mean"] < 0.005
    ee = np.load(out / "trajectory.npz")["ee_pos"]
    half = ee[len(ee) // 2:, :2]
    moved = 0.1 * np.asarray(small_model.demonstrations_[0]) + [0.45, 0.0]
    assert np.abs(half.mean(0) - moved.mean(0)).max() < 0.01  # the loop's centre, to 10 % of its size
    r = CliRunner().invoke(cli.app, ["simulate", str(path), "-o", str(out), "--offset", "0.45"])
    assert r.exit_code == 2 and "--offset X,Y" in r.output
    r = CliRunner().invoke(cli.app, ["simulate", str(path), "-o", str(out), "--scale", "-1"])
    assert r.exit_code == 2 and "positive" in r.output


def test_progress_counts_simulated_seconds(controller, capsys):
    """``progress=True``: a bar in simulated seconds on stderr; the run itself is the same as without it."""
    field = lambda x: np.array([0.0, 0.05, 0.0])  # noqa: E731
    quiet = sim.simulate(field, 1.0, controller=controller, record_every=50)
    capsys.readouterr()
    shown = sim.simulate(field, 1.0, controller=controller, record_every=50, progress=True)
    err = capsys.readouterr().err
    assert "simulating" in err and "s simulated" in err
    np.testing.assert_array_equal(shown.ee_pos, quiet.ee_pos)  # same start, same steps: bit for bit
