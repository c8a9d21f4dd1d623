"""Numba kernels of the training tier :mod:`._fast`.

The networks' layers stay as BLAS products on ``(features, points)`` arrays;
what is fused here is the per-point arithmetic between them (LayerNorm, the
tanh derivatives, the radial scaling λ, ``V`` and the closed-form ``∇V`` of
eqs. 1-3, their adjoints, the rotation's adjoint and the loss terms of
eqs. 4-7 and ``J_s``).  The formulas are those of the torch reference
(:class:`periodic_ds.energy.NeumEnergy`, :func:`periodic_ds.energy.energy_loss`);
the arithmetic runs in float64 whatever the storage dtype.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _radial_slopes(o, M, p, rv, sp_w, sp_a, sig_w, sig_a, tz, tb):
    """``∂λ/∂r`` and ``∂λ/∂φ`` (before the η term) at data point ``p``, for the forward pass and its adjoint."""
    Lr = 0.0
    Lp = 0.0
    for i in range(2):
        om = sp_w[i, p] + 1e-6
        al = sp_a[i, p] + 1e-6
        dz = 1.0 - tz[i, p] * tz[i, p]
        db = 1.0 - tb[i, p] * tb[i, p]
        om_p = sig_w[i, p] * o[0, i, M + p]
        al_p = sig_a[i, p] * o[1, i, M + p]
        be_p = o[2, i, M + p]
        Pp = al_p * rv + be_p
        Lr += om * al * dz
        Lp += om_p * (tz[i, p] - tb[i, p]) + om * (dz * Pp - db * be_p)
    return Lr, Lp


@njit(cache=True)
def head_forward(o, M, nd, sp_w, sp_a, sig_w, sig_a, tz, tb, r, ry2, y, yh, cs, sn, thd, eta, lam_out, V_out, g_out):
    """λ, ``V`` at all ``M`` points and ``∇V`` at the first ``nd`` (see ``_fast.forward``)."""
    for p in range(M):
        lam = 0.0
        for i in range(2):
            lam += (sp_w[i, p] + 1e-6) * (tz[i, p] - tb[i, p])
        lam += eta * ry2[p]
        lam_out[p] = lam
        V_out[p] = lam * lam * ry2[p]
    for p in range(nd):
        rv = r[p]
        Lr, Lp = _radial_slopes(o, M, p, rv, sp_w, sp_a, sig_w, sig_a, tz, tb)
        lam = lam_out[p]
        q = ry2[p]
        A = 2.0 * lam * q
        Lpr = Lp / rv
        e0 = -yh[1, p]
        e1 = yh[0, p]
        y0 = y[0, p]
        y1 = y[1, p]
        B = 2.0 * lam * lam
        G0 = A * (Lr * yh[0, p] + Lpr * e0 + 2.0 * eta * y0) + B * y0
        G1 = A * (Lr * yh[1, p] + Lpr * e1 + 2.0 * eta * y1) + B * y1
        Gp = G1 * y0 - G0 * y1
        g_out[p, 0] = cs[p] * G0 - sn[p] * G1 - Gp * thd[0, p]
        g_out[p, 1] = sn[p] * G0 + cs[p] * G1 - Gp * thd[1, p]


@njit(cache=True)
def head_backward(o, M, nd, sp_w, sp_a, sig_w, sig_a, big_w, big_a, tz, tb, r, ry2, y, yh, cs, sn, thd, lam_in,
                  eta, Vbar, gbar, has_g, o_b, y_b, yh_b, r_b, ry2_b, cs_b, sn_b, th_b):
    """Adjoints of :func:`head_forward`'s inputs (all output arrays are overwritten)."""
    for p in range(M):
        lam = lam_in[p]
        q = ry2[p]
        rv = r[p]
        vb = Vbar[p]
        ry2b = lam * lam * vb
        lamb = 2.0 * lam * q * vb
        yb0 = 0.0
        yb1 = 0.0
        yhb0 = 0.0
        yhb1 = 0.0
        rb = 0.0
        csb = 0.0
        snb = 0.0
        omb0 = 0.0
        omb1 = 0.0
        alb0 = 0.0
        alb1 = 0.0
        brb0 = 0.0
        brb1 = 0.0
        tzb0 = 0.0
        tzb1 = 0.0
        tbb0 = 0.0
        tbb1 = 0.0
        if has_g and p < nd:
            gb0 = gbar[p, 0]
            gb1 = gbar[p, 1]
            c = cs[p]
            s = sn[p]
            y0 = y[0, p]
            y1 = y[1, p]
            yh0 = yh[0, p]
            yh1 = yh[1, p]
            e0 = -yh1
            e1 = yh0
            # recompute the forward quantities of this point
            Lr, Lp = _radial_slopes(o, M, p, rv, sp_w, sp_a, sig_w, sig_a, tz, tb)
            A = 2.0 * lam * q
            Lpr = Lp / rv
            Q0 = Lr * yh0 + Lpr * e0 + 2.0 * eta * y0
            Q1 = Lr * yh1 + Lpr * e1 + 2.0 * eta * y1
            B = 2.0 * lam * lam
            G0 = A * Q0 + B * y0
            G1 = A * Q1 + B * y1
            Gp = G1 * y0 - G0 * y1
            # g_t = (Rᵀ G)_t − Gp θ̇_t
            Gb0 = c * gb0 + s * gb1
            Gb1 = c * gb1 - s * gb0
            csb += gb0 * G0 + gb1 * G1
            snb += gb1 * G0 - gb0 * G1
            Gpb = -(gb0 * thd[0, p] + gb1 * thd[1, p])
            th_b[M + p] = -gb0 * Gp
            th_b[M + nd + p] = -gb1 * Gp
            Gb0 -= Gpb * y1
            Gb1 += Gpb * y0
            yb0 += Gpb * G1
            yb1 -= Gpb * G0
            # G = A Q + B y
            Ab = Gb0 * Q0 + Gb1 * Q1
            Qb0 = A * Gb0
            Qb1 = A * Gb1
            Bb = Gb0 * y0 + Gb1 * y1
            yb0 += B * Gb0
            yb1 += B * Gb1
            # Q = Λ_r ŷ + (Λ_φ / r) e + 2η y
            Lrb = Qb0 * yh0 + Qb1 * yh1
            Qe = Qb0 * e0 + Qb1 * e1
            Lpb = Qe / rv
            rb -= Lp * Qe / (rv * rv)
            yhb0 += Lr * Qb0
            yhb1 += Lr * Qb1
            eb0 = Lpr * Qb0
            eb1 = Lpr * Qb1
            yb0 += 2.0 * eta * Qb0
            yb1 += 2.0 * eta * Qb1
            lamb += 2.0 * q * Ab + 4.0 * lam * Bb
            ry2b += 2.0 * lam * Ab
            # e = ŷ⊥ = (−ŷ1, ŷ0)
            yhb0 += eb1
            yhb1 -= eb0
            for i in range(2):
                om = sp_w[i, p] + 1e-6
                al = sp_a[i, p] + 1e-6
                tzi = tz[i, p]
                tbi = tb[i, p]
                dz = 1.0 - tzi * tzi
                db = 1.0 - tbi * tbi
                sw = sig_w[i, p]
                sa = sig_a[i, p]
                otw = o[0, i, M + p]
                ota = o[1, i, M + p]
                om_p = sw * otw
                al_p = sa * ota
                be_p = o[2, i, M + p]
                Pp = al_p * rv + be_p
                brk = tzi - tbi
                om_pb = Lpb * brk
                brb = Lpb * om_p
                omb = Lpb * (dz * Pp - db * be_p)
                Lo = Lpb * om
                dzb = Lo * Pp
                Pb = Lo * dz
                dbb = -Lo * be_p
                be_pb = Pb - Lo * db
                al_pb = Pb * rv
                rb += Pb * al_p
                omb += Lrb * al * dz
                alb = Lrb * om * dz
                dzb += Lrb * om * al
                tzb = -2.0 * tzi * dzb
                tbb = -2.0 * tbi * dbb
                o_b[0, i, M + p] = om_pb * sw
                o_b[1, i, M + p] = al_pb * sa
                o_b[2, i, M + p] = be_pb
                dsw = 0.0 if big_w[i, p] else sw * (1.0 - sw)
                dsa = 0.0 if big_a[i, p] else sa * (1.0 - sa)
                # primal adjoint of the outputs from the σ factors (completed below)
                o_b[0, i, p] = om_pb * otw * dsw
                o_b[1, i, p] = al_pb * ota * dsa
                if i == 0:
                    omb0 = omb
                    alb0 = alb
                    brb0 = brb
                    tzb0 = tzb
                    tbb0 = tbb
                else:
                    omb1 = omb
                    alb1 = alb
                    brb1 = brb
                    tzb1 = tzb
                    tbb1 = tbb
        else:
            for i in range(2):
                o_b[0, i, p] = 0.0
                o_b[1, i, p] = 0.0
        # primal chain: λ = Σ ω br + η r², br = tanh(α r + β) − tanh β
        ry2b += eta * lamb
        for i in range(2):
            om = sp_w[i, p] + 1e-6
            al = sp_a[i, p] + 1e-6
            tzi = tz[i, p]
            tbi = tb[i, p]
            if i == 0:
                omb, alb, brb, tzb, tbb = omb0, alb0, brb0, tzb0, tbb0
            else:
                omb, alb, brb, tzb, tbb = omb1, alb1, brb1, tzb1, tbb1
            omb += lamb * (tzi - tbi)
            brb += lamb * om
            tzb += brb
            tbb -= brb
            zb = tzb * (1.0 - tzi * tzi)
            alb += zb * rv
            rb += zb * al
            o_b[0, i, p] += omb * sig_w[i, p]
            o_b[1, i, p] += alb * sig_a[i, p]
            o_b[2, i, p] = tbb * (1.0 - tbi * tbi) + zb
        y_b[0, p] = yb0
        y_b[1, p] = yb1
        yh_b[0, p] = yhb0
        yh_b[1, p] = yhb1
        r_b[p] = rb
        ry2_b[p] = ry2b
        cs_b[p] = csb
        sn_b[p] = snb
    if not has_g:
        for p in range(nd):
            th_b[M + p] = 0.0
            th_b[M + nd + p] = 0.0
            for i in range(2):
                for k in range(3):
                    o_b[k, i, M + p] = 0.0


