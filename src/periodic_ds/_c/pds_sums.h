/* periodic-ds C export: the GP sums and the phase law's segments (part of periodic_ds.c).
 *
 * Included twice on purpose (no include guard): once as the plain code, and, where the law dispatches
 * at run time (PDS_DISPATCH), once more compiled for AVX2.  The including file defines
 *   PDS_FN(name)  the function's name: pds_name, or pds_avx2_name for the AVX2 copy;
 *   PDS_TARGET    nothing, or the AVX2 target attribute;
 *   PDS_WIDE      1 where the copy may use AVX2's four lanes.
 * These are the sums that the exponential dominates, over hundreds of points: the energy's own work per
 * state (libm calls, short products) costs more from AVX2 code than it gains, so it is compiled once.
 */

/* e[i] = pds_expneg(t[i]) for i < n */
PDS_TARGET static void PDS_FN(expneg_n)(const double *t, double *e, int n)
{
    int i = 0;
#if PDS_WIDE
    for (; i + 3 < n; i += 4) {
        _mm256_storeu_pd(e + i, pds_expneg4(_mm256_loadu_pd(t + i)));
    }
#endif
#if PDS_SSE2
    for (; i + 1 < n; i += 2) {
        _mm_storeu_pd(e + i, pds_expneg2(_mm_loadu_pd(t + i)));
    }
#endif
    for (; i < n; ++i) {
        e[i] = pds_expneg(t[i]);
    }
}

/* GP posterior mean out[j] = amp2 sum_i exp(-|x - X_i|^2 / 2 ls2) A[i, j] + M[j] (j < k) and, with jac,
   its input gradient jac[2 j + d]: _runtime_numba.gp_block for one point.  X holds the n inputs as two
   columns (all first coordinates, then all second ones); the kernel values are formed in blocks of
   PDS_BLOCK points, then summed in the kernel's order. */
PDS_TARGET static void PDS_FN(gp)(const double *X, const double *A, const double *M, int n, int k, double amp2,
                                  double ls2, double x0, double x1, double *out, double *jac)
{
    double c = 0.5 / ls2, e[PDS_BLOCK];
    int i0, i, j;
    for (j = 0; j < k; ++j) {
        out[j] = 0.0;
        if (jac) {
            jac[2 * j] = 0.0;
            jac[2 * j + 1] = 0.0;
        }
    }
    for (i0 = 0; i0 < n; i0 += PDS_BLOCK) {
        int m = n - i0 < PDS_BLOCK ? n - i0 : PDS_BLOCK;
        const double *X0 = X + i0, *X1 = X + n + i0, *Ab = A + k * i0;
        for (i = 0; i < m; ++i) {
            double d0 = x0 - X0[i], d1 = x1 - X1[i];
            e[i] = (d0 * d0 + d1 * d1) * c;
        }
        PDS_FN(expneg_n)(e, e, m);
        for (i = 0; i < m; ++i) {
            for (j = 0; j < k; ++j) {
                double ka = amp2 * e[i] * Ab[k * i + j];
                out[j] += ka;
                if (jac) {
                    jac[2 * j] += ka * (X0[i] - x0);
                    jac[2 * j + 1] += ka * (X1[i] - x1);
                }
            }
        }
    }
    for (j = 0; j < k; ++j) {
        out[j] += M[j];
        if (jac) {
            jac[2 * j] /= ls2;
            jac[2 * j + 1] /= ls2;
        }
    }
}

#if PDS_MODE == 3
/* speed of the phase law: node speeds interpolated along the nearest segment of the loop (ties to the
   lowest index): _runtime_numba.loop_speed_block for one point.  pds_PH row j: node P_j, edge
   P_{j+1} - P_j, 1/|edge|^2, node speed. */
PDS_TARGET static double PDS_FN(segment)(int j, double x0, double x1, double *f_out)
{
    const double *P = pds_PH + 6 * j;
    double rx = x0 - P[0], ry = x1 - P[1];
    double f = (rx * P[2] + ry * P[3]) * P[4], dx, dy;
    f = f > 0.0 ? f : 0.0;
    f = f < 1.0 ? f : 1.0;
    dx = rx - f * P[2];
    dy = ry - f * P[3];
    *f_out = f;
    return dx * dx + dy * dy;
}

PDS_TARGET static double PDS_FN(loop_speed)(double x0, double x1)
{
    double best = HUGE_VAL, d2[PDS_BLOCK], f;
    int j0, j, jb = -1;
    for (j0 = 0; j0 < PDS_N_PHASE; j0 += PDS_BLOCK) {
        int m = PDS_N_PHASE - j0 < PDS_BLOCK ? PDS_N_PHASE - j0 : PDS_BLOCK;
        for (j = 0; j < m; ++j) {
            d2[j] = PDS_FN(segment)(j0 + j, x0, x1, &f);
        }
        for (j = 0; j < m; ++j) {
            if (d2[j] < best) {
                best = d2[j];
                jb = j0 + j;
            }
        }
    }
    if (jb < 0) {
        return 0.0;
    }
    PDS_FN(segment)(jb, x0, x1, &f);
#if PDS_TAN_FADE
    /* faded with the distance to the loop: s band2 / (band2 + d^2) */
    return ((1.0 - f) * pds_PH[6 * jb + 5] + f * pds_PH[6 * ((jb + 1) % PDS_N_PHASE) + 5])
           * (PDS_TAN_BAND2 / (PDS_TAN_BAND2 + best));
#else
    return (1.0 - f) * pds_PH[6 * jb + 5] + f * pds_PH[6 * ((jb + 1) % PDS_N_PHASE) + 5];
#endif
}
#endif
