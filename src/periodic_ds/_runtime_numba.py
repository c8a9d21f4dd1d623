"""Numba kernels of :mod:`periodic_ds.runtime` and of the GP mean (:class:`periodic_ds.dynamics.GPVelocityField`).

The states are processed in blocks of up to ``BLOCK`` points with the point
index innermost, so that the compiler vectorises across states (SIMD): the
energy and its gradient in closed form (forward-mode tangents through the four
networks), the GP posterior mean, the tangential term, the closed-form
projection of eqs. 10-11 with its infeasible branches, the far guard and the
tracking of eq. 16.  ``exp`` and ``tanh`` use a vectorisable exponential
(Cody-Waite reduction, degree-13 polynomial, exponent built from bits; within
1 ulp of libm) because calls to libm do not vectorise.  The formulas are those
of the torch reference (eqs. 1-3 for ``V``, 10-11 for the projection, 16 for
the tracking).

The energy's parameters arrive as the flat vector ``E`` of
:func:`periodic_ds.energy._fast.energy_layout` with ``L``, the int64 start
offsets of the blocks :data:`LAYOUT_BLOCKS` in it
(:func:`periodic_ds.energy._fast.layout_offsets`); no offset is written here.

This module imports nothing of the package but :mod:`._spline_numba`, so that both
:mod:`periodic_ds.runtime` and :mod:`periodic_ds.dynamics` can use it.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from numba import njit, prange

from ._spline_numba import PAD, spline_basis, spline_cell

# GNU OpenMP, numba's default threading layer here, kills any child that a process forks after
# a parallel kernel ran ("fork() called from a process already using GNU OpenMP"), which breaks
# multiprocessing's default start method on Linux.  Numba's own work queue is fork-safe; a user
# who sets NUMBA_THREADING_LAYER keeps their choice.
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

# indices into the packed scalars (see runtime.export_runtime)
ETA, LN_EPS, GP_AMP2, GP_LS2, ORIENT, GAIN, RATE, LEVEL, VMAX_N, MODE = range(10)
OFF0, OFF1, SCALE, VMAX, TR_AMP2, TR_LS2, K_TRACK = range(10, 17)
# the energy: 0 = NEUM (energy_block, layout L), 1 = flow (flow_energy_block: N_LAYERS couplings, Φ(x_c), the
# splines' half-range FLOW_BOUND; H is then the splines' number of intervals)
ENERGY, N_LAYERS, PHIC0, PHIC1, FLOW_BOUND = range(17, 22)
# the phase law's speed fades with the distance d to its loop: s · δ² / (δ² + d²), δ² = TAN_BAND2 (0: no fade)
TAN_BAND2 = 22
# synchronised replay: the gain K (1/s) of s = r_j (ψ̇_ref + K wrap(ψ_ref − ψ(x))) (dynamics._sync)
K_SYNC = 23

#: the parameter blocks the energy kernel reads, in the order of the offsets ``L`` it receives
LAYOUT_BLOCKS = ("center", "W1", "b1", "gamma", "beta_ln", "W2", "b2", "W3", "b3", "Wa", "ba", "Wb", "bb", "Wc", "bc")
(L_CENTER, L_W1, L_B1, L_GAMMA, L_BETA, L_W2, L_B2, L_W3, L_B3, L_WA, L_BA, L_WB, L_BB, L_WC, L_BC) = range(15)

BLOCK = 32
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_LOG2E = 1.4426950408889634
_TINY = 2.2250738585072014e-308  # torch.finfo(float64).tiny
_TWO_PI = 2.0 * math.pi

# scalar rows of the block workspace R (each of length BLOCK)
(R_XB0, R_XB1, R_R2, R_MEAN, R_MT0, R_MT1, R_VAR, R_S, R_DM0, R_DM1, R_TH, R_TH0, R_TH1, R_CS, R_SN,
 R_Y0, R_Y1, R_RY2, R_R, R_YH0, R_YH1, R_LAM, R_LR, R_LP, R_A0, R_A1, R_A2, R_T, R_E, R_SP, R_D2, R_JB, R_FB,
 N_R) = range(34)
# feature rows of the block workspace F (each (H, BLOCK))
(F_H, F_HT0, F_HT1, F_A, F_AT0, F_AT1, F_ACC, F_ACC0, F_ACC1, F_P, F_PT, F_P2, F_P2T, F_PRE, N_F) = range(15)
N_OUT = 12  # direction-network outputs (3 nets x 2) and their angular derivatives


@njit(cache=True, inline="always")
def _poly_exp(r):
    """``e^r`` for ``|r| <= ln2/2`` (Taylor, degree 13: truncation < 1e-17)."""
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return p


@njit(cache=True, inline="always")
def _expneg_parts(t):
    """``exp(−t) = mantissa · 2^−k`` for ``t >= 0``: returns the mantissa and the bits of ``2^−k``."""
    x = min(t, 708.0)
    kf = math.floor(x * _LOG2E + 0.5)
    r = (kf * _LN2_HI - x) + kf * _LN2_LO
    return _poly_exp(r), (np.int64(1023) - np.int64(kf)) << 52


@njit(cache=True)
def _tanh_rows(src, dst, ib, H, n):
    """``dst[k, :n] = tanh(src[k, :n])`` for ``k < H`` (``ib``: int64 scratch of the same shape)."""
    fb = ib.view(np.float64)
    for k in range(H):
        s = src[k]
        d = dst[k]
        b = ib[k]
        for p in range(n):
            m, bits = _expneg_parts(2.0 * abs(s[p]))
            d[p] = m
            b[p] = bits
    for k in range(H):
        s = src[k]
        d = dst[k]
        f = fb[k]
        for p in range(n):
            e = d[p] * f[p]
            t = (1.0 - e) / (1.0 + e)
            d[p] = t if s[p] >= 0.0 else -t


@njit(cache=True, inline="always")
def _feature_rows(H, S):
    """Rows of the feature workspace: the NEUM networks' width, none for the flow (its kernel needs no scratch)."""
    return H if S[ENERGY] < 0.5 else 1