@njit(cache=True)
def rot_backward(M, yh_b, y_b, r_b, ry2_b, cs_b, sn_b, y, r, xb, cs, sn, xb_b, th_b):
    """ŷ = y/r, r = sqrt(r² + tiny), r² = y·y, y = R(θ) x̄: adjoints of x̄ and θ (primal columns)."""
    for p in range(M):
        rv = r[p]
        y0 = y[0, p]
        y1 = y[1, p]
        hb0 = yh_b[0, p]
        hb1 = yh_b[1, p]
        yb0 = y_b[0, p] + hb0 / rv
        yb1 = y_b[1, p] + hb1 / rv
        rb = r_b[p] - (hb0 * y0 + hb1 * y1) / (rv * rv)
        qb = ry2_b[p] + rb / (2.0 * rv)
        yb0 += 2.0 * qb * y0
        yb1 += 2.0 * qb * y1
        c = cs[p]
        s = sn[p]
        csb = cs_b[p] + yb0 * xb[0, p] + yb1 * xb[1, p]
        snb = sn_b[p] + yb0 * xb[1, p] - yb1 * xb[0, p]
        xb_b[0, p] = c * yb0 - s * yb1
        xb_b[1, p] = s * yb0 + c * yb1
        th_b[p] = c * snb - s * csb


