/* The image passes of the `crease` segmentation method (occlusion_cli/segment/crease.py), compiled.
 *
 * crease.py documents the method (depth steps, chord concavity, seeds, growth, border
 * medians, merging) and keeps the numpy implementation it was developed and cross-validated
 * with; this file computes the same thing, step by step with the same arithmetic, so that the
 * labels are identical (tests/segment/test_crease_compiled.py checks it on real and simulated
 * frames):
 *
 *  - every quantity numpy computes in float32 (depths, their noise, chords, concavities, the
 *    border ratios) is computed here in float, those it computes in float64 (the continuity
 *    limits) in double, with the operations in the same order (no fused multiply-adds: the
 *    file is compiled with -ffp-contract=off);
 *  - scipy's uniform_filter (the window mean of the concavity, two 1-D passes, rows then
 *    columns, each a double sum divided by the window and stored as float) is evaluated only at
 *    the kept pixels, from window sums that are exact in double (the concavities are
 *    differences of nearby float depths, multiples of 2^-25 m below 8 m), so each pass gives
 *    the same float as scipy's running sum;
 *  - components are numbered in raster order of their first pixel (as scipy.ndimage.label),
 *    merged regions by their smallest region (as scipy's connected_components);
 *  - growth visits pixels in the order numpy's vectorised rounds see them (ascending for the
 *    right/lower neighbour, descending for the left/upper one, so no pixel sees a label given
 *    in the same direction of the same round).
 *
 * numpy evaluates the concavity at every valid pixel of a per-chord box; only kept pixels are
 * ever read, so here it is computed only there, for the four directions at once (with lazily
 * cached depths-behind-chord and column sums, four lanes per pixel), which is where the time
 * goes.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* step 2 (the window means) has a copy that computes the four directions in the lanes of AVX2
 * vectors; each lane's arithmetic is IEEE's, as the scalar loop's */
#include "avx2.h"

typedef int64_t i64;

/* Layout of the configuration array (doubles) filled by occlusion_cli/_kernels/__init__.py. */
enum {
    CF_F_PX,         /* focal length, pixels */
    CF_CHORD_M,      /* crease_chord_m */
    CF_SEED_SIGMAS,  /* crease_seed_sigmas */
    CF_TAN_SLANT,    /* tan(MAX_SLANT_DEG) */
    CF_STEP_NOISE,   /* STEP_SIGMAS * sqrt(2) */
    CF_CHORD_SIGMAS, /* CHORD_SIGMAS */
    CF_MIN_CHORD,    /* MIN_CHORD_PX */
    CF_MAX_CHORD,    /* MAX_CHORD_PX */
    CF_MAX_ROUNDS,   /* MAX_GROW_ROUNDS */
    CF_MIN_SIZE,     /* kept components smaller than this are left out first */
    CF_NOISE_A,      /* xtion.NOISE_A_M */
    CF_NOISE_B,      /* xtion.NOISE_B_PER_M */
    CF_NOISE_Z0,     /* xtion.NOISE_Z0_M */
    CF_DISP_STEP,    /* xtion.DISPARITY_STEP_PX */
    CF_FX_BASELINE,  /* xtion.NATIVE_FX_PX * xtion.BASELINE_M */
    CF_COUNT
};

/* xtion.depth_sigma_m on a float32 depth, operation by operation. */
static inline float depth_sigma(float z, const float *nc) {
    float t = z - nc[2];
    float axial = nc[0] + nc[1] * (t * t);
    float step = ((z * z) * nc[3]) / nc[4];
    return sqrtf(axial * axial + (step * step) / 12.0f);
}

/* crease.chord_pixels on a float32 depth and its sigma. */
static inline int chord_px(float z, float sigma, float chord_m, float chord_sigmas, float f,
                           int min_chord, int max_chord) {
    float length = chord_sigmas * sigma;
    if (!(length >= chord_m)) length = chord_m; /* np.maximum(chord_m, ...) (no NaN here) */
    float k = rintf((length * f) / z);
    if (k < (float)min_chord) k = (float)min_chord;
    if (k > (float)max_chord) k = (float)max_chord;
    return (int)k;
}

/* chord_px without branches (for loops that vectorise), on a positive depth: rintf(x) of
 * 0 <= x < 2^23 is (x + 2^23) - 2^23 in round-to-nearest-even, and x is first capped at
 * max_chord + 1, which changes no clamped result. */
static inline float chord_px_flat(float z, float sigma, float chord_m, float chord_sigmas, float f,
                                  float min_chord, float max_chord) {
    const float length0 = chord_sigmas * sigma;
    const float length = length0 >= chord_m ? length0 : chord_m;
    float x = (length * f) / z;
    x = x < max_chord + 1.0f ? x : max_chord + 1.0f;
    float k = (x + 8388608.0f) - 8388608.0f;
    k = k < min_chord ? min_chord : k;
    return k > max_chord ? max_chord : k;
}

/* All ones where z is NaN, selected on the bits, and z with a NaN replaced by 1: a float
 * compare-and-choose would be a branch to GCC (it may trap), and the loops that use these
 * would not vectorise. */
static inline uint32_t nan_mask(float z) {
    uint32_t bits;
    memcpy(&bits, &z, 4);
    return (bits & 0x7fffffffu) > 0x7f800000u ? 0xffffffffu : 0u;
}
static inline float one_where(float z, uint32_t mask) {
    uint32_t bits;
    memcpy(&bits, &z, 4);
    bits = (bits & ~mask) | (0x3f800000u & mask);
    memcpy(&z, &bits, 4);
    return z;
}

/* Pixel flags of the working image. */
enum { F_FINITE = 1, F_KEEP = 2, F_CONT_R = 4, F_CONT_D = 8, F_STEP = 16, F_MARK = 32 };

/* A run of set pixels in one row (columns c0..c1) and its union-find parent (a run of the same
 * component that comes earlier in raster order, or itself) and component number. */
typedef struct {
    int32_t r, c0, c1, parent, id;
} Span;

/* The number of spans label4 may need for an (h, w) image: at most ceil(w / 2) per row. */
static inline i64 label4_spans(i64 h, i64 w) { return h * ((w + 1) / 2) + 1; }

static int32_t span_root(Span *s, int32_t a) {
    while (s[a].parent != a) { s[a].parent = s[s[a].parent].parent; a = s[a].parent; }
    return a;
}

/* 4-connected components of the pixels of (h, w) with `bit` set in flags, numbered first,
 * first + 1, ... in raster order of their first pixel (as scipy.ndimage.label), found on runs
 * of set pixels joined where runs of neighbouring rows overlap (a few thousand runs instead of
 * every pixel's four neighbours). `spans` holds label4_spans(h, w); on return its first *n_spans
 * entries are the runs in raster order, each with its component's number. Returns the number of
 * components. */
