"""Numba kernels of the flow energy's training (:func:`periodic_ds.energy.train_flow`, the compiled tier).

The formulas are the torch reference's (:class:`periodic_ds.energy.FlowEnergy`,
:func:`periodic_ds.energy.curve_loss`); here they run without autograd, in
float64:

* :func:`to_kernel` turns the flat parameters (:func:`~periodic_ds.energy._flow.flow_layout`)
  into the kernels' form (``center``, ``cos a``, ``sin a``, padded spline
  rows: :meth:`FlowEnergy.kernel_arrays`), and :func:`gradient_to_flat`
  carries a gradient in that form back to the flat parameters;
* :func:`curve_loss_grad` is the curve loss and its exact gradient: the
  forward map of the centre and the closed-form inverse of every curve point
  (storing, per layer and point, the state after the coupling and
  ``e^{−s}``), the nearest sample of each evenly spaced curve point, the
  P-spline roughness, then the hand-written reverse pass of all of it;
* :func:`adam_step` is torch's Adam (single-tensor form, same formulas) on
  a flat vector with a mask of the entries that learn.

The spline cell and basis are :mod:`periodic_ds._spline_numba`'s, shared with
the run-time kernel (:mod:`periodic_ds._runtime_numba`), which evaluates ``V``
and ``∇V`` from the same kernel form.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._spline_numba import PAD, spline_basis, spline_cell


@njit(cache=True, inline="always")
def _layout(knots, L):
    """Offsets of the two forms: coefficients per row ``k1``, padded row width ``W``, the first padded row ``r0``
    of the kernels' form, and the flat vector's first ``s`` and ``t`` coefficients ``o_s``, ``o_t``."""
    k1 = knots + 1
    return k1, k1 + 2 * PAD, 2 + 2 * L, 2 + L, 2 + L + L * k1


@njit(cache=True)
def to_kernel(flat, knots, n_layers, max_log_scale, E):
    """The kernels' form of the flat parameters into ``E`` (length ``2 + 2L + 2L(K + 1 + 2 PAD)``)."""
    L = n_layers
    k1, W, r0, o_s, o_t = _layout(knots, L)
    E[0] = flat[0]
    E[1] = flat[1]
    for k in range(L):
        E[2 + k] = math.cos(flat[2 + k])
        E[2 + L + k] = math.sin(flat[2 + k])
    for k in range(L):
        rs = r0 + 2 * k * W
        rt = rs + W
        for j in range(k1):
            E[rs + PAD + j] = max_log_scale * math.tanh(flat[o_s + k * k1 + j])
            E[rt + PAD + j] = flat[o_t + k * k1 + j]
        for j in range(PAD):
            E[rs + j] = E[rs + PAD]
            E[rt + j] = E[rt + PAD]
            E[rs + PAD + k1 + j] = E[rs + PAD + k1 - 1]
            E[rt + PAD + k1 + j] = E[rt + PAD + k1 - 1]


@njit(cache=True)
def gradient_to_flat(flat, gE, knots, n_layers, max_log_scale, out):
    """A gradient with respect to the kernels' form ``gE`` as one with respect to the flat parameters (``out``)."""
    L = n_layers
    k1, W, r0, o_s, o_t = _layout(knots, L)
    out[0] = gE[0]
    out[1] = gE[1]
    for k in range(L):
        a = flat[2 + k]
        out[2 + k] = -math.sin(a) * gE[2 + k] + math.cos(a) * gE[2 + L + k]
    for k in range(L):
        rs = r0 + 2 * k * W
        rt = rs + W
        for j in range(k1):
            gs = gE[rs + PAD + j]
            gt = gE[rt + PAD + j]
            if j == 0:
                for m in range(PAD):
                    gs += gE[rs + m]
                    gt += gE[rt + m]
            if j == k1 - 1:
                for m in range(PAD):
                    gs += gE[rs + PAD + k1 + m]
                    gt += gE[rt + PAD + k1 + m]
            th = math.tanh(flat[o_s + k * k1 + j])
            out[o_s + k * k1 + j] = gs * max_log_scale * (1.0 - th * th)
            out[o_t + k * k1 + j] = gt


