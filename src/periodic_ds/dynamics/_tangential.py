"""The tangential speed law: the velocity's component along the level sets of ``V`` (docs/design.md, section 2.8)."""

from __future__ import annotations

import torch

__all__ = ["tangent_directions", "tangential_floor"]


def tangent_directions(g: torch.Tensor, orientation: float, grad_tol: float = 1e-12) -> torch.Tensor:
    """Unit tangents of the level sets of ``V`` in the direction of travel.

    Parameters
    ----------
    g : Tensor of shape (..., 2)
        Energy gradients.
    orientation : float
        ``+1`` if the demonstration turns counter-clockwise relative to
        ``∇V`` (the tangent is ``∇V`` turned by +90°), ``−1`` otherwise.

    Returns
    -------
    Tensor of shape (..., 2)
        Zero where ``‖g‖ ≤ grad_tol``.
    """
    gn = g.norm(dim=-1, keepdim=True)
    t = orientation * torch.stack([-g[..., 1], g[..., 0]], dim=-1)
    return torch.where(gn > grad_tol, t / torch.where(gn > grad_tol, gn, torch.ones_like(gn)), torch.zeros_like(t))


def tangential_floor(o: torch.Tensor, tangent: torch.Tensor, speed: torch.Tensor, exact: bool = False) -> torch.Tensor:
    """Raise the tangential part of ``o`` to at least ``speed``.

    ``õ = o + max(0, s(x) − t̂·o) t̂``.  Only the component along the level
    set changes, so constraint (i) of the correction (which fixes the normal
    component) and hence eq. 15 are untouched; the correction is then solved
    with ``õ`` in place of ``o``.  With ``exact=True`` the tangential part is
    *set* to ``speed``: ``õ = o + (s(x) − t̂·o) t̂``.  Why (the paper's system
    stalls on the loop): docs/design.md, section 2.8.

    Parameters
    ----------
    o, tangent : Tensor of shape (..., 2)
    speed : Tensor of shape (...)
    exact : bool

    Returns
    -------
    Tensor of shape (..., 2)
    """
    along = (o * tangent).sum(-1)
    gap = speed - along
    return o + (gap if exact else torch.clamp(gap, min=0.0))[..., None] * tangent
