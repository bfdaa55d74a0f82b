/* LZF decompression (liblzf 3.x, the format of PCL's binary_compressed PCD data), checked.
 *
 * The stream is a sequence of tokens. A control byte c < 32 starts a literal run of c + 1
 * bytes; otherwise its top three bits are a length (7: plus the next byte) and, with the next
 * byte, an offset: copy length + 2 bytes starting offset + 1 bytes back in the output (the
 * copy may overlap what it writes: a short pattern repeated).
 *
 * Why not python-lzf's liblzf: it copies byte by byte, about 0.7 GB/s here; a VGA frame of PCD
 * data (8 MB) then takes 11 ms. This decoder copies in 16-byte blocks while the output has
 * room for the largest token plus one block (writing a little past the token, into bytes the
 * next tokens overwrite; a short period's first block is one SSSE3 shuffle where the CPU has
 * it), and finishes byte by byte with every bound checked, so it reads
 * exactly the streams liblzf reads and refuses the same corrupt ones
 * (tests/io/test_lzf.py checks both against the pure-Python reference). It is called from
 * Python (occlusion_cli/io/lzf.py) and releases the GIL while it works.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdint.h>
#include <string.h>

#include "lzf.h"

/* Room the fast loop needs: the longest token output (264) rounded up to blocks, plus one. */
#define LZF_FAST_OUT (264 + 32)
/* Input the fast loop reads at most per token: a control byte, a 32-byte literal read as two
 * blocks, or three header bytes. */
#define LZF_FAST_IN 34

static inline void copy16(uint8_t *dst, const uint8_t *src) { memcpy(dst, src, 16); }

/* A copy of len bytes from ref to op > ref that may overlap itself: from ref on, the output
 * repeats with period op - ref, so it is written in copies that do not overlap, each twice as
 * long as the one before (every one starts a whole number of periods after ref). */
static inline void repeat(uint8_t *op, const uint8_t *ref, Py_ssize_t len) {
    Py_ssize_t done = 0;
    while (done < len) {
        Py_ssize_t n = (op - ref) + done;
        if (n > len - done) n = len - done;
        memcpy(op + done, ref, (size_t)n);
        done += n;
    }
}

/* The first 16 bytes of a back-reference whose period (offset) is below 16: the period's
 * bytes repeated. Byte by byte here; with SSSE3 one shuffle of the 16 bytes at ref (the
 * bytes past the period, not yet written, are loaded but never selected). Runs of one float
 * (NaN where a pixel has no return) and of small integers are such references: byte by byte
 * they were a third of the decoder's time on a simulated VGA frame. */
static inline void first16_bytes(uint8_t *op, const uint8_t *ref, Py_ssize_t offset) {
    (void)offset;
    for (int k = 0; k < 16; k++) op[k] = ref[k];
}

#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__))
#define LZF_SSSE3 1
#include <immintrin.h>
#define P(o) {0 % o, 1 % o, 2 % o, 3 % o, 4 % o, 5 % o, 6 % o, 7 % o, 8 % o, 9 % o, 10 % o, 11 % o, \
              12 % o, 13 % o, 14 % o, 15 % o}
/* period_index[o][i] = i % o: the shuffle that repeats o bytes over 16 (row 0 unused) */
static const uint8_t period_index[16][16] = {P(1), P(1), P(2), P(3), P(4), P(5), P(6), P(7), P(8),
                                             P(9), P(10), P(11), P(12), P(13), P(14), P(15)};
#undef P
__attribute__((target("ssse3"))) static inline void first16_ssse3(uint8_t *op, const uint8_t *ref,
                                                                  Py_ssize_t offset) {
    const __m128i bytes = _mm_loadu_si128((const __m128i *)ref);
    const __m128i index = _mm_loadu_si128((const __m128i *)period_index[offset]);
    _mm_storeu_si128((__m128i *)op, _mm_shuffle_epi8(bytes, index));
}
#else
#define LZF_SSSE3 0
#endif

