"""The compiled run-time kernel (periodic_ds.runtime) against the torch reference."""

import io
import os
import time

import numpy as np
import pytest
import torch

from periodic_ds import runtime
from periodic_ds.dynamics import (
    GPVelocityField,
    loop_speed_torch,
    project_velocity,
    tangent_directions,
    tangential_floor,
)
from periodic_ds.integrate import rk4
from tolerances import assert_same_formula, rollout_atol


@pytest.fixture(params=["small_model", "neum_model"])
def either_model(request):
    """The default (flow) model and the paper-energy model: the kernel's two energies."""
    return request.getfixturevalue(request.param)


def _state(model, **kw):
    args = dict(orientation=model.orientation_, speed_gain=model.speed_gain_, rate=model.system_.rate,
                level=model.level_, vmax_n=model.max_speed_ / model.scale_, tangential=model.tangential,
                offset=model.offset_, scale=model.scale_, phase_loop=model.system_.phase_loop,
                phase_speed=model.system_.phase_speed, tangent_band=model.system_.tangent_band_normalised)
    args.update(kw)
    return runtime.export_runtime(model.energy_, model.gp_, **args)


def _reference_torch(model, xn, vmax_n=None, tangential=None, speed_gain=None, rate=None):
    """The planar field (eqs. 10-11, tangential term, far guard) in torch from the model's fitted parts; the
    speed bound, tangential mode, gain and rate default to the model's."""
    vmax_n = model.max_speed_ / model.scale_ if vmax_n is None else vmax_n
    tangential = model.tangential if tangential is None else tangential
    speed_gain = model.speed_gain_ if speed_gain is None else speed_gain
    rate = model.system_.rate if rate is None else rate
    xn = torch.as_tensor(xn, dtype=torch.float64)
    v, g = model.energy_.energy_and_gradient(xn)
    pred = model.gp_.predict_torch(xn)
    o = pred[..., :2]
    if tangential in ("floor", "speed"):
        tan = tangent_directions(g, model.orientation_)
        speed = torch.clamp(pred[..., 2], min=0.0, max=vmax_n)
        o = tangential_floor(o, tan, speed_gain * speed, exact=tangential == "speed")
    elif tangential == "phase":
        tan = tangent_directions(g, model.orientation_)
        nodes = torch.tensor(model.system_.phase_loop)
        speed = loop_speed_torch(nodes, torch.tensor(model.system_.phase_speed), xn,
                                 model.system_.tangent_band_normalised**2)
        o = tangential_floor(o, tan, torch.clamp(speed, min=0.0, max=vmax_n), exact=True)
    b = -(rate / model.level_) * v + rate
    w, feasible = project_velocity(o, g, b, vmax_n)
    xbar = xn - model.energy_.center
    r = xbar.norm(dim=-1, keepdim=True)
    far = (r > 1e3) | ~torch.isfinite(w).all(-1, keepdim=True)
    home = -vmax_n * xbar / torch.where(r > 0, r, torch.ones_like(r))
    w = torch.where(far, torch.nan_to_num(home, nan=0.0), w)
    return w.detach(), feasible & ~far[..., 0]


def _reference(model, xn, *args, **kw):
    w, ok = _reference_torch(model, xn, *args, **kw)
    return w.numpy(), ok.numpy()


