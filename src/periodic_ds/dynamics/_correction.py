"""Closed-form solution of the correction problem (paper eqs. 10-11).

Problem, per state (all quantities at one ``x``):

    minimise  ‖u‖²   subject to  (i)  g·(o + u) = b,   (ii)  ‖o + u‖ ≤ v̄,

with ``g = ∇V(x)``, ``b = −(d/c) V(x) + d`` and ``v̄ > 0``.  Writing
``w = o + u`` this is the Euclidean projection of ``o`` onto the intersection
of the hyperplane ``{g·w = b}`` and the ball ``{‖w‖ ≤ v̄}``.  That set is a
(d−1)-disk centred at ``p = b g / ‖g‖²`` (the hyperplane's closest point to
the origin) with radius ``ρ = sqrt(v̄² − ‖p‖²)``; it is non-empty exactly when
``|b| ≤ v̄ ‖g‖``.  Splitting ``o = (g·o/‖g‖²) g + t`` into its normal part and
its tangential part ``t``, the projection is

    w* = p + t · min(1, ρ / ‖t‖).

Infeasible states
-----------------
``feasible`` is False there; the paper does not treat them (docs/design.md,
section 2.10).

* ``|b| > v̄ ‖g‖``: ``w* = v̄ sign(b) g/‖g‖`` (full speed along ``±∇V``), the
  solution of the relaxation "first make ``|g·w − b|`` as small as the bound
  allows, then minimise ``‖u‖``".
* ``‖g‖ ≤ grad_tol`` (the centre, or a critical point of ``V``): ``w* = o``
  clipped to the ball.

The result is always finite with ``‖w*‖ ≤ v̄`` (up to rounding), whatever the
inputs, provided ``o``, ``g`` and ``b`` are finite.
"""

from __future__ import annotations

import torch

__all__ = ["project_velocity"]


def project_velocity(o: torch.Tensor, g: torch.Tensor, b: torch.Tensor, vmax, grad_tol: float = 1e-12):
    """Corrected velocity ``w* = o + u*`` of eqs. 10-11, batched.

    Parameters
    ----------
    o : Tensor of shape (..., d)
        Nominal velocity ``o(x)``.
    g : Tensor of shape (..., d)
        Energy gradient ``∇V(x)``.
    b : Tensor of shape (...)
        Right-hand side ``−(d/c) V + d`` of constraint (i).
    vmax : float or Tensor of shape (...)
        Speed bound ``v̄(x) > 0``.
    grad_tol : float
        Gradients with ``‖g‖ ≤ grad_tol`` count as zero.

    Returns
    -------
    w : Tensor of shape (..., d)
        The corrected velocity; ``u = w − o``.
    feasible : BoolTensor of shape (...)
        Whether constraints (i) and (ii) could both be met.
    """
    vmax = torch.as_tensor(vmax, dtype=o.dtype)
    g2 = (g * g).sum(-1)
    gn = torch.sqrt(g2)
    has_grad = gn > grad_tol
    safe_g2 = torch.where(has_grad, g2, torch.ones_like(g2))
    safe_gn = torch.where(has_grad, gn, torch.ones_like(gn))
    p = (b / safe_g2)[..., None] * g
    t = o - ((o * g).sum(-1) / safe_g2)[..., None] * g
    rho2 = vmax**2 - (p * p).sum(-1)
    feasible = has_grad & (b.abs() <= vmax * gn)
    rho = torch.sqrt(torch.clamp(rho2, min=0.0))
    tn = t.norm(dim=-1)
    shrink = torch.where(tn > rho, rho / torch.where(tn > 0, tn, torch.ones_like(tn)), torch.ones_like(tn))
    w_feas = p + shrink[..., None] * t
    w_infeas = (vmax * torch.sign(b) / safe_gn)[..., None] * g
    on = o.norm(dim=-1)
    w_flat = o * torch.where(on > vmax, vmax / torch.where(on > 0, on, torch.ones_like(on)),
                             torch.ones_like(on))[..., None]
    w = torch.where(feasible[..., None], w_feas, torch.where(has_grad[..., None], w_infeas, w_flat))
    return w, feasible