static int32_t components4(const uint8_t *flags, uint8_t bit, i64 h, i64 w, int32_t first, Span *spans,
                           int32_t *n_spans) {
    int32_t ns = 0, prev = 0; /* spans of the row above: prev .. row_first - 1 */
    for (i64 r = 0; r < h; r++) {
        const uint8_t *row = flags + r * w;
        const int32_t row_first = ns;
        for (i64 c = 0; c < w;) {
            while (c < w && !(row[c] & bit)) c++;
            if (c == w) break;
            const i64 c0 = c;
            while (c < w && (row[c] & bit)) c++;
            spans[ns] = (Span){(int32_t)r, (int32_t)c0, (int32_t)(c - 1), ns, -1};
            ns++;
        }
        /* join with the overlapping runs of the row above (the earlier root wins, so a
           component's root is its first run) */
        for (int32_t i = prev, j = row_first; i < row_first && j < ns;) {
            if (spans[i].c0 <= spans[j].c1 && spans[j].c0 <= spans[i].c1) {
                const int32_t a = span_root(spans, i), b = span_root(spans, j);
                if (a < b) spans[b].parent = a;
                else if (b < a) spans[a].parent = b;
            }
            if (spans[i].c1 < spans[j].c1) i++;
            else j++;
        }
        prev = row_first;
    }
    int32_t next = first;
    for (int32_t i = 0; i < ns; i++) {
        const int32_t root = span_root(spans, i); /* <= i: numbered already, unless it is i */
        spans[i].id = root == i ? next++ : spans[root].id;
    }
    *n_spans = ns;
    return next - first;
}

/* components4, written to out[] (h * w; untouched where the bit is not set). */
static int32_t label4(const uint8_t *flags, uint8_t bit, i64 h, i64 w, int32_t *out, int32_t first,
                      Span *spans) {
    int32_t ns;
    const int32_t n = components4(flags, bit, h, w, first, spans, &ns);
    for (int32_t i = 0; i < ns; i++) {
        int32_t *o = out + (i64)spans[i].r * w;
        for (i64 c = spans[i].c0; c <= spans[i].c1; c++) o[c] = spans[i].id;
    }
    return n;
}

/* np.fmax: the larger, ignoring a NaN (libm's fmaxf is a call). */
static inline float fmax_nan(float a, float b) { return (a > b || b != b) ? a : b; }

/* The working image (the kept pixels' bounding box, widened) and the lazily filled caches of
 * one chord length k, for the four directions at once (lane d for direction d: one lookup
 * serves all four). A group's pixels are visited in raster order and the window of the pixel
 * at row r reads rows r - half - 1 .. r + half only, so the caches hold only those rows: the
 * depths behind the chord in a ring of `ring` (a power of two > win) rows, tagged with the
 * row they hold, and the column sums over the window's rows (with their means, as
 * uniform_filter's first pass stores them, and their counts of finite values) of the current
 * row, tagged with the row they are for; both stay in cache, where image-sized ones did not. */
typedef struct {
    i64 h, w;
    const float *z, *zz, *inv, *sig;
    float slant_f, noise_f;
    /* the current k */
    int win, half;
    i64 k, ring_mask;
    i64 sy[4], sx[4], off[4]; /* per direction: the chord end's row and column step, and offset */
    float kf;
    double wd;
    int32_t *d_row;  /* (ring, w): the row whose values the slot holds, -1 none */
    float *d_val;    /* (ring, w, 4) */
    int32_t *c_row;  /* (w): the row the column's sums are for, -2 none */
    double *c_sum;   /* (w, 4) */
    float *c_mean;   /* (w, 4) */
    uint8_t *c_cnt;  /* (w, 4) */
    double *c_n, *c_frac; /* (w, 4), the four-lane copy's: counts, and (double)(float)(count / win) */
    double frac[65]; /* (double)(float)(n / win) for n = 0..win: uniform_filter's first pass of a 0/1 image */
} Ctx;

/* Depth behind the chord at pixel (r, c) along each direction (NaN where the point or a chord
 * end is missing, or across a depth step): crease.concavity_maps before the window mean.
 * zz = 1 / (1 / z), as numpy reads a chord end's depth back from the inverse-depth image. */
static inline const float *behind_at(Ctx *x, i64 r, i64 c) {
    const i64 slot = (r & x->ring_mask) * x->w + c;
    float *out = x->d_val + 4 * slot;
    if (x->d_row[slot] == r) return out;
    x->d_row[slot] = (int32_t)r;
    const i64 q = r * x->w + c;
    const float z = x->z[q];
    if (z != z) {
        out[0] = out[1] = out[2] = out[3] = NAN;
        return out;
    }
    const float limit = x->kf * (x->slant_f * z) + x->noise_f * x->sig[q];
    for (int d = 0; d < 4; d++) {
        const i64 sy = x->sy[d], sx = x->sx[d], ax = sx < 0 ? -sx : sx;
        float v = NAN;
        if (r - sy >= 0 && r + sy < x->h && c - ax >= 0 && c + ax < x->w) {
            const i64 qa = q + x->off[d], qb = q - x->off[d];
            const int across = (fabsf(x->zz[qa] - z) > limit) | (fabsf(x->zz[qb] - z) > limit);
            const float dz = z - 2.0f / (x->inv[qa] + x->inv[qb]);
            v = across ? NAN : dz;
        }
        out[d] = v;
    }
    return out;
}

/* Column c's window over rows r - half .. r + half (outside the image: nothing), per
 * direction: the sum and count of its finite depths behind the chord, from the row above when
 * that was the last computed (exact in double: the depths behind are multiples of 2^-25 m
 * below 8 m, so the order of the sums does not matter), and their means over the window as
 * float (uniform_filter's first pass). */
static inline void column_at(Ctx *x, i64 r, i64 c) {
    if (x->c_row[c] == r) return;
    double *s = x->c_sum + 4 * c;
    uint8_t *n = x->c_cnt + 4 * c;
    if (r > 0 && x->c_row[c] == r - 1) {
        const i64 out_r = r - x->half - 1, in_r = r + x->half;
        if (out_r >= 0) {
            const float *v = behind_at(x, out_r, c);
            for (int d = 0; d < 4; d++) if (v[d] == v[d]) { s[d] -= (double)v[d]; n[d]--; }
        }
        if (in_r < x->h) {
            const float *v = behind_at(x, in_r, c);
            for (int d = 0; d < 4; d++) if (v[d] == v[d]) { s[d] += (double)v[d]; n[d]++; }
        }
    } else {
        for (int d = 0; d < 4; d++) { s[d] = 0.0; n[d] = 0; }
        const i64 lo = r - x->half < 0 ? 0 : r - x->half, hi = r + x->half >= x->h ? x->h - 1 : r + x->half;
        for (i64 rr = lo; rr <= hi; rr++) {
            const float *v = behind_at(x, rr, c);
            for (int d = 0; d < 4; d++) if (v[d] == v[d]) { s[d] += (double)v[d]; n[d]++; }
        }
    }
    x->c_row[c] = (int32_t)r;
    for (int d = 0; d < 4; d++) x->c_mean[4 * c + d] = (float)(s[d] / x->wd);
}

