/* periodic-ds: the run-time law of PeriodicSystem.velocity (and pose_velocity) in C99, libm only.
 *
 * This folder is the C side of periodic_ds.export_c.  The export writes a fitted system's numbers as
 * periodic_ds_params.h (every constant as a macro, every array as a static const double array, written
 * so that they read back as the same doubles) and then puts this file together with the headers it
 * includes, in place, into one self-contained C file.  Compiled here, the folder needs a
 * periodic_ds_params.h on the include path (periodic_ds.export_c.c_parameters writes one).
 *
 * The code transcribes the compiled kernel (_runtime_numba) operation by operation, one state per
 * call, each sum in the kernel's order; the parameters header selects the parts:
 *   PDS_FLOW   0 the paper's energy (eqs. 1-3), 1 the flow energy (docs/design.md, section 2.17)
 *   PDS_MODE   the tangential law: 0 none, 1 floor, 2 speed, 3 phase
 *   PDS_NQ     the tracked coordinates of eq. 16 (0 for a planar skill)
 *   PDS_POSE   1 for a pose skill: PREFIX_pose_velocity is defined (docs/design.md, section 2.22)
 * and PDS_PREFIX names the entry points (PDS_API(velocity) is periodic_ds_velocity for the prefix
 * periodic_ds), so that several skills link into one program.
 */
#include "periodic_ds_params.h"
#include <math.h>
#include <stdint.h>
#include <string.h>
#include "pds_simd.h"
#include "pds_exp.h"

#define PDS_CAT_(a, b) a##_##b
#define PDS_CAT(a, b) PDS_CAT_(a, b)
#define PDS_API(name) PDS_CAT(PDS_PREFIX, name)

/* ---- the GP sums and the phase law's segments, plain */
#define PDS_FN(name) pds_##name
#define PDS_TARGET
#define PDS_WIDE PDS_LANES4
#include "pds_sums.h"
#undef PDS_FN
#undef PDS_TARGET
#undef PDS_WIDE

#if PDS_DISPATCH
/* ---- the same compiled for AVX2, chosen at run time */
#define PDS_FN(name) pds_avx2_##name
#define PDS_TARGET PDS_AVX2
#define PDS_WIDE 1
#include "pds_sums.h"
#undef PDS_FN
#undef PDS_TARGET
#undef PDS_WIDE

static void pds_gp_any(const double *X, const double *A, const double *M, int n, int k, double amp2, double ls2,
                       double x0, double x1, double *out, double *jac)
{
    if (__builtin_cpu_supports("avx2")) {
        pds_avx2_gp(X, A, M, n, k, amp2, ls2, x0, x1, out, jac);
    } else {
        pds_gp(X, A, M, n, k, amp2, ls2, x0, x1, out, jac);
    }
}
#if PDS_MODE == 3
static double pds_loop_speed_any(double x0, double x1)
{
    return __builtin_cpu_supports("avx2") ? pds_avx2_loop_speed(x0, x1) : pds_loop_speed(x0, x1);
}
#endif
#else
#define pds_gp_any pds_gp
#define pds_loop_speed_any pds_loop_speed
#endif

/* ---- the energy */
#include "pds_energy.h"

/* ---- the planar law */
/* corrected velocity (normalised units) at a normalised point, and whether eq. 11 was feasible:
   _runtime_numba.field_block for one point */
