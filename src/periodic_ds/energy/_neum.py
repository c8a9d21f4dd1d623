"""The learned Lyapunov energy ``V(x)`` of the paper (eqs. 1-3).

Reading of eq. 1 used here
--------------------------
The paper writes ``λ(y) = ω(r̂_y) σ(y) − ω(0) σ(0) + η‖y‖²`` with
``σ_k(y) = tanh(α_k(r̂_y) r_y + β_k(r̂_y))``.  Taken literally, the term
``ω(0) σ(0)`` evaluates the direction networks at the zero vector, which is not
a direction, and the difference is not sign-definite.  We read it as NEUM does:
the subtracted term is the same direction-dependent expression at radius zero,

    λ(y) = ω(ŷ) · (σ(y) − σ(0 · ŷ)) + η ‖y‖²
         = Σ_k ω_k(ŷ) [tanh(α_k(ŷ) r + β_k(ŷ)) − tanh(β_k(ŷ))] + η r²,

a dot product of two ``d``-vectors.  With ``ω_k > 0`` and ``α_k > 0`` every
bracket is positive for ``r > 0`` and increasing in ``r``, so ``λ > 0`` for
``y ≠ 0`` and ``λ(0) = 0``.  Then ``V = ‖λ(y) y‖² = λ² r²`` is positive
definite with ``V(x_c) = 0`` and radially unbounded (it grows like ``η² r⁶``).
Why this reading: docs/design.md, section 2.1.

The positive outputs are ``softplus`` (+1e-6), the hidden layers ``tanh``, and
the normalisation layer of NN4 a ``LayerNorm`` (docs/design.md, section 2.2).

``∇V`` can vanish away from ``x_c``: the paper's Proposition 2 does not hold
(docs/design.md, section 2.3); :mod:`periodic_ds.verify` checks for such
critical points.
"""

from __future__ import annotations

import torch
from torch import nn

from ._shared import value_and_gradient, weight_penalty

__all__ = ["NeumEnergy"]


def _mlp(n_in: int, n_out: int, width: int, *, norm: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Linear(n_in, width)]
    if norm:
        layers.append(nn.LayerNorm(width))
    layers += [nn.Tanh(), nn.Linear(width, width), nn.Tanh(), nn.Linear(width, n_out)]
    return nn.Sequential(*layers)


class NeumEnergy(nn.Module):
    """NEUM-style radial energy behind a learned rotation and radial scaling.

    ``V(x) = ‖f_T(f_R(x − x_c))‖²`` (paper eqs. 1-3) for planar states.

    Parameters
    ----------
    dim : int, default=2
        State dimension. Only ``2`` is supported: the rotation ``f_R`` of
        eq. 3 is a planar rotation (3-D skills track their extra coordinates,
        eq. 16).
    width : int, default=10
        Hidden width of the four networks (the paper uses 10).
    eta : float, default=0.1
        The positive constant ``η`` of eq. 1 (in normalised units).
    center : array-like of shape (dim,), optional
        Initial value of the learnable centre ``x_c``.

    Notes
    -----
    All methods are batched over leading axes: ``x`` has shape ``(..., dim)``.
    The module follows the dtype of its parameters (``.double()`` for float64).
    """

    def __init__(self, dim: int = 2, width: int = 10, eta: float = 0.1, center=None):
        super().__init__()
        if dim != 2:
            raise ValueError(f"NeumEnergy supports dim=2 only (planar rotation f_R), got dim={dim}")
        if not eta > 0:
            raise ValueError(f"eta must be positive, got {eta}")
        self.dim = dim
        self.width = width
        self.eta = float(eta)
        c0 = torch.zeros(dim) if center is None else torch.as_tensor(center, dtype=torch.float32)
        self.center = nn.Parameter(c0.clone().reshape(dim))
        self.omega_net = _mlp(dim, dim, width)  # NN1, softplus output
        self.alpha_net = _mlp(dim, dim, width)  # NN2, softplus output
        self.beta_net = _mlp(dim, dim, width)  # NN3, free output
        self.theta_net = _mlp(dim + 1, 1, width, norm=True)  # NN4(‖x̄‖², x̄)

    # -- pieces ---------------------------------------------------------------
    def rotate(self, xbar: torch.Tensor) -> torch.Tensor:
        """Rotation ``y = f_R(x̄)`` of eq. 3, ``(..., 2) -> (..., 2)``."""
        r2 = (xbar * xbar).sum(-1, keepdim=True)
        theta = self.theta_net(torch.cat([r2, xbar], dim=-1))
        c, s = torch.cos(theta), torch.sin(theta)
        x1, x2 = xbar[..., :1], xbar[..., 1:2]
        return torch.cat([c * x1 + s * x2, -s * x1 + c * x2], dim=-1)

    def scale(self, y: torch.Tensor) -> torch.Tensor:
        """Radial scaling ``λ(y)`` of eq. 1, ``(..., 2) -> (...)``, positive for ``y ≠ 0``."""
        r2 = (y * y).sum(-1, keepdim=True)
        # r = sqrt(r2 + tiny) keeps the direction and gradients finite at y = 0;
        # the bracket below is exactly zero there, so λ(0) = 0.
        r = torch.sqrt(r2 + torch.finfo(y.dtype).tiny)
        yhat = y / r
        omega = nn.functional.softplus(self.omega_net(yhat)) + 1e-6
        alpha = nn.functional.softplus(self.alpha_net(yhat)) + 1e-6
        beta = self.beta_net(yhat)
        bracket = torch.tanh(alpha * r + beta) - torch.tanh(beta)
        return (omega * bracket).sum(-1) + self.eta * r2[..., 0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Energy ``V(x) = λ(y)² ‖y‖²``, ``(..., 2) -> (...)``."""
        y = self.rotate(x - self.center)
        lam = self.scale(y)
        return lam * lam * (y * y).sum(-1)

    def energy_and_gradient(self, x: torch.Tensor, create_graph: bool = False):
        """``V(x)`` and ``∇V(x)`` by automatic differentiation.

        Parameters
        ----------
        x : torch.Tensor of shape (..., 2)
        create_graph : bool
            Keep the graph of ``∇V`` (needed when a loss depends on it).

        Returns
        -------
        V : torch.Tensor of shape (...)
        grad : torch.Tensor of shape (..., 2)
        """
        return value_and_gradient(self, x, create_graph)

    def weight_penalty(self) -> torch.Tensor:
        """``J_θ``: sum of squared weights of the four networks (biases excluded)."""
        return weight_penalty(self, self.center)