@njit(cache=True)
def loss_data(v, g, xdot, xdn, normals, x, center, prev, curr, gamma, mu1, mu3, level, eps, use_trend, want,
              Vbar, gbar, c_b):
    """J1, Jc, Jt, Jn and, with ``want``, the adjoints ``Vbar[:nd]``, ``gbar`` and ``c_b`` (weights included)."""
    nd = v.shape[0]
    j1 = 0.0
    jc = 0.0
    jn = 0.0
    c0 = center[0]
    c1 = center[1]
    for p in range(nd):
        g0 = g[p, 0]
        g1 = g[p, 1]
        gn = math.sqrt(g0 * g0 + g1 * g1)
        den = gn * xdn[p] + eps
        gx = g0 * xdot[p, 0] + g1 * xdot[p, 1]
        cs = gx / den
        t1 = math.tanh(gamma * cs * cs)
        j1 += t1
        dv = v[p] - level
        jc += dv * dv
        ngd = gn + eps
        gnv = g0 * normals[p, 0] + g1 * normals[p, 1]
        neg = -(gnv / ngd)
        if neg > 0.0:
            jn += neg
        if want:
            cos_b = (1.0 - t1 * t1) * (2.0 * gamma / nd) * cs
            gb0 = (cos_b / den) * xdot[p, 0]
            gb1 = (cos_b / den) * xdot[p, 1]
            gn_b = -cos_b * gx * xdn[p] / (den * den)
            if mu3 > 0.0 and neg > 0.0:
                cn_b = -mu3 / nd
                gb0 += (cn_b / ngd) * normals[p, 0]
                gb1 += (cn_b / ngd) * normals[p, 1]
                gn_b -= cn_b * gnv / (ngd * ngd)
            ig = 1.0 / gn if gn > 0.0 else 0.0
            gbar[p, 0] = gb0 + gn_b * g0 * ig
            gbar[p, 1] = gb1 + gn_b * g1 * ig
            Vbar[p] = (2.0 * mu1 / nd) * dv
    jt = 0.0
    npair = prev.shape[0]
    if use_trend and npair > 0:
        cb0 = 0.0
        cb1 = 0.0
        rc = np.empty(nd)
        for p in range(nd):
            rc[p] = math.sqrt((x[p, 0] - c0) ** 2 + (x[p, 1] - c1) ** 2)
        for k in range(npair):
            a = prev[k]
            b = curr[k]
            ra = rc[a]
            rb = rc[b]
            d = (v[b] - v[a]) - (rb - ra)
            jt += d * d
            if want:
                w = (2.0 * mu1 / npair) * d
                Vbar[b] += w
                Vbar[a] -= w
                # r = ‖x − c‖, ∂r/∂c = −(x − c)/r: r̄_b = −w, r̄_a = +w
                if rb > 0.0:
                    cb0 += w * (x[b, 0] - c0) / rb
                    cb1 += w * (x[b, 1] - c1) / rb
                if ra > 0.0:
                    cb0 -= w * (x[a, 0] - c0) / ra
                    cb1 -= w * (x[a, 1] - c1) / ra
        c_b[0] = cb0
        c_b[1] = cb1
        jt /= npair
    elif use_trend:
        jt = np.nan
    return j1 / nd, jc / nd, jt, jn / nd