/* The fast loop: every literal and copy below fits in the output, and literals in the input.
 * Advances *ipp and *opp; returns LZF_OK, or LZF_BAD_REFERENCE with *bad_token set. */
#define DEFINE_LZF_FAST(NAME, ATTR, FIRST16)                                                       \
ATTR static int NAME(const uint8_t **ipp, const uint8_t *in, const uint8_t *in_end, uint8_t **opp,  \
                     uint8_t *out, uint8_t *out_end, Py_ssize_t *bad_token) {                       \
    const uint8_t *ip = *ipp;                                                                       \
    uint8_t *op = *opp;                                                                             \
    int status = LZF_OK;                                                                            \
    while (in_end - ip >= LZF_FAST_IN && out_end - op >= LZF_FAST_OUT) {                            \
        unsigned ctrl = *ip++;                                                                      \
        if (ctrl < 32) {                                                                            \
            copy16(op, ip);                                                                         \
            copy16(op + 16, ip + 16);                                                               \
            op += ctrl + 1;                                                                         \
            ip += ctrl + 1;                                                                         \
            continue;                                                                               \
        }                                                                                           \
        Py_ssize_t len = ctrl >> 5;                                                                 \
        const uint8_t *token = ip - 1;                                                              \
        if (len == 7) len += *ip++;                                                                 \
        Py_ssize_t offset = ((Py_ssize_t)(ctrl & 0x1f) << 8) + *ip++ + 1;                           \
        len += 2;                                                                                   \
        if (offset > op - out) { *bad_token = token - in; status = LZF_BAD_REFERENCE; break; }      \
        /* In blocks of 16, each read `step` bytes back: the output repeats with period offset, */ \
        /* and step is a multiple of it and at least 16, so a block reads only bytes already    */ \
        /* written (a short period's first block is the period repeated). A period that divides */ \
        /* 16 (runs of one float, one byte, one 16-bit value) repeats the first block itself:    */ \
        /* reading it, not the block just stored, keeps the copies independent of each other.   */ \
        Py_ssize_t k = 0, step = offset;                                                            \
        if (offset < 16) {                                                                          \
            FIRST16(op, op - offset, offset);                                                       \
            k = 16;                                                                                 \
            if ((offset & (offset - 1)) == 0) { /* 1, 2, 4 or 8 */                               \
                for (; k < len; k += 16) copy16(op + k, op);                                        \
                op += len;                                                                          \
                continue;                                                                           \
            }                                                                                       \
            step = offset * ((16 + offset - 1) / offset);                                           \
        }                                                                                           \
        for (; k < len; k += 16) copy16(op + k, op + k - step);                                     \
        op += len;                                                                                  \
    }                                                                                               \
    *ipp = ip;                                                                                      \
    *opp = op;                                                                                      \
    return status;                                                                                  \
}
DEFINE_LZF_FAST(lzf_fast, , first16_bytes)
#if LZF_SSSE3
DEFINE_LZF_FAST(lzf_fast_ssse3, __attribute__((target("ssse3"))), first16_ssse3)
#endif

/* Which fast loop runs: -1 the best the CPU has (default), 0 the plain one (tests run both;
 * see occlusion_cli/_kernels/__init__.py). Returns the previous setting. (A copy in 32-byte
 * AVX2 blocks measured slower than this one on simulated VGA frames: 3.9 ms against 3.7.) */
static int lzf_level = -1;
int occ_lzf_set_level(int level) { int was = lzf_level; lzf_level = level; return was; }

