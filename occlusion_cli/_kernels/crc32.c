/* CRC-32 (the zlib / gzip / MCAP polynomial, reflected 0xEDB88320): the same value as Python's
 * zlib.crc32(data, value), for the MCAP reader's chunk checks (an 8-10 MB chunk per VGA cloud,
 * checked once per pass).
 *
 * Where the CPU has PCLMULQDQ (x86-64, chosen at run time), whole 16-byte blocks are folded
 * with carry-less multiplies, four lanes of 128 bits at a time, then reduced by Barrett's
 * method: Intel's "Fast CRC Computation for Generic Polynomials Using PCLMULQDQ" (Gopal et al.,
 * 2009), with the bit-reflected constants of its appendix as Chromium's zlib uses them. The
 * rest (fewer than 64 bytes, the tail) goes byte by byte through a table. Tested against
 * zlib.crc32 on every length up to 300, at every alignment, and on real chunks.
 */
#include "crc32.h"

#include <string.h>

static uint32_t table[256];
static int table_ready = 0;

static void make_table(void) {
    for (uint32_t n = 0; n < 256; n++) {
        uint32_t c = n;
        for (int k = 0; k < 8; k++) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        table[n] = c;
    }
    table_ready = 1;
}

/* On the register value (the complement of the CRC). */
static uint32_t bytewise(uint32_t reg, const uint8_t *p, size_t n) {
    while (n--) reg = table[(reg ^ *p++) & 0xFF] ^ (reg >> 8);
    return reg;
}

#if (defined(__x86_64__) || defined(_M_X64)) && (defined(__GNUC__) || defined(__clang__))
#define OCC_CLMUL 1
#include <immintrin.h>

/* n: a multiple of 16, at least 64. Returns the register value after the n bytes. */
__attribute__((target("pclmul,sse4.1")))
static uint32_t folded(uint32_t reg, const uint8_t *buf, size_t n) {
    const __m128i k1k2 = _mm_set_epi64x(0x01c6e41596LL, 0x0154442bd4LL);
    const __m128i k3k4 = _mm_set_epi64x(0x00ccaa009eLL, 0x01751997d0LL);
    const __m128i k5k0 = _mm_set_epi64x(0x0000000000LL, 0x0163cd6124LL);
    const __m128i poly = _mm_set_epi64x(0x01f7011641LL, 0x01db710641LL);
    __m128i x0, x1, x2, x3, x4, x5, x6, x7, x8, y5, y6, y7, y8;

    x1 = _mm_loadu_si128((const __m128i *)(buf + 0x00));
    x2 = _mm_loadu_si128((const __m128i *)(buf + 0x10));
    x3 = _mm_loadu_si128((const __m128i *)(buf + 0x20));
    x4 = _mm_loadu_si128((const __m128i *)(buf + 0x30));
    x1 = _mm_xor_si128(x1, _mm_cvtsi32_si128((int)reg));
    x0 = k1k2;
    buf += 64;
    n -= 64;
    while (n >= 64) { /* four lanes, each folded 512 bits forward */
        x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
        x6 = _mm_clmulepi64_si128(x2, x0, 0x00);
        x7 = _mm_clmulepi64_si128(x3, x0, 0x00);
        x8 = _mm_clmulepi64_si128(x4, x0, 0x00);
        x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
        x2 = _mm_clmulepi64_si128(x2, x0, 0x11);
        x3 = _mm_clmulepi64_si128(x3, x0, 0x11);
        x4 = _mm_clmulepi64_si128(x4, x0, 0x11);
        y5 = _mm_loadu_si128((const __m128i *)(buf + 0x00));
        y6 = _mm_loadu_si128((const __m128i *)(buf + 0x10));
        y7 = _mm_loadu_si128((const __m128i *)(buf + 0x20));
        y8 = _mm_loadu_si128((const __m128i *)(buf + 0x30));
        x1 = _mm_xor_si128(_mm_xor_si128(x1, x5), y5);
        x2 = _mm_xor_si128(_mm_xor_si128(x2, x6), y6);
        x3 = _mm_xor_si128(_mm_xor_si128(x3, x7), y7);
        x4 = _mm_xor_si128(_mm_xor_si128(x4, x8), y8);
        buf += 64;
        n -= 64;
    }
    /* the four lanes folded into one */
    x0 = k3k4;
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x2), x5);
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x3), x5);
    x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
    x1 = _mm_xor_si128(_mm_xor_si128(x1, x4), x5);
    while (n >= 16) { /* the remaining 16-byte blocks */
        x2 = _mm_loadu_si128((const __m128i *)buf);
        x5 = _mm_clmulepi64_si128(x1, x0, 0x00);
        x1 = _mm_clmulepi64_si128(x1, x0, 0x11);
        x1 = _mm_xor_si128(_mm_xor_si128(x1, x2), x5);
        buf += 16;
        n -= 16;
    }
    /* 128 bits to 64 */
    x2 = _mm_clmulepi64_si128(x1, x0, 0x10);
    x3 = _mm_setr_epi32(~0, 0, ~0, 0);
    x1 = _mm_srli_si128(x1, 8);
    x1 = _mm_xor_si128(x1, x2);
    x0 = k5k0;
    x2 = _mm_srli_si128(x1, 4);
    x1 = _mm_and_si128(x1, x3);
    x1 = _mm_clmulepi64_si128(x1, x0, 0x00);
    x1 = _mm_xor_si128(x1, x2);
    /* Barrett reduction to 32 bits */
    x0 = poly;
    x2 = _mm_and_si128(x1, x3);
    x2 = _mm_clmulepi64_si128(x2, x0, 0x10);
    x2 = _mm_and_si128(x2, x3);
    x2 = _mm_clmulepi64_si128(x2, x0, 0x00);
    x1 = _mm_xor_si128(x1, x2);
    return (uint32_t)_mm_extract_epi32(x1, 1);
}
#else
#define OCC_CLMUL 0
#endif

uint32_t occ_crc32(const uint8_t *buf, size_t n, uint32_t crc, int allow_simd) {
    if (!table_ready) make_table(); /* a C caller; Python's calls made it under the GIL */
    uint32_t reg = ~crc;
#if OCC_CLMUL
    if (allow_simd && n >= 64 && __builtin_cpu_supports("pclmul") && __builtin_cpu_supports("sse4.1")) {
        const size_t blocks = n & ~(size_t)15;
        reg = folded(reg, buf, blocks);
        buf += blocks;
        n -= blocks;
    }
#else
    (void)allow_simd;
#endif
    return ~bytewise(reg, buf, n);
}

/* crc32(data, value=0, /) -> int, as zlib.crc32; the GIL is released for large buffers. */
PyObject *occ_py_crc32(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer view;
    unsigned int value = 0;
    int simd = 1;
    if (!PyArg_ParseTuple(args, "y*|Ip:crc32", &view, &value, &simd)) return NULL;
    uint32_t out;
    if (!table_ready) make_table(); /* under the GIL: threads never fill the table at once */
    if (view.len >= 65536) {
        Py_BEGIN_ALLOW_THREADS
        out = occ_crc32((const uint8_t *)view.buf, (size_t)view.len, value, simd);
        Py_END_ALLOW_THREADS
    } else {
        out = occ_crc32((const uint8_t *)view.buf, (size_t)view.len, value, simd);
    }
    PyBuffer_Release(&view);
    return PyLong_FromUnsignedLong(out);
}