static int pds_field(double x0, double x1, double *w0, double *w1)
{
    double V, a0, a1, g2, gn, o0, o1, b, sg2, sgn, v0, v1, xb0, xb1, am, u0, u1, un;
    double gp[3];
    int ok, has_grad;
    const double vmax = PDS_VMAX_N, kb = PDS_RATE / PDS_LEVEL;
    pds_energy(x0, x1, &V, &a0, &a1);
    g2 = a0 * a0 + a1 * a1;
    gn = sqrt(g2);
#if PDS_MODE == 3
    /* the phase law replaces o's tangential part and the correction its normal part: o drops out
       wherever the gradient does not vanish (_runtime_numba.field_block) */
    if (gn > 1e-12) {
        gp[0] = 0.0;
        gp[1] = 0.0;
        gp[2] = 0.0;
    } else
#endif
    pds_gp_any(pds_gp_X, pds_gp_A, pds_gp_M, PDS_N_GP, 3, PDS_GP_AMP2, PDS_GP_LS2, x0, x1, gp, NULL);
    o0 = gp[0];
    o1 = gp[1];
#if PDS_MODE > 0
    { /* tangential_floor: "floor" (1), "speed" (2) or "phase" (3) */
        double t0, t1, sp, gap;
        if (gn > 1e-12) {
            t0 = PDS_ORIENT * -a1 / gn;
            t1 = PDS_ORIENT * a0 / gn;
        } else {
            t0 = 0.0;
            t1 = 0.0;
        }
#if PDS_MODE == 3
        sp = pds_loop_speed_any(x0, x1);
        sp = sp > 0.0 ? sp : 0.0;
        sp = sp < vmax ? sp : vmax;
#else
        sp = gp[2] > 0.0 ? gp[2] : 0.0;
        sp = PDS_GAIN * (sp < vmax ? sp : vmax);
#endif
        gap = sp - (o0 * t0 + o1 * t1);
#if PDS_MODE == 1
        if (gap < 0.0) {
            gap = 0.0;
        }
#endif
        o0 = o0 + gap * t0;
        o1 = o1 + gap * t1;
    }
#endif
    b = -kb * V + PDS_RATE;
    /* projection onto {g.w = b} and {|w| <= vmax} (dynamics.project_velocity) */
    has_grad = gn > 1e-12;
    sg2 = has_grad ? g2 : 1.0;
    sgn = has_grad ? gn : 1.0;
    ok = has_grad && fabs(b) <= vmax * gn;
    if (ok) {
        double pc = b / sg2, q0, q1, tc, p0, p1, rho2, rho, tn, shrink;
        q0 = pc * a0;
        q1 = pc * a1;
        tc = (o0 * a0 + o1 * a1) / sg2;
        p0 = o0 - tc * a0;
        p1 = o1 - tc * a1;
        rho2 = vmax * vmax - (q0 * q0 + q1 * q1);
        rho = rho2 > 0.0 ? sqrt(rho2) : 0.0;
        tn = sqrt(p0 * p0 + p1 * p1);
        shrink = tn > rho ? rho / tn : 1.0;
        v0 = q0 + shrink * p0;
        v1 = q1 + shrink * p1;
    } else if (has_grad) { /* infeasible: full speed along the gradient, the sign of b */
        double sb = b > 0.0 ? 1.0 : (b < 0.0 ? -1.0 : 0.0);
        double f = vmax * sb / sgn;
        v0 = f * a0;
        v1 = f * a1;
    } else { /* no gradient: the original system, within the speed bound */
        double on = sqrt(o0 * o0 + o1 * o1);
        double f = on > vmax ? vmax / on : 1.0;
        v0 = o0 * f;
        v1 = o1 * f;
    }
    /* far guard: full speed back to the centre where |x - x_c| > 1e3 or the velocity is not finite
       (the direction from xb / max|xb_i|, which survives |xb|^2 overflowing) */
    xb0 = x0 - pds_E[PDS_L_CENTER];
    xb1 = x1 - pds_E[PDS_L_CENTER + 1];
    if (xb0 != xb0) {
        xb0 = 0.0;
    }
    if (xb1 != xb1) {
        xb1 = 0.0;
    }
    xb0 = xb0 > -1e300 ? (xb0 < 1e300 ? xb0 : 1e300) : -1e300;
    xb1 = xb1 > -1e300 ? (xb1 < 1e300 ? xb1 : 1e300) : -1e300;
    am = fabs(xb0) > fabs(xb1) ? fabs(xb0) : fabs(xb1);
    u0 = am > 0.0 ? xb0 / am : 0.0;
    u1 = am > 0.0 ? xb1 / am : 0.0;
    un = sqrt(u0 * u0 + u1 * u1);
    if (am * un > 1e3 || !(isfinite(v0) && isfinite(v1))) {
        double den = un > 0.0 ? un : 1.0;
        v0 = -vmax * u0 / den;
        v1 = -vmax * u1 / den;
        ok = 0;
    }
    *w0 = v0;
    *w1 = v1;
    return ok;
}

