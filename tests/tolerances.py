"""Tolerances for comparing two implementations of one formula, derived from float64 arithmetic.

The torch reference and the compiled kernel evaluate the same formula in a
different order of operations (vector width, fused multiply-add, the order of
a sum): they may differ by rounding only, never by a bug's size.  Rounding in
a chain of ``n`` operations is bounded by ``n · κ · u`` relative to the size of
the terms involved, with ``u = 2⁻⁵³`` the float64 unit roundoff and ``κ`` the
condition of the chain.  Our longest chains are the GP means (sums of up to
1500 kernel terms, ``n ≈ 1.5e3``, with weights that alternate in sign and are
up to ``1e2``–``1e3`` times the result, ``κ ≲ 1e3``) and the minimum-norm
correction (one division by ``‖∇V‖²``, ``κ ≲ 1e3`` at the states the tests
draw).  ``n · κ ≲ 1.5e6 · 1e1`` leaves ``KERNEL_RTOL = 1e7 · u ≈ 1.1e-9``,
measured against the *scale of the batch* (its largest magnitude), since a
small component of a large vector carries the rounding of the large one.

The same bound is six orders of magnitude below any modelling error the
comparisons are there to catch (a wrong sign, branch or constant changes the
result by ``1e-3`` or more of its scale).

Rollouts: a step of length ``dt`` moves by ``dt · v``; a velocity error of
``KERNEL_RTOL · v̄`` therefore moves each step by at most ``dt · KERNEL_RTOL ·
v̄``, and over ``t`` seconds by ``t · KERNEL_RTOL · v̄`` (the flow contracts
normal to the loop and is neutral along it, so a position error does not grow
exponentially; RK4's stage weights sum to one).  :func:`rollout_atol` gives it.
"""

from __future__ import annotations

import numpy as np

#: float64 unit roundoff ``u = 2⁻⁵³``
UNIT_ROUNDOFF = np.finfo(np.float64).eps / 2
#: relative agreement of two float64 evaluations of one formula (see the module docstring)
KERNEL_RTOL = 1e7 * UNIT_ROUNDOFF


def scale_of(ref) -> float:
    """The batch's largest magnitude (``1`` for an all-zero batch), the scale rounding errors are measured on."""
    m = float(np.max(np.abs(np.asarray(ref, float)))) if np.size(ref) else 0.0
    return m if m > 0 else 1.0


def assert_same_formula(actual, ref, *, rtol: float = KERNEL_RTOL, err_msg: str = "") -> None:
    """``actual`` and ``ref`` agree to rounding: ``|a − r| ≤ rtol · (|r| + max|r|)``."""
    ref = np.asarray(ref, float)
    np.testing.assert_allclose(np.asarray(actual, float), ref, rtol=rtol, atol=rtol * scale_of(ref),
                               err_msg=err_msg)


def rollout_atol(t_max: float, vmax: float) -> float:
    """Largest position difference of two rollouts over ``t_max`` s whose velocities differ by rounding."""
    return float(t_max * vmax * KERNEL_RTOL)
