"""Input checks shared by the baselines (private)."""

from __future__ import annotations

import numpy as np

from ..datasets import as_demonstrations as as_demo_list
from ..errors import NotFittedError

__all__ = ["NotFittedError", "as_demo_list", "check_points", "check_rollout_args", "require_fitted"]


def require_fitted(model, attribute: str) -> None:
    if not hasattr(model, attribute):
        raise NotFittedError(
            f"this {type(model).__name__} is not fitted yet: call fit(demonstrations) first"
        )


def check_points(x, dim: int, name: str = "x") -> np.ndarray:
    """``x`` as a finite float array of shape ``(..., dim)``, else ValueError."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real array of shape (..., {dim}): {exc}") from exc
    if arr.ndim < 1 or arr.shape[-1] != dim:
        raise ValueError(f"{name} must have shape (..., {dim}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def check_rollout_args(x0, dim: int, t_max, dt) -> tuple[np.ndarray, bool, int]:
    """Validate rollout arguments: returns ``(x0 as (m, dim), single, n_steps)``."""
    arr = check_points(x0, dim, "x0")
    if arr.ndim > 2:
        raise ValueError(f"x0 must have shape (m, {dim}) or ({dim},), got {arr.shape}")
    try:
        t_max, dt = float(t_max), float(dt)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"t_max and dt must be numbers, got t_max={t_max!r}, dt={dt!r}") from exc
    if not (dt > 0 and t_max > 0 and np.isfinite(dt) and np.isfinite(t_max)):
        raise ValueError(f"t_max and dt must be positive and finite, got t_max={t_max}, dt={dt}")
    n_steps = int(round(t_max / dt))
    if n_steps < 1:
        raise ValueError(f"t_max={t_max} is shorter than half a step dt={dt}: nothing to integrate")
    return np.atleast_2d(arr), arr.ndim == 1, n_steps
