/* periodic-ds C export: the kernel's vectorisable exp(-t) (part of periodic_ds.c).
 *
 * exp(-t) for t >= 0 as _runtime_numba._expneg_parts computes it: Cody-Waite reduction, the degree-13
 * Taylor polynomial of exp(r) by Horner's rule (coefficients highest first, the kernel's _poly_exp),
 * and 2^-k built from its bits (floor by truncation: the argument is positive).  NaN stays NaN.  The
 * scalar, SSE2 and AVX2 copies do the same operations, so they give the same doubles.
 */
#ifndef PDS_EXP_H
#define PDS_EXP_H

static double pds_expneg(double t)
{
    double x = t > 708.0 ? 708.0 : t;
    double v = x * PDS_LOG2E + 0.5;
    int ki = v == v ? (int)v : 0;
    double kf = (double)ki, r = (kf * PDS_LN2_HI - x) + kf * PDS_LN2_LO, p, f;
    uint64_t bits = (uint64_t)(1023 - ki) << 52;
    p = 1.0 / 6227020800.0;
    p = p * r + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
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
    __m128d p = _mm_set1_pd(1.0 / 6227020800.0);
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 479001600.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 39916800.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 3628800.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 362880.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 40320.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 5040.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 720.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 120.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 24.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0 / 6.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(0.5));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0));
    p = _mm_add_pd(_mm_mul_pd(p, r), _mm_set1_pd(1.0));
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
    __m256d p = _mm256_set1_pd(1.0 / 6227020800.0);
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 479001600.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 39916800.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 3628800.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 362880.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 40320.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 5040.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 720.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 120.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 24.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0 / 6.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(0.5));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0));
    p = _mm256_add_pd(_mm256_mul_pd(p, r), _mm256_set1_pd(1.0));
    return _mm256_mul_pd(p, f);
}
#endif

#endif /* PDS_EXP_H */
