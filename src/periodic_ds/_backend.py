"""The one backend vocabulary of the package: ``"compiled"`` (numba kernels) or ``"torch"`` (the reference).

Every function with a ``backend=`` argument (:func:`periodic_ds.energy.train_energy`,
the functions of :mod:`periodic_ds.runtime`) validates it with :func:`check_backend`.
"""

from __future__ import annotations

__all__ = ["BACKENDS", "COMPILED", "TORCH", "DEFAULT_BACKEND", "check_backend"]

#: the compiled tier: numba kernels (``@njit(cache=True)``)
COMPILED = "compiled"
#: the reference tier: torch, differentiable with autograd
TORCH = "torch"
BACKENDS = (COMPILED, TORCH)
DEFAULT_BACKEND = COMPILED


def check_backend(backend) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else ``ValueError``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    return backend
