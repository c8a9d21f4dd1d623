"""Fast run-time kernel of the controller: ``ẋ = o(x) + u(x)`` without torch or autograd.

:func:`export_runtime` copies a fitted energy, GP and controller settings into
a :class:`RuntimeState` (contiguous float64 NumPy arrays, the int64 parameter
layout and scalars).  Then

* :func:`field` is the corrected planar field of eqs. 10-11 (normalised
  states ``(..., 2)`` -> velocity ``(..., 2)`` and feasibility mask ``(...)``),
  equal to the fitted model's torch field up to rounding;
* :func:`field_full` is the velocity of eq. 16 in user units for
  coordinates ``y = [p, z]`` (periodic pair ``p`` and ``q`` tracked
  coordinates ``z``);
* :func:`rollout` integrates :func:`field_full` with fixed-step RK4 or Euler
  (all steps inside the kernel);
* each of these three takes ``reference``, the phase reference of
  synchronised replay (phase law only; :mod:`periodic_ds.dynamics._sync`);
* :func:`energy_and_gradient` is ``V`` and ``∇V`` of the energy.

Backend
-------
The kernels are numba's (``@njit(cache=True)``: compiled once, then loaded
from numba's on-disk cache), tested against the torch reference.  Every
function takes ``backend="compiled"`` (:mod:`periodic_ds._backend`); the
torch reference is not served here: it is the fitted model's own torch path
(``NeumEnergy.energy_and_gradient``, ``GPVelocityField.predict_torch`` and
the model's field built from them).

Semantics (per state ``x_n``, normalised units)
-----------------------------------------------
``V, g = V(x_n), ∇V(x_n)``; ``[o, s] = GP mean`` (RBF kernel
``amplitude² exp(−d²/2ℓ²) @ α + y_mean``); with ``tangential`` "floor",
"speed" or "phase", ``t̂ = tangent_directions(g, orientation)``,
``s ← speed_gain · clip(s, 0, v̄_n)`` ("floor", "speed") or ``s ← clip(s_loop(x_n),
0, v̄_n)`` ("phase": :func:`periodic_ds.dynamics.loop_speed_torch`) and
``o ← tangential_floor(o, t̂, s, exact=(tangential != "floor"))``; ``b = −(rate/level) V + rate``;
``w, feasible = project_velocity(o, g, b, v̄_n)``; far from the centre
(``‖x_n − x_c‖ > 1e3``, evaluated so that it cannot overflow) or where ``w`` is not finite,
``w = −v̄_n (x_n − x_c)/‖x_n − x_c‖`` and ``feasible = False``.

Tracking (eq. 16), :func:`field_full`: ``p_n = (y[:2] − offset)/scale``,
``ṗ = w(p_n)·scale``, ``ż = −k_track (z − f(p_n)) + (∂f/∂p_n) w(p_n)`` with
``f`` the tracking GP (inputs ``p_n``, outputs in user units), ``v = [ṗ, ż]``
and, if ``‖v‖ > vmax``, ``v ← v · vmax/‖v‖`` (a uniform scaling keeps the
signs of ``V̇`` and of the tracking error's decay).

Synchronised replay (``reference`` given): under the phase law, ``s_loop`` is
replaced by ``r_j (ψ̇_ref + K wrap(ψ_ref − ψ(x)))`` before the fade and the clip
(:func:`periodic_ds.dynamics.sync_speed_torch`; ``K = sync_gain · Ω``, ``Ω``
the law's own clock rate).  Without it the kernel runs the autonomous law
above, bit for bit.

Tempo: ``export_runtime(..., tempo=k)`` multiplies every rate of the law by
``k`` (the GP outputs, ``rate``, the speed bounds, the loop speeds,
``k_track`` and the synchronisation gain ``K``), which is exactly
``v ← k v``: the same paths, ``k`` times as fast (a synchronised rollout
then follows its reference ``k`` times as fast as well).
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from typing import NamedTuple

import numpy as np
from tqdm.auto import tqdm

from . import _runtime_numba as nb
from ._backend import COMPILED, DEFAULT_BACKEND, check_backend
from .dynamics import loop_clock, loop_geometry
from .energy import warmup_training
from .energy._fast import FlatEnergy, layout_offsets
from .energy._flow import flow_layout, kernel_arrays

__all__ = ["RuntimeState", "export_runtime", "field", "field_full", "rollout", "energy_and_gradient", "warmup",
           "PARALLEL_MIN"]

_MODES = {"none": 0, "floor": 1, "speed": 2, "phase": 3}
#: batches at least this large use the multi-threaded kernel
PARALLEL_MIN = 4096


class RuntimeState(NamedTuple):
    """Everything the kernel needs, as float64 arrays and Python scalars (no torch).

    ``energy`` is the flat parameter vector of the energy in the layout of
    :func:`periodic_ds.energy._fast.energy_layout` and ``layout`` (int64) the
    start offsets in it of the blocks ``_runtime_numba.LAYOUT_BLOCKS``; ``gp_*`` the GP of
    ``[o_x, o_y, speed]`` on normalised positions; ``track_*`` the tracking GP
    (``q = track_alpha.shape[1]`` outputs, zero columns without tracking);
    ``energy_kind`` is "neum" (eqs. 1-3) or "flow"
    (:class:`periodic_ds.energy.FlowEnergy` in its kernel form
    ``FlowEnergy.kernel_arrays()``: ``n_layers`` couplings whose splines have
    ``width`` intervals, ``phi_center = Φ(x_c)``, ``layout`` all zeros: the
    centre leads the vector); ``phase (M, 6)`` the phase law's loop (nodes, edges, ``1/len²``, node
    speeds; ``(0, 6)`` unless ``tangential="phase"``); ``clock (M, 3)`` its clock
    (:meth:`periodic_ds.dynamics.LoopClock.kernel_array`: ``ψ_j, Δψ_j, r_j``; ``(0, 3)``
    without the phase law) and ``sync_gain`` the gain ``K`` (1/s, tempo
    included) of synchronised replay; ``tempo`` the factor
    already applied to every rate; ``scalars`` packs the scalars for the
    compiled kernels.
    """

    energy: np.ndarray
    layout: np.ndarray
    width: int
    eta: float
    ln_eps: float
    gp_X: np.ndarray
    gp_alpha: np.ndarray
    gp_y_mean: np.ndarray
    gp_amplitude: float
    gp_length_scale: float
    orientation: float
    speed_gain: float
    rate: float
    level: float
    vmax_n: float
    tangential: str
    offset: np.ndarray
    scale: float
    vmax: float
    track_X: np.ndarray
    track_alpha: np.ndarray
    track_y_mean: np.ndarray
    track_amplitude: float
    track_length_scale: float
    k_track: float
    phase: np.ndarray
    clock: np.ndarray
    sync_gain: float
    tempo: float
    energy_kind: str
    n_layers: int
    phi_center: np.ndarray
    scalars: np.ndarray

    @property
    def q(self) -> int:
        """Number of tracked coordinates."""
        return int(self.track_alpha.shape[1])

    @property
    def center(self) -> np.ndarray:
        """Centre ``x_c`` of the energy (normalised units)."""
        c = int(self.layout[nb.L_CENTER])
        return self.energy[c:c + 2].copy()


def _gp_arrays(gp, n_in=2):
    if gp is None:
        return np.zeros((0, n_in)), np.zeros((0, 0)), np.zeros(0), 1.0, 1.0
    X = np.ascontiguousarray(gp.X_, float)
    A = np.ascontiguousarray(np.asarray(gp.alpha_, float).reshape(len(X), -1))
    m = np.ascontiguousarray(np.asarray(gp.y_mean_, float).reshape(-1))
    if X.ndim != 2 or X.shape[1] != n_in:
        raise ValueError(f"the GP must have {n_in}-D inputs, got X of shape {X.shape}")
    return X, A, m, float(gp.amplitude_), float(gp.length_scale_)


_ANNOUNCED = []  # one message per process


#: Seconds between the updates of the compile message's elapsed time (on a terminal).
HEARTBEAT_SECONDS = 5.0


def announce_first_compile(stream=None, *, compile_now: bool = True) -> bool:
    """On a cold cache, say that the compiled kernels are being built, build them, and say when they are done.

    numba compiles the kernels on their first call and caches them on disk
    beside the package; a cold first run is otherwise a silent minute.  So,
    once per process and only when the cache is missing, this writes one
    line saying what is happening and roughly how long it takes, compiles
    every run-time kernel at once (:func:`warmup`, for both energies) and
    both energies' training kernels (:func:`~periodic_ds.energy.warmup_training`), and
    ends the same line with the time it took.  On a terminal the line shows
    the elapsed time, rewritten in place every :data:`HEARTBEAT_SECONDS`;
    elsewhere (a log, a pipe) it is written once, in two parts.  The fit
    calls this before its first candidate, so that the message stands on
    its own line, above any progress bar, and forked workers find the
    kernels compiled.  ``compile_now=False`` only writes the message.
    Returns whether anything was written (``False`` when the cache exists,
    after the first call, or when numba's cache cannot be located).
    """
    if _ANNOUNCED:
        return False
    _ANNOUNCED.append(True)
    try:
        index = nb.rollout_batch._cache._cache_file._index_path  # numba's on-disk cache index of one kernel
    except AttributeError:
        return False
    if os.path.exists(index):
        return False
    out = sys.stderr if stream is None else stream
    head = ("periodic-ds: compiling the run-time kernels and the training kernels (first run only, from 20 s to 2 "
            "minutes; cached in "
            f"{os.path.dirname(index)})")
    if not compile_now:
        print(head, file=out, flush=True)
        return True
    # rewritten in place only on a terminal wide enough for the whole line (a carriage return goes back one row)
    terminal = bool(getattr(out, "isatty", lambda: False)()) and len(head) + 24 <= shutil.get_terminal_size().columns
    print(head + " ...", end="", file=out, flush=True)
    done = threading.Event()
    t0 = time.perf_counter()

    def heartbeat():  # the same line, with the time so far
        while not done.wait(HEARTBEAT_SECONDS):
            print(f"\r{head} ... {time.perf_counter() - t0:.0f} s", end="", file=out, flush=True)

    beat = threading.Thread(target=heartbeat, daemon=True)
    if terminal:
        beat.start()
    try:
        warmup()
        warmup(_dummy_state(flow=True))
        warmup_training()
    finally:
        done.set()
        if terminal:
            beat.join()
            print(f"\r{head} ...", end="", file=out, flush=True)
    print(f" done in {time.perf_counter() - t0:.0f} s", file=out, flush=True)
    return True


def export_runtime(energy, gp, *, orientation, speed_gain, rate, level, vmax_n, tangential,
                   track_gp=None, k_track=1.0, offset=None, scale=1.0, vmax=None, phase_loop=None,
                   phase_speed=None, tempo=1.0, tangent_band=0.0, sync_gain=0.0, clock=None) -> RuntimeState:
    """Copy a fitted model's parts into a :class:`RuntimeState`.

    Parameters
    ----------
    energy : NeumEnergy, FlatEnergy or FlowEnergy
        The learned energy (normalised coordinates).
    gp : GPVelocityField
        GP of ``[o_x, o_y, speed]`` on normalised positions (``PeriodicDS.gp_``).
    orientation, speed_gain, rate, level, vmax_n : float
        ``PeriodicDS.orientation_``, ``speed_gain_``, ``rate``, ``level_`` and
        ``max_speed_ / scale_``.
    tangential : {"phase", "speed", "floor", "none"}
    track_gp : GPVelocityField, optional
        Tracking GP for :func:`field_full`: inputs normalised ``p_n (2)``,
        outputs ``f (q)`` in user units.
    k_track : float
        Gain of the tracking error.
    offset : array (2,), optional
        Offset of the normalisation ``p_n = (y[:2] − offset)/scale`` of
        :func:`field_full` and :func:`rollout` (``PeriodicDS.offset_``; default 0).
    scale : float
        Its scale (``PeriodicDS.scale_``; default 1).
    vmax : float, optional
        Speed bound of the full velocity in user units (default ``vmax_n · scale``).
    phase_loop : array (M, 2), phase_speed : array (M,)
        The phase law's loop nodes (normalised) and node speeds (normalised
        units per second); required with ``tangential="phase"``.
    tempo : float
        Multiplies every rate of the law (see the module docstring); ``> 0``.
    tangent_band : float
        ``δ`` (normalised units) of the phase law's fade: its speed is
        ``s · δ² / (δ² + d²)`` at distance ``d`` from its loop; ``0``: no fade.
    sync_gain : float
        The synchronisation gain per radian of the clock (dimensionless,
        ``≥ 0``): ``K = sync_gain · clock.omega · tempo`` (1/s).
    clock : periodic_ds.dynamics.LoopClock, optional
        The clock phases along the loop for synchronised replay (default:
        the law's own timing, :func:`periodic_ds.dynamics.loop_clock`).
    """
    announce_first_compile()
    if tangential not in _MODES:
        raise ValueError(f"tangential must be one of {sorted(_MODES)}, got {tangential!r}")
    kind = getattr(energy, "kind", "neum")
    bound = 0.0
    if kind == "flow":
        flat = np.ascontiguousarray(energy.kernel_arrays(), np.float64)
        width, n_layers, eta, ln_eps = int(energy.knots), int(energy.n_layers), 0.0, 0.0
        bound = float(energy.bound)
        layout = np.zeros(len(nb.LAYOUT_BLOCKS), np.int64)  # only L_CENTER is read: the centre leads the vector
        phi_c = nb.flow_transform(flat, width, n_layers, bound, np.ascontiguousarray(flat[None, :2]))[0][0]
    else:
        fe = energy if isinstance(energy, FlatEnergy) else FlatEnergy.from_module(energy, dtype=np.float64)
        flat = np.ascontiguousarray(fe.flat, np.float64).copy()
        width, n_layers, eta, ln_eps = int(fe.width), 0, float(fe.eta), float(fe.ln_eps)
        layout = layout_offsets(fe.width, nb.LAYOUT_BLOCKS)
        phi_c = np.zeros(2)
    offset = np.zeros(2) if offset is None else np.ascontiguousarray(np.asarray(offset, float).reshape(2))
    scale = float(scale)
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"scale must be positive, got {scale}")
    vmax_n = float(vmax_n)
    if not vmax_n > 0:
        raise ValueError(f"vmax_n must be positive, got {vmax_n}")
    vmax = vmax_n * scale if vmax is None else float(vmax)
    tempo = float(tempo)
    if not (np.isfinite(float(tangent_band)) and float(tangent_band) >= 0):
        raise ValueError(f"tangent_band must be finite and non-negative, got {tangent_band}")
    if not (np.isfinite(tempo) and tempo > 0):
        raise ValueError(f"tempo must be positive and finite, got {tempo}")
    if not (np.isfinite(float(sync_gain)) and float(sync_gain) >= 0):
        raise ValueError(f"sync_gain must be finite and non-negative, got {sync_gain}")
    ph, ck, k_sync = np.zeros((0, 6)), np.zeros((0, 3)), 0.0
    if tangential == "phase":
        if phase_loop is None or phase_speed is None:
            raise ValueError('tangential="phase" needs phase_loop and phase_speed')
        nodes = np.asarray(phase_loop, float)
        speeds = np.asarray(phase_speed, float)
        if nodes.ndim != 2 or nodes.shape[1] != 2 or len(nodes) < 3 or speeds.shape != (len(nodes),):
            raise ValueError(f"phase_loop must be (M >= 3, 2) and phase_speed (M,), got {nodes.shape} and "
                             f"{speeds.shape}")
        edges = np.roll(nodes, -1, axis=0) - nodes
        len2 = (edges * edges).sum(1)
        if not (np.all(np.isfinite(nodes)) and np.all(np.isfinite(speeds)) and np.all(len2 > 0)):
            raise ValueError("the phase loop must be finite with distinct consecutive nodes")
        ph = np.ascontiguousarray(np.column_stack([nodes, edges, 1.0 / len2, tempo * speeds]))
        if clock is None:  # tempo-free: ψ and r_j are shares of a lap
            clock = loop_clock(loop_geometry(nodes), speeds)
        ck, k_sync = clock.kernel_array(), float(sync_gain) * clock.omega * tempo
        if ck.shape != (len(nodes), 3):
            raise ValueError(f"the clock must have one row per loop node ({len(nodes)}), got {ck.shape[0]}")
    gX, gA, gM, gamp, gls = _gp_arrays(gp)
    if tempo != 1.0:  # every rate of the law, scaled once here
        gA, gM = gA * tempo, gM * tempo
        rate, vmax_n, vmax, k_track = rate * tempo, vmax_n * tempo, vmax * tempo, k_track * tempo
    if gA.shape[1] != 3:
        raise ValueError(f"the GP must have 3 outputs [o_x, o_y, speed], got {gA.shape[1]}")
    tX, tA, tM, tamp, tls = _gp_arrays(track_gp)
    if track_gp is None:
        tA = np.zeros((0, 0))
    state = dict(
        energy=flat, layout=layout, width=width, eta=eta, ln_eps=ln_eps,
        gp_X=gX, gp_alpha=gA, gp_y_mean=gM, gp_amplitude=gamp, gp_length_scale=gls,
        orientation=float(orientation), speed_gain=float(speed_gain), rate=float(rate), level=float(level),
        vmax_n=vmax_n, tangential=tangential, offset=offset, scale=scale, vmax=vmax,
        track_X=tX, track_alpha=tA, track_y_mean=tM, track_amplitude=tamp, track_length_scale=tls,
        k_track=float(k_track), phase=ph, clock=ck, sync_gain=k_sync, tempo=tempo, energy_kind=kind,
        n_layers=n_layers,
        phi_center=np.asarray(phi_c, float),
    )
    sc = np.array([
        state["eta"], state["ln_eps"], gamp**2, gls**2, state["orientation"], state["speed_gain"],
        state["rate"], state["level"], vmax_n, float(_MODES[tangential]),
        offset[0], offset[1], scale, vmax, tamp**2, tls**2, state["k_track"],
        1.0 if kind == "flow" else 0.0, float(n_layers), float(phi_c[0]), float(phi_c[1]), bound,
        float(tangent_band) ** 2, k_sync,
    ])  # order: _runtime_numba.ETA ... K_SYNC
    if len(sc) != nb.K_SYNC + 1:
        raise AssertionError("the packed scalars do not match _runtime_numba's indices")
    return RuntimeState(**state, scalars=sc)


def _compiled(backend):
    """Validate ``backend``: the functions of this module serve the compiled tier only."""
    if check_backend(backend) != COMPILED:
        raise ValueError("periodic_ds.runtime serves the compiled kernel only (backend='compiled'); the torch "
                         "reference is the fitted model's torch path (NeumEnergy.energy_and_gradient, "
                         "GPVelocityField.predict_torch and the model's field built from them)")


def warmup(state: RuntimeState | None = None) -> float:
    """Compile (or load from numba's cache) the kernels; returns the seconds it took."""
    t0 = time.perf_counter()
    if state is None:
        state = _dummy_state()
    x = np.zeros((1, 2))
    field(state, x)
    field(state, np.zeros((PARALLEL_MIN, 2)))
    field_full(state, np.zeros((1, 2 + state.q)))
    rollout(state, np.zeros((1, 2 + state.q)), 0.01, 1)
    energy_and_gradient(state, x)
    return time.perf_counter() - t0


class _ZeroFlow:
    """A flow energy of one coupling with one spline interval, all coefficients zero (the identity): compiles
    the flow kernels."""

    kind, knots, n_layers, bound = "flow", 1, 1, 1.0

    @staticmethod
    def kernel_arrays():
        return kernel_arrays(np.zeros(flow_layout(1, 1)), 1, 1)


def _dummy_state(flow: bool = False):
    fe = FlatEnergy(2, 0.1)
    fe.views["gamma"][:] = 1.0

    class _GP:
        X_ = np.zeros((1, 2))
        alpha_ = np.zeros((1, 3))
        y_mean_ = np.zeros(3)
        amplitude_ = 1.0
        length_scale_ = 1.0

    class _TGP(_GP):
        alpha_ = np.zeros((1, 1))
        y_mean_ = np.zeros(1)

    return export_runtime(_ZeroFlow() if flow else fe, _GP(), orientation=1.0, speed_gain=1.0, rate=1.0,
                          level=1.0, vmax_n=1.0, tangential="speed", track_gp=_TGP())


def _as_points(x, dim, name):
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    lead = arr.shape[:-1]
    return np.ascontiguousarray(arr.reshape(-1, dim)), lead


_NO_REFERENCE = np.zeros((0, 2))


def _references(state: RuntimeState, reference, lead) -> tuple[np.ndarray, bool]:
    """``reference (..., 2)`` (phase, rate per state, broadcast to ``lead``) as ``(m, 2)`` rows, and whether given."""
    if reference is None:
        return _NO_REFERENCE, False
    if state.tangential != "phase":
        raise ValueError(f'synchronised replay needs the phase law (tangential="phase"), this state has '
                         f'{state.tangential!r}')
    ref = np.asarray(reference, np.float64)
    if ref.ndim < 1 or ref.shape[-1] != 2:
        raise ValueError(f"reference must have shape (..., 2): phase (rad) and rate (rad/s), got {ref.shape}")
    try:
        ref = np.broadcast_to(ref, tuple(lead) + (2,))
    except ValueError:
        raise ValueError(f"reference of shape {ref.shape} does not broadcast against the states' "
                         f"{tuple(lead)}") from None
    if not np.all(np.isfinite(ref)):
        raise ValueError("reference contains NaN or infinite values")
    return np.ascontiguousarray(ref.reshape(-1, 2)), True


# ------------------------------------------------------------------ API
def energy_and_gradient(state: RuntimeState, xn, backend=DEFAULT_BACKEND):
    """``V (...)`` and ``∇V (..., 2)`` (eqs. 1-3) at normalised points ``xn (..., 2)``."""
    _compiled(backend)
    pts, lead = _as_points(xn, 2, "xn")
    V = np.empty(len(pts))
    g = np.empty((len(pts), 2))
    nb.energy_batch(state.energy, state.layout, state.width, state.scalars, pts, V, g)
    return V.reshape(lead), g.reshape(lead + (2,))


def field(state: RuntimeState, xn, backend=DEFAULT_BACKEND, reference=None):
    """Corrected velocity ``w (..., 2)`` (normalised units) and ``feasible (...)`` at ``xn (..., 2)``.

    The field of the module docstring ("Semantics"), i.e. the fitted model's
    planar field; ``reference (..., 2)``: each state's reference phase (rad)
    and rate (rad/s) for the synchronised law (broadcast against the states).
    """
    _compiled(backend)
    pts, lead = _as_points(xn, 2, "xn")
    refs, sync = _references(state, reference, lead)
    m = len(pts)
    w = np.empty((m, 2))
    feas = np.empty(m, np.bool_)
    args = (state.energy, state.layout, state.width, state.scalars, state.gp_X, state.gp_alpha, state.gp_y_mean,
            state.phase, state.clock, refs, sync, pts, w, feas)
    if m >= PARALLEL_MIN:
        nb.field_batch_parallel(*args, 1024)
    else:
        nb.field_batch(*args)
    return w.reshape(lead + (2,)), feas.reshape(lead)


def field_full(state: RuntimeState, y, backend=DEFAULT_BACKEND, reference=None):
    """Velocity of eq. 16 ``v (..., 2 + q)`` in user units and ``feasible (...)`` at ``y (..., 2 + q)``.

    ``reference``: as in :func:`field`.
    """
    _compiled(backend)
    pts, lead = _as_points(y, 2 + state.q, "y")
    refs, sync = _references(state, reference, lead)
    v = np.empty_like(pts)
    feas = np.empty(len(pts), np.bool_)
    nb.full_batch(state.energy, state.layout, state.width, state.scalars, state.gp_X, state.gp_alpha,
                  state.gp_y_mean, state.phase, state.clock, refs, sync, state.track_X, state.track_alpha,
                  state.track_y_mean, pts, v, feas)
    return v.reshape(lead + (2 + state.q,)), feas.reshape(lead)


#: state-steps above which a rollout shows a progress bar (about ten seconds of integration)
PROGRESS_MIN_WORK = 2_000_000


def rollout(state: RuntimeState, y0, dt, n_steps, method="rk4", backend=DEFAULT_BACKEND, progress=None,
            reference=None):
    """Integrate :func:`field_full` from each start ``y0 (m, 2 + q)`` (or ``(2 + q,)``).

    Same steps as :func:`periodic_ds.integrate.rk4`; returns ``(m, n_steps + 1, 2 + q)``
    (``(n_steps + 1, 2 + q)`` for a single start).  ``progress`` (default:
    when ``m · n_steps`` exceeds :data:`PROGRESS_MIN_WORK`) integrates in
    100 blocks of steps under a tqdm bar; the steps, and so the result, are
    the same.  ``reference (2 n_steps + 1, 2)``: the phase reference on the
    stage times ``k dt / 2`` (:func:`periodic_ds.dynamics.reference_stages`),
    the same for every start; ``None``: the autonomous law.
    """
    _compiled(backend)
    if method not in ("rk4", "euler"):
        raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
    y0 = np.asarray(y0, float)
    single = y0.ndim == 1
    pts, _ = _as_points(np.atleast_2d(y0), 2 + state.q, "y0")
    n_steps = int(n_steps)
    stages, sync = _references(state, reference, (2 * n_steps + 1,))
    out = np.empty((len(pts), n_steps + 1, pts.shape[1]))
    show = len(pts) * n_steps > PROGRESS_MIN_WORK if progress is None else bool(progress)
    block = max(1, -(-n_steps // 100)) if show else max(1, n_steps)
    bar = tqdm(total=n_steps, desc="rollout", unit="step", disable=not show, leave=False)
    start, done = pts, 0
    while True:  # blocks of steps, each starting where the last one ended
        k = min(block, n_steps - done)
        part = out[:, done:done + k + 1] if done + k + 1 <= n_steps + 1 else out[:, done:]
        seg = np.empty((len(pts), k + 1, pts.shape[1]))
        rows = stages[2 * done:2 * (done + k) + 1] if sync else stages
        nb.rollout_batch(state.energy, state.layout, state.width, state.scalars, state.gp_X, state.gp_alpha,
                         state.gp_y_mean, state.phase, state.clock, rows, sync, state.track_X, state.track_alpha,
                         state.track_y_mean, np.ascontiguousarray(start), float(dt), k, method == "rk4", seg)
        part[...] = seg
        done += k
        bar.update(k)
        if done >= n_steps:
            break
        start = seg[:, -1]
    bar.close()
    return out[0] if single else out