@njit(cache=True)
def workspace(H, nq=0):
    """Scratch arrays of one block: feature rows, scalar rows, outputs, int scratch, GP accumulators."""
    F = np.empty((N_F, H, BLOCK))
    R = np.empty((N_R, BLOCK))
    O = np.empty((N_OUT, BLOCK))
    IB = np.empty((max(H, N_OUT), BLOCK), np.int64)
    ACC = np.empty((3 + 3 * max(nq, 1), BLOCK))
    return F, R, O, IB, ACC


@njit(cache=True)
def energy_block(E, L, H, eta, ln_eps, x0, x1, n, F, R, O, IB, V, g0, g1):
    """``V`` and ``∇V`` (eqs. 1-3) at the ``n <= BLOCK`` points ``(x0[p], x1[p])`` into ``V, g0, g1``.

    ``E``: flat parameters; ``L``: start offsets of :data:`LAYOUT_BLOCKS` in ``E`` (blocks row-major).
    """
    oW1 = L[L_W1]
    ob1 = L[L_B1]
    og = L[L_GAMMA]
    obl = L[L_BETA]
    oW2 = L[L_W2]
    ob2 = L[L_B2]
    oW3 = L[L_W3]
    ob3 = L[L_B3]
    oWa = L[L_WA]
    oba = L[L_BA]
    oWb = L[L_WB]
    obb = L[L_BB]
    oWc = L[L_WC]
    obc = L[L_BC]
    c0 = E[L[L_CENTER]]
    c1 = E[L[L_CENTER] + 1]
    xb0 = R[R_XB0]
    xb1 = R[R_XB1]
    r2 = R[R_R2]
    mean = R[R_MEAN]
    mt0 = R[R_MT0]
    mt1 = R[R_MT1]
    for p in range(n):
        a = x0[p] - c0
        b = x1[p] - c1
        xb0[p] = a
        xb1[p] = b
        r2[p] = a * a + b * b
        mean[p] = 0.0
        mt0[p] = 0.0
        mt1[p] = 0.0
    # ---- rotation network, layer 1 and LayerNorm, with the tangents ∂/∂x0, ∂/∂x1
    h = F[F_H]
    ht0 = F[F_HT0]
    ht1 = F[F_HT1]
    for k in range(H):
        w0 = E[oW1 + 3 * k]
        w1 = E[oW1 + 3 * k + 1]
        w2 = E[oW1 + 3 * k + 2]
        bk = E[ob1 + k]
        hk = h[k]
        h0 = ht0[k]
        h1 = ht1[k]
        for p in range(n):
            v = w0 * r2[p] + w1 * xb0[p] + w2 * xb1[p] + bk
            t0 = 2.0 * xb0[p] * w0 + w1
            t1 = 2.0 * xb1[p] * w0 + w2
            hk[p] = v
            h0[p] = t0
            h1[p] = t1
            mean[p] += v
            mt0[p] += t0
            mt1[p] += t1
    var = R[R_VAR]
    dm0 = R[R_DM0]
    dm1 = R[R_DM1]
    for p in range(n):
        mean[p] /= H
        mt0[p] /= H
        mt1[p] /= H
        var[p] = 0.0
        dm0[p] = 0.0
        dm1[p] = 0.0
    for k in range(H):
        hk = h[k]
        h0 = ht0[k]
        h1 = ht1[k]
        for p in range(n):
            d = hk[p] - mean[p]
            e0 = h0[p] - mt0[p]
            e1 = h1[p] - mt1[p]
            hk[p] = d
            h0[p] = e0
            h1[p] = e1
            var[p] += d * d
            dm0[p] += d * e0
            dm1[p] += d * e1
    s = R[R_S]
    for p in range(n):
        s[p] = 1.0 / math.sqrt(var[p] / H + ln_eps)
        dm0[p] /= H
        dm1[p] /= H
    pre = F[F_PRE]
    for k in range(H):
        gk = E[og + k]
        bk = E[obl + k]
        hk = h[k]
        pk = pre[k]
        for p in range(n):
            pk[p] = hk[p] * s[p] * gk + bk
    a = F[F_A]
    _tanh_rows(pre, a, IB, H, n)
    at0 = F[F_AT0]
    at1 = F[F_AT1]
    for k in range(H):
        gk = E[og + k]
        ak = a[k]
        hk = h[k]
        h0 = ht0[k]
        h1 = ht1[k]
        a0 = at0[k]
        a1 = at1[k]
        for p in range(n):
            sp = s[p]
            s3 = sp * sp * sp
            dk = (1.0 - ak[p] * ak[p]) * gk
            a0[p] = (sp * h0[p] - s3 * dm0[p] * hk[p]) * dk
            a1[p] = (sp * h1[p] - s3 * dm1[p] * hk[p]) * dk
    # ---- layer 2 and the angle θ
    acc = F[F_ACC]
    acc0 = F[F_ACC0]
    acc1 = F[F_ACC1]
    for k in range(H):
        bk = E[ob2 + k]
        c = acc[k]
        t0 = acc0[k]
        t1 = acc1[k]
        for p in range(n):
            c[p] = bk
            t0[p] = 0.0
            t1[p] = 0.0
        for j in range(H):
            w = E[oW2 + H * k + j]
            aj = a[j]
            a0 = at0[j]
            a1 = at1[j]
            for p in range(n):
                c[p] += w * aj[p]
                t0[p] += w * a0[p]
                t1[p] += w * a1[p]
    a2 = F[F_P]
    _tanh_rows(acc, a2, IB, H, n)
    th = R[R_TH]
    th0 = R[R_TH0]
    th1 = R[R_TH1]
    for p in range(n):
        th[p] = E[ob3]
        th0[p] = 0.0
        th1[p] = 0.0
    for k in range(H):
        w3 = E[oW3 + k]
        ak = a2[k]
        t0 = acc0[k]
        t1 = acc1[k]
        for p in range(n):
            d2 = w3 * (1.0 - ak[p] * ak[p])
            th[p] += w3 * ak[p]
            th0[p] += d2 * t0[p]
            th1[p] += d2 * t1[p]
    cs = R[R_CS]
    sn = R[R_SN]
    y0 = R[R_Y0]
    y1 = R[R_Y1]
    ry2 = R[R_RY2]
    rr = R[R_R]
    yh0 = R[R_YH0]
    yh1 = R[R_YH1]
    for p in range(n):  # libm sin/cos (exact reference rounding; 2 calls per point)
        c = math.cos(th[p])
        sv = math.sin(th[p])
        cs[p] = c
        sn[p] = sv
        v0 = c * xb0[p] + sv * xb1[p]
        v1 = c * xb1[p] - sv * xb0[p]
        y0[p] = v0
        y1[p] = v1
        q = v0 * v0 + v1 * v1
        ry2[p] = q
        rv = math.sqrt(q + _TINY)
        rr[p] = rv
        yh0[p] = v0 / rv
        yh1[p] = v1 / rv
    # ---- direction networks: outputs o[net, comp] (O rows 0..5) and ∂o/∂φ along ŷ⊥ (rows 6..11)
    pq = F[F_PRE]
    p1 = F[F_P]
    p1t = F[F_PT]
    p2 = F[F_P2]
    p2t = F[F_P2T]
    for net in range(3):
        for k in range(H):
            wa0 = E[oWa + net * 2 * H + 2 * k]
            wa1 = E[oWa + net * 2 * H + 2 * k + 1]
            bk = E[oba + net * H + k]
            q = pq[k]
            qt = p1t[k]
            for p in range(n):
                q[p] = wa0 * yh0[p] + wa1 * yh1[p] + bk
                qt[p] = wa1 * yh0[p] - wa0 * yh1[p]  # Wa · ŷ⊥, ŷ⊥ = (−ŷ1, ŷ0)
        _tanh_rows(pq, p1, IB, H, n)
        for k in range(H):
            pk = p1[k]
            qt = p1t[k]
            for p in range(n):
                qt[p] *= 1.0 - pk[p] * pk[p]
        for k in range(H):
            bk = E[obb + net * H + k]
            c = acc[k]
            t0 = acc0[k]
            for p in range(n):
                c[p] = bk
                t0[p] = 0.0
            for j in range(H):
                w = E[oWb + net * H * H + H * k + j]
                pj = p1[j]
                ptj = p1t[j]
                for p in range(n):
                    c[p] += w * pj[p]
                    t0[p] += w * ptj[p]
        _tanh_rows(acc, p2, IB, H, n)
        for k in range(H):
            pk = p2[k]
            t0 = acc0[k]
            q = p2t[k]
            for p in range(n):
                q[p] = (1.0 - pk[p] * pk[p]) * t0[p]
        for i in range(2):
            ob = E[obc + 2 * net + i]
            oo = O[2 * net + i]
            ot = O[6 + 2 * net + i]
            for p in range(n):
                oo[p] = ob
                ot[p] = 0.0
            for k in range(H):
                wc = E[oWc + net * 2 * H + H * i + k]
                pk = p2[k]
                q = p2t[k]
                for p in range(n):
                    oo[p] += wc * pk[p]
                    ot[p] += wc * q[p]
    # ---- radial scaling λ, V and ∇V (closed form, see energy._fast)
    for p in range(n):
        rv = rr[p]
        lam = 0.0
        Lr = 0.0
        Lp = 0.0
        for i in range(2):
            ow = O[i, p]
            oa = O[2 + i, p]
            bt = O[4 + i, p]
            if ow > 20.0:  # torch softplus threshold
                om = ow + 1e-6
                sw = 1.0
            else:
                zw = math.exp(ow)
                om = math.log1p(zw) + 1e-6
                sw = zw / (zw + 1.0)
            if oa > 20.0:
                al = oa + 1e-6
                sa = 1.0
            else:
                za = math.exp(oa)
                al = math.log1p(za) + 1e-6
                sa = za / (za + 1.0)
            tz = math.tanh(al * rv + bt)
            tb = math.tanh(bt)
            brk = tz - tb
            dz = 1.0 - tz * tz
            db = 1.0 - tb * tb
            om_p = sw * O[6 + i, p]
            al_p = sa * O[8 + i, p]
            be_p = O[10 + i, p]
            lam += om * brk
            Lr += om * al * dz
            Lp += om_p * brk + om * (dz * (al_p * rv + be_p) - db * be_p)
        q = ry2[p]
        lam += eta * q
        V[p] = lam * lam * q
        A = 2.0 * lam * q
        Lpr = Lp / rv
        e0 = -yh1[p]
        e1 = yh0[p]
        v0 = y0[p]
        v1 = y1[p]
        B = 2.0 * lam * lam
        G0 = A * (Lr * yh0[p] + Lpr * e0 + 2.0 * eta * v0) + B * v0
        G1 = A * (Lr * yh1[p] + Lpr * e1 + 2.0 * eta * v1) + B * v1
        Gp = G1 * v0 - G0 * v1
        g0[p] = cs[p] * G0 - sn[p] * G1 - Gp * th0[p]
        g1[p] = sn[p] * G0 + cs[p] * G1 - Gp * th1[p]


