"""Fast run-time kernel of the controller: ``ẋ = o(x) + u(x)`` without torch or autograd.

:func:`export_runtime` copies a fitted energy, GP and controller settings into
a :class:`RuntimeState` (contiguous float64 NumPy arrays and scalars).  Then

* :func:`field` is :meth:`periodic_ds.PeriodicDS._field` (normalised planar
  states, the corrected velocity and the feasibility mask), to ~1e-12;
* :func:`field_full` is the velocity of eq. 16 in user units for
  coordinates ``y = [p, z]`` (periodic pair ``p`` and ``q`` tracked
  coordinates ``z``);
* :func:`rollout` integrates :func:`field_full` with fixed-step RK4 or Euler
  (all steps inside the kernel);
* :func:`energy_and_gradient` is ``V`` and ``∇V`` of the energy.

Backends
--------
With `numba <https://numba.pydata.org>`_ installed (an optional dependency)
the kernels are compiled per-state loops (``@njit(cache=True)``: compiled
once, then loaded from numba's on-disk cache); otherwise, or with
``PERIODIC_DS_NO_NUMBA=1`` in the environment or ``backend="numpy"``, a
vectorised NumPy implementation with the same semantics runs.  Both are
tested against the torch reference.

Semantics (per state ``x_n``, normalised units)
-----------------------------------------------
``V, g = V(x_n), ∇V(x_n)``; ``[o, s] = GP mean`` (RBF kernel
``amplitude² exp(−d²/2ℓ²) @ α + y_mean``); with ``tangential`` "floor" or
"speed", ``t̂ = tangent_directions(g, orientation)``,
``s ← speed_gain · clip(s, 0, v̄_n)`` and ``o ← tangential_floor(o, t̂, s,
exact=(tangential == "speed"))``; ``b = −(rate/level) V + rate``;
``w, feasible = project_velocity(o, g, b, v̄_n)``; far from the centre
(``‖x_n − x_c‖ > 1e3``, measured so that it cannot overflow) or where ``w`` is not finite,
``w = −v̄_n (x_n − x_c)/‖x_n − x_c‖`` and ``feasible = False``.

Tracking (eq. 16), :func:`field_full`: ``p_n = (y[:2] − offset)/scale``,
``ṗ = w(p_n)·scale``, ``ż = −k_track (z − f(p_n)) + (∂f/∂p_n) w(p_n)`` with
``f`` the tracking GP (inputs ``p_n``, outputs in user units), ``v = [ṗ, ż]``
and, if ``‖v‖ > vmax``, ``v ← v · vmax/‖v‖`` (a uniform scaling keeps the
signs of ``V̇`` and of the tracking error's decay).
"""

from __future__ import annotations

import os
import time
from typing import NamedTuple

import numpy as np

__all__ = ["RuntimeState", "export_runtime", "field", "field_full", "rollout", "energy_and_gradient",
           "numba_available", "warmup", "NO_NUMBA_ENV"]

#: set to 1 to force the NumPy implementation
NO_NUMBA_ENV = "PERIODIC_DS_NO_NUMBA"
_MODES = {"none": 0, "floor": 1, "speed": 2}
#: batches at least this large use the multi-threaded numba kernel
PARALLEL_MIN = 4096


class RuntimeState(NamedTuple):
    """Everything the kernel needs, as float64 arrays and Python scalars (no torch).

    ``energy`` is the flat parameter vector of the energy in the layout of
    :class:`periodic_ds.energy._fast.FlatEnergy`; ``gp_*`` the GP of
    ``[o_x, o_y, speed]`` on normalised positions; ``track_*`` the tracking GP
    (``q = track_alpha.shape[1]`` outputs, zero columns without tracking);
    ``scalars`` packs the scalars for the compiled kernels.
    """

    energy: np.ndarray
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
    scalars: np.ndarray

    @property
    def q(self) -> int:
        """Number of tracked coordinates."""
        return int(self.track_alpha.shape[1])

    @property
    def center(self) -> np.ndarray:
        """Centre ``x_c`` of the energy (normalised units)."""
        return self.energy[:2].copy()


def _gp_arrays(gp, n_in=2):
    if gp is None:
        return np.zeros((0, n_in)), np.zeros((0, 0)), np.zeros(0), 1.0, 1.0
    X = np.ascontiguousarray(gp.X_, float)
    A = np.ascontiguousarray(np.asarray(gp.alpha_, float).reshape(len(X), -1))
    m = np.ascontiguousarray(np.asarray(gp.y_mean_, float).reshape(-1))
    if X.ndim != 2 or X.shape[1] != n_in:
        raise ValueError(f"the GP must have {n_in}-D inputs, got X of shape {X.shape}")
    return X, A, m, float(gp.amplitude_), float(gp.length_scale_)


