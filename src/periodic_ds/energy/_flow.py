"""A certified energy: a radial energy behind a learned diffeomorphism (an extension beyond the paper).

    V(x) = ‖Φ(x) − Φ(x_c)‖²,    Φ = C_L ∘ R_L ∘ … ∘ C_1 ∘ R_1

Each ``R_k`` is a rotation by a learned angle ``a_k`` and each ``C_k`` an
affine coupling of the plane: with ``d = k mod 2`` the coordinate ``u = y_d``
passes through and the other becomes ``v e^{s(u)} + t(u)``, where
``[s̃, t] = NN_k(u)`` (two hidden tanh layers) and ``s = S tanh(s̃)`` with
``S`` = :data:`MAX_LOG_SCALE`.  Every layer is a smooth bijection of the
plane whose Jacobian has determinant ``e^{s} > 0``, so ``Φ`` is a
diffeomorphism and ``∇V(x) = 2 J_Φ(x)ᵀ (Φ(x) − Φ(x_c))`` vanishes only at
``x_c``: no spurious critical point anywhere, by construction.  The level
set ``V = c`` is the image under ``Φ⁻¹`` of a circle, one simple closed curve
around ``x_c``.  ``V`` is radially unbounded: far from the data the networks
saturate and each layer is affine with a bounded log-scale.

docs/design.md, section 2.17, says why and compares it with the paper's
energy (:class:`~periodic_ds.energy.NeumEnergy`, still selectable).  The
parameters, in one flat vector for the compiled kernel
(:func:`flow_layout`): ``center (2)``, then per layer ``angle (1)``,
``W1 (H)``, ``b1 (H)``, ``W2 (H, H)``, ``b2 (H)``, ``W3 (2, H)``, ``b3 (2)``.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from ._shared import weight_penalty

__all__ = ["FlowEnergy", "flow_layout", "curve_loss", "train_flow", "MAX_LOG_SCALE", "JUMP"]

#: bound on each coupling's log-scale ``|s|`` (a layer stretches by at most ``e^S``)
MAX_LOG_SCALE = 2.0


def flow_layout(width: int, n_layers: int) -> int:
    """Length of the flat parameter vector of a flow of ``n_layers`` couplings of hidden width ``width``."""
    h = int(width)
    return 2 + int(n_layers) * (1 + h + h + h * h + h + 2 * h + 2)


class _Coupling(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.l1 = nn.Linear(1, width)
        self.l2 = nn.Linear(width, width)
        self.l3 = nn.Linear(width, 2)
        nn.init.zeros_(self.l3.weight)  # every coupling starts as the identity
        nn.init.zeros_(self.l3.bias)

    def forward(self, u):
        out = self.l3(torch.tanh(self.l2(torch.tanh(self.l1(u)))))
        return MAX_LOG_SCALE * torch.tanh(out[..., :1]), out[..., 1:]

    def with_derivative(self, u):
        """``s, t`` and their derivatives ``ds/du, dt/du`` at ``u (..., 1)``, by forward-mode tangents."""
        h1 = torch.tanh(self.l1(u))
        d1 = (1 - h1 * h1) * self.l1.weight[:, 0]
        h2 = torch.tanh(self.l2(h1))
        d2 = (1 - h2 * h2) * (d1 @ self.l2.weight.T)
        out = self.l3(h2)
        dout = d2 @ self.l3.weight.T
        ts = torch.tanh(out[..., :1])
        return MAX_LOG_SCALE * ts, out[..., 1:], MAX_LOG_SCALE * (1 - ts * ts) * dout[..., :1], dout[..., 1:]


class FlowEnergy(nn.Module):
    """``V(x) = ‖Φ(x) − Φ(x_c)‖²`` with ``Φ`` a learned diffeomorphism of the plane (module docstring).

    Parameters
    ----------
    width : int
        Hidden width ``H`` of each coupling's network.
    n_layers : int
        Number ``L`` of rotation + coupling layers.
    center : array-like (2,), optional
        Initial centre ``x_c``.

    Notes
    -----
    Batched over leading axes, ``x (..., 2)``; follows the dtype of its
    parameters.  Same interface as :class:`~periodic_ds.energy.NeumEnergy`:
    ``forward``, ``energy_and_gradient``, ``weight_penalty``, ``center``.
    """

    kind = "flow"

    def __init__(self, width: int = 32, n_layers: int = 8, center=None):
        super().__init__()
        if int(width) < 1 or int(n_layers) < 1:
            raise ValueError(f"width and n_layers must be positive, got {width} and {n_layers}")
        self.width = int(width)
        self.n_layers = int(n_layers)
        c0 = torch.zeros(2) if center is None else torch.as_tensor(center, dtype=torch.float32)
        self.center = nn.Parameter(c0.clone().reshape(2))
        self.angles = nn.Parameter(torch.zeros(self.n_layers))
        self.couplings = nn.ModuleList([_Coupling(self.width) for _ in range(self.n_layers)])

    def transform(self, x: torch.Tensor) -> torch.Tensor:
        """``Φ(x)``, ``(..., 2) -> (..., 2)``."""
        y = x
        for k, coupling in enumerate(self.couplings):
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            y = torch.stack([c * y[..., 0] - s * y[..., 1], s * y[..., 0] + c * y[..., 1]], dim=-1)
            d = k % 2
            u, v = y[..., d:d + 1], y[..., 1 - d:2 - d]
            log_s, t = coupling(u)
            v = v * torch.exp(log_s) + t
            y = torch.cat([u, v], dim=-1) if d == 0 else torch.cat([v, u], dim=-1)
        return y

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """``Φ⁻¹(z)``, ``(..., 2) -> (..., 2)``, in closed form: the layers undone in reverse order.

        A coupling keeps ``u``, so ``v = (v' − t(u)) e^{−s(u)}``; a rotation
        is undone by its transpose.  ``Φ(Φ⁻¹(z)) = z`` to rounding.
        """
        a, b = z[..., 0:1], z[..., 1:2]
        for k in reversed(range(self.n_layers)):
            if k % 2 == 0:
                log_s, t = self.couplings[k](a)
                b = (b - t) * torch.exp(-log_s)
            else:
                log_s, t = self.couplings[k](b)
                a = (a - t) * torch.exp(-log_s)
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            a, b = c * a + s * b, -s * a + c * b
        return torch.cat([a, b], -1)

    def transform_and_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``Φ(x) (..., 2)`` and its Jacobian ``J_Φ(x) (..., 2, 2)`` (rows: components), by forward-mode tangents.

        Per layer: a rotation maps the rows by ``R``; a coupling keeps the
        row of ``u`` and maps that of ``v`` to ``e^{s} J_v + (v e^{s} s'(u) + t'(u)) J_u``.
        The two coordinates and the two rows are kept as separate tensors
        (no slicing of a stacked one), which keeps autograd's backward cheap.
        """
        a, b = x[..., 0:1], x[..., 1:2]  # the coordinates, (..., 1) each
        one, zero = torch.ones_like(a), torch.zeros_like(a)
        ja, jb = torch.cat([one, zero], -1), torch.cat([zero, one], -1)  # their gradient rows, (..., 2)
        for k, coupling in enumerate(self.couplings):
            c, s = torch.cos(self.angles[k]), torch.sin(self.angles[k])
            a, b = c * a - s * b, s * a + c * b
            ja, jb = c * ja - s * jb, s * ja + c * jb
            u, v, ju, jv = (a, b, ja, jb) if k % 2 == 0 else (b, a, jb, ja)
            log_s, t, dlog_s, dt = coupling.with_derivative(u)
            scale = torch.exp(log_s)
            jv = scale * jv + (v * scale * dlog_s + dt) * ju
            v = v * scale + t
            a, b, ja, jb = (u, v, ju, jv) if k % 2 == 0 else (v, u, jv, ju)
        return torch.cat([a, b], -1), torch.stack([ja, jb], -2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Energy ``V(x)``, ``(..., 2) -> (...)``."""
        z = self.transform(x) - self.transform(self.center[None])[0]
        return (z * z).sum(-1)

    def energy_and_gradient(self, x: torch.Tensor, create_graph: bool = False):
        """``V (...)`` and ``∇V = 2 J_Φᵀ (Φ(x) − Φ(x_c))`` ``(..., 2)`` at ``x (..., 2)``.

        In closed form through :meth:`transform_and_jacobian`, so that a loss
        on ``∇V`` needs one backward pass, not autograd's double backward
        (the tests compare it with autograd's gradient of :meth:`forward`).
        ``create_graph=False`` detaches the result.
        """
        with torch.set_grad_enabled(create_graph or torch.is_grad_enabled()):
            y, jac = self.transform_and_jacobian(x)
            z = y - self.transform(self.center[None])[0]
            v = (z * z).sum(-1)
            g = 2.0 * (jac * z[..., :, None]).sum(-2)
        return (v, g) if create_graph else (v.detach(), g.detach())

    def weight_penalty(self) -> torch.Tensor:
        """Sum of squared weights of the couplings' networks (biases and angles excluded)."""
        return weight_penalty(self, self.center)

    def flat(self) -> np.ndarray:
        """The parameters as one float64 vector in the order of the module docstring (for the compiled kernel)."""
        parts = [self.center.detach().double().reshape(-1)]
        for k, c in enumerate(self.couplings):
            parts += [self.angles[k].detach().double().reshape(1), c.l1.weight.detach().double().reshape(-1),
                      c.l1.bias.detach().double(), c.l2.weight.detach().double().reshape(-1),
                      c.l2.bias.detach().double(), c.l3.weight.detach().double().reshape(-1),
                      c.l3.bias.detach().double()]
        out = torch.cat(parts).numpy().copy()
        assert len(out) == flow_layout(self.width, self.n_layers)
        return out


def curve_loss(energy: FlowEnergy, x: torch.Tensor, phases: torch.Tensor, offset, *, level=1.0, spread=1.0,
               n_curve=256):
    """The flow's training objective: the demonstration as the image of a circle (eq. 6's ``V = c``).

    With ``C(φ) = Φ⁻¹(Φ(x_c) + √c (cos φ, sin φ))``, the curve ``V = c``:

        J = mean_i ‖C(θ_i + δ) − x_i‖²  +  spread · mean_k min_i ‖C(φ_k) − x_i‖²

    over the demonstrated positions ``x (N, 2)`` at their phases ``θ (N,)``
    (rad, increasing counter-clockwise), with ``δ`` a learned phase offset
    (a 0-d tensor) and ``φ_k`` ``n_curve`` even angles.  The first term
    puts every sample on the curve at its phase; the second keeps every part
    of the curve near a sample, so that the curve cannot leave the
    demonstration between samples.  Both are in the demonstration's
    (normalised) units, so a sample off the level set costs its distance
    however steep ``V`` is there, and since ``Φ⁻¹`` maps the disc onto the
    inside of the curve no grid of inside and outside points is needed.
    Returns ``(J, terms)`` with ``terms`` ``J``, ``curve_rmse`` and
    ``spread_rmse`` (the square roots of the two means).
    """
    z0 = energy.transform(energy.center[None])[0]
    r = math.sqrt(level)
    angle = phases + offset
    on = ((energy.inverse(z0 + r * torch.stack([torch.cos(angle), torch.sin(angle)], -1)) - x) ** 2).sum(-1).mean()
    loss = on
    terms = {"curve_rmse": math.sqrt(max(float(on.detach()), 0.0))}
    if spread > 0:
        phi = torch.arange(int(n_curve), dtype=x.dtype) * (2 * math.pi / int(n_curve))
        curve = energy.inverse(z0 + r * torch.stack([torch.cos(phi), torch.sin(phi)], -1))
        near = torch.cdist(curve, x).min(-1).values.pow(2).mean()
        loss = loss + spread * near
        terms["spread_rmse"] = math.sqrt(max(float(near.detach()), 0.0))
    terms["J"] = float(loss.detach())
    return loss, terms


#: a loss above ``JUMP[0] × (lowest so far) + JUMP[1]`` (or not finite) is a divergence: train_flow steps back
JUMP = (3.0, 0.05)


def train_flow(energy: FlowEnergy, x: torch.Tensor, phases, *, epochs=1500, lr=0.003, free_phases=1 / 3,
               level=1.0, spread=1.0, progress=False, desc="learning V (flow)") -> dict:
    """Fit ``V = c`` to the demonstration: Adam on :func:`curve_loss` (docs/design.md, section 2.17).

    ``x (N, 2)`` are the demonstrated positions and ``phases (N,)`` their
    initial phases in radians (:func:`periodic_ds.geometry.loop_phases`:
    the arc length of the nearest sample of a reference lap).  For the
    first ``1 − free_phases`` of the ``epochs`` the phases are fixed and
    only the flow, the centre (if it requires grad) and the offset ``δ``
    learn: a regression onto the demonstrated order along the loop.  For
    the rest, each phase is learned too, so that a sample is matched to
    the nearest point of the curve rather than to the reference lap's
    point of the same arc length (laps drawn apart would otherwise pull the
    curve between them).  A divergence (a loss that is not finite, or above
    :data:`JUMP` relative to the lowest so far) restores the parameters of
    the lowest loss and halves the learning rate; ``terms["rollbacks"]``
    counts them.  ``terms``: the final ``J`` and ``curve_rmse`` (normalised
    units), ``level_error`` (mean ``|V − c|/c`` on ``x``), ``rollbacks``
    and ``history`` (``J`` per epoch).
    """
    theta = torch.nn.Parameter(torch.as_tensor(np.asarray(phases, float), dtype=x.dtype).reshape(-1).clone())
    if theta.shape[0] != x.shape[0]:
        raise ValueError(f"train_flow needs one phase per position: {theta.shape[0]} phases, {x.shape[0]} positions")
    offset = torch.nn.Parameter(torch.zeros((), dtype=x.dtype))
    opt = torch.optim.Adam([*energy.parameters(), offset, theta], lr=lr)
    history = np.empty(int(epochs))
    free_from = int(round(int(epochs) * (1 - float(free_phases))))

    def snapshot():
        return copy.deepcopy(energy.state_dict()), offset.detach().clone(), theta.detach().clone()

    best, best_state, rollbacks = np.inf, snapshot(), 0
    bar = tqdm(range(int(epochs)), desc=desc, disable=not progress, leave=False)
    for i in bar:
        opt.zero_grad(set_to_none=True)
        loss, _ = curve_loss(energy, x, theta, offset, level=level, spread=spread)
        history[i] = float(loss.detach())
        if not history[i] <= JUMP[0] * best + JUMP[1]:  # NaN included
            state, off, th = best_state
            energy.load_state_dict(state)
            with torch.no_grad():
                offset.copy_(off)
                theta.copy_(th)
            for group in opt.param_groups:
                group["lr"] *= 0.5
            rollbacks += 1
            continue
        if history[i] < best:
            best, best_state = history[i], snapshot()
        loss.backward()
        if i < free_from:
            theta.grad = None  # Adam skips a parameter without a gradient
        opt.step()
        if progress and i % 50 == 0:
            bar.set_postfix(loss=f"{history[i]:.4f}")
    with torch.no_grad():
        _, terms = curve_loss(energy, x, theta, offset, level=level, spread=spread)
        terms["level_error"] = float(((energy(x) - level).abs() / level).mean())
    terms["history"], terms["rollbacks"] = history, rollbacks
    return terms