/* The window means at pixel (r, c) along the four directions (scipy's uniform_filter of the
 * finite values over that of their indicator: two passes, each a double sum over the window
 * divided by its length and stored as float), NaN where the pixel's own value is not finite.
 * `run` carries each direction's second-pass sums from the pixel to the left where that
 * direction was computed there (as scipy's running sum moves along a row: adding and dropping
 * float values is exact in double here). */
typedef struct {
    int valid[4];
    i64 r, c;
    double total[4], count[4];
} Run;

static inline void window_means(Ctx *x, i64 r, i64 c, Run *run, float *m) {
    const float *ownp = behind_at(x, r, c);
    const float own[4] = {ownp[0], ownp[1], ownp[2], ownp[3]};
    const int adjacent = run->r == r && run->c == c - 1;
    run->r = r;
    run->c = c;
    if (x->win <= 1) {
        for (int d = 0; d < 4; d++) m[d] = own[d];
        return;
    }
    int inc[4], full[4], any_inc = 0, any_full = 0;
    for (int d = 0; d < 4; d++) {
        const int ok = own[d] == own[d];
        inc[d] = ok && adjacent && run->valid[d];
        full[d] = ok && !inc[d];
        any_inc |= inc[d];
        any_full |= full[d];
    }
    if (any_inc) {
        const i64 ci = c + x->half, co = c - x->half - 1;
        const float *mi = NULL, *mo = NULL;
        const uint8_t *ni = NULL, *no = NULL;
        if (ci < x->w) { column_at(x, r, ci); mi = x->c_mean + 4 * ci; ni = x->c_cnt + 4 * ci; }
        if (co >= 0) { column_at(x, r, co); mo = x->c_mean + 4 * co; no = x->c_cnt + 4 * co; }
        for (int d = 0; d < 4; d++) {
            if (!inc[d]) continue;
            const double m_in = mi ? (double)mi[d] : 0.0, f_in = mi ? x->frac[ni[d]] : 0.0;
            const double m_out = mo ? (double)mo[d] : 0.0, f_out = mo ? x->frac[no[d]] : 0.0;
            run->total[d] += m_in - m_out;
            run->count[d] += f_in - f_out;
        }
    }
    if (any_full) {
        double total[4] = {0.0, 0.0, 0.0, 0.0}, count[4] = {0.0, 0.0, 0.0, 0.0};
        const i64 lo = c - x->half < 0 ? 0 : c - x->half, hi = c + x->half >= x->w ? x->w - 1 : c + x->half;
        /* columns outside the image add 0.0, which changes no sum: they are skipped */
        for (i64 cc = lo; cc <= hi; cc++) {
            column_at(x, r, cc);
            const float *mc = x->c_mean + 4 * cc;
            const uint8_t *nc = x->c_cnt + 4 * cc;
            for (int d = 0; d < 4; d++) { total[d] += (double)mc[d]; count[d] += x->frac[nc[d]]; }
        }
        for (int d = 0; d < 4; d++)
            if (full[d]) { run->total[d] = total[d]; run->count[d] = count[d]; }
    }
    for (int d = 0; d < 4; d++) {
        if (own[d] != own[d]) { run->valid[d] = 0; m[d] = NAN; continue; }
        run->valid[d] = 1;
        m[d] = (float)(run->total[d] / x->wd) / (float)(run->count[d] / x->wd);
    }
}

/* The window means of one chord's pixels order[from..to) (ascending), into maps (4 a pixel). */
static void group_means(Ctx *x, const int32_t *order, i64 from, i64 to, float *maps) {
    Run run;
    memset(&run, 0, sizeof run);
    run.r = -1;
    i64 r = 0, row_start = 0; /* p's row, found by stepping: a group's pixels ascend */
    for (i64 i = from; i < to; i++) {
        const i64 p = order[i];
        while (p >= row_start + x->w) { r++; row_start += x->w; }
        window_means(x, r, p - row_start, &run, maps + 4 * p);
    }
}

#if OCC_AVX2
/* The same, the four directions in the lanes of one vector (GCC's and Clang's vector
 * extensions, compiled for AVX2). The caches are the scalar loop's arrays (four floats or
 * doubles a pixel or column), read as vectors; counts are kept as doubles (exact), and their
 * fractions of the window are stored beside them instead of looked up. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wpsabi" /* 32-byte vectors passed between static functions */
#endif
typedef float v4f __attribute__((vector_size(16), aligned(4), may_alias));
typedef double v4d __attribute__((vector_size(32), aligned(8), may_alias));
typedef int32_t v4i __attribute__((vector_size(16), aligned(4), may_alias));
typedef int64_t v4l __attribute__((vector_size(32), aligned(8), may_alias));

OCC_AVX2_TARGET static inline int any4(v4i m) { return (m[0] | m[1] | m[2] | m[3]) != 0; }
/* a where m (all ones), else b */
OCC_AVX2_TARGET static inline v4f pick4f(v4i m, v4f a, v4f b) { return (v4f)(((v4i)a & m) | ((v4i)b & ~m)); }
OCC_AVX2_TARGET static inline v4d pick4d(v4i m, v4d a, v4d b) {
    const v4l ml = __builtin_convertvector(m, v4l); /* -1 stays -1 */
    return (v4d)(((v4l)a & ml) | ((v4l)b & ~ml));
}
/* v as doubles where finite, +0.0 elsewhere (a +0.0 changes no sum here: none is -0.0) */
OCC_AVX2_TARGET static inline v4d finite_or_zero(v4f v, v4i finite) {
    return (v4d)((v4l)__builtin_convertvector(v, v4d) & __builtin_convertvector(finite, v4l));
}
OCC_AVX2_TARGET static inline v4d one_or_zero(v4i finite) {
    const v4d one = {1.0, 1.0, 1.0, 1.0};
    return (v4d)((v4l)one & __builtin_convertvector(finite, v4l));
}