@njit(cache=True, inline="always")
def _flow_point(E, knots, nl, bound, x0, x1):
    """``Φ(x)`` and its Jacobian ``J`` at one point (forward-mode tangents through every layer).

    ``E``: the flow in the kernels' form (``FlowEnergy.kernel_arrays``): centre, ``cos a``, ``sin a``, then per
    layer the padded coefficient rows of ``s`` and ``t`` (``knots + 1 + 2 PAD`` each).
    """
    y0 = x0
    y1 = x1
    j00 = 1.0
    j01 = 0.0
    j10 = 0.0
    j11 = 1.0
    W = knots + 1 + 2 * PAD
    r0 = 2 + 2 * nl
    for k in range(nl):
        c = E[2 + k]
        sn = E[2 + nl + k]
        y0, y1 = c * y0 - sn * y1, sn * y0 + c * y1
        j00, j01, j10, j11 = c * j00 - sn * j10, c * j01 - sn * j11, sn * j00 + c * j10, sn * j01 + c * j11
        if k % 2 == 0:
            u, du0, du1, v, dv0, dv1 = y0, j00, j01, y1, j10, j11
        else:
            u, du0, du1, v, dv0, dv1 = y1, j10, j11, y0, j00, j01
        base, f, slope = spline_cell(u, knots, bound)
        w0, w1, w2, w3, d0, d1, d2, d3 = spline_basis(f)
        d0 *= slope
        d1 *= slope
        d2 *= slope
        d3 *= slope
        rs = r0 + 2 * k * W + base
        rt = rs + W
        log_s = w0 * E[rs] + w1 * E[rs + 1] + w2 * E[rs + 2] + w3 * E[rs + 3]
        shift = w0 * E[rt] + w1 * E[rt + 1] + w2 * E[rt + 2] + w3 * E[rt + 3]
        dl = d0 * E[rs] + d1 * E[rs + 1] + d2 * E[rs + 2] + d3 * E[rs + 3]
        dt = d0 * E[rt] + d1 * E[rt + 1] + d2 * E[rt + 2] + d3 * E[rt + 3]
        es = math.exp(log_s)
        nv = v * es + shift
        q = v * es * dl + dt
        n0 = dv0 * es + q * du0
        n1 = dv1 * es + q * du1
        if k % 2 == 0:
            y1, j10, j11 = nv, n0, n1
        else:
            y0, j00, j01 = nv, n0, n1
    return y0, y1, j00, j01, j10, j11


