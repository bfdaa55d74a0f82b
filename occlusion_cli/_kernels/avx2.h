/* Which loops of native.c and crease.c also get an AVX2 copy: on x86-64 with GCC or Clang a
 * loop that vectorises only with AVX2 is compiled for it too and chosen at run time when the
 * CPU has it (__builtin_cpu_supports). Neither copy fuses multiply-adds (-ffp-contract=off)
 * or reorders a sum, so both give the same results (tested). */
#ifndef OCC_AVX2_H
#define OCC_AVX2_H

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define OCC_AVX2 1
#define OCC_AVX2_TARGET __attribute__((target("avx2")))
/* The same, for a loop that vectorises only if its conditionals may be evaluated in every lane
 * (GCC's -fno-trapping-math: floating-point exceptions are not trapped, the values are the same). */
#if defined(__clang__)
#define OCC_AVX2_SELECT_TARGET OCC_AVX2_TARGET
#else
#define OCC_AVX2_SELECT_TARGET __attribute__((target("avx2"), optimize("no-trapping-math")))
#endif
#else
#define OCC_AVX2 0
#endif

#endif
