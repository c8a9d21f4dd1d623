"""The flow energy's uniform cubic B-spline, for numba kernels (imports nothing of the package).

One definition of the spline grid and basis, shared by the training kernels
(:mod:`periodic_ds.energy._flow_numba`) and the run-time kernel
(:mod:`periodic_ds._runtime_numba`); the torch reference is
:func:`periodic_ds.energy._flow.spline_cells`.  A spline of ``knots``
intervals over ``[−bound, bound]`` has ``knots + 1`` coefficients, stored as
a row padded by :data:`PAD` copies of each end value; outside the range the
spline is its end value (constant, so C² everywhere).
"""

from __future__ import annotations

import math

from numba import njit

#: copies of each end coefficient on both sides of a padded row (periodic_ds.energy._flow.PAD)
PAD = 3


@njit(cache=True, inline="always")
def spline_cell(u, knots, bound):
    """Cell of ``u``: padded index of its first coefficient, fraction ``f`` in the cell, ``d tau / du``.

    ``d tau / du`` is 0 where ``u`` is outside the varying range (the spline
    is constant there: NaN lands there too), ``knots / (2 bound)`` inside.
    """
    inv_h = knots / (2.0 * bound)
    tau = (u + bound) * inv_h
    slope = inv_h
    if not tau > -1.0:
        tau = -1.0
        slope = 0.0
    elif not tau < knots + 1.0:
        tau = knots + 1.0
        slope = 0.0
    cell = math.floor(tau)
    if cell > knots:
        cell = float(knots)
    return int(cell) + PAD - 1, tau - cell, slope


@njit(cache=True, inline="always")
def spline_basis(f):
    """The four uniform cubic B-spline weights at fraction ``f`` of a cell, and their derivatives in ``f``."""
    g = 1.0 - f
    f2 = f * f
    w0 = g * g * g / 6.0
    w1 = (3.0 * f2 * f - 6.0 * f2 + 4.0) / 6.0
    w2 = (-3.0 * f2 * f + 3.0 * f2 + 3.0 * f + 1.0) / 6.0
    w3 = f2 * f / 6.0
    d0 = -0.5 * g * g
    d1 = 1.5 * f2 - 2.0 * f
    d2 = -1.5 * f2 + f + 0.5
    d3 = 0.5 * f2
    return w0, w1, w2, w3, d0, d1, d2, d3