def export_runtime(energy, gp, *, orientation, speed_gain, rate, level, vmax_n, tangential,
                   track_gp=None, k_track=1.0, frame=None, vmax=None) -> RuntimeState:
    """Copy a fitted model's parts into a :class:`RuntimeState`.

    Parameters
    ----------
    energy : NeumEnergy or FlatEnergy
        The learned energy (normalised coordinates).
    gp : GPVelocityField
        GP of ``[o_x, o_y, speed]`` on normalised positions (``PeriodicDS.gp_``).
    orientation, speed_gain, rate, level, vmax_n : float
        ``PeriodicDS.orientation_``, ``speed_gain_``, ``rate``, ``level_`` and
        ``max_speed_ / scale_``.
    tangential : {"speed", "floor", "none"}
    track_gp : GPVelocityField, optional
        Tracking GP for :func:`field_full`: inputs normalised ``p_n (2)``,
        outputs ``f (q)`` in user units.
    k_track : float
        Gain of the tracking error.
    frame : (offset (2,), scale) or object with ``offset_`` and ``scale_``, optional
        Normalisation ``p_n = (y[:2] − offset)/scale`` of :func:`field_full`
        (default offset 0, scale 1).
    vmax : float, optional
        Speed bound of the full velocity in user units (default ``vmax_n · scale``).
    """
    from .energy._fast import FlatEnergy

    if tangential not in _MODES:
        raise ValueError(f"tangential must be one of {sorted(_MODES)}, got {tangential!r}")
    fe = energy if isinstance(energy, FlatEnergy) else FlatEnergy.from_module(energy, dtype=np.float64)
    flat = np.ascontiguousarray(fe.flat, np.float64).copy()
    if frame is None:
        offset, scale = np.zeros(2), 1.0
    elif hasattr(frame, "offset_"):
        offset, scale = frame.offset_, frame.scale_
    else:
        offset, scale = frame
    offset = np.ascontiguousarray(np.asarray(offset, float).reshape(2))
    scale = float(scale)
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"scale must be positive, got {scale}")
    vmax_n = float(vmax_n)
    if not vmax_n > 0:
        raise ValueError(f"vmax_n must be positive, got {vmax_n}")
    vmax = vmax_n * scale if vmax is None else float(vmax)
    gX, gA, gM, gamp, gls = _gp_arrays(gp)
    if gA.shape[1] != 3:
        raise ValueError(f"the GP must have 3 outputs [o_x, o_y, speed], got {gA.shape[1]}")
    tX, tA, tM, tamp, tls = _gp_arrays(track_gp)
    if track_gp is None:
        tA = np.zeros((0, 0))
    state = dict(
        energy=flat, width=int(fe.width), eta=float(fe.eta), ln_eps=float(fe.ln_eps),
        gp_X=gX, gp_alpha=gA, gp_y_mean=gM, gp_amplitude=gamp, gp_length_scale=gls,
        orientation=float(orientation), speed_gain=float(speed_gain), rate=float(rate), level=float(level),
        vmax_n=vmax_n, tangential=tangential, offset=offset, scale=scale, vmax=vmax,
        track_X=tX, track_alpha=tA, track_y_mean=tM, track_amplitude=tamp, track_length_scale=tls,
        k_track=float(k_track),
    )
    sc = np.array([
        state["eta"], state["ln_eps"], gamp**2, gls**2, state["orientation"], state["speed_gain"],
        state["rate"], state["level"], vmax_n, float(_MODES[tangential]),
        offset[0], offset[1], scale, vmax, tamp**2, tls**2, state["k_track"],
    ])  # order: _runtime_numba.ETA ... K_TRACK
    return RuntimeState(**state, scalars=sc)


# --------------------------------------------------------------- backends
_NB = None
_NB_ERR = None


def _numba():
    """The compiled kernels module, or None (numba missing or disabled)."""
    global _NB, _NB_ERR
    if os.environ.get(NO_NUMBA_ENV, "").strip() not in ("", "0"):
        return None
    if _NB is None and _NB_ERR is None:
        try:
            from . import _runtime_numba as nb

            _NB = nb
        except ImportError as exc:  # numba not installed
            _NB_ERR = exc
    return _NB


def numba_available() -> bool:
    """Whether the compiled kernels are used (numba importable and not disabled)."""
    return _numba() is not None


def _backend(backend):
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"backend must be 'auto', 'numba' or 'numpy', got {backend!r}")
    if backend == "numpy":
        return None
    nb = _numba()
    if nb is None and backend == "numba":
        raise RuntimeError(f"numba is not available ({_NB_ERR or NO_NUMBA_ENV + ' is set'})")
    return nb