@njit(cache=True)
def flow_energy_block(E, knots, nl, bound, phic0, phic1, x0, x1, n, V, g0, g1):
    """``V = ‖Φ(x) − Φ(x_c)‖²`` and ``∇V = 2 Jᵀ (Φ(x) − Φ(x_c))`` at ``n`` points (periodic_ds.energy._flow)."""
    for p in range(n):
        y0, y1, j00, j01, j10, j11 = _flow_point(E, knots, nl, bound, x0[p], x1[p])
        z0 = y0 - phic0
        z1 = y1 - phic1
        V[p] = z0 * z0 + z1 * z1
        g0[p] = 2.0 * (j00 * z0 + j10 * z1)
        g1[p] = 2.0 * (j01 * z0 + j11 * z1)


@njit(cache=True)
def flow_transform(E, knots, nl, bound, x):
    """``Φ(x)`` and ``J_Φ(x)`` at the rows of ``x (m, 2)``: ``(m, 2)``, ``(m, 2, 2)``."""
    m = x.shape[0]
    y = np.empty((m, 2))
    jac = np.empty((m, 2, 2))
    for p in range(m):
        y0, y1, j00, j01, j10, j11 = _flow_point(E, knots, nl, bound, x[p, 0], x[p, 1])
        y[p, 0] = y0
        y[p, 1] = y1
        jac[p, 0, 0] = j00
        jac[p, 0, 1] = j01
        jac[p, 1, 0] = j10
        jac[p, 1, 1] = j11
    return y, jac


