/* periodic-ds C export: the energy V and its gradient at a normalised point (part of periodic_ds.c).
 *
 * PDS_FLOW selects the energy: 0 the paper's (eqs. 1-3, a NEUM's networks), 1 the flow
 * (docs/design.md, section 2.17).  Each is the transcription of its _runtime_numba kernel for one
 * point, every sum in the kernel's order.
 */
#ifndef PDS_ENERGY_H
#define PDS_ENERGY_H

#if !PDS_FLOW
/* d[k] = tanh(s[k]) for k < n as _runtime_numba._tanh_rows computes it: (1 - e) / (1 + e) with
   e = exp(-2|s|), signed */
static void pds_tanh(const double *s, double *d, int n)
{
    double e[PDS_H];
    int k;
    for (k = 0; k < n; ++k) {
        e[k] = 2.0 * fabs(s[k]);
    }
    pds_expneg_n(e, e, n);
    for (k = 0; k < n; ++k) {
        double t = (1.0 - e[k]) / (1.0 + e[k]);
        d[k] = s[k] >= 0.0 ? t : -t;
    }
}

/* V and its gradient (eqs. 1-3) at a normalised point: _runtime_numba.energy_block for one point.
   The matrix-vector products run over the columns of the transposed matrices in pds_WT, so that each
   row's sum is formed in the kernel's order while the rows proceed side by side. */