def warmup(state: RuntimeState | None = None) -> float:
    """Compile (or load from numba's cache) the kernels; returns the seconds it took (0 without numba)."""
    nb = _numba()
    if nb is None:
        return 0.0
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


def _dummy_state():
    from .energy._fast import FlatEnergy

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

    return export_runtime(fe, _GP(), orientation=1.0, speed_gain=1.0, rate=1.0, level=1.0, vmax_n=1.0,
                          tangential="speed", track_gp=_TGP())


def _as_points(x, dim, name):
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    lead = arr.shape[:-1]
    return np.ascontiguousarray(arr.reshape(-1, dim)), lead


# ------------------------------------------------------------------ API
def energy_and_gradient(state: RuntimeState, xn, backend="auto"):
    """``V (...)`` and ``∇V (..., 2)`` at normalised points ``xn (..., 2)``."""
    pts, lead = _as_points(xn, 2, "xn")
    nb = _backend(backend)
    if nb is not None:
        V = np.empty(len(pts))
        g = np.empty((len(pts), 2))
        nb.energy_batch(state.energy, state.width, state.eta, state.ln_eps, pts, V, g)
    else:
        V, g = _np_energy(state, pts)
    return V.reshape(lead), g.reshape(lead + (2,))


def field(state: RuntimeState, xn, backend="auto"):
    """Corrected velocity ``w (..., 2)`` (normalised units) and ``feasible (...)`` at ``xn (..., 2)``.

    Same as :meth:`periodic_ds.PeriodicDS._field` on the model the state was exported from.
    """
    pts, lead = _as_points(xn, 2, "xn")
    nb = _backend(backend)
    m = len(pts)
    if nb is not None:
        w = np.empty((m, 2))
        feas = np.empty(m, np.bool_)
        args = (state.energy, state.width, state.scalars, state.gp_X, state.gp_alpha, state.gp_y_mean, pts, w, feas)
        if m >= PARALLEL_MIN:
            nb.field_batch_parallel(*args, 1024)
        else:
            nb.field_batch(*args)
    else:
        w, feas = _np_field(state, pts)
    return w.reshape(lead + (2,)), feas.reshape(lead)


def field_full(state: RuntimeState, y, backend="auto"):
    """Velocity of eq. 16 ``v (..., 2 + q)`` in user units and ``feasible (...)`` at ``y (..., 2 + q)``."""
    pts, lead = _as_points(y, 2 + state.q, "y")
    nb = _backend(backend)
    if nb is not None:
        v = np.empty_like(pts)
        feas = np.empty(len(pts), np.bool_)
        nb.full_batch(state.energy, state.width, state.scalars, state.gp_X, state.gp_alpha, state.gp_y_mean,
                      state.track_X, state.track_alpha, state.track_y_mean, pts, v, feas)
    else:
        v, feas = _np_field_full(state, pts)
    return v.reshape(lead + (2 + state.q,)), feas.reshape(lead)


def rollout(state: RuntimeState, y0, dt, n_steps, method="rk4", backend="auto"):
    """Integrate :func:`field_full` from each start ``y0 (m, 2 + q)`` (or ``(2 + q,)``).

    Same steps as :func:`periodic_ds.integrate.rk4`; returns ``(m, n_steps + 1, 2 + q)``
    (``(n_steps + 1, 2 + q)`` for a single start).
    """
    if method not in ("rk4", "euler"):
        raise ValueError(f"method must be 'rk4' or 'euler', got {method!r}")
    y0 = np.asarray(y0, float)
    single = y0.ndim == 1
    pts, _ = _as_points(np.atleast_2d(y0), 2 + state.q, "y0")
    n_steps = int(n_steps)
    nb = _backend(backend)
    if nb is not None:
        out = np.empty((len(pts), n_steps + 1, pts.shape[1]))
        nb.rollout_batch(state.energy, state.width, state.scalars, state.gp_X, state.gp_alpha, state.gp_y_mean,
                         state.track_X, state.track_alpha, state.track_y_mean, pts, float(dt), n_steps,
                         method == "rk4", out)
    else:
        from .integrate import rk4

        out = rk4(lambda x: _np_field_full(state, x)[0], pts, float(dt), n_steps, method=method)
    return out[0] if single else out


# ------------------------------------------------------- NumPy reference
def _np_energy(state, pts):
    from .energy._fast import FlatEnergy, energy_and_gradient as fast_eg

    fe = FlatEnergy(state.width, state.eta, ln_eps=state.ln_eps, dtype=np.float64, flat=state.energy)
    V = np.empty(len(pts))
    g = np.empty((len(pts), 2))
    for s in range(0, len(pts), 8192):  # bounded temporaries
        V[s:s + 8192], g[s:s + 8192] = fast_eg(fe, pts[s:s + 8192])
    return V, g


