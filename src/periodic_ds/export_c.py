"""A fitted system as one self-contained C99 file, for a real-time control loop.

:func:`export_c` writes the law of :meth:`periodic_ds.PeriodicSystem.velocity`
as C: the compiled kernel's state (:attr:`PeriodicSystem.kernel_state`, the
energy's weights, the GP coefficients, the phase law's loop, the tracker,
the frame and every scalar, with the tempo already applied) as ``static const
double`` arrays and macros, and the kernel's arithmetic
(:mod:`periodic_ds._runtime_numba`: the energy and its gradient, the GP mean,
the tangential law, the closed-form projection of eqs. 10-11 with its
infeasible branches, the far guard, eq. 16's tracking and the speed clip)
transcribed operation by operation, one state per call, each sum in the
kernel's order.  The file includes ``<math.h>``, ``<stdint.h>`` and
``<string.h>`` (and, on x86, the compiler's SSE2/AVX2 intrinsics headers)
and links only libm.

Vector paths (SSE2; AVX2 where the file is compiled for it, or, with GCC or
Clang on x86-64, a second copy of the law for AVX2 chosen at run time by
``__builtin_cpu_supports``) do the scalar code's operations lane by lane, so
every path gives the same doubles; none uses FMA.  The results equal the
compiled kernel's bit for bit for the paper's energy, as far as both call
the same libm; the flow energy's spline couplings are the same operations as
the kernel's (one ``exp`` per coupling), so they agree to rounding
(``tests/test_export_c.py`` bounds the difference by ``1e-9`` relative).

The file's interface (``prefix`` is ``"periodic_ds"`` unless given)::

    #define PERIODIC_DS_DIM        D          /* length of x and v */
    #define PERIODIC_DS_N_TRACKED  D - 2
    #define PERIODIC_DS_MAX_SPEED  ...        /* bound on |v|: system.speed_limit */
    #define PERIODIC_DS_TEMPO      ...        /* system.tempo, already in the law */
    int periodic_ds_velocity(const double *x, double *v);
    int periodic_ds_velocity_feasible(const double *x, double *v, int *feasible);

``x (D)`` and ``v (D)`` are in the user's coordinates, as
``system.velocity(x)`` takes and returns them; ``feasible`` (may be NULL)
receives ``system.feasible(x)``.  The calls return 0, or 1 for an ``x`` with
a NaN or infinite entry (``v`` is then zeros and ``*feasible`` 0).  They
allocate nothing, keep no state between calls (so they are reentrant and
thread-safe), and every loop's length is a constant of the file.  The time
per call still varies: far from the data the GP's terms underflow towards
subnormal numbers, which CPUs process slowly.

Numbers are written as ``repr(float)``, the shortest decimal that reads back
as the same double, so the file holds the state exactly.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from . import _runtime_numba as nb
from . import io
from ._version import __version__
from .runtime import RuntimeState

__all__ = ["export_c", "c_source"]

_MODES = {"none": 0, "floor": 1, "speed": 2, "phase": 3}
_PREFIX = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_PER_LINE = 4


def _lit(v) -> str:
    """``v`` as a C double literal that reads back as the same double; ``ValueError`` if not finite."""
    f = float(v)
    if not np.isfinite(f):
        raise ValueError(f"cannot export a non-finite number ({f}) to C")
    s = repr(f)
    return s if ("." in s or "e" in s) else s + ".0"


def _macro(v) -> str:
    """A double literal for a macro body, parenthesised so that a sign cannot merge with its neighbours."""
    return f"({_lit(v)})"


def _array(name: str, values, shape_note: str) -> str:
    """``static const double name[n] = {...};`` of the flattened ``values`` (``n >= 1``)."""
    flat = np.asarray(values, float).reshape(-1)
    if flat.size == 0:
        raise ValueError(f"{name}: cannot write an empty C array")
    lines = [", ".join(_lit(v) for v in flat[i:i + _PER_LINE]) for i in range(0, flat.size, _PER_LINE)]
    body = ",\n    ".join(lines)
    return f"/* {shape_note} */\nstatic const double {name}[{flat.size}] = {{\n    {body}\n}};\n"


def _define(name: str, value, note: str = "") -> str:
    tail = f"  /* {note} */" if note else ""
    return f"#define {name} {value}{tail}\n"


# ------------------------------------------------------------------ the C code, by part
# Each part is the transcription of the kernel named in its comment; the expressions keep the
# kernel's operand order and grouping, so both evaluate the same float64 operations.

#: the Taylor coefficients of exp(r) (degree 13, highest first), as ``_runtime_numba._expneg_parts`` has them;
#: the scalar, SSE2 and AVX2 copies of ``pds_expneg`` evaluate them by Horner's rule
_EXP_TAYLOR = ("1.0 / 6227020800.0", "1.0 / 479001600.0", "1.0 / 39916800.0", "1.0 / 3628800.0", "1.0 / 362880.0",
               "1.0 / 40320.0", "1.0 / 5040.0", "1.0 / 720.0", "1.0 / 120.0", "1.0 / 24.0", "1.0 / 6.0", "0.5",
               "1.0", "1.0")


def _horner(first: str, step: str) -> str:
    """The Horner chain of :data:`_EXP_TAYLOR` in ``p``: ``first`` sets it, ``step`` (with ``{c}``) advances it."""
    return "\n".join([f"    {first.format(c=_EXP_TAYLOR[0])};"] + [f"    {step.format(c=c)};" for c in _EXP_TAYLOR[1:]])


_C_EXP = r"""
/* exp(-t) for t >= 0 as _runtime_numba._expneg_parts computes it: Cody-Waite reduction, degree-13
   Taylor polynomial and 2^-k built from its bits (floor by truncation: the argument is positive).
   NaN stays NaN. */