#if PDS_NQ > 0
/* ---- the tracked coordinates */
/* velocity of eq. 16 in frame coordinates y = [p, z] (user units), scaled as a whole onto the speed
   bound: _runtime_numba.full_block for one point */
static int pds_full(const double *y, double *v)
{
    double pn0 = (y[0] - PDS_OFF0) / PDS_SCALE, pn1 = (y[1] - PDS_OFF1) / PDS_SCALE;
    double w0, w1, nv2, nv;
    double f[PDS_NQ], J[2 * PDS_NQ];
    int ok = pds_field(pn0, pn1, &w0, &w1), j;
    pds_gp_any(pds_tr_X, pds_tr_A, pds_tr_M, PDS_N_TRACK, PDS_NQ, PDS_TR_AMP2, PDS_TR_LS2, pn0, pn1,
           f, J);
    v[0] = w0 * PDS_SCALE;
    v[1] = w1 * PDS_SCALE;
    nv2 = v[0] * v[0] + v[1] * v[1];
    for (j = 0; j < PDS_NQ; ++j) {
        double z = -PDS_K_TRACK * (y[2 + j] - f[j]) + (J[2 * j] * w0 + J[2 * j + 1] * w1);
        v[2 + j] = z;
        nv2 += z * z;
    }
    nv = sqrt(nv2);
    if (nv > PDS_VMAX) {
        double s = PDS_VMAX / nv;
        for (j = 0; j < PDS_DIM; ++j) {
            v[j] *= s;
        }
    }
    return ok;
}
#endif

/* ---- the law in the user's coordinates */
#if PDS_NQ == 0
/* v (D) at a finite x (D), and the normalised plane point pn (2); returns the feasibility */
static int pds_law(const double *x, double *v, double *pn)
{
    double w0, w1;
    int ok;
    pn[0] = (x[0] - PDS_OFF0) / PDS_SCALE;
    pn[1] = (x[1] - PDS_OFF1) / PDS_SCALE;
    ok = pds_field(pn[0], pn[1], &w0, &w1);
    v[0] = w0 * PDS_SCALE;
    v[1] = w1 * PDS_SCALE;
    return ok;
}
#else
/* v (D) at a finite x (D), and the normalised plane point pn (2); returns the feasibility */
static int pds_law(const double *x, double *v, double *pn)
{
    double d[PDS_DIM], y[PDS_DIM], vy[PDS_DIM];
    int i, j, ok;
    /* the frame: y = (x - origin) B, with B (D, D) row-major */
    for (i = 0; i < PDS_DIM; ++i) {
        d[i] = x[i] - pds_frame_origin[i];
    }
    for (j = 0; j < PDS_DIM; ++j) {
        double s = 0.0;
        for (i = 0; i < PDS_DIM; ++i) {
            s += d[i] * pds_frame_basis[PDS_DIM * i + j];
        }
        y[j] = s;
    }
    pn[0] = (y[0] - PDS_OFF0) / PDS_SCALE;
    pn[1] = (y[1] - PDS_OFF1) / PDS_SCALE;
    ok = pds_full(y, vy);
    /* back to the user's axes: v = B vy */
    for (i = 0; i < PDS_DIM; ++i) {
        double s = 0.0;
        for (j = 0; j < PDS_DIM; ++j) {
            s += vy[j] * pds_frame_basis[PDS_DIM * i + j];
        }
        v[i] = s;
    }
    return ok;
}
#endif

/* 1 if every entry of x (D) is finite */
static int pds_finite(const double *x)
{
    int i;
    for (i = 0; i < PDS_DIM; ++i) {
        if (!isfinite(x[i])) {
            return 0;
        }
    }
    return 1;
}

/* ---- the interface (declared in the parameters header) */
int PDS_API(velocity_feasible)(const double *x, double *v, int *feasible)
{
    double pn[2];
    int i, ok;
    if (!pds_finite(x)) {
        for (i = 0; i < PDS_DIM; ++i) {
            v[i] = 0.0;
        }
        if (feasible) {
            *feasible = 0;
        }
        return 1;
    }
    ok = pds_law(x, v, pn);
    if (feasible) {
        *feasible = ok;
    }
    return 0;
}