OCC_AVX2_TARGET static inline v4f behind_at4(Ctx *x, i64 r, i64 c) {
    const i64 slot = (r & x->ring_mask) * x->w + c;
    v4f *cached = (v4f *)(x->d_val + 4 * slot);
    if (x->d_row[slot] == r) return *cached;
    x->d_row[slot] = (int32_t)r;
    const i64 q = r * x->w + c;
    const float z = x->z[q];
    v4f out = {NAN, NAN, NAN, NAN};
    if (z == z) {
        const float limit = x->kf * (x->slant_f * z) + x->noise_f * x->sig[q];
        if (r >= x->k && r + x->k < x->h && c >= x->k && c + x->k < x->w) {
            /* every chord end inside the image (no step is longer than k) */
            const i64 o0 = x->off[0], o1 = x->off[1], o2 = x->off[2], o3 = x->off[3];
            const float *zz = x->zz + q, *inv = x->inv + q;
            const v4f za = {zz[o0], zz[o1], zz[o2], zz[o3]}, zb = {zz[-o0], zz[-o1], zz[-o2], zz[-o3]};
            const v4f ia = {inv[o0], inv[o1], inv[o2], inv[o3]}, ib = {inv[-o0], inv[-o1], inv[-o2], inv[-o3]};
            const v4f zv = {z, z, z, z}, lim = {limit, limit, limit, limit}, two = {2.0f, 2.0f, 2.0f, 2.0f};
            const v4i abs_bits = {0x7fffffff, 0x7fffffff, 0x7fffffff, 0x7fffffff};
            const v4i across = ((v4f)((v4i)(za - zv) & abs_bits) > lim) | ((v4f)((v4i)(zb - zv) & abs_bits) > lim);
            out = pick4f(across, out, zv - two / (ia + ib));
        } else {
            for (int d = 0; d < 4; d++) {
                const i64 sy = x->sy[d], sx = x->sx[d], ax = sx < 0 ? -sx : sx;
                if (r - sy >= 0 && r + sy < x->h && c - ax >= 0 && c + ax < x->w) {
                    const i64 qa = q + x->off[d], qb = q - x->off[d];
                    const int across = (fabsf(x->zz[qa] - z) > limit) | (fabsf(x->zz[qb] - z) > limit);
                    const float dz = z - 2.0f / (x->inv[qa] + x->inv[qb]);
                    out[d] = across ? NAN : dz;
                }
            }
        }
    }
    *cached = out;
    return out;
}

OCC_AVX2_TARGET static inline void column_at4(Ctx *x, i64 r, i64 c) {
    if (x->c_row[c] == r) return;
    v4d *sum = (v4d *)(x->c_sum + 4 * c), *cnt = (v4d *)(x->c_n + 4 * c);
    v4d s = {0.0, 0.0, 0.0, 0.0}, n = {0.0, 0.0, 0.0, 0.0};
    if (r > 0 && x->c_row[c] == r - 1) {
        s = *sum;
        n = *cnt;
        const i64 out_r = r - x->half - 1, in_r = r + x->half;
        if (out_r >= 0) {
            const v4f v = behind_at4(x, out_r, c);
            const v4i ok = v == v;
            s -= finite_or_zero(v, ok);
            n -= one_or_zero(ok);
        }
        if (in_r < x->h) {
            const v4f v = behind_at4(x, in_r, c);
            const v4i ok = v == v;
            s += finite_or_zero(v, ok);
            n += one_or_zero(ok);
        }
    } else {
        const i64 lo = r - x->half < 0 ? 0 : r - x->half, hi = r + x->half >= x->h ? x->h - 1 : r + x->half;
        for (i64 rr = lo; rr <= hi; rr++) {
            const v4f v = behind_at4(x, rr, c);
            const v4i ok = v == v;
            s += finite_or_zero(v, ok);
            n += one_or_zero(ok);
        }
    }
    const v4d wd = {x->wd, x->wd, x->wd, x->wd};
    x->c_row[c] = (int32_t)r;
    *sum = s;
    *cnt = n;
    *(v4f *)(x->c_mean + 4 * c) = __builtin_convertvector(s / wd, v4f);
    *(v4d *)(x->c_frac + 4 * c) = __builtin_convertvector(__builtin_convertvector(n / wd, v4f), v4d);
}

typedef struct {
    v4i valid;
    i64 r, c;
    v4d total, count;
} Run4;

OCC_AVX2_TARGET static inline void window_means4(Ctx *x, i64 r, i64 c, Run4 *run, float *m) {
    const v4f own = behind_at4(x, r, c);
    const int adjacent = run->r == r && run->c == c - 1;
    run->r = r;
    run->c = c;
    if (x->win <= 1) {
        memcpy(m, &own, sizeof own);
        return;
    }
    const v4i ok = own == own, zero = {0, 0, 0, 0};
    const v4i inc = ok & (adjacent ? run->valid : zero), full = ok & ~inc;
    if (any4(inc)) {
        const i64 ci = c + x->half, co = c - x->half - 1;
        const v4d none = {0.0, 0.0, 0.0, 0.0};
        v4d m_in = none, f_in = none, m_out = none, f_out = none;
        if (ci < x->w) {
            column_at4(x, r, ci);
            m_in = __builtin_convertvector(*(const v4f *)(x->c_mean + 4 * ci), v4d);
            f_in = *(const v4d *)(x->c_frac + 4 * ci);
        }
        if (co >= 0) {
            column_at4(x, r, co);
            m_out = __builtin_convertvector(*(const v4f *)(x->c_mean + 4 * co), v4d);
            f_out = *(const v4d *)(x->c_frac + 4 * co);
        }
        run->total = pick4d(inc, run->total + (m_in - m_out), run->total);
        run->count = pick4d(inc, run->count + (f_in - f_out), run->count);
    }
    if (any4(full)) {
        v4d total = {0.0, 0.0, 0.0, 0.0}, count = {0.0, 0.0, 0.0, 0.0};
        const i64 lo = c - x->half < 0 ? 0 : c - x->half, hi = c + x->half >= x->w ? x->w - 1 : c + x->half;
        for (i64 cc = lo; cc <= hi; cc++) { /* columns outside the image add 0.0: skipped */
            column_at4(x, r, cc);
            total += __builtin_convertvector(*(const v4f *)(x->c_mean + 4 * cc), v4d);
            count += *(const v4d *)(x->c_frac + 4 * cc);
        }
        run->total = pick4d(full, total, run->total);
        run->count = pick4d(full, count, run->count);
    }
    run->valid = ok;
    const v4d wd = {x->wd, x->wd, x->wd, x->wd};
    const v4f mean = __builtin_convertvector(run->total / wd, v4f) / __builtin_convertvector(run->count / wd, v4f);
    const v4f nan4 = {NAN, NAN, NAN, NAN};
    const v4f out = pick4f(ok, mean, nan4);
    memcpy(m, &out, sizeof out);
}