static void pds_energy(double x0, double x1, double *V, double *g0, double *g1)
{
    const double *E = pds_E;
    double h[PDS_H], ht0[PDS_H], ht1[PDS_H], pre[PDS_H], a[PDS_H], at0[PDS_H], at1[PDS_H];
    double acc[PDS_H], acc0[PDS_H], acc1[PDS_H], a2[PDS_H];
    double p1[PDS_H], p1t[PDS_H], p2[PDS_H], t0[PDS_H];
    double O[12];
    double c0 = E[PDS_L_CENTER], c1 = E[PDS_L_CENTER + 1];
    double xb0 = x0 - c0, xb1 = x1 - c1;
    double r2 = xb0 * xb0 + xb1 * xb1;
    double mean = 0.0, mt0 = 0.0, mt1 = 0.0, var = 0.0, dm0 = 0.0, dm1 = 0.0, s, s3;
    double th, th0, th1, cs, sn, y0, y1, ry2, rv, yh0, yh1;
    double lam = 0.0, Lr = 0.0, Lp = 0.0, A, B, Lpr, e0, e1, G0, G1, Gp;
    int k, j, net, i;
    /* rotation network, layer 1 and LayerNorm, with the tangents d/dx0, d/dx1 */
    for (k = 0; k < PDS_H; ++k) {
        double w0 = E[PDS_L_W1 + 3 * k], w1 = E[PDS_L_W1 + 3 * k + 1], w2 = E[PDS_L_W1 + 3 * k + 2];
        h[k] = w0 * r2 + w1 * xb0 + w2 * xb1 + E[PDS_L_B1 + k];
        ht0[k] = 2.0 * xb0 * w0 + w1;
        ht1[k] = 2.0 * xb1 * w0 + w2;
    }
    for (k = 0; k < PDS_H; ++k) {
        mean += h[k];
        mt0 += ht0[k];
        mt1 += ht1[k];
    }
    mean /= PDS_H;
    mt0 /= PDS_H;
    mt1 /= PDS_H;
    for (k = 0; k < PDS_H; ++k) {
        h[k] = h[k] - mean;
        ht0[k] = ht0[k] - mt0;
        ht1[k] = ht1[k] - mt1;
    }
    for (k = 0; k < PDS_H; ++k) {
        var += h[k] * h[k];
        dm0 += h[k] * ht0[k];
        dm1 += h[k] * ht1[k];
    }
    s = 1.0 / sqrt(var / PDS_H + PDS_LN_EPS);
    dm0 /= PDS_H;
    dm1 /= PDS_H;
    s3 = s * s * s;
    for (k = 0; k < PDS_H; ++k) {
        pre[k] = h[k] * s * E[PDS_L_GAMMA + k] + E[PDS_L_BETA + k];
    }
    pds_tanh(pre, a, PDS_H);
    for (k = 0; k < PDS_H; ++k) {
        double dk = (1.0 - a[k] * a[k]) * E[PDS_L_GAMMA + k];
        at0[k] = (s * ht0[k] - s3 * dm0 * h[k]) * dk;
        at1[k] = (s * ht1[k] - s3 * dm1 * h[k]) * dk;
    }
    /* layer 2 and the angle theta */
    for (k = 0; k < PDS_H; ++k) {
        acc[k] = E[PDS_L_B2 + k];
        acc0[k] = 0.0;
        acc1[k] = 0.0;
    }
    for (j = 0; j < PDS_H; ++j) {
        const double *w = pds_WT + PDS_H * j;
        double aj = a[j], aj0 = at0[j], aj1 = at1[j];
        for (k = 0; k < PDS_H; ++k) {
            acc[k] += w[k] * aj;
            acc0[k] += w[k] * aj0;
            acc1[k] += w[k] * aj1;
        }
    }
    pds_tanh(acc, a2, PDS_H);
    th = E[PDS_L_B3];
    th0 = 0.0;
    th1 = 0.0;
    for (k = 0; k < PDS_H; ++k) {
        double w3 = E[PDS_L_W3 + k];
        double d2 = w3 * (1.0 - a2[k] * a2[k]);
        th += w3 * a2[k];
        th0 += d2 * acc0[k];
        th1 += d2 * acc1[k];
    }
    cs = cos(th);
    sn = sin(th);
    y0 = cs * xb0 + sn * xb1;
    y1 = cs * xb1 - sn * xb0;
    ry2 = y0 * y0 + y1 * y1;
    rv = sqrt(ry2 + PDS_TINY);
    yh0 = y0 / rv;
    yh1 = y1 / rv;
    /* direction networks: outputs O[2 net + i] and their derivatives along the angle O[6 + 2 net + i] */
    for (net = 0; net < 3; ++net) {
        for (k = 0; k < PDS_H; ++k) {
            double wa0 = E[PDS_L_WA + net * 2 * PDS_H + 2 * k], wa1 = E[PDS_L_WA + net * 2 * PDS_H + 2 * k + 1];
            pre[k] = wa0 * yh0 + wa1 * yh1 + E[PDS_L_BA + net * PDS_H + k];
            p1t[k] = wa1 * yh0 - wa0 * yh1;
        }
        pds_tanh(pre, p1, PDS_H);
        for (k = 0; k < PDS_H; ++k) {
            p1t[k] *= 1.0 - p1[k] * p1[k];
            acc[k] = E[PDS_L_BB + net * PDS_H + k];
            t0[k] = 0.0;
        }
        for (j = 0; j < PDS_H; ++j) {
            const double *w = pds_WT + PDS_H * PDS_H * (1 + net) + PDS_H * j;
            double pj = p1[j], ptj = p1t[j];
            for (k = 0; k < PDS_H; ++k) {
                acc[k] += w[k] * pj;
                t0[k] += w[k] * ptj;
            }
        }
        pds_tanh(acc, p2, PDS_H);
        for (k = 0; k < PDS_H; ++k) {
            t0[k] = (1.0 - p2[k] * p2[k]) * t0[k];
        }
        for (i = 0; i < 2; ++i) {
            double oo = E[PDS_L_BC + 2 * net + i], ot = 0.0;
            for (k = 0; k < PDS_H; ++k) {
                double wc = E[PDS_L_WC + net * 2 * PDS_H + PDS_H * i + k];
                oo += wc * p2[k];
                ot += wc * t0[k];
            }
            O[2 * net + i] = oo;
            O[6 + 2 * net + i] = ot;
        }
    }
    /* radial scaling lambda, V and the gradient in closed form */
    for (i = 0; i < 2; ++i) {
        double ow = O[i], oa = O[2 + i], bt = O[4 + i];
        double om, sw, al, sa, tz, tb, brk, dz, db, om_p, al_p, be_p;
        if (ow > 20.0) { /* torch's softplus threshold */
            om = ow + 1e-6;
            sw = 1.0;
        } else {
            double zw = exp(ow);
            om = log1p(zw) + 1e-6;
            sw = zw / (zw + 1.0);
        }
        if (oa > 20.0) {
            al = oa + 1e-6;
            sa = 1.0;
        } else {
            double za = exp(oa);
            al = log1p(za) + 1e-6;
            sa = za / (za + 1.0);
        }
        tz = tanh(al * rv + bt);
        tb = tanh(bt);
        brk = tz - tb;
        dz = 1.0 - tz * tz;
        db = 1.0 - tb * tb;
        om_p = sw * O[6 + i];
        al_p = sa * O[8 + i];
        be_p = O[10 + i];
        lam += om * brk;
        Lr += om * al * dz;
        Lp += om_p * brk + om * (dz * (al_p * rv + be_p) - db * be_p);
    }
    lam += PDS_ETA * ry2;
    *V = lam * lam * ry2;
    A = 2.0 * lam * ry2;
    Lpr = Lp / rv;
    e0 = -yh1;
    e1 = yh0;
    B = 2.0 * lam * lam;
    G0 = A * (Lr * yh0 + Lpr * e0 + 2.0 * PDS_ETA * y0) + B * y0;
    G1 = A * (Lr * yh1 + Lpr * e1 + 2.0 * PDS_ETA * y1) + B * y1;
    Gp = G1 * y0 - G0 * y1;
    *g0 = cs * G0 - sn * G1 - Gp * th0;
    *g1 = sn * G0 + cs * G1 - Gp * th1;
}
#else /* PDS_FLOW */