int PDS_API(velocity)(const double *x, double *v)
{
    return PDS_API(velocity_feasible)(x, v, NULL);
}

#if PDS_POSE
#include "pds_rotation.h"

/* the pose law of docs/design.md, section 2.22 (OrientationTracker.angular_velocity): at the position x
   (D) and the tool orientation q (4, a unit quaternion, scalar last), v = velocity(x) and
   w = w* - k R e (world frame, rad/s), scaled into PDS_W_MAX, where
     R* = Rbar exp(r(pn)), e = log(R*^T R), and
     w* = Rbar log(exp(r + h rdot) exp(r - h rdot)^T) / (2 h), rdot = J(pn) pdot_n, h |rdot| = PDS_FD_ANGLE,
   the target's angular velocity as the Python law computes it (a central difference on the group);
   pdot_n is v in the frame's plane axes over the scale, as PeriodicSystem.pose_velocity forms it.
   Returns 0; 1 for an x with a NaN or infinite entry (v and w zeros); 2 for a q that is not finite with
   norm within PDS_QUAT_NORM_TOL of 1 (v as velocity gives it, w zeros). */
int PDS_API(pose_velocity)(const double *x, const double *q, double *v, double *w)
{
    double pn[2], pd0, pd1, r[3], J[6], rd[3], size, qu[4], qt[4], qe[4], e[3], we[3], ws[3] = {0.0, 0.0, 0.0};
    double speed;
    int i;
    w[0] = 0.0;
    w[1] = 0.0;
    w[2] = 0.0;
    if (!pds_finite(x)) {
        for (i = 0; i < PDS_DIM; ++i) {
            v[i] = 0.0;
        }
        return 1;
    }
    pds_law(x, v, pn);
    if (pds_quat_unit(q, PDS_QUAT_NORM_TOL, qu)) {
        return 2;
    }
#if PDS_NQ == 0
    pd0 = v[0] / PDS_SCALE;
    pd1 = v[1] / PDS_SCALE;
#else
    pd0 = 0.0;
    pd1 = 0.0;
    for (i = 0; i < PDS_DIM; ++i) {
        pd0 += v[i] * pds_frame_basis[PDS_DIM * i];
        pd1 += v[i] * pds_frame_basis[PDS_DIM * i + 1];
    }
    pd0 /= PDS_SCALE;
    pd1 /= PDS_SCALE;
#endif
    /* r(pn) and its Jacobian (3, 2) */
    pds_gp_any(pds_at_X, pds_at_A, pds_at_M, PDS_N_ATT, 3, PDS_AT_AMP2, PDS_AT_LS2, pn[0], pn[1], r, J);
    for (i = 0; i < 3; ++i) {
        rd[i] = J[2 * i] * pd0 + J[2 * i + 1] * pd1;
    }
    size = sqrt(rd[0] * rd[0] + rd[1] * rd[1] + rd[2] * rd[2]);
    if (size > 0.0) { /* the target's rate w* */
        double h = PDS_FD_ANGLE / size, a[3], b[3], qa[4], qb[4], step[3];
        for (i = 0; i < 3; ++i) {
            a[i] = r[i] + h * rd[i];
            b[i] = r[i] - h * rd[i];
        }
        pds_rotvec_exp(a, qa);
        pds_rotvec_exp(b, qb);
        pds_qmul_inv_right(qa, qb, qa);
        pds_quat_log(qa, step);
        for (i = 0; i < 3; ++i) {
            step[i] = step[i] / (2.0 * h);
        }
        pds_qrotate(pds_at_mean, step, ws);
    }
    /* the error e = log(R*^T R) and the feedback k R e */
    pds_rotvec_exp(r, qt);
    pds_qmul(pds_at_mean, qt, qt);
    pds_qmul_inv_left(qt, qu, qe);
    pds_quat_log(qe, e);
    pds_qrotate(qu, e, we);
    for (i = 0; i < 3; ++i) {
        w[i] = ws[i] - PDS_K_ATT * we[i];
    }
    speed = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    if (speed > PDS_W_MAX) {
        double s = PDS_W_MAX / speed;
        for (i = 0; i < 3; ++i) {
            w[i] = w[i] * s;
        }
    }
    return 0;
}
#endif
