/* periodic-ds C export: the vector paths' configuration (part of periodic_ds.c).
 *
 * Vector paths give the same results as the scalar code: the same operations, lane by lane.  SSE2
 * (every x86-64 compiler) is used where present; compiled for AVX2 (-mavx2), the law uses it too;
 * compiled by GCC or Clang for x86-64 without it, the GP and the phase law's segments are compiled
 * twice and the AVX2 copy runs where the CPU has AVX2 (__builtin_cpu_supports).  No path uses FMA.
 * -DPERIODIC_DS_NO_DISPATCH keeps one copy, -DPERIODIC_DS_NO_SIMD keeps the scalar code only.
 */
#ifndef PDS_SIMD_H
#define PDS_SIMD_H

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

#endif /* PDS_SIMD_H */