OCC_AVX2_TARGET static void group_means4(Ctx *x, const int32_t *order, i64 from, i64 to, float *maps) {
    Run4 run;
    memset(&run, 0, sizeof run);
    run.r = -1;
    i64 r = 0, row_start = 0;
    for (i64 i = from; i < to; i++) {
        const i64 p = order[i];
        while (p >= row_start + x->w) { r++; row_start += x->w; }
        window_means4(x, r, p - row_start, &run, maps + 4 * p);
    }
}
#endif

/* Whether step 2 may take the four-lane copy (on by default; tests turn it off to compare it
 * with the scalar loop). */
static int crease_vectors_on = 1;
int occ_set_crease_vectors(int on) { int was = crease_vectors_on; crease_vectors_on = on != 0; return was; }

/* The depth (z) of image pixel p of a float32 or float64 (h*w, 3) point array, as double. */
static inline double depth_at(const void *pts, i64 f32, i64 p) {
    return f32 ? (double)((const float *)pts)[3 * p + 2] : ((const double *)pts)[3 * p + 2];
}

typedef struct {
    i64 key;
    float r;
} Border;

static int border_cmp(const void *pa, const void *pb) {
    const Border *a = (const Border *)pa, *b = (const Border *)pb;
    if (a->key != b->key) return a->key < b->key ? -1 : 1;
    return a->r < b->r ? -1 : (a->r > b->r ? 1 : 0);
}

static i64 uf_root(i64 *parent, i64 a) {
    while (parent[a] != a) { parent[a] = parent[parent[a]]; a = parent[a]; }
    return a;
}

/* The inverse depth, the depth read back from it, the depth noise and the chord length of
 * every pixel of the box (NaN stays NaN: numpy's where(finite, ..., nan); the noise and chord
 * of a NaN pixel are those of 1 m, as numpy computes the noise; only finite pixels' chords are
 * read). Restrict pointers and no branches, so the loop vectorises: division and square root
 * are correctly rounded in every lane, so the values are the scalar loop's. */
static void depth_images(const float *restrict z32, float *restrict inv, float *restrict zz,
                         float *restrict sig, uint8_t *restrict chord, i64 n, const float *nc,
                         float chord_m, float chord_sigmas, float f, int min_chord, int max_chord) {
    const float a = nc[0], b = nc[1], z0 = nc[2], s = nc[3], d = nc[4];
    const float lo = (float)min_chord, hi = (float)max_chord;
    for (i64 p = 0; p < n; p++) {
        const float z = z32[p];
        const float q = 1.0f / z;
        inv[p] = q;
        zz[p] = 1.0f / q;
        const float zs = one_where(z, nan_mask(z));
        /* depth_sigma(zs, nc), operation by operation */
        const float t = zs - z0;
        const float axial = a + b * (t * t);
        const float step = ((zs * zs) * s) / d;
        const float sg = sqrtf(axial * axial + (step * step) / 12.0f);
        sig[p] = sg;
        chord[p] = (uint8_t)(int)chord_px_flat(zs, sg, chord_m, chord_sigmas, f, lo, hi);
    }
}

/* The longest chord of the n pixels from image pixel p0 on (one run of a row; at least
 * min_chord), their depths first copied to zbuf (n floats, NaN where not positive and finite:
 * those do not count) so that the chord loop vectorises. */
static int run_max_chord(const void *pts, i64 pts_f32, i64 p0, i64 n, float *restrict zbuf, const float *nc,
                         float chord_m, float chord_sigmas, float f, int min_chord, int max_chord) {
    for (i64 i = 0; i < n; i++) {
        const double zd = depth_at(pts, pts_f32, p0 + i);
        zbuf[i] = zd > 0 && isfinite(zd) ? (float)zd : NAN;
    }
    const float lo = (float)min_chord, hi = (float)max_chord;
    int32_t most = min_chord;
    for (i64 i = 0; i < n; i++) {
        const uint32_t is_nan = nan_mask(zbuf[i]);
        const float zs = one_where(zbuf[i], is_nan);
        const int32_t k = (int32_t)chord_px_flat(zs, depth_sigma(zs, nc), chord_m, chord_sigmas, f, lo, hi);
        const int32_t kk = (int32_t)(((uint32_t)k & ~is_nan) | ((uint32_t)min_chord & is_nan));
        most = kk > most ? kk : most;
    }
    return most;
}

/* ---------------------------------------------------------------------------------------- */
/* Workspace: the caller keeps one buffer per thread and passes it to every call (fresh pages */
/* cost more than the method itself on a VGA frame). Per pixel: the kept box's flags (1),     */
/* labels (4), components' runs (10) and pixel order (4), and the working box's flags and     */
/* chords (2), depth images (16) and concavity maps (16); per column: step 2's ring of at     */
/* most 64 rows (win <= 63) of four depths behind (16) and their row tags (4), one row of     */
/* column sums (32), means (16), counts (4 and, for the four-lane copy, 32), count fractions */
/* (32) and tags (4), and one run's depths (4); and up to 15 bytes of alignment for each of   */
/* the 20 arrays (the kernel checks that they fit).                                           */
/* ---------------------------------------------------------------------------------------- */
#define WS_PER_PIXEL (1 + 4 + 10 + 4 + 2 + 16 + 16)
#define WS_RING_ROWS 64
#define WS_PER_COLUMN (WS_RING_ROWS * (16 + 4) + 32 + 16 + 4 + 4 + 4 + 2 * 32 + 2 * 16)

i64 occ_crease_workspace_bytes(i64 h, i64 w) {
    return WS_PER_PIXEL * h * w + (i64)sizeof(Span) * (h + 1) + WS_PER_COLUMN * w + 16 * 22;
}

typedef struct {
    char *next;
} Arena;

static void *take(Arena *a, i64 bytes) {
    void *out = a->next;
    a->next += (bytes + 15) & ~(i64)15;
    return out;
}