@njit(cache=True)
def energy_of(E, L, H, S, x0, x1, n, F, R, O, IB, V, g0, g1):
    """``V`` and ``∇V`` of the system's energy at ``n`` points: the flow if ``S[ENERGY]`` says so, else NEUM."""
    if S[ENERGY] > 0.5:
        flow_energy_block(E, H, int(S[N_LAYERS]), S[FLOW_BOUND], S[PHIC0], S[PHIC1], x0, x1, n, V, g0, g1)
    else:
        energy_block(E, L, H, S[ETA], S[LN_EPS], x0, x1, n, F, R, O, IB, V, g0, g1)


@njit(cache=True)
def gp_block(X, alpha, y_mean, amp2, ls2, x0, x1, n, out, IB, jac):
    """GP posterior mean at ``n`` points into ``out[j, p]`` (``j < k``) and, with ``jac``, the input
    Jacobian into ``out[k + 2j + d, p]`` (``GPVelocityField.predict`` / ``jacobian``)."""
    k = alpha.shape[1]
    nrow = 3 * k if jac else k
    for j in range(nrow):
        for p in range(n):
            out[j, p] = 0.0
    mant = out[nrow]  # scratch row
    bits = IB[0]
    fb = IB.view(np.float64)[0]
    # t = d²/(2ℓ²) by one multiplication (a division per pair costs as much as the rest of the loop): within
    # ~1.5 ulp of the reference's (0.5 d²)/ℓ², so each kernel value moves by < 1 ulp of amplitude² · t e^{-t}
    c = 0.5 / ls2
    for i in range(X.shape[0]):
        X0 = X[i, 0]
        X1 = X[i, 1]
        for p in range(n):
            d0 = x0[p] - X0
            d1 = x1[p] - X1
            m, b = _expneg_parts((d0 * d0 + d1 * d1) * c)
            mant[p] = m
            bits[p] = b
        for j in range(k):
            aj = alpha[i, j]
            o = out[j]
            if jac:
                o0 = out[k + 2 * j]
                o1 = out[k + 2 * j + 1]
                for p in range(n):
                    ka = amp2 * (mant[p] * fb[p]) * aj
                    o[p] += ka
                    o0[p] += ka * (X0 - x0[p])
                    o1[p] += ka * (X1 - x1[p])
            else:
                for p in range(n):
                    o[p] += amp2 * (mant[p] * fb[p]) * aj
    for j in range(k):
        for p in range(n):
            out[j, p] += y_mean[j]
            if jac:
                out[k + 2 * j, p] /= ls2
                out[k + 2 * j + 1, p] /= ls2


@njit(cache=True)
def loop_speed_block(PH, x0, x1, n, best, sp, jb, fb):
    """Speed of the phase law at ``n`` points into ``sp``: node speeds interpolated along the nearest segment
    of the loop ``PH``; ``best`` receives the squared distance to it, ``jb`` that segment's index (as a float)
    and ``fb`` the fraction along it.  Ties go to the lowest segment index."""
    m = PH.shape[0]
    for p in range(n):
        best[p] = np.inf
        sp[p] = 0.0
    for j in range(m):
        px = PH[j, 0]
        py = PH[j, 1]
        ex = PH[j, 2]
        ey = PH[j, 3]
        inv = PH[j, 4]
        s0 = PH[j, 5]
        s1 = PH[(j + 1) % m, 5]
        for p in range(n):
            rx = x0[p] - px
            ry = x1[p] - py
            f = (rx * ex + ry * ey) * inv
            f = min(max(f, 0.0), 1.0)
            dx = rx - f * ex
            dy = ry - f * ey
            d2 = dx * dx + dy * dy
            if d2 < best[p]:
                best[p] = d2
                sp[p] = (1.0 - f) * s0 + f * s1
                jb[p] = j
                fb[p] = f