@njit(cache=True)
def sample_grid(x, per_cell=3.0):
    """A uniform grid over the samples ``x (N, 2)`` for :func:`nearest_sample`.

    Returns ``G = [x0, y0, cell, nx, ny]`` (origin, cell size, cells per
    axis), ``start (nx ny + 1)`` and ``items (N)``: the samples of cell
    ``c = i nx + j`` are ``items[start[c]:start[c + 1]]``, in increasing
    index.  About ``per_cell`` samples a cell.
    """
    N = x.shape[0]
    lo0, lo1, hi0, hi1 = np.inf, np.inf, -np.inf, -np.inf
    for j in range(N):
        lo0 = min(lo0, x[j, 0])
        lo1 = min(lo1, x[j, 1])
        hi0 = max(hi0, x[j, 0])
        hi1 = max(hi1, x[j, 1])
    w0 = max(hi0 - lo0, 1e-12)
    w1 = max(hi1 - lo1, 1e-12)
    cell = max(math.sqrt(w0 * w1 * per_cell / max(N, 1)), 1e-3 * max(w0, w1))
    nx = min(int(w0 / cell) + 1, 1024)
    ny = min(int(w1 / cell) + 1, 1024)
    cell = max(cell, w0 / nx, w1 / ny) * (1.0 + 1e-12)
    index = np.empty(N, np.int64)
    count = np.zeros(nx * ny + 1, np.int64)
    for j in range(N):
        ci = min(int((x[j, 0] - lo0) / cell), nx - 1)
        cj = min(int((x[j, 1] - lo1) / cell), ny - 1)
        index[j] = cj * nx + ci
        count[index[j] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    items = np.empty(N, np.int64)
    for j in range(N):
        items[fill[index[j]]] = j
        fill[index[j]] += 1
    return np.array([lo0, lo1, cell, float(nx), float(ny)]), start, items


@njit(cache=True, inline="always")
def nearest_sample(a, b, x, G, start, items):
    """The index of the sample of ``x`` nearest to ``(a, b)`` (the lowest index among equals) and its squared
    distance: rings of cells of :func:`sample_grid` outwards, until no unvisited cell can hold a nearer one."""
    lo0, lo1, cell = G[0], G[1], G[2]
    nx, ny = int(G[3]), int(G[4])
    qi = min(max(int(math.floor((a - lo0) / cell)), 0), nx - 1)
    qj = min(max(int(math.floor((b - lo1) / cell)), 0), ny - 1)
    best = np.inf
    jb = -1
    r = 0
    while True:
        i0, i1, j0, j1 = qi - r, qi + r, qj - r, qj + r
        for cj in range(max(j0, 0), min(j1, ny - 1) + 1):
            ring_row = cj == j0 or cj == j1
            ci = max(i0, 0)
            while ci <= min(i1, nx - 1):
                c = cj * nx + ci
                for t in range(start[c], start[c + 1]):
                    j = items[t]
                    d0 = a - x[j, 0]
                    d1 = b - x[j, 1]
                    d2 = d0 * d0 + d1 * d1
                    if d2 < best or (d2 == best and j < jb):
                        best = d2
                        jb = j
                if ring_row or ci == i1:
                    ci += 1
                else:
                    ci = i1  # inside the ring: only its two end cells are new
        # the nearest unvisited cell lies beyond one of the box's sides that is not the grid's edge
        gap = np.inf
        if i0 > 0:
            gap = min(gap, a - (lo0 + i0 * cell))
        if i1 < nx - 1:
            gap = min(gap, lo0 + (i1 + 1) * cell - a)
        if j0 > 0:
            gap = min(gap, b - (lo1 + j0 * cell))
        if j1 < ny - 1:
            gap = min(gap, lo1 + (j1 + 1) * cell - b)
        if gap == np.inf or (jb >= 0 and best <= gap * gap and gap > 0):
            return jb, best
        r += 1


@njit(cache=True, inline="always")
def _coupling(E, k, W, r0, u, knots, bound):
    """``s_k(u)``, ``t_k(u)``, their derivatives, the padded index of the cell's first coefficient and its weights."""
    base, f, slope = spline_cell(u, knots, bound)
    w0, w1, w2, w3, d0, d1, d2, d3 = spline_basis(f)
    rs = r0 + 2 * k * W + base
    rt = rs + W
    ls = w0 * E[rs] + w1 * E[rs + 1] + w2 * E[rs + 2] + w3 * E[rs + 3]
    t = w0 * E[rt] + w1 * E[rt + 1] + w2 * E[rt + 2] + w3 * E[rt + 3]
    dls = slope * (d0 * E[rs] + d1 * E[rs + 1] + d2 * E[rs + 2] + d3 * E[rs + 3])
    dt = slope * (d0 * E[rt] + d1 * E[rt + 1] + d2 * E[rt + 2] + d3 * E[rt + 3])
    return ls, t, dls, dt, rs, w0, w1, w2, w3


@njit(cache=True, inline="always")
def _scatter(gE, rs, W, gls, gt, w0, w1, w2, w3):
    """Adjoints ``gls`` of ``s`` and ``gt`` of ``t`` onto the four coefficients of their cell."""
    gE[rs] += gls * w0
    gE[rs + 1] += gls * w1
    gE[rs + 2] += gls * w2
    gE[rs + 3] += gls * w3
    gE[rs + W] += gt * w0
    gE[rs + W + 1] += gt * w1
    gE[rs + W + 2] += gt * w2
    gE[rs + W + 3] += gt * w3


@njit(cache=True)
def curve_loss_grad(E, knots, bound, n_layers, x, angle, n_on, radius, spread, smoothing, F, target, shape_weight,
                    want, gE, g_angle, P, EI, G, start, items):
    """The flow's loss (:func:`periodic_ds.energy.curve_loss`) and, with ``want``, its exact gradient.

    ``E``: the kernels' form; ``x (N, 2)`` the samples; ``angle (M,)`` the
    angles of the curve points on the circle of ``radius = √c`` about
    ``Φ(x_c)``: the first ``n_on`` are the samples' ``θ_i + δ``, the rest the
    spread term's even angles, whose nearest samples are found with the grid
    ``G, start, items`` of :func:`sample_grid`.  ``F (K, 2)`` are the shape
    term's points and ``target (K,)`` their signed distances ``s`` to the
    demonstration: the radius ``‖Φ(x) − Φ(x_c)‖`` asked of each is
    ``√c (1 + α s)`` with the best slope ``α`` (``shape_weight`` the term's weight).  ``gE`` (zeroed here) receives the
    gradient with respect to ``E`` and ``g_angle (M,)`` the one with respect
    to each angle.  ``P (L, M, 2)`` and ``EI (L, M)`` are scratch.  Returns
    ``(J, mean on-curve squared distance, mean spread squared distance,
    roughness, mean squared radius error of the shape term)``.
    """
    L = n_layers
    M = angle.shape[0]
    nf = F.shape[0] + 1  # the forward points: the centre, then the shape term's
    _, W, r0, _, _ = _layout(knots, L)
    for i in range(gE.shape[0]):
        gE[i] = 0.0
    # forward map of the centre and the shape points, keeping each layer's rotated state and e^s
    RA = np.empty((L, nf))
    RB = np.empty((L, nf))
    ES = np.empty((L, nf))
    Z = np.empty((nf, 2))
    # each coupling's derivatives, cell and weights, kept for the reverse passes (not evaluated twice)
    FD = np.empty((L, nf, 2))
    FW = np.empty((L, nf, 4))
    FR = np.empty((L, nf), np.int64)
    CD = np.empty((L, M, 2))
    CW = np.empty((L, M, 4))
    CR = np.empty((L, M), np.int64)
    for p in range(nf):
        a = E[0] if p == 0 else F[p - 1, 0]
        b = E[1] if p == 0 else F[p - 1, 1]
        for k in range(L):
            c = E[2 + k]
            s = E[2 + L + k]
            a, b = c * a - s * b, s * a + c * b
            RA[k, p] = a
            RB[k, p] = b
            u = a if k % 2 == 0 else b
            v = b if k % 2 == 0 else a
            ls, t, dls, dt, rs, w0, w1, w2, w3 = _coupling(E, k, W, r0, u, knots, bound)
            FD[k, p, 0], FD[k, p, 1], FR[k, p] = dls, dt, rs
            FW[k, p, 0], FW[k, p, 1], FW[k, p, 2], FW[k, p, 3] = w0, w1, w2, w3
            e = math.exp(ls)
            ES[k, p] = e
            if k % 2 == 0:
                b = v * e + t
            else:
                a = v * e + t
        Z[p, 0] = a
        Z[p, 1] = b
    z0a = Z[0, 0]
    z0b = Z[0, 1]
    # every curve point through the inverse (layers L-1 ... 0)
    C = np.empty((M, 2))
    for p in range(M):
        a = z0a + radius * math.cos(angle[p])
        b = z0b + radius * math.sin(angle[p])
        for k in range(L - 1, -1, -1):
            u = a if k % 2 == 0 else b
            ls, t, dls, dt, rs, w0, w1, w2, w3 = _coupling(E, k, W, r0, u, knots, bound)
            CD[k, p, 0], CD[k, p, 1], CR[k, p] = dls, dt, rs
            CW[k, p, 0], CW[k, p, 1], CW[k, p, 2], CW[k, p, 3] = w0, w1, w2, w3
            ei = math.exp(-ls)
            if k % 2 == 0:
                b = (b - t) * ei
            else:
                a = (a - t) * ei
            P[k, p, 0] = a
            P[k, p, 1] = b
            EI[k, p] = ei
            c = E[2 + k]
            s = E[2 + L + k]
            a, b = c * a + s * b, -s * a + c * b
        C[p, 0] = a
        C[p, 1] = b
    # the two distance terms and the adjoints of the curve points
    A = np.empty((M, 2))
    on = 0.0
    for p in range(n_on):
        d0 = C[p, 0] - x[p, 0]
        d1 = C[p, 1] - x[p, 1]
        on += d0 * d0 + d1 * d1
        A[p, 0] = 2.0 * d0 / n_on
        A[p, 1] = 2.0 * d1 / n_on
    on = on / n_on if n_on > 0 else 0.0
    n_curve = M - n_on
    near = 0.0
    for p in range(n_on, M):
        jb, best = nearest_sample(C[p, 0], C[p, 1], x, G, start, items)
        near += best
        A[p, 0] = spread * 2.0 * (C[p, 0] - x[jb, 0]) / n_curve
        A[p, 1] = spread * 2.0 * (C[p, 1] - x[jb, 1]) / n_curve
    near = near / n_curve if n_curve > 0 else 0.0
    # the shape term: each point's radius about Φ(x_c) against √c (1 + α s), with the slope α that fits best
    # (by the envelope theorem the gradient is the one at that α held fixed), and the adjoints of the images
    AZ = np.zeros((nf, 2))
    shape = 0.0
    n_shape = nf - 1
    RHO = np.empty(nf)
    num = 0.0
    den = 0.0
    for p in range(1, nf):
        da = Z[p, 0] - z0a
        db = Z[p, 1] - z0b
        RHO[p] = math.sqrt(da * da + db * db)
        num += target[p - 1] * (RHO[p] / radius - 1.0)
        den += target[p - 1] * target[p - 1]
    slope = num / den if den > 0.0 else 0.0
    for p in range(1, nf):
        da = Z[p, 0] - z0a
        db = Z[p, 1] - z0b
        rho = RHO[p]
        err = rho - radius * (1.0 + slope * target[p - 1])
        shape += err * err
        if rho > 0.0:
            gr = shape_weight * 2.0 * err / (n_shape * rho)
            AZ[p, 0] = gr * da
            AZ[p, 1] = gr * db
            AZ[0, 0] -= gr * da
            AZ[0, 1] -= gr * db
    shape = shape / n_shape if n_shape > 0 else 0.0
    # roughness: second differences of every row padded by one end copy
    h = 2.0 * bound / knots
    h3 = h * h * h
    rough = 0.0
    for k in range(2 * L):
        row = r0 + k * W + PAD - 1
        for j in range(knots + 1):
            d2 = E[row + j] - 2.0 * E[row + j + 1] + E[row + j + 2]
            rough += d2 * d2
            if want:
                gd = 2.0 * smoothing * d2 / h3
                gE[row + j] += gd
                gE[row + j + 1] -= 2.0 * gd
                gE[row + j + 2] += gd
    rough /= h3
    J = on + spread * near + smoothing * rough + shape_weight * shape
    if not want:
        return J, on, near, rough, shape
    # reverse pass through the inverse (layers 0 ... L-1), point by point
    for p in range(M):
        ga = A[p, 0]
        gb = A[p, 1]
        for k in range(L):
            c = E[2 + k]
            s = E[2 + L + k]
            pa = P[k, p, 0]
            pb = P[k, p, 1]
            gE[2 + k] += ga * pa + gb * pb
            gE[2 + L + k] += ga * pb - gb * pa
            gpa = c * ga - s * gb
            gpb = s * ga + c * gb
            if k % 2 == 0:
                u, vp, gu, gv = pa, pb, gpa, gpb
            else:
                u, vp, gu, gv = pb, pa, gpb, gpa
            ei = EI[k, p]
            dls, dt, rs = CD[k, p, 0], CD[k, p, 1], CR[k, p]
            w0, w1, w2, w3 = CW[k, p, 0], CW[k, p, 1], CW[k, p, 2], CW[k, p, 3]
            gvy = gv * ei
            gt = -gv * ei
            gls = -gv * vp
            gu = gu + gt * dt + gls * dls
            _scatter(gE, rs, W, gls, gt, w0, w1, w2, w3)
            if k % 2 == 0:
                ga, gb = gu, gvy
            else:
                ga, gb = gvy, gu
        AZ[0, 0] += ga  # the start point z = Φ(x_c) + r (cos, sin)
        AZ[0, 1] += gb
        g_angle[p] = radius * (-math.sin(angle[p]) * ga + math.cos(angle[p]) * gb)
    # reverse pass through the forward map (layers L-1 ... 0) of the centre and the shape points
    for p in range(nf):
        ga = AZ[p, 0]
        gb = AZ[p, 1]
        if ga == 0.0 and gb == 0.0:
            continue
        for k in range(L - 1, -1, -1):
            if k % 2 == 0:
                u, v, gu, gv = RA[k, p], RB[k, p], ga, gb
            else:
                u, v, gu, gv = RB[k, p], RA[k, p], gb, ga
            e = ES[k, p]
            dls, dt, rs = FD[k, p, 0], FD[k, p, 1], FR[k, p]
            w0, w1, w2, w3 = FW[k, p, 0], FW[k, p, 1], FW[k, p, 2], FW[k, p, 3]
            gls = gv * v * e
            gt = gv
            gvr = gv * e
            gu = gu + gls * dls + gt * dt
            _scatter(gE, rs, W, gls, gt, w0, w1, w2, w3)
            if k % 2 == 0:
                gra, grb = gu, gvr
            else:
                gra, grb = gvr, gu
            c = E[2 + k]
            s = E[2 + L + k]
            a0 = c * RA[k, p] + s * RB[k, p]  # the state before this layer's rotation
            b0 = -s * RA[k, p] + c * RB[k, p]
            gE[2 + k] += gra * a0 + grb * b0
            gE[2 + L + k] += -gra * b0 + grb * a0
            ga = c * gra + s * grb
            gb = -s * gra + c * grb
        if p == 0:
            gE[0] += ga
            gE[1] += gb
    return J, on, near, rough, shape


@njit(cache=True)
def adam_step(flat, grad, m, v, step, lr, mask, beta1, beta2, eps):
    """One step of torch's Adam (single-tensor form) on the entries of ``flat`` where ``mask`` is true."""
    bc1 = 1.0 - beta1**step
    bc2 = math.sqrt(1.0 - beta2**step)
    for i in range(flat.shape[0]):
        if not mask[i]:
            continue
        g = grad[i]
        m[i] += (1.0 - beta1) * (g - m[i])
        v[i] = beta2 * v[i] + (1.0 - beta2) * g * g
        flat[i] -= lr / bc1 * m[i] / (math.sqrt(v[i]) / bc2 + eps)
