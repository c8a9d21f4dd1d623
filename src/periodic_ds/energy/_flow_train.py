"""Training the flow energy: Adam on the curve loss, with a stopping rule from convergence (docs/design.md, 2.17)."""

from __future__ import annotations

import math

import numpy as np
import torch
from tqdm.auto import tqdm

from .._backend import DEFAULT_BACKEND, TORCH, check_backend
from ..geometry import point_to_curve_distance, winding_number
from . import _flow_numba as K
from ._flow import MAX_LOG_SCALE, FlowEnergy, curve_loss, kernel_arrays

__all__ = ["train_flow", "shape_targets", "JUMP", "STOPPING", "SMOOTHING", "SHAPE"]

#: a loss above ``JUMP[0] × (lowest so far) + JUMP[1]`` (or not finite) is a divergence: train_flow steps back
JUMP = (3.0, 0.05)
#: the stopping rule: a stage ends when its lowest loss fell by less than ``rtol`` (relative) over the last
#: ``window`` steps, tested every ``every`` steps, after at least ``window`` steps of the stage; the last stage
#: then halves the learning rate ``anneal`` times, each time until it converges again, before it ends
STOPPING = {"window": 100, "rtol": 0.01, "every": 25, "anneal": 1}
#: weight of the splines' roughness in the curve loss (normalised units)
SMOOTHING = 1e-4
#: the shape term (:func:`shape_targets`): its weight, grid points per axis, the box's margin (a fraction of
#: the samples' larger extent, on each side), the depth inside the loop it reaches and the band about the samples it
#: leaves to the curve terms (normalised units)
SHAPE = {"weight": 0.3, "grid": 24, "margin": 0.5, "inside": 0.3, "clear": 0.02}


