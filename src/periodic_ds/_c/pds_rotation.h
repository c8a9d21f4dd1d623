/* periodic-ds C export: rotations as unit quaternions (part of periodic_ds.c).
 *
 * Quaternions are (x, y, z, w), scalar last, as SciPy's Rotation.as_quat has them; rotation vectors r
 * are the axis times the angle (rad), as Rotation.as_rotvec has them.  No state, no allocation.
 *
 * The series switches (docs/design.md, section 2.20, and tests/test_export_c.py for their tolerances):
 *  - exp, |r| < 1e-4: sin(|r| / 2) / |r| and cos(|r| / 2) are replaced by 1/2 - |r|^2 / 48 and
 *    1 - |r|^2 / 8.  The next terms, |r|^4 / 3840 and |r|^4 / 384, are below 2.7e-20 and 2.7e-19, under
 *    0.003 ulp of the values.  Above the switch the closed form has no cancellation; below it, it would
 *    divide 0 by 0 at r = 0, and |r|^2 underflows for entries under 1e-154.
 *  - log, |u| < 1e-4 (u the vector part, w >= 0): 2 atan2(|u|, w) / |u| is replaced by
 *    (2 / w)(1 - t^2 / 3), t = |u| / w.  The next term, t^4 / 5 < 2.1e-17, is under 0.1 ulp of the
 *    value.  Near the angle pi (w -> 0, |u| -> 1) nothing needs a series: atan2 is accurate to an ulp
 *    for every argument and |u| is near 1, so the vector keeps full relative accuracy.  Only its sign is
 *    a choice there: q and -q are one rotation, the form with w >= 0 is taken (as SciPy does), and at
 *    w = 0 exactly both r and -r (|r| = pi) are logs of the same rotation.
 */
#ifndef PDS_ROTATION_H
#define PDS_ROTATION_H

#include <math.h>

/* c = a b, the Hamilton product: the rotation b followed by a (SciPy's a * b); c may alias a or b */
static void pds_qmul(const double *a, const double *b, double *c)
{
    double x = a[3] * b[0] + a[0] * b[3] + a[1] * b[2] - a[2] * b[1];
    double y = a[3] * b[1] - a[0] * b[2] + a[1] * b[3] + a[2] * b[0];
    double z = a[3] * b[2] + a[0] * b[1] - a[1] * b[0] + a[2] * b[3];
    double w = a[3] * b[3] - a[0] * b[0] - a[1] * b[1] - a[2] * b[2];
    c[0] = x;
    c[1] = y;
    c[2] = z;
    c[3] = w;
}

/* c = conj(a) b: for unit a, the rotation a^T b (SciPy's a.inv() * b) */
static void pds_qmul_inv_left(const double *a, const double *b, double *c)
{
    double ai[4];
    ai[0] = -a[0];
    ai[1] = -a[1];
    ai[2] = -a[2];
    ai[3] = a[3];
    pds_qmul(ai, b, c);
}

/* c = a conj(b): for unit b, a b^T (SciPy's a * b.inv()) */
static void pds_qmul_inv_right(const double *a, const double *b, double *c)
{
    double bi[4];
    bi[0] = -b[0];
    bi[1] = -b[1];
    bi[2] = -b[2];
    bi[3] = b[3];
    pds_qmul(a, bi, c);
}

/* out = R v for the unit quaternion q: v + w t + u x t with t = 2 u x v (u the vector part);
   out may alias v */
static void pds_qrotate(const double *q, const double *v, double *out)
{
    double t0 = 2.0 * (q[1] * v[2] - q[2] * v[1]);
    double t1 = 2.0 * (q[2] * v[0] - q[0] * v[2]);
    double t2 = 2.0 * (q[0] * v[1] - q[1] * v[0]);
    double o0 = v[0] + q[3] * t0 + (q[1] * t2 - q[2] * t1);
    double o1 = v[1] + q[3] * t1 + (q[2] * t0 - q[0] * t2);
    double o2 = v[2] + q[3] * t2 + (q[0] * t1 - q[1] * t0);
    out[0] = o0;
    out[1] = o1;
    out[2] = o2;
}

/* q = exp(r): the unit quaternion of the rotation vector r (finite, |r| well below 1e154): the angle
   |r| about r / |r|, q = (sin(|r| / 2) r / |r|, cos(|r| / 2)); the series below |r| = 1e-4 (above) */
static void pds_rotvec_exp(const double *r, double *q)
{
    double t2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2], s, c;
    if (t2 < 1e-8) {
        s = 0.5 - t2 / 48.0;
        c = 1.0 - t2 / 8.0;
    } else {
        double t = sqrt(t2);
        s = sin(0.5 * t) / t;
        c = cos(0.5 * t);
    }
    q[0] = s * r[0];
    q[1] = s * r[1];
    q[2] = s * r[2];
    q[3] = c;
}

/* r = log(q): the rotation vector of the unit quaternion q, |r| <= pi: q or -q, whichever has w >= 0,
   gives r = (2 atan2(|u|, w) / |u|) u; the series below |u| = 1e-4 (above) */
static void pds_quat_log(const double *q, double *r)
{
    double sg = q[3] < 0.0 ? -1.0 : 1.0;
    double x = sg * q[0], y = sg * q[1], z = sg * q[2], w = sg * q[3];
    double s2 = x * x + y * y + z * z, f;
    if (s2 < 1e-8) {
        double t = sqrt(s2) / w;
        f = (2.0 / w) * (1.0 - t * t / 3.0);
    } else {
        double s = sqrt(s2);
        f = 2.0 * atan2(s, w) / s;
    }
    r[0] = f * x;
    r[1] = f * y;
    r[2] = f * z;
}

/* q / |q| into out; returns 0, or 1 (out untouched) unless q is finite with | |q| - 1 | <= tol */
static int pds_quat_unit(const double *q, double tol, double *out)
{
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    int i;
    if (!(fabs(n - 1.0) <= tol)) { /* NaN, infinite and overflowing entries fail too */
        return 1;
    }
    for (i = 0; i < 4; ++i) {
        out[i] = q[i] / n;
    }
    return 0;
}

#endif /* PDS_ROTATION_H */