def _points(model, rng, n=400):
    c = model.energy_.center.detach().numpy()
    demo = (model.demonstrations_[0] - model.offset_) / model.scale_
    return np.concatenate([
        rng.uniform(-2.5, 2.5, size=(n, 2)),
        demo[rng.choice(len(demo), n // 4)] + rng.normal(scale=0.03, size=(n // 4, 2)),
        c + rng.normal(scale=1e-3, size=(8, 2)),
        [c, c + [2e3, 0.0], c + [0.0, -5e4]],  # the centre, and two far points
    ])


def test_field_matches_the_model(either_model, rng):
    state = _state(either_model)
    xn = _points(either_model, rng)
    w, ok = runtime.field(state, xn)
    ref_w, ref_ok = _reference(either_model, xn)
    assert_same_formula(w, ref_w)
    np.testing.assert_array_equal(ok, ref_ok)
    assert not ok[-2:].any()  # far guard


@pytest.mark.parametrize("tangential", ["phase", "speed", "floor", "none"])
@pytest.mark.parametrize("vmax_scale", [1.0, 0.05])
def test_field_all_branches(either_model, rng, tangential, vmax_scale):
    """Tangential modes, and a speed bound small enough that many states are infeasible."""
    vmax_n = vmax_scale * either_model.max_speed_ / either_model.scale_
    state = _state(either_model, tangential=tangential, vmax_n=vmax_n, speed_gain=1.3, rate=2.0)
    xn = _points(either_model, rng)
    w, ok = runtime.field(state, xn)
    ref_w, ref_ok = _reference(either_model, xn, vmax_n, tangential, speed_gain=1.3, rate=2.0)
    assert_same_formula(w, ref_w)
    np.testing.assert_array_equal(ok, ref_ok)
    if vmax_scale < 1:
        assert (~ok).sum() > 10 and ok.sum() > 0
    # a rescaled vector's norm is exact to a few ulps (u ≈ 1.1e-16)
    assert np.all(np.linalg.norm(w, axis=-1) <= vmax_n * (1 + 1e-12))


def test_energy_and_gradient(either_model, rng):
    state = _state(either_model)
    x = rng.uniform(-3, 3, size=(300, 2))
    V, g = runtime.energy_and_gradient(state, x)
    Vr, gr = either_model.energy_.energy_and_gradient(torch.as_tensor(x))
    assert_same_formula(V, Vr.detach().numpy())
    assert_same_formula(g, gr.numpy())


def test_shapes_and_single_state(small_model, rng):
    state = _state(small_model)
    xn = rng.normal(size=(3, 4, 2))
    w, ok = runtime.field(state, xn)
    assert w.shape == (3, 4, 2) and ok.shape == (3, 4) and ok.dtype == bool
    w1, ok1 = runtime.field(state, xn[1, 2])
    assert w1.shape == (2,) and ok1.shape == ()
    assert_same_formula(w1, w[1, 2])  # one state or a batch: another code path
    with pytest.raises(ValueError, match="shape"):
        runtime.field(state, np.zeros((4, 3)))


def test_field_full_planar_is_the_velocity(small_model, rng):
    state = _state(small_model)
    x = small_model.offset_ + small_model.scale_ * rng.uniform(-2, 2, size=(100, 2))
    v, ok = runtime.field_full(state, x)
    w, ref_ok = _reference(small_model, (x - small_model.offset_) / small_model.scale_)
    assert_same_formula(v, w * small_model.scale_)  # the torch field in user units
    np.testing.assert_array_equal(ok, ref_ok)
    assert_same_formula(v, small_model.velocity(x))  # the model's public velocity
    np.testing.assert_array_equal(ok, small_model.feasible(x))


def _tracking(model, rng, k_track=2.5, vmax=None):
    demo = model.demonstrations_[0]
    pn = (demo - model.offset_) / model.scale_
    z = np.column_stack([np.sin(3 * pn[:, 0]) + 0.2, 0.5 * pn[:, 1] ** 2])  # two tracked coordinates
    track = GPVelocityField(max_points=120, random_state=0).fit(pn, z, center_y=[True, False])
    vmax = 0.6 * model.max_speed_ if vmax is None else vmax
    state = _state(model, track_gp=track, k_track=k_track, vmax=vmax)
    y = np.column_stack([demo[::7], z[::7] + rng.normal(scale=0.3, size=(len(demo[::7]), 2))])
    return state, track, y


def _full_reference(model, state, track, y):
    """Eq. 16 in torch: the model's torch field, the tracking GP's torch mean and Jacobian, one uniform scaling."""
    y = torch.as_tensor(np.asarray(y, float))
    pn = (y[..., :2] - torch.as_tensor(model.offset_)) / model.scale_
    w, ok = _reference_torch(model, pn)
    f, jac = track.predict_and_jacobian_torch(pn)
    zdot = -state.k_track * (y[..., 2:] - f) + (jac @ w[..., None])[..., 0]
    ref = torch.cat([w * model.scale_, zdot], dim=-1).detach().numpy()
    nv = np.linalg.norm(ref, axis=-1, keepdims=True)
    return np.where(nv > state.vmax, ref * state.vmax / nv, ref), ok.numpy(), nv[..., 0]


def test_field_full_tracking(small_model, rng):
    """Eq. 16: ż = −k (z − f(p)) + (∂f/∂p) ṗ/scale, then one uniform scaling to the speed bound."""
    state, track, y = _tracking(small_model, rng)
    assert state.q == 2
    v, ok = runtime.field_full(state, y)
    ref, ref_ok, nv = _full_reference(small_model, state, track, y)
    assert_same_formula(v, ref)
    np.testing.assert_array_equal(ok, ref_ok)
    assert (nv > state.vmax).any()  # the bound was exercised
    # a rescaled vector's norm is exact to a few ulps (u ≈ 1.1e-16)
    assert np.all(np.linalg.norm(v, axis=1) <= state.vmax * (1 + 1e-12))


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_rollout_matches_rk4_of_the_torch_field(small_model, rng, method):
    state, track, y = _tracking(small_model, rng)
    y0 = y[:5]
    out = runtime.rollout(state, y0, 0.02, 40, method=method)
    ref = rk4(lambda s: _full_reference(small_model, state, track, s)[0], y0, 0.02, 40, method=method)
    assert out.shape == (5, 41, 4)
    np.testing.assert_allclose(out, ref, rtol=0, atol=rollout_atol(0.8, state.vmax))
    single = runtime.rollout(state, y0[0], 0.02, 40, method=method)
    np.testing.assert_allclose(single, out[0], rtol=0, atol=rollout_atol(0.8, state.vmax))


def test_planar_rollout_matches_the_model(small_model):
    state = _state(small_model)
    x0 = small_model.demonstrations_[0][[0, 30]]
    ref = small_model.rollout(x0, t_max=1.0, dt=0.02)
    np.testing.assert_allclose(runtime.rollout(state, x0, 0.02, 50), ref, rtol=0,
                               atol=rollout_atol(1.0, small_model.max_speed_))


def test_backend_is_compiled_only(small_model, rng):
    """One vocabulary (periodic_ds._backend); the torch tier is the model's own torch path, not served here."""
    state = _state(small_model)
    xn = rng.normal(size=(5, 2))
    y = small_model.offset_ + xn
    for call in (lambda b: runtime.field(state, xn, backend=b), lambda b: runtime.field_full(state, y, backend=b),
                 lambda b: runtime.energy_and_gradient(state, xn, backend=b),
                 lambda b: runtime.rollout(state, y, 0.01, 2, backend=b)):
        call("compiled")
        with pytest.raises(ValueError, match="torch reference"):
            call("torch")
        for bad in ("numpy", "numba", "auto"):
            with pytest.raises(ValueError, match="backend"):
                call(bad)


def test_kernel_reads_the_layout_it_is_given(neum_model, rng):
    """The kernel takes the paper energy's parameter offsets from state.layout (energy_layout), none of its own."""
    state = _state(neum_model)
    xn = rng.uniform(-2, 2, size=(50, 2))
    pad = 7
    shifted = state._replace(energy=np.concatenate([np.full(pad, np.nan), state.energy]), layout=state.layout + pad)
    for fn in (runtime.energy_and_gradient, runtime.field):
        a, b = fn(state, xn), fn(shifted, xn)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(shifted.center, state.center)


def test_parallel_batches_agree(small_model, rng, monkeypatch):
    state = _state(small_model)
    xn = rng.uniform(-2, 2, size=(3000, 2))
    monkeypatch.setattr(runtime, "PARALLEL_MIN", 1000)
    w_par, ok_par = runtime.field(state, xn)
    monkeypatch.setattr(runtime, "PARALLEL_MIN", 10**9)
    w_ser, ok_ser = runtime.field(state, xn)
    np.testing.assert_array_equal(w_par, w_ser)
    np.testing.assert_array_equal(ok_par, ok_ser)


def test_state_is_plain_numpy(small_model):
    state = _state(small_model)
    for name, value in state._asdict().items():
        assert not isinstance(value, torch.Tensor), name
        if isinstance(value, np.ndarray):
            assert value.dtype == (np.int64 if name == "layout" else np.float64), name
            assert value.flags.c_contiguous, name
    assert state.q == 0
    np.testing.assert_array_equal(state.center, small_model.energy_.center.numpy())


def test_export_validates(small_model):
    with pytest.raises(ValueError, match="tangential"):
        _state(small_model, tangential="sideways")
    with pytest.raises(ValueError, match="vmax_n"):
        _state(small_model, vmax_n=0.0)
    with pytest.raises(ValueError, match="scale"):
        _state(small_model, offset=np.zeros(2), scale=-1.0)


def test_fork_after_a_parallel_kernel_is_safe():
    """A process forked after a multi-threaded batch can still run the kernel (no GNU OpenMP abort)."""
    import multiprocessing

    state = runtime._dummy_state()
    pts = np.random.default_rng(0).uniform(-2, 2, size=(runtime.PARALLEL_MIN + 10, 2))
    runtime.field(state, pts)  # the parallel kernel
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        # the parallel kernel again, in the child (a killed child would leave apply() waiting forever)
        out = pool.apply_async(_child_field, (pts,)).get(timeout=120)
    np.testing.assert_allclose(out, runtime.field(state, pts)[0])


def _child_field(x):
    from periodic_ds import runtime

    return runtime.field(runtime._dummy_state(), x)[0]


def test_first_compile_is_announced_once(monkeypatch, tmp_path):
    """With no cache index on disk the first call says what is happening; later calls and a warm cache are silent."""
    monkeypatch.setattr(runtime, "_ANNOUNCED", [])
    monkeypatch.setattr(runtime.nb.rollout_batch._cache._cache_file, "_index_path", str(tmp_path / "none.nbi"))
    out = io.StringIO()
    assert runtime.announce_first_compile(out, compile_now=False) is True
    assert "compiling the run-time kernels" in out.getvalue() and "first run only" in out.getvalue()
    assert runtime.announce_first_compile(out) is False  # once per process
    monkeypatch.setattr(runtime, "_ANNOUNCED", [])
    (tmp_path / "none.nbi").write_text("")
    assert runtime.announce_first_compile(io.StringIO()) is False  # a warm cache: nothing to say


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("terminal", [False, True])
def test_first_compile_compiles_every_kernel_on_one_line(monkeypatch, tmp_path, terminal):
    """On a cold cache the compile is one message on one line: what it does, then (same line) its time.

    Here the kernels are already loaded, so the warm-up is quick; a slow one is stood in by a warm-up that
    sleeps 10 heartbeats (the training kernels' warm-up by an instant one).  On a terminal the elapsed time is
    rewritten in place (carriage returns, no new line); each update waits at least one heartbeat, so there are at
    most 10 of them, and at least one unless the thread was not woken within 9 heartbeats (0.45 s).  Elsewhere no
    update is written.
    """
    monkeypatch.setattr(runtime, "_ANNOUNCED", [])
    monkeypatch.setattr(runtime.nb.rollout_batch._cache._cache_file, "_index_path", str(tmp_path / "none.nbi"))
    monkeypatch.setattr(runtime, "HEARTBEAT_SECONDS", 0.05)
    monkeypatch.setattr(runtime.shutil, "get_terminal_size", lambda: os.terminal_size((400, 40)))
    calls = []

    def slow_warmup(state=None):
        calls.append(getattr(state, "width", None))
        if state is None:
            time.sleep(0.5)
        return 0.0

    monkeypatch.setattr(runtime, "warmup", slow_warmup)
    monkeypatch.setattr(runtime, "warmup_training", lambda: calls.append("training") or 0.0)
    out = _Terminal() if terminal else io.StringIO()
    assert runtime.announce_first_compile(out) is True
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n")
    assert text.startswith("periodic-ds: compiling the run-time kernels") and " done in " in text
    updates = text.count("\r")
    assert (2 <= updates <= 11) if terminal else updates == 0  # the last "\r" rewrites the line without a time
    assert len(calls) == 3 and calls[-1] == "training"  # the paper's energy's kernels, the flow's, both trainings'


def test_the_flow_stand_in_compiles_and_runs_the_flow_kernels():
    """The flow warm-up state is the identity flow: V is the squared distance to the centre (0, 0)."""
    state = runtime._dummy_state(flow=True)
    x = np.array([[0.3, -0.4], [1.0, 2.0]])
    V, g = runtime.energy_and_gradient(state, x)
    np.testing.assert_allclose(V, (x ** 2).sum(-1), rtol=1e-12)
    np.testing.assert_allclose(g, 2 * x, rtol=1e-12)


def test_rollout_in_blocks_takes_the_same_steps(small_model, rng):
    """With a progress bar the rollout runs in blocks of steps, each from the last one's end: the same result."""
    x0 = small_model.demonstrations_[0][:3] + rng.normal(scale=0.1, size=(3, 2))
    plain = small_model.rollout(x0, t_max=5.0, dt=0.01, progress=False)
    blocks = small_model.rollout(x0, t_max=5.0, dt=0.01, progress=True)
    np.testing.assert_array_equal(blocks, plain)
    np.testing.assert_array_equal(small_model.rollout(x0[0], t_max=0.005, dt=0.01, progress=True), x0[0][None])