static double pds_expneg(double t)
{
    double x = t > 708.0 ? 708.0 : t;
    double v = x * PDS_LOG2E + 0.5;
    int ki = v == v ? (int)v : 0;
    double kf = (double)ki, r = (kf * PDS_LN2_HI - x) + kf * PDS_LN2_LO, p, f;
    uint64_t bits = (uint64_t)(1023 - ki) << 52;
@HORNER_SCALAR@
    memcpy(&f, &bits, sizeof f);
    return p * f;
}

#if PDS_SSE2
/* the same operations on two lanes (SSE2, which every x86-64 compiler enables): identical results */
static __m128d pds_expneg2(__m128d t)
{
    __m128d x = _mm_min_pd(_mm_set1_pd(708.0), t); /* 708 < t ? 708 : t, NaN stays */
    __m128d v = _mm_add_pd(_mm_mul_pd(x, _mm_set1_pd(PDS_LOG2E)), _mm_set1_pd(0.5));
    __m128i ki = _mm_cvttpd_epi32(v);
    __m128d kf = _mm_cvtepi32_pd(ki);
    __m128d r = _mm_add_pd(_mm_sub_pd(_mm_mul_pd(kf, _mm_set1_pd(PDS_LN2_HI)), x),
                           _mm_mul_pd(kf, _mm_set1_pd(PDS_LN2_LO)));
    __m128i e = _mm_sub_epi32(_mm_set1_epi32(1023), ki);
    __m128d f = _mm_castsi128_pd(_mm_slli_epi64(_mm_unpacklo_epi32(e, _mm_setzero_si128()), 52));
@HORNER_SSE2@
    return _mm_mul_pd(p, f);
}
#endif