/* ---------------------------------------------------------------------------------------- */
/* crease.crease_regions: steps 1-4 and the border statistics of step 5.                     */
/* pts (h*w, 3) metres (NaN where invalid), float32 when pts_f32 else float64 (only the depths */
/* are read, as double: a float32 depth converts exactly, so both give the same result),     */
/* kept (h*w) uint8, cfg (CF_COUNT), ws a                                                    */
/* workspace of occ_crease_workspace_bytes(h, w). Writes regions (h*w) int64 (-1 outside the */
/* kept pixels), up to `cap` adjacent region pairs (a < b, ascending) with their border       */
/* medians; *n_pairs = how many. Returns the number of regions, -1 when out of memory, -2     */
/* when more than `cap` pairs.                                                                */
/* ---------------------------------------------------------------------------------------- */
i64 occ_crease_regions(const void *pts, i64 pts_f32, i64 H, i64 W, const uint8_t *kept, const double *cfg,
                       char *ws, i64 ws_bytes, i64 *regions, i64 *pairs, float *medians, i64 cap,
                       i64 *n_pairs) {
    const i64 N = H * W;
    const double f = cfg[CF_F_PX], tan_slant = cfg[CF_TAN_SLANT];
    const float f32 = (float)f, chord_m = (float)cfg[CF_CHORD_M], chord_sigmas = (float)cfg[CF_CHORD_SIGMAS];
    const float step_noise = (float)cfg[CF_STEP_NOISE], seed_sigmas = (float)cfg[CF_SEED_SIGMAS];
    const int min_chord = (int)cfg[CF_MIN_CHORD], max_chord = (int)cfg[CF_MAX_CHORD];
    const int max_rounds = (int)cfg[CF_MAX_ROUNDS];
    const i64 min_size = (i64)cfg[CF_MIN_SIZE];
    const float nc[5] = {(float)cfg[CF_NOISE_A], (float)cfg[CF_NOISE_B], (float)cfg[CF_NOISE_Z0],
                         (float)cfg[CF_DISP_STEP], (float)cfg[CF_FX_BASELINE]};
    *n_pairs = 0;
    if (ws_bytes < occ_crease_workspace_bytes(H, W) || max_chord > 64) return -1;

    Arena arena = {ws};
    uint8_t *keep_box = (uint8_t *)take(&arena, N); /* the kept flags in their bounding box */
    int32_t *label = (int32_t *)take(&arena, 4 * N);
    Span *spans = (Span *)take(&arena, (i64)sizeof(Span) * label4_spans(H, W));
    int32_t *order = (int32_t *)take(&arena, 4 * N);
    float *zbuf = (float *)take(&arena, 4 * W); /* the depths of one run */
    if (arena.next - ws > ws_bytes) return -1;

    /* regions: -1 everywhere (all bytes 0xff), then the working box is written at the end */
    memset(regions, 0xff, sizeof(i64) * (size_t)N);
    /* The kept pixels' bounding box: the passes before the working box read only inside it
       (whole-image passes were a quarter of the kernel's time on a frame whose objects fill a
       tenth of it). Components numbered in the box's raster order are the image's own, so
       their sizes, the only thing read, are the same. */
    i64 kr0 = H, kr1 = -1, kc0 = W, kc1 = -1;
    for (i64 r = 0; r < H; r++) {
        const uint8_t *row = kept + r * W;
        i64 c = 0, e = W - 1;
        while (c < W && !row[c]) c++;
        if (c == W) continue;
        while (!row[e]) e--;
        if (kr0 == H) kr0 = r;
        kr1 = r;
        if (c < kc0) kc0 = c;
        if (e > kc1) kc1 = e;
    }
    if (kr1 < 0) return 0;
    const i64 kw = kc1 - kc0 + 1;
    for (i64 r = kr0; r <= kr1; r++) {
        const uint8_t *row = kept + r * W + kc0;
        uint8_t *out = keep_box + (r - kr0) * kw;
        for (i64 c = 0; c < kw; c++) out[c] = row[c] ? F_KEEP : 0;
    }
    /* kept components smaller than min_size are left out first; the bounding box of what
       stays (in the image), and its longest chord */
    i64 rmin = H, rmax = -1, cmin = W, cmax = -1;
    int k_max = min_chord;
    {
        int32_t n_spans;
        const int32_t n_comp = components4(keep_box, F_KEEP, kr1 - kr0 + 1, kw, 0, spans, &n_spans);
        int32_t *size = order; /* scratch: n_comp <= the kept pixels */
        memset(size, 0, sizeof(int32_t) * (size_t)n_comp);
        for (int32_t i = 0; i < n_spans; i++) size[spans[i].id] += spans[i].c1 - spans[i].c0 + 1;
        for (int32_t i = 0; i < n_spans; i++) {
            const Span *sp = spans + i;
            const i64 r = kr0 + sp->r, ca = kc0 + sp->c0, cb = kc0 + sp->c1;
            if (size[sp->id] < min_size) {
                memset(keep_box + (i64)sp->r * kw + sp->c0, 0, (size_t)(cb - ca + 1));
                continue;
            }
            if (r < rmin) rmin = r;
            if (r > rmax) rmax = r;
            if (ca < cmin) cmin = ca;
            if (cb > cmax) cmax = cb;
            const int k = run_max_chord(pts, pts_f32, r * W + ca, cb - ca + 1, zbuf, nc, chord_m, chord_sigmas,
                                        f32, min_chord, max_chord);
            if (k > k_max) k_max = k;
        }
    }
    if (rmax < 0) return 0;

    /* the working box: that box widened by twice the longest chord (a kept pixel's window and
       chord ends lie within 1.5 chords of it) */
    const i64 pad = 2 * (i64)k_max + 1;
    const i64 r0 = rmin - pad < 0 ? 0 : rmin - pad, r1 = rmax + pad >= H ? H - 1 : rmax + pad;
    const i64 c0 = cmin - pad < 0 ? 0 : cmin - pad, c1 = cmax + pad >= W ? W - 1 : cmax + pad;
    const i64 h = r1 - r0 + 1, w = c1 - c0 + 1, n = h * w;

    uint8_t *flags = (uint8_t *)take(&arena, n), *chord = (uint8_t *)take(&arena, n);
    float *z32 = (float *)take(&arena, 4 * n), *zz = (float *)take(&arena, 4 * n);
    float *inv = (float *)take(&arena, 4 * n), *sig = (float *)take(&arena, 4 * n);
    float *maps = (float *)take(&arena, 16 * n);
    /* step 2's caches: a ring of rows, and one row of columns */
    int32_t *d_row = (int32_t *)take(&arena, 4 * WS_RING_ROWS * w);
    float *d_val = (float *)take(&arena, 16 * WS_RING_ROWS * w);
    int32_t *c_row = (int32_t *)take(&arena, 4 * w);
    double *c_sum = (double *)take(&arena, 32 * w);
    float *c_mean = (float *)take(&arena, 16 * w);
    uint8_t *c_cnt = (uint8_t *)take(&arena, 4 * w);
    double *c_n = (double *)take(&arena, 32 * w), *c_frac = (double *)take(&arena, 32 * w);
    double *z_rows = (double *)take(&arena, 16 * w), *lim_rows = (double *)take(&arena, 16 * w);
    if (arena.next - ws > ws_bytes) return -1;

    for (i64 r = 0; r < h; r++) {
        const i64 row = (r + r0) * W + c0;
        for (i64 c = 0; c < w; c++) {
            const i64 p = r * w + c;
            const double zd = depth_at(pts, pts_f32, row + c);
            const int fin = zd > 0 && isfinite(zd);
            z32[p] = fin ? (float)zd : NAN;
            flags[p] = (uint8_t)(fin ? F_FINITE : 0);
            label[p] = -1;
        }
    }
    /* the kept flags, where the kept box overlaps the working box (small components left out
       may lie outside the working box, which is padded around what stayed) */
    {
        const i64 ra = r0 > kr0 ? r0 : kr0, rb = r1 < kr1 ? r1 : kr1;
        const i64 ca = c0 > kc0 ? c0 : kc0, cb = c1 < kc1 ? c1 : kc1;
        for (i64 r = ra; r <= rb; r++) {
            const uint8_t *krow = keep_box + (r - kr0) * kw + (ca - kc0);
            uint8_t *frow = flags + (r - r0) * w + (ca - c0);
            for (i64 c = 0; c <= cb - ca; c++) frow[c] |= krow[c];
        }
    }
    depth_images(z32, inv, zz, sig, chord, n, nc, chord_m, chord_sigmas, f32, min_chord, max_chord);

    /* 1. continuity of right / lower neighbours among kept pixels (float64, as numpy), and the
       pixels at a step. Each kept pixel's depth and limit tan_slant z / f + step_noise sigma
       are computed once (for its row, while the row above is tested against it) and read
       as its own and as its neighbours' "other": the same values the test computed each time. */
    for (i64 r = 0; r < h; r++) {
        double *zc = z_rows + (r & 1) * w, *lc = lim_rows + (r & 1) * w;
        double *zn = z_rows + ((r + 1) & 1) * w, *ln = lim_rows + ((r + 1) & 1) * w;
        for (i64 rr = (r == 0 ? 0 : r + 1); rr <= r + 1 && rr < h; rr++) { /* row 0 and 1, then the next */
            double *zo = z_rows + (rr & 1) * w, *lo = lim_rows + (rr & 1) * w;
            for (i64 c = 0; c < w; c++) {
                const i64 p = rr * w + c;
                if (!(flags[p] & F_KEEP)) continue;
                const double z = (flags[p] & F_FINITE) ? depth_at(pts, pts_f32, (rr + r0) * W + c + c0) : NAN;
                zo[c] = z;
                lo[c] = tan_slant * z / f + (double)(step_noise * sig[p]);
            }
        }
        for (i64 c = 0; c < w; c++) {
            const i64 p = r * w + c;
            if (!(flags[p] & F_KEEP)) continue;
            const double zp = zc[c], own = lc[c];
            if (c + 1 < w && (flags[p + 1] & F_KEEP)) {
                if (fabs(zp - zc[c + 1]) <= 0.5 * (own + lc[c + 1])) flags[p] |= F_CONT_R;
                else { flags[p] |= F_STEP; flags[p + 1] |= F_STEP; }
            }
            if (r + 1 < h && (flags[p + w] & F_KEEP)) {
                if (fabs(zp - zn[c]) <= 0.5 * (own + ln[c])) flags[p] |= F_CONT_D;
                else { flags[p] |= F_STEP; flags[p + w] |= F_STEP; }
            }
        }
    }

    /* 2. creases: the concavity along the four directions at the kept pixels, grouped by chord */
    i64 k_count[65] = {0}, n_kept = 0;
    for (i64 p = 0; p < n; p++) {
        n_kept += (flags[p] & F_KEEP) != 0;
        if ((flags[p] & (F_KEEP | F_FINITE)) == (F_KEEP | F_FINITE)) {
            k_count[chord[p]]++;
            continue;
        }
        chord[p] = 0; /* (depth_images gave every pixel one) */
        if (flags[p] & F_KEEP)
            for (int d = 0; d < 4; d++) maps[4 * p + d] = NAN;
    }
    {
        i64 start[65];
        i64 acc = 0;
        for (int k = 0; k <= 64; k++) { start[k] = acc; acc += k_count[k]; }
        for (i64 p = 0; p < n; p++)
            if (chord[p]) order[start[chord[p]]++] = (int32_t)p;
    }
    Ctx x;
    memset(&x, 0, sizeof x);
    x.h = h; x.w = w; x.z = z32; x.zz = zz; x.inv = inv; x.sig = sig;
    x.slant_f = (float)(tan_slant / f); x.noise_f = step_noise;
    x.d_row = d_row; x.d_val = d_val; x.c_row = c_row; x.c_mean = c_mean;
    x.c_sum = c_sum; x.c_cnt = c_cnt; x.c_n = c_n; x.c_frac = c_frac;
#if OCC_AVX2
    const int vectors = crease_vectors_on && __builtin_cpu_supports("avx2");
#endif
    static const int dirs[4][2] = {{0, 1}, {1, 0}, {1, 1}, {1, -1}};
    i64 at = 0;
    for (int k = 1; k <= 64; k++) {
        if (!k_count[k]) continue;
        int diag = (int)floor((double)k / sqrt(2.0) + 0.5); /* round(k / sqrt 2): never a tie */
        if (diag < 1) diag = 1;
        x.kf = (float)k;
        x.k = k;
        x.win = 2 * ((k + 1) / 2) - 1;
        x.half = x.win / 2;
        x.wd = (double)x.win;
        for (int j = 0; j <= x.win; j++) x.frac[j] = (double)(float)((double)j / x.wd);
        for (int d = 0; d < 4; d++) {
            const int st = (dirs[d][0] == 0 || dirs[d][1] == 0) ? k : diag;
            x.sy[d] = dirs[d][0] * st;
            x.sx[d] = dirs[d][1] * st;
            x.off[d] = x.sy[d] * w + x.sx[d];
        }
        i64 ring = 1;
        while (ring <= x.win) ring *= 2;
        x.ring_mask = ring - 1;
        for (i64 j = 0; j < ring * w; j++) d_row[j] = -1;
        for (i64 j = 0; j < w; j++) c_row[j] = -2;
#if OCC_AVX2
        if (vectors) group_means4(&x, order, at, at + k_count[k], maps);
        else
#endif
            group_means(&x, order, at, at + k_count[k], maps);
        at += k_count[k];
    }

    /* 3. seeds: kept pixels neither creased nor at a step */
    for (i64 p = 0; p < n; p++) {
        if (!(flags[p] & F_KEEP)) continue;
        const float *m = maps + 4 * p;
        const float worst = fmax_nan(fmax_nan(m[0], m[1]), fmax_nan(m[2], m[3]));
        const int creased = worst > seed_sigmas * sig[p];
        if (!creased && !(flags[p] & F_STEP)) flags[p] |= F_MARK;
    }
    const int32_t n_seeds = label4(flags, F_MARK, h, w, label, 0, spans);

    /* 4. growth through continuous neighbours, in the order numpy's rounds see the pixels */
    int32_t *todo = order;
    i64 n_todo = 0;
    for (i64 p = 0; p < n; p++)
        if ((flags[p] & F_KEEP) && label[p] < 0) todo[n_todo++] = (int32_t)p;
    for (int round = 0; round < max_rounds && n_todo > 0; round++) {
        int grew = 0;
        for (i64 i = 0; i < n_todo; i++) { /* from the right neighbour */
            const i64 p = todo[i];
            if (label[p] < 0 && (flags[p] & F_CONT_R) && label[p + 1] >= 0) { label[p] = label[p + 1]; grew = 1; }
        }
        for (i64 i = 0; i < n_todo; i++) { /* from the lower neighbour */
            const i64 p = todo[i];
            if (label[p] < 0 && (flags[p] & F_CONT_D) && label[p + w] >= 0) { label[p] = label[p + w]; grew = 1; }
        }
        for (i64 i = n_todo - 1; i >= 0; i--) { /* from the left (a row's first pixel: never linked) */
            const i64 p = todo[i];
            if (label[p] < 0 && p > 0 && (flags[p - 1] & F_CONT_R) && label[p - 1] >= 0) { label[p] = label[p - 1]; grew = 1; }
        }
        for (i64 i = n_todo - 1; i >= 0; i--) { /* from the upper neighbour */
            const i64 p = todo[i];
            if (label[p] < 0 && p >= w && (flags[p - w] & F_CONT_D) && label[p - w] >= 0) { label[p] = label[p - w]; grew = 1; }
        }
        i64 m = 0;
        for (i64 i = 0; i < n_todo; i++)
            if (label[todo[i]] < 0) todo[m++] = todo[i];
        n_todo = m;
        if (!grew) break;
    }
    /* pixels no seed reached: regions of their own */
    for (i64 p = 0; p < n; p++) {
        flags[p] &= (uint8_t)~F_MARK;
        if ((flags[p] & F_KEEP) && label[p] < 0) flags[p] |= F_MARK;
    }
    const i64 n_regions = n_seeds + label4(flags, F_MARK, h, w, label, n_seeds, spans);

    /* 5. border statistics: per pixel pair across two regions, the concavity in sigma (at
       most two pairs a labelled pixel, and only kept pixels are labelled) */
    Border *border = (Border *)malloc(sizeof(Border) * (size_t)(2 * n_kept + 1));
    if (!border) return -1;
    i64 nb = 0;
    /* (one pass for both neighbours: the medians depend only on each pair's set of ratios) */
    for (i64 r = 0; r < h; r++)
        for (i64 c = 0; c < w; c++) {
            const i64 p = r * w + c, lp = label[p];
            if (lp < 0) continue;
            for (int dir = 0; dir < 2; dir++) { /* 0: right (horizontal chord), 1: lower (vertical) */
                i64 q;
                if (dir == 0) { if (c + 1 >= w) continue; q = p + 1; }
                else { if (r + 1 >= h) continue; q = p + w; }
                const i64 lq = label[q];
                if (lq < 0 || lq == lp) continue;
                const float s = 0.5f * (sig[p] + sig[q]);
                float ratio = fmax_nan(maps[4 * p + dir], maps[4 * q + dir]) / s;
                if (!isfinite(ratio)) ratio = 0.0f; /* no chord (near holes): no evidence */
                if (!(flags[p] & (dir == 0 ? F_CONT_R : F_CONT_D))) ratio = INFINITY;
                const i64 a = lp < lq ? lp : lq, b = lp < lq ? lq : lp;
                border[nb].key = a * n_regions + b;
                border[nb].r = ratio;
                nb++;
            }
        }
    qsort(border, (size_t)nb, sizeof(Border), border_cmp);
    i64 np_ = 0, result = n_regions;
    for (i64 i = 0; i < nb;) {
        i64 j = i;
        while (j < nb && border[j].key == border[i].key) j++;
        if (np_ >= cap) { result = -2; break; }
        pairs[2 * np_] = border[i].key / n_regions;
        pairs[2 * np_ + 1] = border[i].key % n_regions;
        medians[np_] = border[i + (j - i) / 2].r;
        np_++;
        i = j;
    }
    free(border);
    *n_pairs = np_;
    if (result >= 0)
        for (i64 r = 0; r < h; r++)
            for (i64 c = 0; c < w; c++) regions[(r + r0) * W + (c + c0)] = label[r * w + c];
    return result;
}