@njit(cache=True)
def field_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, x0, x1, n, F, R, O, IB, ACC, w0, w1, feas):
    """Corrected velocity (normalised units) and feasibility at ``n`` normalised points.

    ``PH (M, 6)``: the phase law's loop, one row per node ``j``: ``P_j``, the edge ``P_{j+1} − P_j``,
    ``1/len_j²`` and the node speed ``s_j`` (:mod:`periodic_ds.dynamics._phase`); empty unless
    ``S[MODE] == 3``.  With ``sync`` (phase law only), the speed along the level set is the synchronised
    one, ``r_j (ψ̇_ref + K wrap(ψ_ref − ψ(x)))`` (:mod:`periodic_ds.dynamics._sync`): ``CK (M, 3)`` holds
    ``ψ_j, Δψ_j, r_j`` per segment, ``RF[0, p]`` and ``RF[1, p]`` the reference's phase (rad) and rate
    (rad/s) at point ``p``, ``S[K_SYNC]`` the gain ``K``; without it ``CK`` and ``RF`` are not read.
    """
    V = R[R_A0]
    g0 = R[R_A1]
    g1 = R[R_A2]
    energy_of(E, L, H, S, x0, x1, n, F, R, O, IB, V, g0, g1)
    mode = S[MODE]
    # Under the phase law the velocity is s t̂ + (b/‖∇V‖²) ∇V wherever ∇V ≠ 0: o's tangential part is replaced by
    # the loop speed and its normal part by the correction, so o(x) drops out exactly (t̂, ∇V/‖∇V‖ span the
    # plane).  The GP is evaluated only for a block with a state where ∇V vanishes (o is then the velocity).
    need_o = mode < 2.5
    if not need_o:
        for p in range(n):
            if not math.sqrt(g0[p] * g0[p] + g1[p] * g1[p]) > 1e-12:  # has_grad below, the same test
                need_o = True
    if need_o:
        gp_block(gpX, gpA, gpM, S[GP_AMP2], S[GP_LS2], x0, x1, n, ACC, IB, False)
    else:
        for p in range(n):
            ACC[0, p] = 0.0
            ACC[1, p] = 0.0
            ACC[2, p] = 0.0
    vmax = S[VMAX_N]
    orient = S[ORIENT]
    gain = S[GAIN]
    kb = S[RATE] / S[LEVEL]
    rate = S[RATE]
    c0 = E[L[L_CENTER]]
    c1 = E[L[L_CENTER] + 1]
    SP = R[R_SP]
    D2 = R[R_D2]
    JB = R[R_JB]
    FB = R[R_FB]
    band2 = S[TAN_BAND2]
    ksync = S[K_SYNC]
    if mode > 2.5:
        loop_speed_block(PH, x0, x1, n, D2, SP, JB, FB)
    for p in range(n):
        a0 = g0[p]
        a1 = g1[p]
        o0 = ACC[0, p]
        o1 = ACC[1, p]
        g2 = a0 * a0 + a1 * a1
        gn = math.sqrt(g2)
        if mode > 0.5:  # "floor" (1), "speed" (2) or "phase" (3): tangential_floor
            if gn > 1e-12:
                t0 = orient * -a1 / gn
                t1 = orient * a0 / gn
            else:
                t0 = 0.0
                t1 = 0.0
            if mode > 2.5:  # off the loop, less speed along it (tangent_band)
                fade = band2 / (band2 + D2[p]) if band2 > 0.0 else 1.0
                if sync:  # the clock phase of the nearest loop point against the reference's
                    j = int(JB[p])
                    e = RF[0, p] - (CK[j, 0] + FB[p] * CK[j, 1])
                    e = e - _TWO_PI * math.floor((e + math.pi) / _TWO_PI)
                    sp = min(max(CK[j, 2] * (RF[1, p] + ksync * e) * fade, 0.0), vmax)
                else:
                    sp = min(max(SP[p] * fade, 0.0), vmax)
            else:
                sp = gain * min(max(ACC[2, p], 0.0), vmax)
            gap = sp - (o0 * t0 + o1 * t1)
            if mode < 1.5 and gap < 0.0:
                gap = 0.0
            o0 = o0 + gap * t0
            o1 = o1 + gap * t1
        b = -kb * V[p] + rate
        # projection onto {g·w = b} ∩ {‖w‖ <= v̄} (dynamics.project_velocity)
        has_grad = gn > 1e-12
        sg2 = g2 if has_grad else 1.0
        sgn = gn if has_grad else 1.0
        ok = has_grad and abs(b) <= vmax * gn
        if ok:
            pc = b / sg2
            q0 = pc * a0
            q1 = pc * a1
            tc = (o0 * a0 + o1 * a1) / sg2
            u0 = o0 - tc * a0
            u1 = o1 - tc * a1
            rho2 = vmax * vmax - (q0 * q0 + q1 * q1)
            rho = math.sqrt(rho2) if rho2 > 0.0 else 0.0
            tn = math.sqrt(u0 * u0 + u1 * u1)
            shrink = rho / tn if tn > rho else 1.0
            v0 = q0 + shrink * u0
            v1 = q1 + shrink * u1
        elif has_grad:
            sb = 1.0 if b > 0.0 else (-1.0 if b < 0.0 else 0.0)
            f = vmax * sb / sgn
            v0 = f * a0
            v1 = f * a1
        else:
            on = math.sqrt(o0 * o0 + o1 * o1)
            f = vmax / on if on > vmax else 1.0
            v0 = o0 * f
            v1 = o1 * f
        # far guard
        # (direction from x̄ / max|x̄ᵢ|, which survives ‖x̄‖² overflowing)
        xb0 = x0[p] - c0
        xb1 = x1[p] - c1
        if math.isnan(xb0):
            xb0 = 0.0
        if math.isnan(xb1):
            xb1 = 0.0
        xb0 = min(max(xb0, -1e300), 1e300)
        xb1 = min(max(xb1, -1e300), 1e300)
        am = max(abs(xb0), abs(xb1))
        u0 = xb0 / am if am > 0.0 else 0.0
        u1 = xb1 / am if am > 0.0 else 0.0
        un = math.sqrt(u0 * u0 + u1 * u1)
        if am * un > 1e3 or not (math.isfinite(v0) and math.isfinite(v1)):
            den = un if un > 0.0 else 1.0
            v0 = -vmax * u0 / den
            v1 = -vmax * u1 / den
            ok = False
        w0[p] = v0
        w1[p] = v1
        feas[p] = ok