@njit(cache=True, inline="always")
def _side_hinges(V, o, n, sign, level, margin, mu3, want, Vbar):
    """``Σ relu(s (c − V) + m c)²`` over ``V[o:o + n]``, and its adjoint (weighted ``mu3 / n``) into ``Vbar``."""
    j = 0.0
    for p in range(n):
        u = sign[p] * (level - V[o + p]) + margin * level
        h = u if u > 0.0 else 0.0
        j += h * h
        if want:
            Vbar[o + p] = (-2.0 * mu3 / n) * h * sign[p]
    return j


@njit(cache=True)
def loss_side(V, nd, nb, ng, bsign, gsign, radial_idx, level, margin, mu3, want, Vbar):
    """J_band, J_grid, J_radial and their adjoints (``Vbar[nd:]``)."""
    jb = _side_hinges(V, nd, nb, bsign, level, margin, mu3, want, Vbar)
    o = nd + nb
    jg = _side_hinges(V, o, ng, gsign, level, margin, mu3, want, Vbar)
    nr = radial_idx.shape[0]
    jr = 0.0
    ob = nd + nb + ng
    for p in range(nr):
        qv = V[ob + p] - V[o + radial_idx[p]]
        h = qv if qv > 0.0 else 0.0
        jr += h * h
        if want:
            wr = (2.0 * mu3 / nr) * h
            Vbar[ob + p] = wr
            Vbar[o + radial_idx[p]] -= wr
    return (jb / nb if nb else 0.0), (jg / ng if ng else 0.0), (jr / nr if nr else 0.0)