/* ---------------------------------------------------------------------------------------- */
/* crease.merge_regions: join the regions of every pair whose border median is below         */
/* merge_sigmas (compared in float, as numpy compares a float32 array with a Python float);  */
/* segments are numbered by their smallest region. labels (n) int64 out, -1 where regions is */
/* -1. Returns the number of segments, -1 when out of memory.                                */
/* ---------------------------------------------------------------------------------------- */
i64 occ_crease_merge(const i64 *regions, i64 n, i64 n_regions, const i64 *pairs, const float *medians,
                     i64 n_pairs, double merge_sigmas, i64 *labels) {
    if (n_regions <= 0) {
        for (i64 p = 0; p < n; p++) labels[p] = -1;
        return 0;
    }
    i64 *parent = (i64 *)malloc(sizeof(i64) * n_regions), *id = (i64 *)malloc(sizeof(i64) * n_regions);
    if (!parent || !id) { free(parent); free(id); return -1; }
    for (i64 i = 0; i < n_regions; i++) { parent[i] = i; id[i] = -1; }
    const float limit = (float)merge_sigmas;
    for (i64 i = 0; i < n_pairs; i++) {
        if (!(medians[i] < limit)) continue;
        i64 a = uf_root(parent, pairs[2 * i]), b = uf_root(parent, pairs[2 * i + 1]);
        if (a != b) { if (a < b) parent[b] = a; else parent[a] = b; }
    }
    i64 k = 0;
    for (i64 i = 0; i < n_regions; i++) {
        i64 root = uf_root(parent, i);
        if (id[root] < 0) id[root] = k++;
        id[i] = id[root];
    }
    for (i64 p = 0; p < n; p++) labels[p] = regions[p] >= 0 ? id[regions[p]] : -1;
    free(parent);
    free(id);
    return k;
}