@njit(cache=True)
def full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, y, n, F, R, O, IB, ACC, v, feas):
    """Velocity of eq. 16 in user units at the rows ``y[:n]`` (``(n, 2 + q)``) into ``v[:n]`` (``CK, RF, sync``:
    :func:`field_block`)."""
    scale = S[SCALE]
    pn0 = R[R_T]
    pn1 = R[R_E]
    for p in range(n):
        pn0[p] = (y[p, 0] - S[OFF0]) / scale
        pn1[p] = (y[p, 1] - S[OFF1]) / scale
    w0 = O[0]  # O is free again after field_block's energy part: use rows 0, 1
    w1 = O[1]
    field_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, pn0, pn1, n, F, R, O, IB, ACC, w0, w1, feas)
    nq = trA.shape[1]
    if nq > 0:
        gp_block(trX, trA, trM, S[TR_AMP2], S[TR_LS2], pn0, pn1, n, ACC, IB, True)
    k = S[K_TRACK]
    vmax = S[VMAX]
    for p in range(n):
        a = w0[p] * scale
        b = w1[p] * scale
        v[p, 0] = a
        v[p, 1] = b
        nv2 = a * a + b * b
        for j in range(nq):
            z = -k * (y[p, 2 + j] - ACC[j, p]) + (ACC[nq + 2 * j, p] * w0[p] + ACC[nq + 2 * j + 1, p] * w1[p])
            v[p, 2 + j] = z
            nv2 += z * z
        nv = math.sqrt(nv2)
        if nv > vmax:
            f = vmax / nv
            for j in range(2 + nq):
                v[p, j] *= f


@njit(cache=True, inline="always")
def _gather_block(x, s, n, x0, x1):
    """Rows ``s … s + n − 1`` of ``x (m, 2)`` into the block columns ``x0, x1``."""
    for p in range(n):
        x0[p] = x[s + p, 0]
        x1[p] = x[s + p, 1]


@njit(cache=True)
def field_batch(E, L, H, S, gpX, gpA, gpM, PH, CK, refs, sync, xn, w, feas):
    """:func:`field_block` at the rows of ``xn (m, 2)``; with ``sync``, ``refs (m, 2)`` holds each row's reference
    phase and rate."""
    F, R, O, IB, ACC = workspace(_feature_rows(H, S))
    m = xn.shape[0]
    x0 = np.empty(BLOCK)
    x1 = np.empty(BLOCK)
    w0 = np.empty(BLOCK)
    w1 = np.empty(BLOCK)
    fb = np.empty(BLOCK, np.bool_)
    RF = np.zeros((2, BLOCK))
    for s in range(0, m, BLOCK):
        n = min(BLOCK, m - s)
        _gather_block(xn, s, n, x0, x1)
        if sync:
            _gather_block(refs, s, n, RF[0], RF[1])
        field_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, x0, x1, n, F, R, O, IB, ACC, w0, w1, fb)
        for p in range(n):
            w[s + p, 0] = w0[p]
            w[s + p, 1] = w1[p]
            feas[s + p] = fb[p]


@njit(cache=True, parallel=True)
def field_batch_parallel(E, L, H, S, gpX, gpA, gpM, PH, CK, refs, sync, xn, w, feas, chunk):
    m = xn.shape[0]
    nchunks = (m + chunk - 1) // chunk
    for c in prange(nchunks):
        lo = c * chunk
        hi = min(m, lo + chunk)
        field_batch(E, L, H, S, gpX, gpA, gpM, PH, CK, refs[lo:hi] if sync else refs, sync, xn[lo:hi], w[lo:hi],
                    feas[lo:hi])


@njit(cache=True)
def full_batch(E, L, H, S, gpX, gpA, gpM, PH, CK, refs, sync, trX, trA, trM, y, v, feas):
    """:func:`full_block` at the rows of ``y (m, 2 + q)``; with ``sync``, ``refs (m, 2)`` as in :func:`field_batch`."""
    nq = trA.shape[1]
    F, R, O, IB, ACC = workspace(_feature_rows(H, S), nq)
    m = y.shape[0]
    dim = 2 + nq
    yb = np.empty((BLOCK, dim))
    vb = np.empty((BLOCK, dim))
    fb = np.empty(BLOCK, np.bool_)
    RF = np.zeros((2, BLOCK))
    for s in range(0, m, BLOCK):
        n = min(BLOCK, m - s)
        for p in range(n):
            for j in range(dim):
                yb[p, j] = y[s + p, j]
        if sync:
            _gather_block(refs, s, n, RF[0], RF[1])
        full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, yb, n, F, R, O, IB, ACC, vb, fb)
        for p in range(n):
            for j in range(dim):
                v[s + p, j] = vb[p, j]
            feas[s + p] = fb[p]


@njit(cache=True, inline="always")
def _stage(RF, stages, k, n, sync):
    """The reference of stage row ``k`` (:func:`periodic_ds.dynamics.reference_stages`) for the block's ``n`` points."""
    if sync:
        for p in range(n):
            RF[0, p] = stages[k, 0]
            RF[1, p] = stages[k, 1]