def shape_targets(curves, *, grid=SHAPE["grid"], margin=SHAPE["margin"], inside=SHAPE["inside"],
                  clear=SHAPE["clear"]):
    """The points ``(K, 2)`` and signed distances ``(K,)`` of the flow's shape term (:func:`curve_loss`).

    ``curves``: the demonstrations, each an ``(n, 2)`` polyline in
    normalised units (RMS radius 1).  On a ``grid × grid`` lattice over their
    box widened on each side by ``margin`` of its larger extent, ``s`` is the
    signed distance to the demonstrations' polylines (negative inside the
    loop, by winding number), and the term asks ``‖Φ(x) − Φ(x_c)‖ = √c (1 + α s)``
    at the best slope ``α``: the radius grows like the distance to the
    demonstration, so the level sets of ``V`` off the loop follow its offset
    curves, whose normals lead straight to the nearest part of the loop (a
    circle meets every target with ``Φ`` a similarity).  Points
    deeper inside than ``inside`` (where the inner offset curves stop being
    loops) and within ``clear`` of a polyline (where inside and outside are
    ambiguous, and the curve terms decide) are left out.
    """
    curves = [np.asarray(c, float) for c in curves]
    pts = np.concatenate(curves)
    lo, hi = pts.min(0), pts.max(0)
    pad = margin * float((hi - lo).max())  # the same on both axes, so that a thin loop's sides are covered too
    axes = [np.linspace(lo[k] - pad, hi[k] + pad, int(grid)) for k in range(2)]
    lattice = np.stack(np.meshgrid(*axes, indexing="xy"), -1).reshape(-1, 2)
    dist = np.min([point_to_curve_distance(lattice, c) for c in curves], axis=0)  # to the polylines, not the samples
    inner = np.zeros(len(lattice), bool)
    for c in curves:
        inner |= np.abs(winding_number(lattice, c[:: max(1, len(c) // 400)])) >= 0.5
    signed = np.where(inner, -dist, dist)
    keep = (dist > clear) & (signed > -inside)
    return lattice[keep], signed[keep]
_BETAS, _EPS = (0.9, 0.999), 1e-8


class _Stages:
    """Which step belongs to which stage, and when a stage has converged (:data:`STOPPING`)."""

    def __init__(self, budget: int, free_phases: float, stopping):
        self.budget = int(budget)
        self.fixed_budget = int(round(self.budget * (1.0 - float(free_phases))))
        self.rule = dict(STOPPING, **(stopping or {}))
        self.stage, self.start, self.stage_best, self.annealed = 0, 0, [], 0

    def step(self, i: int, best: float) -> str:
        """Record step ``i``'s lowest-so-far loss of the stage.

        Returns "go", "free" (start stage 2), "anneal" (halve the learning rate and go on) or "stop".
        """
        self.stage_best.append(best)
        n = i + 1 - self.start
        w, every = int(self.rule["window"]), int(self.rule["every"])
        limit = self.fixed_budget if self.stage == 0 else self.budget
        done = i + 1 >= limit
        if not done and self.rule["rtol"] is not None and n >= w and n % every == 0:
            old, new = self.stage_best[-w], self.stage_best[-1]
            done = not (old - new > float(self.rule["rtol"]) * abs(new))
        if not done:
            return "go"
        if self.stage == 0 and self.fixed_budget < self.budget:
            self.stage, self.start, self.stage_best = 1, i + 1, []
            return "free"
        if i + 1 < limit and self.annealed < int(self.rule.get("anneal", 0)):
            self.annealed += 1
            self.start, self.stage_best = i + 1, []
            return "anneal"
        return "stop"


def train_flow(energy: FlowEnergy, x: torch.Tensor, phases, *, epochs=3000, lr=0.02, free_phases=1 / 3,
               level=1.0, spread=1.0, smoothing=SMOOTHING, n_curve=256, shape=None, shape_weight=None,
               stopping=None, progress=False, desc="learning V (flow)", backend=DEFAULT_BACKEND) -> dict:
    """Fit ``V = c`` to the demonstration: Adam on :func:`curve_loss` (docs/design.md, section 2.17).

    ``x (N, 2)`` are the demonstrated positions and ``phases (N,)`` their
    initial phases in radians (:func:`periodic_ds.geometry.loop_phases`:
    the arc length of the nearest sample of a reference lap).  Two stages:
    first the phases are fixed and only the flow, the centre (if it
    requires grad) and the offset ``δ`` learn, a regression onto the
    demonstrated order along the loop; then each phase learns too, so that a
    sample is matched to the nearest point of the curve rather than to the
    reference lap's point of the same arc length.  ``shape``: the shape
    term's points and target radii (:func:`shape_targets`; default none),
    weighted by ``shape_weight`` (default ``SHAPE["weight"]``).

    ``epochs`` is the budget: at most ``(1 − free_phases) · epochs`` steps
    for the first stage and the rest, plus what the first left unused, for
    the second.  Each stage ends earlier when it has converged
    (:data:`STOPPING`: its lowest loss fell by less than ``rtol`` over the
    last ``window`` steps; ``stopping={"rtol": None}`` runs the whole
    budget); then the second halves its learning rate (``anneal`` times,
    each time until it converges again), which takes Adam's steps down to a
    finer fit.  A divergence (a loss that is not finite, or above
    :data:`JUMP` relative to the lowest so far) restores the parameters of
    the lowest loss and halves the learning rate.

    ``backend``: "compiled" (default; the loss and its exact gradient by the
    numba kernels of :mod:`._flow_numba`, float64, and Adam on one flat
    vector) or "torch" (autograd through :func:`curve_loss` and
    ``torch.optim.Adam``, in the energy's dtype).  Both take the same steps
    up to rounding.  The energy is trained in place.

    Returns ``terms``: the final ``J``, ``curve_rmse``, ``spread_rmse`` and
    ``shape_rmse`` (normalised units), ``roughness``, ``level_error`` (mean ``|V − c|/c`` on
    ``x``), ``rollbacks``, ``epochs_run``, ``free_from`` (the first step of
    the second stage), ``converged`` and ``history`` (``J`` per step run).
    """
    check_backend(backend)
    theta0 = np.asarray(phases, float).reshape(-1)
    if theta0.shape[0] != x.shape[0]:
        raise ValueError(f"train_flow needs one phase per position: {theta0.shape[0]} phases, {x.shape[0]} "
                         "positions")
    if int(epochs) < 1 or not float(lr) > 0:
        raise ValueError(f"epochs must be a positive integer and lr positive, got {epochs!r} and {lr!r}")
    stages = _Stages(int(epochs), free_phases, stopping)
    points, target = (np.zeros((0, 2)), np.zeros(0)) if shape is None else (np.asarray(a, float) for a in shape)
    weight = float(SHAPE["weight"] if shape_weight is None else shape_weight) if len(points) else 0.0
    kw = dict(level=float(level), spread=float(spread), smoothing=float(smoothing), n_curve=int(n_curve),
              shape_points=np.ascontiguousarray(points.reshape(-1, 2)), shape_target=np.ascontiguousarray(target),
              shape_weight=weight)
    bar = tqdm(total=int(epochs), desc=desc, disable=not progress, leave=False, unit="step")
    run = _train_torch if backend == TORCH else _train_compiled
    try:
        history, rollbacks, free_from, converged, terms = run(energy, x, theta0, stages, float(lr), kw, bar)
    finally:
        bar.close()
    with torch.no_grad():
        xe = x.to(energy.center.dtype)
        terms["level_error"] = float(((energy(xe) - level).abs() / level).mean())
    terms.update(history=np.asarray(history, float), rollbacks=rollbacks, epochs_run=len(history),
                 free_from=free_from, converged=converged)
    return terms


def _report(bar, i, loss, every=50):
    bar.update(1)
    if i % every == 0:
        bar.set_postfix(loss=f"{loss:.4g}")


def _train_compiled(energy, x, theta0, stages, lr, kw, bar):
    knots, n_layers, bound = energy.knots, energy.n_layers, energy.bound
    xs = np.ascontiguousarray(x.detach().cpu().numpy(), np.float64)
    n = len(xs)
    n_curve = kw["n_curve"] if kw["spread"] > 0 else 0
    phi = np.arange(n_curve) * (2 * math.pi / max(n_curve, 1))
    n_par = len(energy.flat())
    # one vector: the flow's parameters, the offset δ, the phases θ
    z = np.concatenate([energy.flat(), [0.0], theta0])
    mask = np.ones(len(z), np.bool_)
    mask[:2] = bool(energy.center.requires_grad)
    mask[n_par + 1:] = False  # the phases learn from the second stage on
    E = np.empty(len(kernel_arrays(z[:n_par], knots, n_layers)))
    gE = np.empty_like(E)
    angle = np.empty(n + n_curve)
    angle[n:] = phi
    g_angle = np.empty_like(angle)
    grid = K.sample_grid(xs)  # for the spread term's nearest samples (the samples do not move)
    P = np.empty((n_layers, n + n_curve, 2))
    EI = np.empty((n_layers, n + n_curve))
    grad = np.zeros_like(z)
    m, v = np.zeros_like(z), np.zeros_like(z)
    r = math.sqrt(kw["level"])

    def loss_and_grad(zz, want):
        K.to_kernel(zz[:n_par], knots, n_layers, MAX_LOG_SCALE, E)
        angle[:n] = zz[n_par + 1:] + zz[n_par]
        out = K.curve_loss_grad(E, knots, bound, n_layers, xs, angle, n, r, kw["spread"], kw["smoothing"],
                                kw["shape_points"], kw["shape_target"], kw["shape_weight"], want, gE, g_angle, P, EI,
                                *grid)
        if want:
            K.gradient_to_flat(zz[:n_par], gE, knots, n_layers, MAX_LOG_SCALE, grad[:n_par])
            grad[n_par] = g_angle[:n].sum()
            grad[n_par + 1:] = g_angle[:n]
        return out

    history, best, best_z, rollbacks, free_from, step = [], np.inf, z.copy(), 0, None, 0
    converged = False
    for i in range(stages.budget):
        J = loss_and_grad(z, True)[0]
        history.append(J)
        if not J <= JUMP[0] * best + JUMP[1]:  # NaN included: back to the best parameters, half the rate
            z[:] = best_z
            lr *= 0.5
            rollbacks += 1
        else:
            if J < best:
                best, best_z[:] = J, z
            step += 1
            K.adam_step(z, grad, m, v, step, lr, mask, _BETAS[0], _BETAS[1], _EPS)
        _report(bar, i, J)
        state = stages.step(i, best)
        if state == "free":
            mask[n_par + 1:] = True
            free_from = i + 1
        elif state == "anneal":
            lr *= 0.5
        elif state == "stop":
            converged = i + 1 < stages.budget
            break
    # the result is the last parameters unless a later step made them worse than the best
    J, on, near, rough, shape = loss_and_grad(z, False)
    if not J <= best:
        z[:] = best_z
        J, on, near, rough, shape = loss_and_grad(z, False)
    energy.load_flat(z[:n_par])
    terms = {"J": J, "curve_rmse": math.sqrt(max(on, 0.0)), "spread_rmse": math.sqrt(max(near, 0.0)),
             "roughness": rough, "shape_rmse": math.sqrt(max(shape, 0.0))}
    return history, rollbacks, free_from, converged, terms


def _train_torch(energy, x, theta0, stages, lr, kw, bar):
    x = x.to(energy.center.dtype)
    kw = dict(kw, shape_points=torch.as_tensor(kw["shape_points"], dtype=x.dtype),
              shape_target=torch.as_tensor(kw["shape_target"], dtype=x.dtype))
    theta = torch.nn.Parameter(torch.as_tensor(theta0, dtype=x.dtype).clone())
    offset = torch.nn.Parameter(torch.zeros((), dtype=x.dtype))
    opt = torch.optim.Adam([*energy.parameters(), offset, theta], lr=lr)

    def snapshot():
        return {k: t.detach().clone() for k, t in energy.state_dict().items()}, offset.detach().clone(), \
            theta.detach().clone()

    def restore(state):
        energy.load_state_dict(state[0])
        with torch.no_grad():
            offset.copy_(state[1])
            theta.copy_(state[2])

    history, best, best_state, rollbacks, free_from, free = [], np.inf, snapshot(), 0, None, False
    converged = False
    for i in range(stages.budget):
        opt.zero_grad(set_to_none=True)
        loss, _ = curve_loss(energy, x, theta, offset, **kw)
        J = float(loss.detach())
        history.append(J)
        if not J <= JUMP[0] * best + JUMP[1]:
            restore(best_state)
            for group in opt.param_groups:
                group["lr"] *= 0.5
            rollbacks += 1
        else:
            if J < best:
                best, best_state = J, snapshot()
            loss.backward()
            if not free:
                theta.grad = None  # Adam skips a parameter without a gradient
            opt.step()
        _report(bar, i, J)
        state = stages.step(i, best)
        if state == "free":
            free, free_from = True, i + 1
        elif state == "anneal":
            for group in opt.param_groups:
                group["lr"] *= 0.5
        elif state == "stop":
            converged = i + 1 < stages.budget
            break
    with torch.no_grad():
        loss, terms = curve_loss(energy, x, theta, offset, **kw)
        if not float(loss) <= best:
            restore(best_state)
            loss, terms = curve_loss(energy, x, theta, offset, **kw)
    terms = {k: terms.get(k, 0.0) for k in ("J", "curve_rmse", "spread_rmse", "roughness", "shape_rmse")}
    return history, rollbacks, free_from, converged, terms