@njit(cache=True)
def tanh_tail(p, q, E, M, nd, nt, gs):
    """After ``p[..., :M] = tanh(pre)``: ``E = 1 − p²`` and the tangent columns
    ``p[b, k, M + t nd + i] = gs[k] q[b, k, M + t nd + i] E[b, k, i]`` (arrays ``(B, H, ·)``)."""
    for b in range(p.shape[0]):
        for k in range(p.shape[1]):
            pr = p[b, k]
            er = E[b, k]
            qr = q[b, k]
            g = gs[k]
            for m in range(M):
                er[m] = 1.0 - pr[m] * pr[m]
            for t in range(nt):
                o = M + t * nd
                for i in range(nd):
                    pr[o + i] = g * qr[o + i] * er[i]


@njit(cache=True)
def tanh_tail_backward(pb, p, q, E, M, nd, nt, gs):
    """Adjoint of :func:`tanh_tail` and of ``tanh``, in place on ``pb`` (the adjoint of ``p``): the primal
    columns become the adjoint of the pre-activation and the tangent columns that of ``q``."""
    for b in range(pb.shape[0]):
        for k in range(pb.shape[1]):
            br = pb[b, k]
            pr = p[b, k]
            er = E[b, k]
            qr = q[b, k]
            g2 = 2.0 * gs[k]
            for t in range(nt):
                o = M + t * nd
                for i in range(nd):
                    br[i] -= g2 * pr[i] * br[o + i] * qr[o + i]
            for t in range(nt):
                o = M + t * nd
                for i in range(nd):
                    br[o + i] *= er[i]
            for m in range(M):
                br[m] *= er[m]


@njit(cache=True)
def ln_forward(h1, M, nd, eps, gamma, beta, d, s, nh, dd, mt, pre):
    """LayerNorm over the ``H`` rows of ``h1 (H, M + 2 nd)`` with its two tangents (see ``_fast.forward``).

    Writes ``d = h − mean``, ``s = 1/sqrt(var + eps)``, ``nh`` (normalised, primal and tangent
    columns), ``dd`` (centred tangents ``(H, 2, nd)``), ``mt = mean(d ḋ)`` ``(2, nd)`` and
    ``pre = γ nh + β`` (primal columns).
    """
    H = h1.shape[0]
    mean = np.zeros(M, h1.dtype)
    var = np.zeros(M, h1.dtype)
    for k in range(H):
        hr = h1[k]
        for m in range(M):
            mean[m] += hr[m]
    for m in range(M):
        mean[m] /= H
    for k in range(H):
        hr = h1[k]
        dr = d[k]
        for m in range(M):
            v = hr[m] - mean[m]
            dr[m] = v
            var[m] += v * v
    for m in range(M):
        s[m] = 1.0 / math.sqrt(var[m] / H + eps)
    for k in range(H):
        dr = d[k]
        nr = nh[k]
        pr = pre[k]
        g = gamma[k]
        b = beta[k]
        for m in range(M):
            v = dr[m] * s[m]
            nr[m] = v
            pr[m] = v * g + b
    if nd:
        for t in range(2):
            o = M + t * nd
            tm = np.zeros(nd, h1.dtype)
            for k in range(H):
                hr = h1[k]
                for i in range(nd):
                    tm[i] += hr[o + i]
            for i in range(nd):
                tm[i] /= H
                mt[t, i] = 0.0
            for k in range(H):
                hr = h1[k]
                dr = d[k]
                for i in range(nd):
                    v = hr[o + i] - tm[i]
                    dd[k, t, i] = v
                    mt[t, i] += dr[i] * v
            for i in range(nd):
                mt[t, i] /= H
            for k in range(H):
                dr = d[k]
                nr = nh[k]
                for i in range(nd):
                    si = s[i]
                    nr[o + i] = si * dd[k, t, i] - (si * si * si * mt[t, i]) * dr[i]