@njit(cache=True)
def rollout_batch(E, L, H, S, gpX, gpA, gpM, PH, CK, stages, sync, trX, trA, trM, y0, dt, n_steps, rk4, out):
    """Fixed-step RK4 (or Euler) of :func:`full_block` from the rows of ``y0``, into ``out (m, n+1, dim)``.

    Same arithmetic as :func:`periodic_ds.integrate.rk4`; the starts advance together in blocks.  With
    ``sync``, ``stages (2 n_steps + 1, 2)`` is the reference on the stage times ``k dt/2``
    (:func:`periodic_ds.dynamics.reference_stages`): step ``i`` reads rows ``2i``, ``2i + 1`` (both middle
    stages) and ``2i + 2``; every start sees the same reference.
    """
    nq = trA.shape[1]
    dim = 2 + nq
    F, R, O, IB, ACC = workspace(_feature_rows(H, S), nq)
    x = np.empty((BLOCK, dim))
    xt = np.empty((BLOCK, dim))
    k1 = np.empty((BLOCK, dim))
    k2 = np.empty((BLOCK, dim))
    k3 = np.empty((BLOCK, dim))
    k4 = np.empty((BLOCK, dim))
    fb = np.empty(BLOCK, np.bool_)
    RF = np.zeros((2, BLOCK))
    m = y0.shape[0]
    for s in range(0, m, BLOCK):
        n = min(BLOCK, m - s)
        for p in range(n):
            for j in range(dim):
                x[p, j] = y0[s + p, j]
                out[s + p, 0, j] = x[p, j]
        for it in range(n_steps):
            _stage(RF, stages, 2 * it, n, sync)
            full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, x, n, F, R, O, IB, ACC, k1, fb)
            if rk4:
                _stage(RF, stages, 2 * it + 1, n, sync)
                for p in range(n):
                    for j in range(dim):
                        xt[p, j] = x[p, j] + 0.5 * dt * k1[p, j]
                full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, xt, n, F, R, O, IB, ACC, k2,
                           fb)
                for p in range(n):
                    for j in range(dim):
                        xt[p, j] = x[p, j] + 0.5 * dt * k2[p, j]
                full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, xt, n, F, R, O, IB, ACC, k3,
                           fb)
                _stage(RF, stages, 2 * it + 2, n, sync)
                for p in range(n):
                    for j in range(dim):
                        xt[p, j] = x[p, j] + dt * k3[p, j]
                full_block(E, L, H, S, gpX, gpA, gpM, PH, CK, RF, sync, trX, trA, trM, xt, n, F, R, O, IB, ACC, k4,
                           fb)
                for p in range(n):
                    for j in range(dim):
                        x[p, j] = x[p, j] + (dt / 6.0) * (k1[p, j] + 2.0 * k2[p, j] + 2.0 * k3[p, j] + k4[p, j])
            else:
                for p in range(n):
                    for j in range(dim):
                        x[p, j] = x[p, j] + dt * k1[p, j]
            for p in range(n):
                for j in range(dim):
                    out[s + p, it + 1, j] = x[p, j]


@njit(cache=True)
def energy_batch(E, L, H, S, x, V, g):
    """``V (m,)`` and ``∇V (m, 2)`` at the rows of ``x (m, 2)`` (:func:`energy_of`)."""
    F, R, O, IB, ACC = workspace(_feature_rows(H, S))
    m = x.shape[0]
    x0 = np.empty(BLOCK)
    x1 = np.empty(BLOCK)
    vb = np.empty(BLOCK)
    g0 = np.empty(BLOCK)
    g1 = np.empty(BLOCK)
    for s in range(0, m, BLOCK):
        n = min(BLOCK, m - s)
        _gather_block(x, s, n, x0, x1)
        energy_of(E, L, H, S, x0, x1, n, F, R, O, IB, vb, g0, g1)
        for p in range(n):
            V[s + p] = vb[p]
            g[s + p, 0] = g0[p]
            g[s + p, 1] = g1[p]



@njit(cache=True)
def gp_batch(X, alpha, y_mean, amp2, ls2, x, mean, jac, want_jac):
    """GP posterior mean ``mean (m, k)`` and, with ``want_jac``, its input Jacobian ``jac (m, k, 2)``
    at the rows of ``x (m, 2)``: ``amp2 exp(−‖x − X_i‖²/2ℓ²) @ alpha + y_mean``, ``ls2 = ℓ²``."""
    k = alpha.shape[1]
    m = x.shape[0]
    nrow = 3 * k if want_jac else k
    out = np.empty((nrow + 1, BLOCK))
    IB = np.empty((1, BLOCK), np.int64)
    x0 = np.empty(BLOCK)
    x1 = np.empty(BLOCK)
    for s in range(0, m, BLOCK):
        n = min(BLOCK, m - s)
        _gather_block(x, s, n, x0, x1)
        gp_block(X, alpha, y_mean, amp2, ls2, x0, x1, n, out, IB, want_jac)
        for p in range(n):
            for j in range(k):
                mean[s + p, j] = out[j, p]
                if want_jac:
                    jac[s + p, j, 0] = out[k + 2 * j, p]
                    jac[s + p, j, 1] = out[k + 2 * j + 1, p]


VERSION = numba.__version__