/* Returns 0, or an error (LZF_* in lzf.h) with the input position of the bad token. */
int occ_lzf_decode(const uint8_t *in, Py_ssize_t in_len, uint8_t *out, Py_ssize_t out_len,
                   Py_ssize_t *written, Py_ssize_t *bad_token) {
    const uint8_t *ip = in, *const in_end = in + in_len;
    uint8_t *op = out, *const out_end = out + out_len;
    int status;
#if LZF_SSSE3
    if (lzf_level != 0 && __builtin_cpu_supports("ssse3"))
        status = lzf_fast_ssse3(&ip, in, in_end, &op, out, out_end, bad_token);
    else
#endif
        status = lzf_fast(&ip, in, in_end, &op, out, out_end, bad_token);
    if (status != LZF_OK) goto done;
    /* The tail, every bound checked. */
    while (ip < in_end) {
        const uint8_t *token = ip;
        unsigned ctrl = *ip++;
        if (ctrl < 32) {
            Py_ssize_t run = ctrl + 1;
            if (run > in_end - ip) { *bad_token = token - in; status = LZF_LITERAL_PAST_END; goto done; }
            if (run > out_end - op) { *bad_token = token - in; status = LZF_OUTPUT_OVERFLOW; goto done; }
            memcpy(op, ip, (size_t)run);
            op += run;
            ip += run;
            continue;
        }
        Py_ssize_t len = ctrl >> 5;
        if (len == 7) {
            if (ip >= in_end) { *bad_token = token - in; status = LZF_LENGTH_MISSING; goto done; }
            len += *ip++;
        }
        if (ip >= in_end) { *bad_token = token - in; status = LZF_OFFSET_MISSING; goto done; }
        Py_ssize_t offset = ((Py_ssize_t)(ctrl & 0x1f) << 8) + *ip++ + 1;
        len += 2;
        if (offset > op - out) { *bad_token = token - in; status = LZF_BAD_REFERENCE; goto done; }
        if (len > out_end - op) { *bad_token = token - in; status = LZF_OUTPUT_OVERFLOW; goto done; }
        repeat(op, op - offset, len);
        op += len;
    }
done:
    *written = op - out;
    return status;
}

/* lzf_decompress(data, size) -> bytes: `data` (any contiguous buffer) decoded to exactly `size`
 * bytes. Raises ValueError naming what is wrong (and where) for a corrupt stream or another
 * size. */
PyObject *occ_py_lzf_decompress(PyObject *self, PyObject *args) {
    (void)self;
    Py_buffer data;
    Py_ssize_t size;
    if (!PyArg_ParseTuple(args, "y*n", &data, &size)) return NULL;
    if (size < 0) {
        PyBuffer_Release(&data);
        PyErr_SetString(PyExc_ValueError, "negative output size");
        return NULL;
    }
    PyObject *result = PyBytes_FromStringAndSize(NULL, size);
    if (result == NULL) {
        PyBuffer_Release(&data);
        return NULL;
    }
    Py_ssize_t written = 0, bad = 0;
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = occ_lzf_decode((const uint8_t *)data.buf, data.len, (uint8_t *)PyBytes_AS_STRING(result),
                            size, &written, &bad);
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&data);
    if (status == LZF_OK && written == size) return result;
    Py_DECREF(result);
    switch (status) {
    case LZF_OK:
        PyErr_Format(PyExc_ValueError, "LZF data expands to %zd bytes, expected %zd", written, size);
        break;
    case LZF_LITERAL_PAST_END:
        PyErr_Format(PyExc_ValueError, "literal run at input byte %zd runs past the end", bad);
        break;
    case LZF_LENGTH_MISSING:
        PyErr_Format(PyExc_ValueError, "back-reference length byte missing at the end of the input");
        break;
    case LZF_OFFSET_MISSING:
        PyErr_Format(PyExc_ValueError, "back-reference offset byte missing at the end of the input");
        break;
    case LZF_BAD_REFERENCE:
        PyErr_Format(PyExc_ValueError,
                     "back-reference at input byte %zd reaches before the start of the output "
                     "(output position %zd)", bad, written);
        break;
    default:
        PyErr_Format(PyExc_ValueError, "LZF data expands to more than the expected %zd bytes", size);
    }
    return NULL;
}