/* V = |Phi(x) - Phi(x_c)|^2 and its gradient 2 J^T (Phi(x) - Phi(x_c)) at a normalised point:
   _runtime_numba._flow_point and flow_energy_block for one point (_spline_numba's cell and basis).
   pds_E is the flow's kernel form: the centre, cos a_k, sin a_k, then per coupling the padded
   coefficient rows of s and t (PDS_FLOW_ROW doubles each). */
static void pds_energy(double x0, double x1, double *V, double *g0, double *g1)
{
    const double *E = pds_E;
    const double inv_h = PDS_H / (2.0 * PDS_FLOW_BOUND);
    double y0 = x0, y1 = x1, j00 = 1.0, j01 = 0.0, j10 = 0.0, j11 = 1.0, z0, z1;
    int k;
    for (k = 0; k < PDS_N_LAYERS; ++k) {
        double c = E[2 + k], sn = E[2 + PDS_N_LAYERS + k];
        double u, du0, du1, v, dv0, dv1, ny0, ny1, nj00, nj01, nj10, nj11;
        double tau, slope, cell, f, g, f2, w0, w1, w2, w3, d0, d1, d2, d3, log_s, shift, dl, dt, es, nv, q;
        const double *rs, *rt;
        ny0 = c * y0 - sn * y1;
        ny1 = sn * y0 + c * y1;
        y0 = ny0;
        y1 = ny1;
        nj00 = c * j00 - sn * j10;
        nj01 = c * j01 - sn * j11;
        nj10 = sn * j00 + c * j10;
        nj11 = sn * j01 + c * j11;
        j00 = nj00;
        j01 = nj01;
        j10 = nj10;
        j11 = nj11;
        if (k % 2 == 0) {
            u = y0; du0 = j00; du1 = j01; v = y1; dv0 = j10; dv1 = j11;
        } else {
            u = y1; du0 = j10; du1 = j11; v = y0; dv0 = j00; dv1 = j01;
        }
        tau = (u + PDS_FLOW_BOUND) * inv_h;
        slope = inv_h;
        if (!(tau > -1.0)) {
            tau = -1.0;
            slope = 0.0;
        } else if (!(tau < PDS_H + 1.0)) {
            tau = PDS_H + 1.0;
            slope = 0.0;
        }
        cell = floor(tau);
        if (cell > PDS_H) {
            cell = PDS_H;
        }
        f = tau - cell;
        g = 1.0 - f;
        f2 = f * f;
        w0 = g * g * g / 6.0;
        w1 = (3.0 * f2 * f - 6.0 * f2 + 4.0) / 6.0;
        w2 = (-3.0 * f2 * f + 3.0 * f2 + 3.0 * f + 1.0) / 6.0;
        w3 = f2 * f / 6.0;
        d0 = -0.5 * g * g * slope;
        d1 = (1.5 * f2 - 2.0 * f) * slope;
        d2 = (-1.5 * f2 + f + 0.5) * slope;
        d3 = 0.5 * f2 * slope;
        rs = E + 2 + 2 * PDS_N_LAYERS + 2 * k * PDS_FLOW_ROW + ((int)cell + PDS_FLOW_PAD - 1);
        rt = rs + PDS_FLOW_ROW;
        log_s = w0 * rs[0] + w1 * rs[1] + w2 * rs[2] + w3 * rs[3];
        shift = w0 * rt[0] + w1 * rt[1] + w2 * rt[2] + w3 * rt[3];
        dl = d0 * rs[0] + d1 * rs[1] + d2 * rs[2] + d3 * rs[3];
        dt = d0 * rt[0] + d1 * rt[1] + d2 * rt[2] + d3 * rt[3];
        es = exp(log_s);
        nv = v * es + shift;
        q = v * es * dl + dt;
        if (k % 2 == 0) {
            y1 = nv; j10 = dv0 * es + q * du0; j11 = dv1 * es + q * du1;
        } else {
            y0 = nv; j00 = dv0 * es + q * du0; j01 = dv1 * es + q * du1;
        }
    }
    z0 = y0 - PDS_PHIC0;
    z1 = y1 - PDS_PHIC1;
    *V = z0 * z0 + z1 * z1;
    *g0 = 2.0 * (j00 * z0 + j10 * z1);
    *g1 = 2.0 * (j01 * z0 + j11 * z1);
}
#endif /* PDS_FLOW */

#endif /* PDS_ENERGY_H */
