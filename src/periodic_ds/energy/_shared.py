"""What both energy modules share: ``V`` and ``∇V`` by automatic differentiation, and the weight penalty."""

from __future__ import annotations

import torch

__all__ = ["value_and_gradient", "weight_penalty"]


def value_and_gradient(energy: torch.nn.Module, x: torch.Tensor, create_graph: bool = False):
    """``energy(x) (...)`` and its gradient in ``x`` ``(..., 2)``; ``create_graph`` keeps the graph of ``∇V``."""
    with torch.enable_grad():
        if not x.requires_grad:
            x = x.detach().requires_grad_(True)
        v = energy(x)
        (g,) = torch.autograd.grad(v.sum(), x, create_graph=create_graph)
    return v, g


def weight_penalty(energy: torch.nn.Module, like: torch.Tensor) -> torch.Tensor:
    """Sum of the squared weight matrices of ``energy`` (biases, normalisation gains, angles and centre excluded).

    ``like`` gives the result's dtype and device.
    """
    total = like.new_zeros(())
    for name, p in energy.named_parameters():
        if name.endswith("weight") and p.ndim == 2:
            total = total + (p * p).sum()
    return total