@njit(cache=True)
def ln_backward(n_b, nh, gamma, d, s, dd, mt, M, nd, h1_b, g_gamma, g_beta):
    """Adjoint of :func:`ln_forward` (from the adjoint ``n_b`` of ``γ nh + β`` and of ``γ ṅh``)."""
    H = n_b.shape[0]
    W = n_b.shape[1]
    dt = n_b.dtype
    for k in range(H):
        acc = 0.0
        accb = 0.0
        nbr = n_b[k]
        nr = nh[k]
        for j in range(W):
            acc += nbr[j] * nr[j]
        for m in range(M):
            accb += nbr[m]
        g_gamma[k] = acc
        g_beta[k] = accb
    s_b = np.zeros(M, dt)
    d_b = np.empty((H, M), dt)
    for k in range(H):
        g = gamma[k]
        nbr = n_b[k]
        dr = d[k]
        dbr = d_b[k]
        for m in range(M):
            v = nbr[m] * g
            dbr[m] = v * s[m]
            s_b[m] += v * dr[m]
    if nd:
        s3 = np.empty(nd, dt)
        for i in range(nd):
            s3[i] = s[i] * s[i] * s[i]
        ntd = np.empty(nd, dt)
        ndd = np.empty(nd, dt)
        cf = np.empty(nd, dt)
        meanb = np.empty(nd, dt)
        for t in range(2):
            o = M + t * nd
            mtt = mt[t]
            for i in range(nd):
                ntd[i] = 0.0
                ndd[i] = 0.0
                meanb[i] = 0.0
            for k in range(H):
                g = gamma[k]
                nbr = n_b[k]
                dr = d[k]
                ddr = dd[k, t]
                for i in range(nd):
                    v = nbr[o + i] * g
                    ntd[i] += v * dr[i]
                    ndd[i] += v * ddr[i]
            for i in range(nd):
                cf[i] = s3[i] * ntd[i] / H
            for k in range(H):
                g = gamma[k]
                nbr = n_b[k]
                dr = d[k]
                ddr = dd[k, t]
                hbr = h1_b[k]
                dbr = d_b[k]
                for i in range(nd):
                    v = nbr[o + i] * g
                    ddb = s[i] * v - cf[i] * dr[i]
                    hbr[o + i] = ddb
                    meanb[i] += ddb
                    dbr[i] -= s3[i] * (mtt[i] * v) + cf[i] * ddr[i]
            for i in range(nd):
                meanb[i] /= H
            for k in range(H):
                hbr = h1_b[k]
                for i in range(nd):
                    hbr[o + i] -= meanb[i]
            for i in range(nd):
                si = s[i]
                s_b[i] += ndd[i] - 3.0 * si * si * mtt[i] * ntd[i]
    cv = np.empty(M, dt)
    for m in range(M):
        sm = s[m]
        cv[m] = (2.0 / H) * (-0.5 * sm * sm * sm * s_b[m])
    meanm = np.zeros(M, dt)
    for k in range(H):
        dr = d[k]
        dbr = d_b[k]
        for m in range(M):
            v = dbr[m] + cv[m] * dr[m]
            dbr[m] = v
            meanm[m] += v
    for m in range(M):
        meanm[m] /= H
    for k in range(H):
        dbr = d_b[k]
        hbr = h1_b[k]
        for m in range(M):
            hbr[m] = dbr[m] - meanm[m]