def _np_gp(X, A, ymean, amp, ls, pts, jac=False, block=2048):
    """``GPVelocityField.predict`` (and ``jacobian``), in blocks of points."""
    k = A.shape[1]
    out = np.empty((len(pts), k))
    J = np.empty((len(pts), k, 2)) if jac else None
    for s in range(0, len(pts), block):
        x = pts[s:s + block]
        diff = x[:, None, :] - X  # (b, m, 2)
        d2 = (diff**2).sum(-1)
        kx = amp**2 * np.exp(-0.5 * d2 / ls**2)
        out[s:s + block] = kx @ A + ymean
        if jac:
            J[s:s + block] = np.einsum("bm,mj,bmd->bjd", kx, A, -diff) / ls**2
    return out, J


def _np_field(state, xn):
    V, g = _np_energy(state, xn)
    pred, _ = _np_gp(state.gp_X, state.gp_alpha, state.gp_y_mean, state.gp_amplitude, state.gp_length_scale, xn)
    o = pred[:, :2]
    vmax = state.vmax_n
    gn = np.sqrt(g[:, 0] ** 2 + g[:, 1] ** 2)
    if state.tangential in ("floor", "speed"):
        has = gn > 1e-12
        tan = state.orientation * np.stack([-g[:, 1], g[:, 0]], -1)
        tan = np.where(has[:, None], tan / np.where(has, gn, 1.0)[:, None], 0.0)
        speed = state.speed_gain * np.clip(pred[:, 2], 0.0, vmax)
        gap = speed - (o[:, 0] * tan[:, 0] + o[:, 1] * tan[:, 1])
        if state.tangential == "floor":
            gap = np.maximum(gap, 0.0)
        o = o + gap[:, None] * tan
    b = -(state.rate / state.level) * V + state.rate
    w, feas = _np_project(o, g, b, vmax)
    # the direction home from x̄ / max|x̄ᵢ|, which survives ‖x̄‖² overflowing
    xbar = np.clip(np.nan_to_num(xn - state.energy[:2]), -1e300, 1e300)
    amax = np.abs(xbar).max(-1)
    unit = xbar / np.where(amax > 0, amax, 1.0)[:, None]
    un = np.sqrt(unit[:, 0] ** 2 + unit[:, 1] ** 2)
    far = (amax * un > 1e3) | ~np.isfinite(w).all(-1)
    if far.any():
        home = -vmax * unit / np.where(un > 0, un, 1.0)[:, None]
        w = np.where(far[:, None], home, w)
    return w, feas & ~far


def _np_project(o, g, b, vmax, grad_tol=1e-12):
    """:func:`periodic_ds.dynamics.project_velocity` in NumPy (2-D)."""
    g2 = g[:, 0] ** 2 + g[:, 1] ** 2
    gn = np.sqrt(g2)
    has = gn > grad_tol
    sg2 = np.where(has, g2, 1.0)
    sgn = np.where(has, gn, 1.0)
    p = (b / sg2)[:, None] * g
    t = o - ((o[:, 0] * g[:, 0] + o[:, 1] * g[:, 1]) / sg2)[:, None] * g
    rho2 = vmax**2 - (p[:, 0] ** 2 + p[:, 1] ** 2)
    feas = has & (np.abs(b) <= vmax * gn)
    rho = np.sqrt(np.maximum(rho2, 0.0))
    tn = np.sqrt(t[:, 0] ** 2 + t[:, 1] ** 2)
    shrink = np.where(tn > rho, rho / np.where(tn > 0, tn, 1.0), 1.0)
    w_feas = p + shrink[:, None] * t
    w_inf = (vmax * np.sign(b) / sgn)[:, None] * g
    on = np.sqrt(o[:, 0] ** 2 + o[:, 1] ** 2)
    w_flat = o * np.where(on > vmax, vmax / np.where(on > 0, on, 1.0), 1.0)[:, None]
    w = np.where(feas[:, None], w_feas, np.where(has[:, None], w_inf, w_flat))
    return w, feas


def _np_field_full(state, y):
    y = np.asarray(y, float)
    pn = (y[:, :2] - state.offset) / state.scale
    w, feas = _np_field(state, pn)
    pdot = w * state.scale
    if state.q:
        f, J = _np_gp(state.track_X, state.track_alpha, state.track_y_mean, state.track_amplitude,
                      state.track_length_scale, pn, jac=True)
        zdot = -state.k_track * (y[:, 2:] - f) + np.einsum("mjd,md->mj", J, w)
        v = np.concatenate([pdot, zdot], axis=1)
    else:
        v = pdot
    nv = np.sqrt((v * v).sum(-1))
    over = nv > state.vmax
    if over.any():
        v = np.where(over[:, None], v * (state.vmax / np.where(over, nv, 1.0))[:, None], v)
    return v, feas