#if PDS_LANES4 || PDS_DISPATCH
/* the same operations on four lanes (AVX2) */
PDS_AVX2 static __m256d pds_expneg4(__m256d t)
{
    __m256d x = _mm256_min_pd(_mm256_set1_pd(708.0), t);
    __m256d v = _mm256_add_pd(_mm256_mul_pd(x, _mm256_set1_pd(PDS_LOG2E)), _mm256_set1_pd(0.5));
    __m128i ki = _mm256_cvttpd_epi32(v);
    __m256d kf = _mm256_cvtepi32_pd(ki);
    __m256d r = _mm256_add_pd(_mm256_sub_pd(_mm256_mul_pd(kf, _mm256_set1_pd(PDS_LN2_HI)), x),
                              _mm256_mul_pd(kf, _mm256_set1_pd(PDS_LN2_LO)));
    __m128i e = _mm_sub_epi32(_mm_set1_epi32(1023), ki);
    __m256d f = _mm256_castsi256_pd(_mm256_slli_epi64(_mm256_cvtepu32_epi64(e), 52));
@HORNER_AVX2@
    return _mm256_mul_pd(p, f);
}
#endif
"""
_C_EXP = (_C_EXP.replace("@HORNER_SCALAR@", _horner("p = {c}", "p = p * r + {c}"))
          .replace("@HORNER_SSE2@", _horner("__m128d p = _mm_set1_pd({c})",
                                            "p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd({c}))"))
          .replace("@HORNER_AVX2@", _horner("__m256d p = _mm256_set1_pd({c})",
                                            "p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd({c}))")))

_C_EXPN = r"""
/* e[i] = pds_expneg(t[i]) for i < n */
static void pds_expneg_n(const double *t, double *e, int n)
{
    int i = 0;
#if PDS_LANES4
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
"""

_C_TANH = r"""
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
"""

_C_NEUM = r"""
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
"""

_C_FLOW = r"""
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
"""

_C_GP = r"""
/* GP posterior mean out[j] = amp2 sum_i exp(-|x - X_i|^2 / 2 ls2) A[i, j] + M[j] (j < k) and, with jac,
   its input gradient jac[2 j + d]: _runtime_numba.gp_block for one point.  X holds the n inputs as two
   columns (all first coordinates, then all second ones); the kernel values are formed in blocks of
   PDS_BLOCK points, then summed in the kernel's order. */
static void pds_gp(const double *X, const double *A, const double *M, int n, int k, double amp2, double ls2,
                   double x0, double x1, double *out, double *jac)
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
        pds_expneg_n(e, e, m);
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
"""

_C_PHASE = r"""
/* speed of the phase law: node speeds interpolated along the nearest segment of the loop (ties to the
   lowest index): _runtime_numba.loop_speed_block for one point.  pds_PH row j: node P_j, edge
   P_{j+1} - P_j, 1/|edge|^2, node speed. */
static double pds_segment(int j, double x0, double x1, double *f_out)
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

static double pds_loop_speed(double x0, double x1)
{
    double best = HUGE_VAL, d2[PDS_BLOCK], f;
    int j0, j, jb = -1;
    for (j0 = 0; j0 < PDS_N_PHASE; j0 += PDS_BLOCK) {
        int m = PDS_N_PHASE - j0 < PDS_BLOCK ? PDS_N_PHASE - j0 : PDS_BLOCK;
        for (j = 0; j < m; ++j) {
            d2[j] = pds_segment(j0 + j, x0, x1, &f);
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
    pds_segment(jb, x0, x1, &f);
#if PDS_TAN_FADE
    /* faded with the distance to the loop: s band2 / (band2 + d^2) */
    return ((1.0 - f) * pds_PH[6 * jb + 5] + f * pds_PH[6 * ((jb + 1) % PDS_N_PHASE) + 5])
           * (PDS_TAN_BAND2 / (PDS_TAN_BAND2 + best));
#else
    return (1.0 - f) * pds_PH[6 * jb + 5] + f * pds_PH[6 * ((jb + 1) % PDS_N_PHASE) + 5];
#endif
}
"""

_C_FIELD = r"""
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
"""

_C_FULL = r"""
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
"""

_C_ENTRY_2D = r"""
int @PREFIX@_velocity_feasible(const double *x, double *v, int *feasible)
{
    double w0, w1;
    int ok;
    if (!(isfinite(x[0]) && isfinite(x[1]))) {
        v[0] = 0.0;
        v[1] = 0.0;
        if (feasible) {
            *feasible = 0;
        }
        return 1;
    }
    ok = pds_field_any((x[0] - PDS_OFF0) / PDS_SCALE, (x[1] - PDS_OFF1) / PDS_SCALE, &w0, &w1);
    v[0] = w0 * PDS_SCALE;
    v[1] = w1 * PDS_SCALE;
    if (feasible) {
        *feasible = ok;
    }
    return 0;
}
"""

_C_ENTRY_ND = r"""
int @PREFIX@_velocity_feasible(const double *x, double *v, int *feasible)
{
    double d[PDS_DIM], y[PDS_DIM], vy[PDS_DIM];
    int i, j, ok;
    for (i = 0; i < PDS_DIM; ++i) {
        if (!isfinite(x[i])) {
            for (j = 0; j < PDS_DIM; ++j) {
                v[j] = 0.0;
            }
            if (feasible) {
                *feasible = 0;
            }
            return 1;
        }
    }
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
    ok = pds_full_any(y, vy);
    /* back to the user's axes: v = B vy */
    for (i = 0; i < PDS_DIM; ++i) {
        double s = 0.0;
        for (j = 0; j < PDS_DIM; ++j) {
            s += vy[j] * pds_frame_basis[PDS_DIM * i + j];
        }
        v[i] = s;
    }
    if (feasible) {
        *feasible = ok;
    }
    return 0;
}
"""

_C_VELOCITY = r"""
int @PREFIX@_velocity(const double *x, double *v)
{
    return @PREFIX@_velocity_feasible(x, v, NULL);
}
"""


_LAW_FUNCTIONS = re.compile(r"\bpds_(expneg_n|tanh|energy|gp|segment|loop_speed|field|full)\b")

_C_DISPATCH_GP = r"""
static void pds_gp_any(const double *X, const double *A, const double *M, int n, int k, double amp2, double ls2,
                       double x0, double x1, double *out, double *jac)
{
    if (__builtin_cpu_supports("avx2")) {
        pds_avx2_gp(X, A, M, n, k, amp2, ls2, x0, x1, out, jac);
    } else {
        pds_gp(X, A, M, n, k, amp2, ls2, x0, x1, out, jac);
    }
}
"""

_C_DISPATCH_PHASE = r"""
static double pds_loop_speed_any(double x0, double x1)
{
    return __builtin_cpu_supports("avx2") ? pds_avx2_loop_speed(x0, x1) : pds_loop_speed(x0, x1);
}
"""


def _avx2_copy(law: str) -> str:
    """The functions of ``law`` again, named ``pds_avx2_*``, compiled for AVX2 and using its four lanes."""
    text = law.replace("pds_gp_any(", "pds_gp(").replace("pds_loop_speed_any(", "pds_loop_speed(")
    text = _LAW_FUNCTIONS.sub(lambda m: f"pds_avx2_{m.group(1)}", text)
    text = re.sub(r"^static ", "PDS_AVX2 static ", text, flags=re.M)
    return text.replace("#if PDS_LANES4", "#if 1")


def _square_blocks_transposed(k) -> np.ndarray:
    """The paper energy's ``(H, H)`` weight matrices ``W2`` and the three ``Wb``, each transposed, in turn."""
    H, E = int(k.width), k.energy
    starts = [int(k.layout[nb.L_W2])] + [int(k.layout[nb.L_WB]) + n * H * H for n in range(3)]
    return np.concatenate([E[s:s + H * H].reshape(H, H).T.reshape(-1) for s in starts])


def _system_of(obj):
    """The fitted system of ``obj``: a ``PeriodicSystem`` or a fitted estimator's ``system_``.

    The system is taken by what it has (``kernel_state``, ``n_features``,
    ``frame_origin``, ``frame_basis``), so that :mod:`periodic_ds.system` can
    call this module without an import cycle.  ``TypeError`` for anything
    else; an estimator that is not fitted raises its ``NotFittedError``.
    """
    if not hasattr(obj, "kernel_state") and callable(getattr(type(obj), "fit", None)):
        obj = obj.system_
    if not (isinstance(getattr(obj, "kernel_state", None), RuntimeState)
            and all(hasattr(obj, n) for n in ("n_features", "frame_origin", "frame_basis"))):
        raise TypeError(f"export_c needs a PeriodicSystem or a fitted estimator, got {type(obj).__name__}")
    return obj


def _header(system, prefix: str) -> str:
    k = system.kernel_state
    energy = "flow (docs/design.md, section 2.17)" if k.energy_kind == "flow" else "NEUM (eqs. 1-3)"
    up = prefix.upper()
    return f"""/* {prefix}: a periodic dynamical system exported by periodic-ds {__version__}.
 *
 * The law of PeriodicSystem.velocity (docs/design.md): energy {energy}, tangential="{k.tangential}",
 * {system.n_features} dimensions ({k.q} tracked), tempo {k.tempo!r}, speed bound {k.vmax!r} user units/s.
 * Self-contained C99, needs libm only:  cc -std=c99 -O2 -c <this file>   (link with -lm)
 *
 *   int {prefix}_velocity(const double *x, double *v);
 *   int {prefix}_velocity_feasible(const double *x, double *v, int *feasible);
 *
 * x and v hold {up}_DIM doubles in the coordinates of the demonstration; the calls return 0, or 1 for
 * an x with a NaN or infinite entry (v is then zeros).  No allocation, no state between calls
 * (reentrant), loops of fixed length.  Generated file: do not edit.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>
/* Vector paths give the same results as the scalar code: the same operations, lane by lane.  SSE2
   (every x86-64 compiler) is used where present; compiled for AVX2 (-mavx2), the file uses it too;
   compiled by GCC or Clang for x86-64 without it, the law is compiled twice and the AVX2 copy runs where
   the CPU has AVX2.  No path uses FMA.  -DPERIODIC_DS_NO_DISPATCH keeps one copy, -DPERIODIC_DS_NO_SIMD
   keeps the scalar code only. */
#if defined(__SSE2__) && !defined(PERIODIC_DS_NO_SIMD)
#include <emmintrin.h>
#define PDS_SSE2 1
#else
#define PDS_SSE2 0
#endif
#if PDS_SSE2 && defined(__AVX2__)
#define PDS_LANES4 1
#define PDS_DISPATCH 0
#elif PDS_SSE2 && (defined(__GNUC__) || defined(__clang__)) && defined(__x86_64__) && !defined(PERIODIC_DS_NO_DISPATCH)
#define PDS_LANES4 0
#define PDS_DISPATCH 1
#else
#define PDS_LANES4 0
#define PDS_DISPATCH 0
#endif
#if PDS_LANES4 || PDS_DISPATCH
#include <immintrin.h>
#endif
#if PDS_DISPATCH
#define PDS_AVX2 __attribute__((target("avx2")))
#else
#define PDS_AVX2
#endif

"""


def c_source(system, *, prefix: str = "periodic_ds") -> str:
    """The C99 text of ``system``'s law (module docstring): a ``PeriodicSystem`` or a fitted estimator.

    ``prefix`` names the entry points (``{prefix}_velocity``) and the macros
    (``{PREFIX}_DIM``, ...); it must be a C identifier.  ``ValueError`` for a
    bad prefix or a non-finite number in the state.
    """
    system = _system_of(system)
    if not isinstance(prefix, str) or not _PREFIX.match(prefix):
        raise ValueError(f"prefix must be a C identifier, got {prefix!r}")
    k = system.kernel_state
    S = k.scalars
    dim, q, up = system.n_features, k.q, prefix.upper()
    flow = k.energy_kind == "flow"
    out = [_header(system, prefix)]
    out.append("/* ---- interface */\n")
    out.append(_define(f"{up}_DIM", dim, "length of x and v"))
    out.append(_define(f"{up}_N_TRACKED", q, "tracked coordinates (eq. 16)"))
    out.append(_define(f"{up}_MAX_SPEED", _macro(k.vmax), "bound on |v|, user units per second"))
    out.append(_define(f"{up}_TEMPO", _macro(k.tempo), "already applied to every rate of the law"))
    out.append(_define("PDS_DIM", f"{up}_DIM"))
    out.append(_define("PDS_NQ", f"{up}_N_TRACKED"))
    out.append("\n/* ---- the law's constants (normalised units unless said otherwise) */\n")
    consts = [
        ("PDS_H", int(k.width), "hidden width of the energy's networks (the flow: its splines' intervals)"),
        ("PDS_MODE", _MODES[k.tangential], f'tangential="{k.tangential}": 0 none, 1 floor, 2 speed, 3 phase'),
        ("PDS_ORIENT", _macro(S[nb.ORIENT]), "direction of travel"),
        ("PDS_GAIN", _macro(S[nb.GAIN]), "speed gain"),
        ("PDS_RATE", _macro(S[nb.RATE]), "d of eq. 11 (1/s)"),
        ("PDS_LEVEL", _macro(S[nb.LEVEL]), "c, the level of the loop"),
        ("PDS_VMAX_N", _macro(S[nb.VMAX_N]), "speed bound of the planar law"),
        ("PDS_OFF0", _macro(S[nb.OFF0]), "p_n = (p - offset) / scale"),
        ("PDS_OFF1", _macro(S[nb.OFF1]), ""),
        ("PDS_SCALE", _macro(S[nb.SCALE]), ""),
        ("PDS_VMAX", _macro(S[nb.VMAX]), "speed bound of the whole velocity (user units)"),
        ("PDS_GP_AMP2", _macro(S[nb.GP_AMP2]), "GP of [o_x, o_y, speed]: amplitude^2"),
        ("PDS_GP_LS2", _macro(S[nb.GP_LS2]), "length scale^2"),
        ("PDS_N_GP", len(k.gp_X), "its points"),
        ("PDS_BLOCK", 32, "points per block of the GP and the phase law's segments"),
        ("PDS_TINY", _macro(nb._TINY), "smallest normal double"),
        ("PDS_LN2_HI", _macro(nb._LN2_HI), "exp's argument reduction"),
        ("PDS_LN2_LO", _macro(nb._LN2_LO), ""),
        ("PDS_LOG2E", _macro(nb._LOG2E), ""),
    ]
    if flow:
        consts += [("PDS_N_LAYERS", int(k.n_layers), "couplings of the flow"),
                   ("PDS_PHIC0", _macro(S[nb.PHIC0]), "Phi(x_c)"),
                   ("PDS_PHIC1", _macro(S[nb.PHIC1]), ""),
                   ("PDS_FLOW_BOUND", _macro(S[nb.FLOW_BOUND]), "the splines vary on [-bound, bound]"),
                   ("PDS_FLOW_PAD", nb.PAD, "copies of each end coefficient on both sides of a row"),
                   ("PDS_FLOW_ROW", int(k.width) + 1 + 2 * nb.PAD, "doubles per padded coefficient row"),
                   ("PDS_L_CENTER", 0, "the centre leads the flow's parameters")]
    else:
        consts += [("PDS_ETA", _macro(S[nb.ETA]), "eta of eq. 1"),
                   ("PDS_LN_EPS", _macro(S[nb.LN_EPS]), "LayerNorm eps")]
        consts += [(f"PDS_L_{name.upper() if name != 'beta_ln' else 'BETA'}", int(k.layout[i]),
                    "offset in pds_E" if i == 0 else "")
                   for i, name in enumerate(nb.LAYOUT_BLOCKS)]
    if k.tangential == "phase":
        consts.append(("PDS_N_PHASE", len(k.phase), "nodes of the phase law's loop"))
        consts.append(("PDS_TAN_FADE", int(S[nb.TAN_BAND2] > 0), "1: the phase law's speed fades off its loop"))
        consts.append(("PDS_TAN_BAND2", _macro(S[nb.TAN_BAND2]), "delta^2 of the fade delta^2 / (delta^2 + d^2)"))
    if q:
        consts += [("PDS_TR_AMP2", _macro(S[nb.TR_AMP2]), "tracking GP: amplitude^2"),
                   ("PDS_TR_LS2", _macro(S[nb.TR_LS2]), "length scale^2"),
                   ("PDS_N_TRACK", len(k.track_X), "its points"),
                   ("PDS_K_TRACK", _macro(S[nb.K_TRACK]), "k of eq. 16 (1/s)")]
    out += [_define(name, value, note) for name, value, note in consts]
    out.append("\n/* ---- the law's arrays */\n")
    out.append(_array("pds_E", k.energy, f"energy parameters ({len(k.energy)})"))
    if not flow:
        out.append(_array("pds_WT", _square_blocks_transposed(k),
                          "the energy's square weight matrices, each transposed (column-major)"))
    out.append(_array("pds_gp_X", k.gp_X.T, f"GP inputs as columns (2, {len(k.gp_X)})"))
    out.append(_array("pds_gp_A", k.gp_alpha, f"GP weights ({len(k.gp_X)}, 3)"))
    out.append(_array("pds_gp_M", k.gp_y_mean, "GP output means (3)"))
    if k.tangential == "phase":
        out.append(_array("pds_PH", k.phase, f"phase loop ({len(k.phase)}, 6): node, edge, 1/|edge|^2, node speed"))
    if q:
        out.append(_array("pds_tr_X", k.track_X.T, f"tracking GP inputs as columns (2, {len(k.track_X)})"))
        out.append(_array("pds_tr_A", k.track_alpha, f"tracking GP weights ({len(k.track_X)}, {q})"))
        out.append(_array("pds_tr_M", k.track_y_mean, f"tracking GP output means ({q})"))
        out.append(_array("pds_frame_origin", system.frame_origin, f"frame origin ({dim}), user units"))
        out.append(_array("pds_frame_basis", system.frame_basis, f"frame basis ({dim}, {dim}), orthonormal"))
    out.append("\n/* ---- the law */\n")
    out.append(_C_EXP)
    phase = k.tangential == "phase"
    parts = _C_EXPN + _C_GP + (_C_PHASE if phase else "")  # no libm call
    rest = (_C_FLOW if flow else _C_TANH + _C_NEUM) + _C_FIELD + (_C_FULL if q else "")
    out.append(parts)
    # An AVX2 copy, chosen at run time, of the GP sums and the phase law's segments: the energy's own work per
    # state (libm calls, short products) costs more from AVX2 code than it gains.
    out.append("\n#if PDS_DISPATCH\n/* ---- the GP and the phase law compiled for AVX2 */\n")
    out.append(_avx2_copy(parts) + _C_DISPATCH_GP + (_C_DISPATCH_PHASE if phase else ""))
    out.append("#else\n")
    out.append("#define pds_gp_any pds_gp\n" + ("#define pds_loop_speed_any pds_loop_speed\n" if phase else ""))
    out.append("#endif\n")
    out.append(rest)
    out.append("#define pds_full_any pds_full\n" if q else "#define pds_field_any pds_field\n")
    out.append("\n/* ---- the interface */\n")
    out.append(f"int {prefix}_velocity_feasible(const double *x, double *v, int *feasible);\n")
    out.append(f"int {prefix}_velocity(const double *x, double *v);\n")
    out.append((_C_ENTRY_ND if q else _C_ENTRY_2D).replace("@PREFIX@", prefix))
    out.append(_C_VELOCITY.replace("@PREFIX@", prefix))
    return "".join(out)


def export_c(system, path, *, prefix: str = "periodic_ds") -> Path:
    """Write :func:`c_source` of ``system`` to ``path`` atomically (:func:`periodic_ds.io.atomic_write`).

    Returns the path.  Compile it with ``cc -std=c99 -O2 -c path`` and link
    with ``-lm``; it exposes ``int {prefix}_velocity(const double *x, double *v)``
    (module docstring).
    """
    text = c_source(system, prefix=prefix)

    def write(tmp):
        Path(tmp).write_text(text, encoding="ascii")

    return io.atomic_write(path, write)
