/* Compiled kernels of occlude's fast paths (organized-grid and grid-radius normals, grid
 * connectivity, plane scoring, per-segment moments).
 *
 * Plain C functions over contiguous arrays, called through ctypes by
 * occlusion_cli/_kernels/__init__.py, which checks every shape and dtype before the call. The
 * file is built as an extension module by the normal `pip install`, so that no run-time
 * compiler or JIT is needed; its only Python functions are the LZF decoder (lzf.c) and the
 * CRC-32 (crc32.c). Everything is single-threaded: one frame, one core.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "avx2.h"
#include "crc32.h"
#include "lzf.h"
#if OCC_AVX2
#include <immintrin.h>
#endif

typedef int64_t i64;

/* Whether sums of moments (the plane inliers', the descriptors') may take their AVX2 copies
 * (on by default; tests turn it off to compare them with the scalar loops). */
static int moment_vectors_on = 1;
int occ_set_moment_vectors(int on) { int was = moment_vectors_on; moment_vectors_on = on != 0; return was; }

/* ---------------------------------------------------------------------------------------- */
/* Smallest-eigenvalue eigenvector of a symmetric 3x3 matrix (a00 a01 a02 a11 a12 a22).      */
/* The matrix is scaled by its largest entry; the eigenvalue comes from Newton's iteration   */
/* on the characteristic polynomial (the trigonometric closed form where that stops short),  */
/* the vector from the largest cross product of two rows of A - lambda I (as PCL's eigen33). */
/* Returns 0 and writes n when defined, -1 for an all-zero matrix.                           */
/* ---------------------------------------------------------------------------------------- */
/* The three steps, also used four matrices at a time (eig_newton4):                          */
/* the matrix a (a00 a01 a02 a11 a12 a22) divided by its largest entry; -1 when that is 0 or   */
/* not finite.                                                                                 */
static inline int eig_scale(double *a) {
    double scale = fabs(a[0]);
    for (int i = 1; i < 6; i++)
        if (fabs(a[i]) > scale) scale = fabs(a[i]);
    if (!(scale > 0.0) || !isfinite(scale)) return -1;
    for (int i = 0; i < 6; i++) a[i] /= scale;
    return 0;
}

/* Newton on det(A - l I) from l = 0: the determinant is convex below the mean eigenvalue, so  */
/* the iteration rises monotonically to the smallest eigenvalue, in a few steps when it is    */
/* well below the others (a surface patch). Returns it, or -1 when the iteration stops short  */
/* (eig_vector then takes the closed form).                                                   */
static inline double eig_newton(const double *a) {
    const double a00 = a[0], a01 = a[1], a02 = a[2], a11 = a[3], a12 = a[4], a22 = a[5];
    double trace = a00 + a11 + a22;
    double q = trace / 3.0;
    double lambda = -1.0;
    double c2 = trace;
    double c1 = a00 * a11 - a01 * a01 + a00 * a22 - a02 * a02 + a11 * a22 - a12 * a12;
    double c0 = a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
    double l = 0.0;
    for (int it = 0; it < 30; it++) {
        double f = ((c2 - l) * l - c1) * l + c0;   /* det(A - l I) = -l^3 + c2 l^2 - c1 l + c0 */
        double df = (2.0 * c2 - 3.0 * l) * l - c1;
        if (!(df < 0)) break;
        double step = f / df;
        l -= step;
        if (fabs(step) <= 1e-13 * (trace > 0 ? trace : 1.0)) { lambda = l; break; }
    }
    if (!(lambda >= -1e-12) || lambda > q) lambda = -1.0;
    return lambda;
}

/* The eigenvector of the scaled matrix a for Newton's eigenvalue lambda (the closed form     */
/* when it is -1), and the curvature when asked. Returns 0.                                    */
static inline int eig_vector(const double *a, double lambda, double *n, double *curvature) {
    const double a00 = a[0], a01 = a[1], a02 = a[2], a11 = a[3], a12 = a[4], a22 = a[5];
    double trace = a00 + a11 + a22;
    double q = trace / 3.0;
    double b00 = a00 - q, b11 = a11 - q, b22 = a22 - q;
    double p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12);
    if (lambda >= -1e-12) {
        /* converged */
    } else if (p2 <= 1e-30) {
        lambda = q; /* isotropic: every direction is an eigenvector */
    } else {
        double p = sqrt(p2 / 6.0);
        /* det(B / p) / 2 */
        double c00 = b00 / p, c11 = b11 / p, c22 = b22 / p, c01 = a01 / p, c02 = a02 / p, c12 = a12 / p;
        double r = 0.5 * (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) +
                          c02 * (c01 * c12 - c11 * c02));
        if (r < -1.0) r = -1.0;
        if (r > 1.0) r = 1.0;
        double phi = acos(r) / 3.0;
        /* eigenvalues q + 2p cos(phi + 2k pi / 3); the smallest is k = 1 */
        lambda = q + 2.0 * p * cos(phi + 2.0943951023931957);
    }
    double r0[3] = {a00 - lambda, a01, a02};
    double r1[3] = {a01, a11 - lambda, a12};
    double r2[3] = {a02, a12, a22 - lambda};
    double c[3][3] = {
        {r0[1] * r1[2] - r0[2] * r1[1], r0[2] * r1[0] - r0[0] * r1[2], r0[0] * r1[1] - r0[1] * r1[0]},
        {r0[1] * r2[2] - r0[2] * r2[1], r0[2] * r2[0] - r0[0] * r2[2], r0[0] * r2[1] - r0[1] * r2[0]},
        {r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2], r1[0] * r2[1] - r1[1] * r2[0]},
    };
    int best = 0;
    double best_len = -1.0;
    for (int k = 0; k < 3; k++) {
        double len = c[k][0] * c[k][0] + c[k][1] * c[k][1] + c[k][2] * c[k][2];
        if (len > best_len) { best_len = len; best = k; }
    }
    if (best_len > 1e-24) {
        double inv = 1.0 / sqrt(best_len);
        n[0] = c[best][0] * inv; n[1] = c[best][1] * inv; n[2] = c[best][2] * inv;
    } else {
        /* A - lambda I has rank <= 1 (points on a line, or isotropic): any vector orthogonal
           to its largest row is an eigenvector of the smallest eigenvalue. */
        double *rows[3] = {r0, r1, r2};
        int k = 0;
        double lk = -1.0;
        for (int i = 0; i < 3; i++) {
            double l = rows[i][0] * rows[i][0] + rows[i][1] * rows[i][1] + rows[i][2] * rows[i][2];
            if (l > lk) { lk = l; k = i; }
        }
        double *r = rows[k];
        if (lk <= 1e-24) { n[0] = 0.0; n[1] = 0.0; n[2] = 1.0; }
        else {
            /* cross with the coordinate axis least aligned with r */
            double ax[3] = {0.0, 0.0, 0.0};
            int m = 0;
            if (fabs(r[1]) < fabs(r[m])) m = 1;
            if (fabs(r[2]) < fabs(r[m])) m = 2;
            ax[m] = 1.0;
            double x = r[1] * ax[2] - r[2] * ax[1], y = r[2] * ax[0] - r[0] * ax[2], z = r[0] * ax[1] - r[1] * ax[0];
            double inv = 1.0 / sqrt(x * x + y * y + z * z);
            n[0] = x * inv; n[1] = y * inv; n[2] = z * inv;
        }
    }
    if (curvature) *curvature = trace > 0 ? lambda / trace : 0.0;
    return 0;
}

static int smallest_eigenvector(double a00, double a01, double a02, double a11, double a12,
                                double a22, double *n, double *curvature) {
    double a[6] = {a00, a01, a02, a11, a12, a22};
    if (eig_scale(a) != 0) return -1;
    return eig_vector(a, eig_newton(a), n, curvature);
}

/* Exposed for tests: the normal of one covariance. */
int occ_smallest_eigenvector(const double *cov, double *normal) {
    return smallest_eigenvector(cov[0], cov[1], cov[2], cov[4], cov[5], cov[8], normal, NULL);
}

/* ---------------------------------------------------------------------------------------- */
/* Grid connectivity: Euclidean chaining with candidate neighbours looked up on the image.   */
/*                                                                                          */
/* Two masked pixels are linked when their points are strictly closer than tol (the strict  */
/* test of PCL's radius search) and                                                         */
/*  - they are within `window` pixels of each other (Chebyshev; 1 = 8-neighbours), or        */
/*  - both are border pixels (an 8-neighbour is not masked, or its point is tol or more     */
/*    away) and they lie within span = min(max_gap, ceil(tol * f / z)) pixels of each other: */
/*    points further apart in the image than the tolerance's footprint at depth z cannot be */
/*    closer than tol; inside a surface the chains of near links already join what a longer  */
/*    link would, and a long link across a hole or past an occluder leaves its surface at a  */
/*    border pixel and lands on one.                                                         */
/* comp (h*w) int64 receives a component id per masked pixel (0..K-1, in order of first     */
/* pixel) and -1 elsewhere. Returns K, or -1 when out of memory.                            */
/* ---------------------------------------------------------------------------------------- */
static i64 uf_find(i64 *parent, i64 a) {
    while (parent[a] != a) { parent[a] = parent[parent[a]]; a = parent[a]; }
    return a;
}

static void uf_union(i64 *parent, i64 p, i64 q) {
    i64 a = uf_find(parent, p), b = uf_find(parent, q);
    if (a != b) { if (a < b) parent[b] = a; else parent[a] = b; }
}

i64 occ_grid_components(const double *xyz, i64 h, i64 w, const uint8_t *mask, double fx, double fy,
                        double tol, i64 max_gap, i64 window, i64 *comp) {
    const i64 n = h * w;
    i64 *parent = (i64 *)malloc(sizeof(i64) * n);
    if (!parent) return -1;
    for (i64 i = 0; i < n; i++) parent[i] = i;
    const double tol2 = tol * tol;
    const double f = fx > fy ? fx : fy;
    uint8_t *border = (uint8_t *)calloc(n, 1);
    if (!border) { free(parent); return -1; }
    for (i64 r = 0; r < h; r++)
        for (i64 c = 0; c < w; c++) {
            i64 p = r * w + c;
            if (!mask[p]) continue;
            const double x = xyz[3 * p], y = xyz[3 * p + 1], z = xyz[3 * p + 2];
            for (i64 dr = -1; dr <= 1 && !border[p]; dr++)
                for (i64 dc = -1; dc <= 1; dc++) {
                    i64 rr = r + dr, cc = c + dc;
                    if ((dr == 0 && dc == 0) || rr < 0 || rr >= h || cc < 0 || cc >= w) continue;
                    i64 q = rr * w + cc;
                    if (!mask[q]) { border[p] = 1; break; }
                    double ddx = xyz[3 * q] - x, ddy = xyz[3 * q + 1] - y, ddz = xyz[3 * q + 2] - z;
                    if (ddx * ddx + ddy * ddy + ddz * ddz >= tol2) { border[p] = 1; break; }
                }
            /* the forward half of the near window */
            for (i64 wr = 0; wr <= window; wr++) {
                i64 rr = r + wr;
                if (rr >= h) break;
                for (i64 wc = -window; wc <= window; wc++) {
                    if (wr == 0 && wc <= 0) continue;
                    i64 cc = c + wc;
                    if (cc < 0 || cc >= w) continue;
                    i64 q = rr * w + cc;
                    if (!mask[q]) continue;
                    double ddx = xyz[3 * q] - x, ddy = xyz[3 * q + 1] - y, ddz = xyz[3 * q + 2] - z;
                    if (ddx * ddx + ddy * ddy + ddz * ddz < tol2) uf_union(parent, p, q);
                }
            }
        }
    /* long links between border pixels: the forward half of each border pixel's span window */
    for (i64 r = 0; r < h; r++)
        for (i64 c = 0; c < w; c++) {
            i64 p = r * w + c;
            if (!border[p]) continue;
            const double x = xyz[3 * p], y = xyz[3 * p + 1], z = xyz[3 * p + 2];
            double spanf = ceil(tol * f / fabs(z));
            i64 span = spanf < (double)max_gap ? (i64)spanf : max_gap;
            if (span <= window) continue;
            i64 r1 = r + span >= h ? h - 1 : r + span;
            i64 c0 = c - span < 0 ? 0 : c - span, c1 = c + span >= w ? w - 1 : c + span;
            for (i64 rr = r; rr <= r1; rr++) {
                i64 ar = rr - r;
                const uint8_t *brow = border + rr * w;
                for (i64 cc = (rr == r ? c + 1 : c0); cc <= c1; cc++) {
                    if (!brow[cc]) continue;
                    i64 ac = cc > c ? cc - c : c - cc;
                    if (ar <= window && ac <= window) continue;
                    i64 q = rr * w + cc;
                    double ddx = xyz[3 * q] - x, ddy = xyz[3 * q + 1] - y, ddz = xyz[3 * q + 2] - z;
                    if (ddx * ddx + ddy * ddy + ddz * ddz < tol2) uf_union(parent, p, q);
                }
            }
        }
    free(border);
    i64 k = 0;
    for (i64 i = 0; i < n; i++) {
        if (!mask[i]) { comp[i] = -1; continue; }
        i64 root = uf_find(parent, i);
        if (root == i) comp[i] = k++;
        else comp[i] = comp[root]; /* root < i, already numbered */
    }
    free(parent);
    return k;
}

/* ---------------------------------------------------------------------------------------- */
/* Plane hypotheses scored on a sample: counts[j] = #{i : |p_i . n_j + d_j| < dist}.         */
/* pts (m, 3) double, planes (k, 4) double.                                                  */
/* ---------------------------------------------------------------------------------------- */
/* The points as three coordinate arrays (xs, ys, zs), so that the loop over them vectorises
 * (inlined, in the AVX2 copies too). The count of points lo..hi-1 within dist of one plane. */
static inline i64 plane_count_range(const double *xs, const double *ys, const double *zs, i64 lo, i64 hi,
                                    const double *plane, double dist) {
    const double a = plane[0], b = plane[1], c = plane[2], d = plane[3];
    i64 cnt = 0;
    for (i64 i = lo; i < hi; i++) {
        double e = a * xs[i] + b * ys[i] + c * zs[i] + d;
        cnt += (e < dist) & (e > -dist);
    }
    return cnt;
}
#define DEFINE_PLANE_COUNTS(NAME, ATTR)                                                            \
ATTR static void NAME(const double *xs, const double *ys, const double *zs, i64 m,                \
                      const double *planes, i64 k, double dist, i64 *counts) {                      \
    for (i64 j = 0; j < k; j++) counts[j] = plane_count_range(xs, ys, zs, 0, m, planes + 4 * j, dist); \
}
DEFINE_PLANE_COUNTS(plane_counts_soa, )
#if OCC_AVX2
DEFINE_PLANE_COUNTS(plane_counts_soa_avx2, OCC_AVX2_TARGET)
#endif

/* The counts screened in float32, eight points to a vector (AVX2): a point whose float32
 * distance is clearly inside (or outside) dist is so in double too, and a hypothesis with a
 * point in between is counted again in double, so every count is that of the double loop.
 * Why it holds: the float32 value differs from the exact one by at most gamma_6 = 6u/(1-6u)
 * (u = 2^-24: the point, the coefficient, the product and three additions each round once)
 * times S = |a| max|x| + |b| max|y| + |c| max|z| + |d|, and the double value (the one the
 * scalar loop compares) by at most 4 * 2^-53 * S; the margin is 16 u S plus 2 u dist (dist -
 * margin and dist + margin themselves rounded to float32) plus 1e-30 (underflow). Returns
 * -1 when a point's coordinates are beyond 1e18 in magnitude or not finite (the caller counts
 * in double). */
#if OCC_AVX2
OCC_AVX2_TARGET static int plane_counts_screened_avx2(const double *xs, const double *ys, const double *zs, i64 m,
                                                      const double *planes, i64 k, double dist, i64 *counts,
                                                      float *buffer) {
    double mx = 0.0, my = 0.0, mz = 0.0;
    for (i64 i = 0; i < m; i++) { /* a NaN fails the comparison below */
        double ax = fabs(xs[i]), ay = fabs(ys[i]), az = fabs(zs[i]);
        mx = ax > mx ? ax : mx; my = ay > my ? ay : my; mz = az > mz ? az : mz;
        if (!(ax <= 1e18 && ay <= 1e18 && az <= 1e18)) return -1;
    }
    const i64 m8 = m & ~(i64)7;
    float *fx = buffer, *fy = buffer + m8, *fz = buffer + 2 * m8;
    for (i64 i = 0; i < m8; i++) { fx[i] = (float)xs[i]; fy[i] = (float)ys[i]; fz[i] = (float)zs[i]; }
    const double u = 0x1p-24;
    const __m256 sign = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fffffff));
    for (i64 j = 0; j < k; j++) {
        const double a = planes[4 * j], b = planes[4 * j + 1], c = planes[4 * j + 2], d = planes[4 * j + 3];
        const double margin = 16.0 * u * (fabs(a) * mx + fabs(b) * my + fabs(c) * mz + fabs(d)) + 2.0 * u * dist + 1e-30;
        const __m256 va = _mm256_set1_ps((float)a), vb = _mm256_set1_ps((float)b), vc = _mm256_set1_ps((float)c),
                     vd = _mm256_set1_ps((float)d);
        const __m256 lo = _mm256_set1_ps((float)(dist - margin)), hi = _mm256_set1_ps((float)(dist + margin));
        /* points surely inside (|e| < lo) and possibly inside (|e| < hi): those in between are in
         * doubt. (A NaN distance, from NaN coefficients, is in neither, as in double.) */
        __m256i inside = _mm256_setzero_si256(), within = _mm256_setzero_si256();
        /* int32 lanes: at most 2^28 points a chunk keeps each lane's count below 2^31 */
        i64 cnt = 0, doubt = 0;
        for (i64 lo_i = 0; lo_i < m8; lo_i += (i64)1 << 28) {
            const i64 hi_i = lo_i + ((i64)1 << 28) < m8 ? lo_i + ((i64)1 << 28) : m8;
            for (i64 i = lo_i; i < hi_i; i += 8) {
                __m256 e = _mm256_add_ps(_mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(va, _mm256_loadu_ps(fx + i)),
                                                                     _mm256_mul_ps(vb, _mm256_loadu_ps(fy + i))),
                                                       _mm256_mul_ps(vc, _mm256_loadu_ps(fz + i))),
                                         vd);
                e = _mm256_and_ps(e, sign);
                inside = _mm256_sub_epi32(inside, _mm256_castps_si256(_mm256_cmp_ps(e, lo, _CMP_LT_OQ)));
                within = _mm256_sub_epi32(within, _mm256_castps_si256(_mm256_cmp_ps(e, hi, _CMP_LT_OQ)));
            }
            int32_t lanes[8], wider[8];
            _mm256_storeu_si256((__m256i *)lanes, inside);
            _mm256_storeu_si256((__m256i *)wider, within);
            for (int l = 0; l < 8; l++) { cnt += lanes[l]; doubt += wider[l] - lanes[l]; }
            inside = _mm256_setzero_si256(); within = _mm256_setzero_si256();
        }
        /* a point near dist: the double loop decides; the last m - m8 points are counted in double */
        counts[j] = doubt ? plane_count_range(xs, ys, zs, 0, m, planes + 4 * j, dist)
                          : cnt + plane_count_range(xs, ys, zs, m8, m, planes + 4 * j, dist);
    }
    return 0;
}
#endif

/* Whether plane_counts may screen in float32 (on by default; tests compare it with the double loop). */
static int plane_screen_on = 1;
int occ_set_plane_screen(int on) { int was = plane_screen_on; plane_screen_on = on != 0; return was; }

void occ_plane_counts(const double *pts, i64 m, const double *planes, i64 k, double dist, i64 *counts) {
    /* the points as three double arrays, and room for them in float32 */
    double *xs = (double *)malloc(sizeof(double) * 3 * (size_t)(m > 0 ? m : 1) + sizeof(float) * 3 * (size_t)(m > 0 ? m : 1));
    if (!xs) { /* out of memory: the points where they are */
        for (i64 j = 0; j < k; j++) {
            const double a = planes[4 * j], b = planes[4 * j + 1], c = planes[4 * j + 2], d = planes[4 * j + 3];
            i64 cnt = 0;
            for (i64 i = 0; i < m; i++) {
                double e = a * pts[3 * i] + b * pts[3 * i + 1] + c * pts[3 * i + 2] + d;
                cnt += (e < dist) & (e > -dist);
            }
            counts[j] = cnt;
        }
        return;
    }
    double *ys = xs + m, *zs = ys + m;
    for (i64 i = 0; i < m; i++) { xs[i] = pts[3 * i]; ys[i] = pts[3 * i + 1]; zs[i] = pts[3 * i + 2]; }
#if OCC_AVX2
    if (__builtin_cpu_supports("avx2")) {
        if (!(plane_screen_on && isfinite(dist) &&
              plane_counts_screened_avx2(xs, ys, zs, m, planes, k, dist, counts, (float *)(xs + 3 * m)) == 0))
            plane_counts_soa_avx2(xs, ys, zs, m, planes, k, dist, counts);
    } else
#endif
    plane_counts_soa(xs, ys, zs, m, planes, k, dist, counts);
    free(xs);
}

/* One block of the lean RANSAC (filters.fit_plane_lean) in one call: the hypotheses from the */
/* random draws a, b (0..m-2), c (0..m-3) (n each, made distinct index triples as             */
/* filters._distinct_triples does), their planes (unit normal of the cross product of the two */
/* edges from p0, offset -n . p0), those with a non-degenerate normal counted as              */
/* occ_plane_counts counts, and the first with the most points. Every value is computed with  */
/* the operations, in the order, of the numpy code it replaces (no fused multiply-adds), so    */
/* the plane is the same bit for bit (tested against it). Returns the best count (plane (4)    */
/* written to best), -1 when no hypothesis is valid, -2 when out of memory, -3 when a draw is  */
/* out of its range (a, b, c are made distinct in place).                                    */
i64 occ_lean_block(const double *pts, i64 m, i64 *a, i64 *b, i64 *c, i64 n, double dist, double *best) {
    for (i64 j = 0; j < n; j++)
        if (a[j] < 0 || a[j] >= m || b[j] < 0 || b[j] >= m - 1 || c[j] < 0 || c[j] >= m - 2) return -3;
    double *planes = (double *)malloc(sizeof(double) * 4 * (size_t)(n > 0 ? n : 1));
    i64 *counts = (i64 *)malloc(sizeof(i64) * (size_t)(n > 0 ? n : 1));
    if (!planes || !counts) { free(planes); free(counts); return -2; }
    i64 k = 0;
    for (i64 j = 0; j < n; j++) {
        /* distinct triples: b skips a, c skips both (as _distinct_triples) */
        b[j] += b[j] >= a[j];
        const i64 lo = a[j] < b[j] ? a[j] : b[j], hi = a[j] < b[j] ? b[j] : a[j];
        c[j] += c[j] >= lo;
        c[j] += c[j] >= hi;
        const double *p0 = pts + 3 * a[j], *p1 = pts + 3 * b[j], *p2 = pts + 3 * c[j];
        const double e10 = p1[0] - p0[0], e11 = p1[1] - p0[1], e12 = p1[2] - p0[2];
        const double e20 = p2[0] - p0[0], e21 = p2[1] - p0[1], e22 = p2[2] - p0[2];
        const double n0 = e11 * e22 - e12 * e21, n1 = e12 * e20 - e10 * e22, n2 = e10 * e21 - e11 * e20;
        const double norm = sqrt(n0 * n0 + n1 * n1 + n2 * n2); /* np.linalg.norm: ((x + y) + z) */
        double scale = sqrt(e10 * e10 + e11 * e11 + e12 * e12) * sqrt(e20 * e20 + e21 * e21 + e22 * e22);
        scale = (scale >= 1e-300 || scale != scale) ? scale : 1e-300; /* np.maximum keeps a NaN */
        if (!(norm > 1e-9 * scale)) continue;
        const double u0 = n0 / norm, u1 = n1 / norm, u2 = n2 / norm;
        double *pl = planes + 4 * k++;
        pl[0] = u0; pl[1] = u1; pl[2] = u2;
        pl[3] = -((u0 * p0[0] + u2 * p0[2]) + u1 * p0[1]); /* np.einsum's order for three terms */
    }
    i64 result = -1;
    if (k > 0) {
        occ_plane_counts(pts, m, planes, k, dist, counts);
        i64 at = 0;
        for (i64 j = 1; j < k; j++) if (counts[j] > counts[at]) at = j; /* np.argmax: the first */
        for (int t = 0; t < 4; t++) best[t] = planes[4 * at + t];
        result = counts[at];
    }
    free(planes); free(counts);
    return result;
}

/* Inliers of one plane (strict |distance| < dist) over the points (those with mask set, or   */
/* all when mask is NULL; unmasked points are never inliers), written to inliers (m) uint8,    */
/* and their moments: mom = [count, sx, sy, sz, sxx, sxy, sxz, syy, syz, szz] about the point  */
/* shift (3), unless mom is NULL. Returns how many inlier flags changed from the previous     */
/* contents. (Unmasked rows may be NaN: their comparison is false, and masked off anyway.)   */
/* The flags of points lo..hi-1 (and how many changed): a loop without branches, which      */
/* vectorises (with AVX2 when the CPU has it).                                               */
#define DEFINE_INLIER_FLAGS(NAME, ATTR, T)                                                         \
ATTR static i64 NAME(const T *pts, i64 lo, i64 hi, const uint8_t *mask, const double *plane,  \
                     double dist, uint8_t *inliers) {                                               \
    const double a = plane[0], b = plane[1], c = plane[2], d = plane[3];                            \
    i64 changed = 0;                                                                                \
    if (mask) {                                                                                     \
        for (i64 i = lo; i < hi; i++) {                                                             \
            double e = a * (double)pts[3 * i] + b * (double)pts[3 * i + 1] + c * (double)pts[3 * i + 2] + d; \
            uint8_t in = (uint8_t)((e < dist) & (e > -dist) & (mask[i] != 0));                      \
            changed += in != inliers[i];                                                            \
            inliers[i] = in;                                                                        \
        }                                                                                           \
    } else {                                                                                        \
        for (i64 i = lo; i < hi; i++) {                                                             \
            double e = a * (double)pts[3 * i] + b * (double)pts[3 * i + 1] + c * (double)pts[3 * i + 2] + d; \
            uint8_t in = (uint8_t)((e < dist) & (e > -dist));                                       \
            changed += in != inliers[i];                                                            \
            inliers[i] = in;                                                                        \
        }                                                                                           \
    }                                                                                               \
    return changed;                                                                                 \
}
DEFINE_INLIER_FLAGS(inlier_flags_f64, , double)
DEFINE_INLIER_FLAGS(inlier_flags_f32, , float)
#if OCC_AVX2
DEFINE_INLIER_FLAGS(inlier_flags_avx2_f64, OCC_AVX2_TARGET, double)
DEFINE_INLIER_FLAGS(inlier_flags_avx2_f32, OCC_AVX2_TARGET, float)
#endif

/* The inlier sums of a block with AVX2 (plane_inliers): a point as [x y z 1] (the shifted    */
/* coordinates; 1 = 0 - (-1), exactly), its products [xx xy xz yy] and [yz zz] from permutes of  */
/* it, three vector sums where the scalar loop keeps ten. Each sum adds the same terms in the   */
/* same order, so the moments are the same bit for bit (tested). sums: 12 doubles, carried     */
/* from block to block.                                                                         */
#if OCC_AVX2
#define DEFINE_INLIER_SUMS4(SUFFIX, T)                                                             \
OCC_AVX2_TARGET static void inlier_sums4_##SUFFIX(const T *pts, const int32_t *at, int32_t n_in,   \
                                                  const double *shift, double *sums) {              \
    const __m256d origin = _mm256_set_pd(-1.0, shift[2], shift[1], shift[0]);                     \
    __m256d s1 = _mm256_loadu_pd(sums), s2 = _mm256_loadu_pd(sums + 4), s3 = _mm256_loadu_pd(sums + 8); \
    for (int32_t r = 0; r < n_in; r++) {                                                            \
        const T *q = pts + 3 * at[r];                                                               \
        const __m256d v = _mm256_sub_pd(_mm256_set_pd(0.0, (double)q[2], (double)q[1], (double)q[0]), origin); \
        s1 = _mm256_add_pd(s1, v);                                                                  \
        s2 = _mm256_add_pd(s2, _mm256_mul_pd(_mm256_permute4x64_pd(v, 0x40),   /* x x x y */       \
                                             _mm256_permute4x64_pd(v, 0x64))); /* x y z y */       \
        s3 = _mm256_add_pd(s3, _mm256_mul_pd(_mm256_permute4x64_pd(v, 0xF9),   /* y z 1 1 */       \
                                             _mm256_permute4x64_pd(v, 0xFA))); /* z z 1 1 */       \
    }                                                                                               \
    _mm256_storeu_pd(sums, s1); _mm256_storeu_pd(sums + 4, s2); _mm256_storeu_pd(sums + 8, s3);    \
}
DEFINE_INLIER_SUMS4(f64, double)
DEFINE_INLIER_SUMS4(f32, float)
#define INLIER_SUMS4(SUFFIX, ...) inlier_sums4_##SUFFIX(__VA_ARGS__)
#else
#define INLIER_SUMS4(SUFFIX, ...) ((void)0)
#endif

#define DEFINE_PLANE_INLIERS(SUFFIX, T)                                                             \
i64 occ_plane_inliers_##SUFFIX(const T *pts, i64 m, const uint8_t *mask, const double *plane, double dist, \
                      const double *shift, uint8_t *inliers, double *mom) {                         \
    i64 (*flags)(const T *, i64, i64, const uint8_t *, const double *, double, uint8_t *) = inlier_flags_##SUFFIX; \
    if (OCC_AVX2 && __builtin_cpu_supports("avx2")) flags = INLIER_FLAGS_AVX2(SUFFIX);              \
    if (!mom) return flags(pts, 0, m, mask, plane, dist, inliers); /* inliers only */               \
    /* In blocks: first the flags of a block, then the sums over its inliers in order (inliers      \
     * and outliers interleave, and a mispredicted branch per point cost more than the sums).       \
     * The sums run over the same points in the same order as one loop would, so the moments        \
     * are the same bit for bit. */                                                                 \
    enum { BLOCK = 2048 };                                                                          \
    int32_t at[BLOCK];                                                                              \
    i64 changed = 0;                                                                                \
    double m0 = 0.0, m1 = 0.0, m2 = 0.0, m3 = 0.0, m4 = 0.0, m5 = 0.0, m6 = 0.0, m7 = 0.0, m8 = 0.0, m9 = 0.0; \
    const double sx = shift[0], sy = shift[1], sz = shift[2];                                       \
    const int vectors = OCC_AVX2 && moment_vectors_on && __builtin_cpu_supports("avx2");            \
    double sums4[12] = {0.0};                                                                       \
    for (i64 lo = 0; lo < m; lo += BLOCK) {                                                         \
        const i64 hi = lo + BLOCK < m ? lo + BLOCK : m;                                             \
        changed += flags(pts, lo, hi, mask, plane, dist, inliers);                                  \
        int32_t n_in = 0;                                                                           \
        for (i64 i = lo; i < hi; i++) {                                                             \
            at[n_in] = (int32_t)(i - lo);                                                           \
            n_in += inliers[i];                                                                     \
        }                                                                                           \
        if (vectors) {                                                                              \
            INLIER_SUMS4(SUFFIX, pts + 3 * lo, at, n_in, shift, sums4);                             \
            continue;                                                                               \
        }                                                                                           \
        for (int32_t r = 0; r < n_in; r++) {                                                        \
            const T *q = pts + 3 * (lo + at[r]);                                                    \
            double x = (double)q[0] - sx, y = (double)q[1] - sy, z = (double)q[2] - sz;             \
            m0 += 1.0; m1 += x; m2 += y; m3 += z;                                                   \
            m4 += x * x; m5 += x * y; m6 += x * z; m7 += y * y; m8 += y * z; m9 += z * z;           \
        }                                                                                           \
    }                                                                                               \
    if (vectors) { /* sums4: [x y z 1], [xx xy xz yy], [yz zz - -] */                              \
        m0 = sums4[3]; m1 = sums4[0]; m2 = sums4[1]; m3 = sums4[2];                                 \
        m4 = sums4[4]; m5 = sums4[5]; m6 = sums4[6]; m7 = sums4[7]; m8 = sums4[8]; m9 = sums4[9];    \
    }                                                                                               \
    mom[0] = m0; mom[1] = m1; mom[2] = m2; mom[3] = m3; mom[4] = m4;                                \
    mom[5] = m5; mom[6] = m6; mom[7] = m7; mom[8] = m8; mom[9] = m9;                                \
    return changed;                                                                                 \
}

#if OCC_AVX2
#define INLIER_FLAGS_AVX2(SUFFIX) inlier_flags_avx2_##SUFFIX
#else
#define INLIER_FLAGS_AVX2(SUFFIX) inlier_flags_##SUFFIX
#endif
DEFINE_PLANE_INLIERS(f64, double)
DEFINE_PLANE_INLIERS(f32, float)

/* The support rule's three counts of one plane over the points (m, 3) double: heights h (as
 * support.heights: ((x a + y b) + z c) + d) with |h| < near, |h| >= dist, and h <= -dist
 * (beneath it, seen from the sensor); NaN rows count in none. A loop without branches. */
#define DEFINE_PLANE_SIDES(NAME, ATTR)                                                              \
ATTR static void NAME(const double *pts, i64 m, const double *plane, double near, double dist, i64 *out) { \
    const double a = plane[0], b = plane[1], c = plane[2], d = plane[3];                            \
    i64 n_near = 0, n_off = 0, n_beneath = 0;                                                       \
    for (i64 i = 0; i < m; i++) {                                                                   \
        const double h = pts[3 * i] * a + pts[3 * i + 1] * b + pts[3 * i + 2] * c + d;              \
        const double ah = fabs(h);                                                                  \
        n_near += ah < near;                                                                        \
        n_off += ah >= dist;                                                                        \
        n_beneath += h <= -dist;                                                                    \
    }                                                                                               \
    out[0] = n_near; out[1] = n_off; out[2] = n_beneath;                                            \
}
DEFINE_PLANE_SIDES(plane_sides_scalar, )
#if OCC_AVX2
DEFINE_PLANE_SIDES(plane_sides_avx2, OCC_AVX2_TARGET)
#endif

void occ_plane_sides(const double *pts, i64 m, const double *plane, double near, double dist, i64 *out) {
#if OCC_AVX2
    if (__builtin_cpu_supports("avx2")) { plane_sides_avx2(pts, m, plane, near, dist, out); return; }
#endif
    plane_sides_scalar(pts, m, plane, near, dist, out);
}

/* ---------------------------------------------------------------------------------------- */
/* Per-label mean and covariance sums of d-dimensional features, rows with a non-finite     */
/* entry left out. feats (n, d) double, labels (n) int64 in [-1, L); count (L) int64, mean   */
/* (L, d), scatter (L, d, d) = sum (f - mean)(f - mean)^T (two passes: exact centring).      */
/* ---------------------------------------------------------------------------------------- */
void occ_label_scatter(const double *feats, i64 n, i64 d, const i64 *labels, i64 L, i64 *count,
                       double *mean, double *scatter) {
    memset(count, 0, sizeof(i64) * L);
    memset(mean, 0, sizeof(double) * L * d);
    memset(scatter, 0, sizeof(double) * L * d * d);
    for (i64 i = 0; i < n; i++) {
        i64 l = labels[i];
        if (l < 0 || l >= L) continue;
        const double *f = feats + i * d;
        int ok = 1;
        for (i64 k = 0; k < d; k++) ok &= isfinite(f[k]) != 0;
        if (!ok) continue;
        count[l]++;
        for (i64 k = 0; k < d; k++) mean[l * d + k] += f[k];
    }
    for (i64 l = 0; l < L; l++)
        if (count[l])
            for (i64 k = 0; k < d; k++) mean[l * d + k] /= (double)count[l];
    double g[64];
    for (i64 i = 0; i < n; i++) {
        i64 l = labels[i];
        if (l < 0 || l >= L) continue;
        const double *f = feats + i * d;
        int ok = 1;
        for (i64 k = 0; k < d; k++) ok &= isfinite(f[k]) != 0;
        if (!ok) continue;
        for (i64 k = 0; k < d; k++) g[k] = f[k] - mean[l * d + k];
        double *s = scatter + l * d * d;
        for (i64 a = 0; a < d; a++)
            for (i64 b = a; b < d; b++) s[a * d + b] += g[a] * g[b];
    }
    for (i64 l = 0; l < L; l++) {
        double *s = scatter + l * d * d;
        for (i64 a = 0; a < d; a++)
            for (i64 b = 0; b < a; b++) s[a * d + b] = s[b * d + a];
    }
}

/* Least-squares sums of the points (m, 3) within margin (m) of a plane (|x a + y b + z c + d|  */
/* < margin[i], the distance summed left to right as numpy's heights()): the centroid (3) (a  */
/* running sum per coordinate, divided once) and the scatter about it (3, 3), two passes for  */
/* exact centring. Returns the number of points within the margin (-1: out of memory). The   */
/* points within are listed first by a loop without branches (whether a random sample's     */
/* point lies within is a coin toss, and a mispredicted branch per point was most of the     */
/* time), then summed in order: the same sums as one loop with a test per point.             */
static void refit_sums_over(const double *pts, const i64 *at, i64 count, double *centroid, double *scatter) {
    double sx = 0.0, sy = 0.0, sz = 0.0;
    for (i64 r = 0; r < count; r++) {
        const double *q = pts + 3 * at[r];
        sx += q[0]; sy += q[1]; sz += q[2];
    }
    for (int k = 0; k < 9; k++) scatter[k] = 0.0;
    if (count == 0) { centroid[0] = centroid[1] = centroid[2] = NAN; return; }
    const double mx = sx / (double)count, my = sy / (double)count, mz = sz / (double)count;
    centroid[0] = mx; centroid[1] = my; centroid[2] = mz;
    double xx = 0.0, xy = 0.0, xz = 0.0, yy = 0.0, yz = 0.0, zz = 0.0;
    for (i64 r = 0; r < count; r++) {
        const double *q = pts + 3 * at[r];
        double x = q[0] - mx, y = q[1] - my, z = q[2] - mz;
        xx += x * x; xy += x * y; xz += x * z; yy += y * y; yz += y * z; zz += z * z;
    }
    scatter[0] = xx; scatter[1] = xy; scatter[2] = xz;
    scatter[3] = xy; scatter[4] = yy; scatter[5] = yz;
    scatter[6] = xz; scatter[7] = yz; scatter[8] = zz;
}

i64 occ_plane_refit_sums(const double *pts, i64 m, const double *plane, const double *margin,
                         double *centroid, double *scatter) {
    const double a = plane[0], b = plane[1], c = plane[2], d = plane[3];
    i64 *at = (i64 *)malloc((size_t)(m > 0 ? m : 1) * sizeof(i64));
    if (!at) return -1;
    i64 count = 0;
    for (i64 i = 0; i < m; i++) {
        double e = pts[3 * i] * a + pts[3 * i + 1] * b + pts[3 * i + 2] * c + d;
        at[count] = i; /* kept only where within: the next point overwrites it otherwise */
        count += fabs(e) < margin[i];
    }
    refit_sums_over(pts, at, count, centroid, scatter);
    free(at);
    return count;
}

/* ---------------------------------------------------------------------------------------- */
/* Kernels over the points as the cloud stores them (float32 or float64), generated for both */
/* types so that no full-frame conversion is needed.                                        */
/* ---------------------------------------------------------------------------------------- */

/* Chessboard distance of every pixel to the nearest depth-change edge pixel (a support pixel  */
/* with a same-label 4-neighbour more than dcf * z deeper or shallower), two raster passes.   */
#define DEFINE_EDGE_DISTANCE(SUFFIX, T)                                                            \
static void edge_distance_##SUFFIX(const T *xyz, i64 h, i64 w, const int32_t *label, double dcf,  \
                                   int32_t *dist) {                                                \
    const int32_t BIG = 1 << 29;                                                                    \
    for (i64 r = 0; r < h; r++)                                                                     \
        for (i64 c = 0; c < w; c++) {                                                               \
            i64 p = r * w + c;                                                                      \
            int32_t l = label[p];                                                                   \
            int edge = 0;                                                                           \
            if (l >= 0) {                                                                           \
                double z = (double)xyz[3 * p + 2], lim = dcf * fabs(z);                             \
                i64 nb[4] = {c > 0 ? p - 1 : -1, c + 1 < w ? p + 1 : -1, r > 0 ? p - w : -1, r + 1 < h ? p + w : -1}; \
                for (int t = 0; t < 4; t++)                                                         \
                    if (nb[t] >= 0 && label[nb[t]] == l && fabs((double)xyz[3 * nb[t] + 2] - z) > lim) edge = 1; \
            }                                                                                       \
            dist[p] = edge ? 0 : BIG;                                                               \
        }                                                                                           \
    for (i64 r = 0; r < h; r++)                                                                     \
        for (i64 c = 0; c < w; c++) {                                                               \
            i64 p = r * w + c;                                                                      \
            int32_t d = dist[p];                                                                    \
            if (c > 0 && dist[p - 1] + 1 < d) d = dist[p - 1] + 1;                                  \
            if (r > 0) {                                                                            \
                if (dist[p - w] + 1 < d) d = dist[p - w] + 1;                                       \
                if (c > 0 && dist[p - w - 1] + 1 < d) d = dist[p - w - 1] + 1;                      \
                if (c + 1 < w && dist[p - w + 1] + 1 < d) d = dist[p - w + 1] + 1;                  \
            }                                                                                       \
            dist[p] = d;                                                                            \
        }                                                                                           \
    for (i64 r = h - 1; r >= 0; r--)                                                                \
        for (i64 c = w - 1; c >= 0; c--) {                                                          \
            i64 p = r * w + c;                                                                      \
            int32_t d = dist[p];                                                                    \
            if (c + 1 < w && dist[p + 1] + 1 < d) d = dist[p + 1] + 1;                              \
            if (r + 1 < h) {                                                                        \
                if (dist[p + w] + 1 < d) d = dist[p + w] + 1;                                       \
                if (c + 1 < w && dist[p + w + 1] + 1 < d) d = dist[p + w + 1] + 1;                  \
                if (c > 0 && dist[p + w - 1] + 1 < d) d = dist[p + w - 1] + 1;                      \
            }                                                                                       \
            dist[p] = d;                                                                            \
        }                                                                                           \
}

DEFINE_EDGE_DISTANCE(f32, float)
DEFINE_EDGE_DISTANCE(f64, double)

/* Organized-grid normals from box sums (integral images), at a list of pixels.               */
/*                                                                                          */
/* xyz (h*w, 3), row-major pixels; label (h*w) int32: pixels with label >= 0 are the support, */
/* and only pixels of the centre's own label enter its window (a label can be one segment,    */
/* or 0 for "every support pixel"); index (k) int64: the pixels that need a normal (label    */
/* >= 0); group (k) int32: the tile of each indexed pixel (pixels of one group share one    */
/* integral image over the union of their windows, and must share a label; e.g. the segment, */
/* so that a few small tiles replace one frame-sized image). The window at a pixel of depth z is the box of half sizes radius*fx/z by           */
/* radius*fy/z pixels (the metric radius at that depth; at least 1, at most max_half),       */
/* shrunk to the chessboard distance to the nearest depth-change edge when dcf > 0 (a       */
/* support pixel with a same-label 4-neighbour more than dcf * z away in depth, as PCL's     */
/* IntegralImageNormalEstimation's depth-change map); edge pixels themselves get NaN, as in   */
/* PCL. The window's covariance comes from integral images of (1, x, y, z, xx, ... zz) over  */
/* each label's box; the normal is its smallest eigenvector, flipped toward viewpoint.        */
/* out (k, 3) in index order; NaN where fewer than min_count window points. Returns 0, or    */
/* -1 when out of memory.                                                                     */
#define DEFINE_GRID_NORMALS_AT(SUFFIX, T)                                                          \
int occ_grid_normals_at_##SUFFIX(const T *xyz, i64 h, i64 w, const int32_t *label, const int32_t *group, \
                                 const i64 *index, i64 k, double fx, double fy, double radius,        \
                                 double dcf, i64 min_count, i64 max_half, const double *viewpoint,    \
                                 double *out) {                                                       \
    for (i64 i = 0; i < 3 * k; i++) out[i] = NAN;                                                   \
    if (k == 0) return 0;                                                                           \
    int32_t max_group = -1;                                                                         \
    for (i64 i = 0; i < k; i++) if (group[i] > max_group) max_group = group[i];                     \
    if (max_group < 0) return 0;                                                                    \
    const i64 G = (i64)max_group + 1;                                                               \
    i64 *bb = (i64 *)malloc(sizeof(i64) * 4 * G);                                                  \
    i64 *start = (i64 *)calloc(G + 1, sizeof(i64));                                                 \
    i64 *fill = (i64 *)malloc(sizeof(i64) * (G + 1));                                               \
    i64 *order = (i64 *)malloc(sizeof(i64) * k);                                                    \
    int32_t *half = (int32_t *)malloc(sizeof(int32_t) * 2 * k);                                     \
    int32_t *dist = dcf > 0 ? (int32_t *)malloc(sizeof(int32_t) * h * w) : NULL;                    \
    double *S = NULL;                                                                               \
    int status = -1;                                                                                \
    if (!bb || !start || !fill || !order || !half || (dcf > 0 && !dist)) goto done_##SUFFIX;         \
    if (dist) edge_distance_##SUFFIX(xyz, h, w, label, dcf, dist);                                  \
    /* counting sort of the wanted pixels by group (the tile their integral image covers) */        \
    for (i64 i = 0; i < k; i++) if (group[i] >= 0) start[group[i] + 1]++;                           \
    for (i64 g = 0; g < G; g++) start[g + 1] += start[g];                                           \
    memcpy(fill, start, sizeof(i64) * (G + 1));                                                     \
    for (i64 i = 0; i < k; i++) if (group[i] >= 0) order[fill[group[i]]++] = i;                     \
    /* the window of each wanted pixel: its half sizes, shrunk at depth-change edges */             \
    for (i64 i = 0; i < k; i++) {                                                                   \
        i64 p = index[i];                                                                           \
        double z = (double)xyz[3 * p + 2];                                                          \
        half[2*i] = half[2*i+1] = 0;                                                                \
        if (!(z > 0) || !isfinite(z) || label[p] < 0 || group[i] < 0) continue;                     \
        double hu = floor(radius * fx / z), hv = floor(radius * fy / z);                            \
        if (hu > (double)max_half) hu = (double)max_half;                                           \
        if (hv > (double)max_half) hv = (double)max_half;                                           \
        i64 ku = hu < 1 ? 1 : (i64)hu, kv = hv < 1 ? 1 : (i64)hv;                                   \
        if (dist) {                                                                                 \
            i64 d = dist[p];                                                                        \
            if (d < 1) continue; /* on an edge: NaN, as PCL */                                      \
            if (ku > d) ku = d;                                                                     \
            if (kv > d) kv = d;                                                                     \
        }                                                                                           \
        half[2*i] = (int32_t)ku; half[2*i+1] = (int32_t)kv;                                         \
    }                                                                                               \
    /* each group's tile: the union of its pixels' windows */                                       \
    i64 max_area = 0;                                                                               \
    for (i64 g = 0; g < G; g++) {                                                                   \
        i64 *b = bb + 4 * g;                                                                        \
        b[0] = h; b[1] = -1; b[2] = w; b[3] = -1;                                                   \
        for (i64 j = start[g]; j < start[g + 1]; j++) {                                             \
            i64 i = order[j], p = index[i], r = p / w, c = p % w, ku = half[2*i], kv = half[2*i+1]; \
            if (ku < 1) continue;                                                                   \
            if (r - kv < b[0]) b[0] = r - kv;                                                       \
            if (r + kv > b[1]) b[1] = r + kv;                                                       \
            if (c - ku < b[2]) b[2] = c - ku;                                                       \
            if (c + ku > b[3]) b[3] = c + ku;                                                       \
        }                                                                                           \
        if (b[1] < 0) continue;                                                                     \
        if (b[0] < 0) b[0] = 0;                                                                     \
        if (b[2] < 0) b[2] = 0;                                                                     \
        if (b[1] >= h) b[1] = h - 1;                                                                \
        if (b[3] >= w) b[3] = w - 1;                                                                \
        i64 area = (b[1] - b[0] + 2) * (b[3] - b[2] + 2);                                           \
        if (area > max_area) max_area = area;                                                       \
    }                                                                                               \
    S = (double *)malloc(sizeof(double) * 10 * (max_area > 0 ? max_area : 1));                      \
    if (!S) goto done_##SUFFIX;                                                                     \
    for (i64 g = 0; g < G; g++) {                                                                   \
        if (start[g] == start[g + 1] || bb[4*g+1] < 0) continue;                                    \
        const i64 r0 = bb[4*g], r1 = bb[4*g+1], c0 = bb[4*g+2], c1 = bb[4*g+3];                      \
        const i64 bh = r1 - r0 + 1, bw = c1 - c0 + 1, W = bw + 1;                                   \
        const i64 p0 = index[order[start[g]]];                                                      \
        const int32_t l = label[p0]; /* every wanted pixel of a group shares its label */            \
        const double sx = (double)xyz[3*p0], sy = (double)xyz[3*p0+1], sz = (double)xyz[3*p0+2];    \
        memset(S, 0, sizeof(double) * 10 * W);                                                      \
        for (i64 r = 0; r < bh; r++) {                                                              \
            double acc[10] = {0};                                                                   \
            double *row = S + 10 * (r + 1) * W, *up = S + 10 * r * W;                               \
            for (int t = 0; t < 10; t++) row[t] = 0.0;                                              \
            const int32_t *lrow = label + (r + r0) * w + c0;                                        \
            const T *prow = xyz + 3 * ((r + r0) * w + c0);                                          \
            for (i64 c = 0; c < bw; c++) {                                                          \
                if (lrow[c] == l) {                                                                 \
                    double x = (double)prow[3*c] - sx, y = (double)prow[3*c+1] - sy, z = (double)prow[3*c+2] - sz; \
                    acc[0] += 1.0; acc[1] += x; acc[2] += y; acc[3] += z;                           \
                    acc[4] += x * x; acc[5] += x * y; acc[6] += x * z;                              \
                    acc[7] += y * y; acc[8] += y * z; acc[9] += z * z;                              \
                }                                                                                   \
                double *o = row + 10 * (c + 1);                                                     \
                const double *u = up + 10 * (c + 1);                                                \
                for (int t = 0; t < 10; t++) o[t] = u[t] + acc[t];                                  \
            }                                                                                       \
        }                                                                                           \
        for (i64 j = start[g]; j < start[g + 1]; j++) {                                             \
            i64 i = order[j], p = index[i];                                                         \
            i64 ku = half[2*i], kv = half[2*i+1];                                                   \
            if (ku < 1 || label[p] != l) continue;                                                  \
            i64 r = p / w, c = p % w;                                                               \
            i64 ra = r - r0 - kv, rb = r - r0 + kv + 1, ca = c - c0 - ku, cb = c - c0 + ku + 1;     \
            if (ra < 0) ra = 0;                                                                     \
            if (ca < 0) ca = 0;                                                                     \
            if (rb > bh) rb = bh;                                                                   \
            if (cb > bw) cb = bw;                                                                   \
            const double *A = S + 10 * (rb * W + cb), *B = S + 10 * (ra * W + cb);                  \
            const double *C = S + 10 * (rb * W + ca), *D = S + 10 * (ra * W + ca);                  \
            double sm[10];                                                                          \
            for (int t = 0; t < 10; t++) sm[t] = A[t] - B[t] - C[t] + D[t];                         \
            double cnt = sm[0];                                                                     \
            if (cnt < (double)min_count - 0.5) continue;                                            \
            double mx = sm[1] / cnt, my = sm[2] / cnt, mz = sm[3] / cnt;                            \
            double nrm[3];                                                                          \
            if (smallest_eigenvector(sm[4]/cnt - mx*mx, sm[5]/cnt - mx*my, sm[6]/cnt - mx*mz,        \
                                     sm[7]/cnt - my*my, sm[8]/cnt - my*mz, sm[9]/cnt - mz*mz,        \
                                     nrm, NULL) != 0) continue;                                     \
            double vx = viewpoint[0] - (double)xyz[3*p], vy = viewpoint[1] - (double)xyz[3*p+1];    \
            double vz = viewpoint[2] - (double)xyz[3*p+2];                                          \
            if (vx * nrm[0] + vy * nrm[1] + vz * nrm[2] < 0) { nrm[0] = -nrm[0]; nrm[1] = -nrm[1]; nrm[2] = -nrm[2]; } \
            out[3*i] = nrm[0]; out[3*i+1] = nrm[1]; out[3*i+2] = nrm[2];                            \
        }                                                                                           \
    }                                                                                               \
    status = 0;                                                                                     \
done_##SUFFIX:                                                                                      \
    free(bb); free(start); free(fill); free(order); free(half); free(dist); free(S);                \
    return status;                                                                                  \
}

/* ---------------------------------------------------------------------------------------- */
/* Radius normals of an organized cloud, neighbours found through the image grid.            */
/* The neighbours of a pixel's point c are the support points (label >= 0) strictly closer   */
/* than `radius` in 3-D, as a radius search finds them. Every such point lies inside the     */
/* image window of half size ceil(f r (1 + |x_c| / z_c) / (z_c - r)) pixels (it is at least  */
/* z_c - r deep, and |x_q / z_q - x_c / z_c| <= r (1 + |x_c| / z_c) / z_q), so scanning that */
/* window and keeping the points within the radius gives exactly the radius neighbourhood    */
/* (windows are capped at max_half, which only binds closer than about 0.3 m). With          */
/* sample_half > 0 the window is scanned on a lattice of stride                              */
/* ceil(max half / sample_half) centred on the pixel: a uniform subsample of the same        */
/* neighbourhood (its covariance, up to sampling noise), at a bounded cost per pixel; a      */
/* pixel whose subsample holds fewer than min_count points is rescanned at stride 1. With     */
/* own_label only points of the centre's own label count (its segment: nothing of a touching  */
/* neighbour enters).                                                                        */
/* out (k, 3) in index order, flipped toward viewpoint; NaN where fewer than min_count       */
/* neighbours (the point included). Returns 0, or -1 when out of memory.                     */
/* ---------------------------------------------------------------------------------------- */
/* The window's half sizes (ku, kv) and the lattice stride of the ball around (cx, cy, cz).     */
static inline void ball_window(double cx, double cy, double cz, double fx, double fy, double radius,
                               i64 max_half, i64 sample_half, i64 *ku, i64 *kv, i64 *stride) {
    double hu = (double)max_half, hv = (double)max_half;
    if (cz > radius) {
        hu = ceil(fx * radius * (1.0 + fabs(cx) / cz) / (cz - radius));
        hv = ceil(fy * radius * (1.0 + fabs(cy) / cz) / (cz - radius));
        if (hu > (double)max_half) hu = (double)max_half;
        if (hv > (double)max_half) hv = (double)max_half;
    }
    *ku = (i64)hu; *kv = (i64)hv;
    *stride = 1;
    if (sample_half > 0) {
        i64 big = *ku > *kv ? *ku : *kv;
        *stride = (big + sample_half - 1) / sample_half;
        if (*stride < 1) *stride = 1;
    }
}

/* Which pixels of a window can hold a point of the ball: those whose ray passes within reach of  */
/* its centre c. A point q of the ball lies within `radius` of c, and a pixel's ray passes within */
/* the point's offset from its own pixel's ray of q; so the rays within radius + slack of c hold  */
/* every ball point whose pixel is off its pinhole ray (and c off its own) by less than           */
/* BALL_REACH_SLACK_PX pixels together (the intrinsics fit accepts 0.05). Along a lattice row    */
/* those rays are one interval of columns (a quadratic in the normalized image coordinate u =   */
/* x / z, with the rows' and columns' rays u_c + du / fx, v_c + dv / fy relative to the centre's */
/* own), so a row scans that interval only instead of the whole window: on a surface seen       */
/* square on, about two thirds of the window's lattice points. The skipped points lie outside    */
/* the ball and added +0.0 to every sum, so the sums and normals are bit for bit the same.      */
#define BALL_REACH_SLACK_PX 1.0
typedef struct { double uy, inv_fy, d2, d1, d0, m1, m0, e; int whole; } ball_reach;

/* The ray (u, v, 1) passes within reach R of c when (u cx + k)^2 >= (|c|^2 - R^2)(u^2 + v^2 + 1) */
/* with k = v cy + cz: along a row (v fixed) a quadratic a u^2 + 2 B u + C >= 0 whose leading     */
/* a = R^2 - cy^2 - cz^2 < 0, so an interval; with B = cx k, C = k^2 - (|c|^2 - R^2)(v^2 + 1),  */
/* its discriminant D = B^2 - a C is quadratic in v (d2 v^2 + d1 v + d0) and its ends, in pixels */
/* from the centre's column, are middle -+ e sqrt(D) with e = fx / a and middle = m1 v + m0.     */
/* Rounding moves the ends by ~1e-12 px, far inside the slack.                                    */
static inline void ball_reach_of(double cx, double cy, double cz, double fx, double fy, double radius,
                                 ball_reach *b) {
    const double ux = cx / cz, uy = cy / cz, f = fx < fy ? fx : fy;
    /* a pixel's offset at depth z (at most cz + radius) is about z (1 + u^2 + v^2) / f metres */
    const double reach = radius + BALL_REACH_SLACK_PX * (cz + radius) * (1.0 + ux * ux + uy * uy) / f;
    const double r2 = reach * reach, c2m = cx * cx + cy * cy + cz * cz - r2, a = r2 - cy * cy - cz * cz;
    const double b1 = cx * cy, b0 = cx * cz, e = fx / a;
    b->uy = uy; b->inv_fy = 1.0 / fy;
    b->d2 = b1 * b1 - a * (cy * cy - c2m);
    b->d1 = 2.0 * (b1 * b0 - a * cy * cz);
    b->d0 = b0 * b0 - a * (cz * cz - c2m);
    b->m1 = -e * b1; b->m0 = -(e * b0 + fx * ux); b->e = e;
    b->whole = !(a < 0) || !(c2m > 0); /* the centre that near the camera: no bound */
}

/* The column offsets [*lo, *hi] (pixels from the centre's column, unrounded) of the row dv     */
/* pixels from the centre's whose rays pass within reach of it; 0 when none does.              */
static inline int ball_row_span(const ball_reach *b, i64 dv, double *lo, double *hi) {
    if (b->whole) { *lo = -INFINITY; *hi = INFINITY; return 1; }
    const double v = b->uy + (double)dv * b->inv_fy, D = (b->d2 * v + b->d1) * v + b->d0;
    if (!(D >= 0)) return 0;
    const double half = b->e * sqrt(D), middle = b->m1 * v + b->m0; /* half <= 0 */
    *lo = middle + half;
    *hi = middle - half;
    return 1;
}

/* The lattice offsets first..last (multiples of stride from lo_off) of [lo_off, hi_off] that   */
/* lie in the span [lo, hi]; 0 when none.                                                        */
static inline int span_lattice(double lo, double hi, i64 lo_off, i64 hi_off, i64 stride, i64 *first,
                               i64 *last) {
    if (!(lo <= hi) || lo > (double)hi_off || hi < (double)lo_off) return 0; /* also NaN */
    i64 a = lo_off, z = hi_off;
    if (lo > (double)lo_off) a = lo_off + (i64)ceil((lo - (double)lo_off) / (double)stride) * stride;
    if (hi < (double)hi_off) z = (i64)floor(hi);
    if (a > z) return 0;
    *first = a; *last = z;
    return 1;
}

/* The covariance a (a00 a01 a02 a11 a12 a22) of the moments acc (count, sums, second sums     */
/* about the centre), or -1 for fewer than min_count points.                                   */
static inline int ball_cov_of(const double *acc, i64 min_count, double *a) {
    double cnt = acc[0];
    if (cnt < (double)min_count - 0.5) return -1;
    double mx = acc[1] / cnt, my = acc[2] / cnt, mz = acc[3] / cnt;
    a[0] = acc[4]/cnt - mx*mx; a[1] = acc[5]/cnt - mx*my; a[2] = acc[6]/cnt - mx*mz;
    a[3] = acc[7]/cnt - my*my; a[4] = acc[8]/cnt - my*mz; a[5] = acc[9]/cnt - mz*mz;
    return 0;
}

/* The normal of the moments acc or -1. */
static inline int ball_normal_of(const double *acc, i64 min_count, double *nrm) {
    double a[6];
    if (ball_cov_of(acc, min_count, a) != 0) return -1;
    return smallest_eigenvector(a[0], a[1], a[2], a[3], a[4], a[5], nrm, NULL);
}

#define DEFINE_BALL_NORMAL(SUFFIX, T)                                                               \
static int ball_normal_##SUFFIX(const T *xyz, i64 h, i64 w, const int32_t *label, i64 p, double fx, \
                                double fy, double radius, i64 min_count, i64 max_half,              \
                                i64 sample_half, i64 own_label, double *nrm) {                      \
    const double r2 = radius * radius;                                                              \
    const double cx = (double)xyz[3*p], cy = (double)xyz[3*p+1], cz = (double)xyz[3*p+2];           \
    const int32_t lp = label[p];                                                                    \
    if (lp < 0 || !(cz > 0) || !isfinite(cx) || !isfinite(cy) || !isfinite(cz)) return -1;          \
    i64 ku, kv, stride;                                                                             \
    ball_window(cx, cy, cz, fx, fy, radius, max_half, sample_half, &ku, &kv, &stride);              \
    const i64 row = p / w, col = p % w;                                                             \
    ball_reach reach;                                                                               \
    ball_reach_of(cx, cy, cz, fx, fy, radius, &reach);                                              \
    double acc[10];                                                                                 \
    for (;;) {                                                                                      \
        for (int t = 0; t < 10; t++) acc[t] = 0.0;                                                  \
        /* the lattice rows and columns inside both the window and the image */                     \
        i64 ra = row - (kv / stride) * stride, ca = col - (ku / stride) * stride;                   \
        while (ra < 0) ra += stride;                                                                \
        while (ca < 0) ca += stride;                                                                \
        const i64 rb = row + kv < h ? row + kv : h - 1, cb = col + ku < w ? col + ku : w - 1;       \
        for (i64 rr = ra; rr <= rb; rr += stride) {                                                 \
            const int32_t *lrow = label + rr * w;                                                   \
            const T *prow = xyz + 3 * rr * w;                                                       \
            double lo, hi;                                                                          \
            i64 first, last;                                                                        \
            if (!ball_row_span(&reach, rr - row, &lo, &hi)                                          \
                || !span_lattice(lo, hi, ca - col, cb - col, stride, &first, &last)) continue;      \
            for (i64 cc = col + first; cc <= col + last; cc += stride) {                            \
                if (own_label ? lrow[cc] != lp : lrow[cc] < 0) continue;                            \
                const T *q = prow + 3 * cc;                                                         \
                double x = (double)q[0] - cx, y = (double)q[1] - cy, z = (double)q[2] - cz;         \
                double d2 = x * x + y * y + z * z;                                                  \
                if (!(d2 < r2)) continue; /* also drops NaN points */                               \
                acc[0] += 1.0; acc[1] += x; acc[2] += y; acc[3] += z;                               \
                acc[4] += x * x; acc[5] += x * y; acc[6] += x * z;                                  \
                acc[7] += y * y; acc[8] += y * z; acc[9] += z * z;                                  \
            }                                                                                       \
        }                                                                                           \
        if (acc[0] >= (double)min_count - 0.5 || stride == 1) break;                                \
        stride = 1;                                                                                 \
    }                                                                                               \
    return ball_normal_of(acc, min_count, nrm);                                                     \
}

DEFINE_BALL_NORMAL(f32, float)
DEFINE_BALL_NORMAL(f64, double)

/* Four centres at once (AVX2): the pixels p + j dq (j = 0..3) of one image row (dq 1: adjacent */
/* pixels; dq = centre_step: the first pixels of four adjacent blocks), when they have the same */
/* lattice stride and their windows lie inside the image (a lane skips the lattice points of    */
/* the four windows' union outside its own). The frame comes as double   */
/* planes X, Y, Z (exact copies of the points, NaN off the support). Each of the four double    */
/* lanes accumulates its own centre's ball over the same lattice offsets, in the scalar loop's  */
/* order, a point outside the ball or support adding +0.0 (masked x, y, z are +0.0, and so are  */
/* their products), so every lane's sums and normal are bit-identical to the one-centre        */
/* function's (tested). Writes nrm[3*j] and ok[j] for each lane and returns 0, or returns -1    */
/* when the group does not qualify (the caller then takes each pixel alone).                   */
#if OCC_AVX2
/* eig_newton of four scaled matrices at once (a[t][j]: entry t of lane j), each lane's        */
/* operations those of the one-matrix function and a lane frozen once it stops (converged, or  */
/* the derivative not negative), so each lane's eigenvalue is eig_newton's bit for bit. The    */
/* iteration's divisions wait on one another; four lanes share the wait (the eigenproblem was  */
/* a quarter of the normals' time where the windows are small).                               */
OCC_AVX2_TARGET static inline void eig_newton4(const double a[6][4], double *lambda) {
    const __m256d a00 = _mm256_loadu_pd(a[0]), a01 = _mm256_loadu_pd(a[1]), a02 = _mm256_loadu_pd(a[2]);
    const __m256d a11 = _mm256_loadu_pd(a[3]), a12 = _mm256_loadu_pd(a[4]), a22 = _mm256_loadu_pd(a[5]);
    const __m256d trace = _mm256_add_pd(_mm256_add_pd(a00, a11), a22);
    const __m256d q = _mm256_div_pd(trace, _mm256_set1_pd(3.0));
    const __m256d c2 = trace;
    __m256d c1 = _mm256_sub_pd(_mm256_mul_pd(a00, a11), _mm256_mul_pd(a01, a01));
    c1 = _mm256_add_pd(c1, _mm256_mul_pd(a00, a22));
    c1 = _mm256_sub_pd(c1, _mm256_mul_pd(a02, a02));
    c1 = _mm256_add_pd(c1, _mm256_mul_pd(a11, a22));
    c1 = _mm256_sub_pd(c1, _mm256_mul_pd(a12, a12));
    const __m256d t0 = _mm256_mul_pd(a00, _mm256_sub_pd(_mm256_mul_pd(a11, a22), _mm256_mul_pd(a12, a12)));
    const __m256d t1 = _mm256_mul_pd(a01, _mm256_sub_pd(_mm256_mul_pd(a01, a22), _mm256_mul_pd(a12, a02)));
    const __m256d t2 = _mm256_mul_pd(a02, _mm256_sub_pd(_mm256_mul_pd(a01, a12), _mm256_mul_pd(a11, a02)));
    const __m256d c0 = _mm256_add_pd(_mm256_sub_pd(t0, t1), t2);
    const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
    const __m256d tol = _mm256_mul_pd(_mm256_set1_pd(1e-13),
                                      _mm256_blendv_pd(one, trace, _mm256_cmp_pd(trace, zero, _CMP_GT_OQ)));
    const __m256d two = _mm256_set1_pd(2.0), three = _mm256_set1_pd(3.0);
    const __m256d sign = _mm256_set1_pd(-0.0);
    __m256d l = zero, lam = _mm256_set1_pd(-1.0), active = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
    for (int it = 0; it < 30; it++) {
        const __m256d f = _mm256_add_pd(_mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(_mm256_sub_pd(c2, l), l), c1), l), c0);
        const __m256d df = _mm256_sub_pd(_mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(two, c2), _mm256_mul_pd(three, l)), l), c1);
        active = _mm256_and_pd(active, _mm256_cmp_pd(df, zero, _CMP_LT_OQ));
        if (_mm256_movemask_pd(active) == 0) break;
        const __m256d step = _mm256_div_pd(f, df);
        l = _mm256_blendv_pd(l, _mm256_sub_pd(l, step), active);
        const __m256d done = _mm256_and_pd(active, _mm256_cmp_pd(_mm256_andnot_pd(sign, step), tol, _CMP_LE_OQ));
        lam = _mm256_blendv_pd(lam, l, done);
        active = _mm256_andnot_pd(done, active);
        if (_mm256_movemask_pd(active) == 0) break;
    }
    double Q[4];
    _mm256_storeu_pd(lambda, lam);
    _mm256_storeu_pd(Q, q);
    for (int j = 0; j < 4; j++)
        if (!(lambda[j] >= -1e-12) || lambda[j] > Q[j]) lambda[j] = -1.0;
}

/* The four lanes' values at q, q + dq, q + 2 dq, q + 3 dq: one load for adjacent pixels. */
/* Lanes two pixels apart (the first pixels of four adjacent 2 x 2 blocks): two loads of four  */
/* neighbours and a shuffle of the even ones, [a0 a4 a2 a6] -> [a0 a2 a4 a6]. With gathers     */
/* instead, the normals of near tabletop frames (whose blocks share) took 1.23-1.30 times as    */
/* long. The double planes have room for the second load past the last pixel.                  */
OCC_AVX2_TARGET static inline __m256d evens_pd(const double *a) {
    return _mm256_permute4x64_pd(_mm256_unpacklo_pd(_mm256_loadu_pd(a), _mm256_loadu_pd(a + 4)), 0xD8);
}
#define LANES_PD(A, q) (dq == 1 ? _mm256_loadu_pd((A) + (q))                                      \
                        : dq == 2 ? evens_pd((A) + (q)) : _mm256_i64gather_pd((A) + (q), lanes, 8))
#define LANES_EPI32(A, q) (dq == 1 ? _mm_loadu_si128((const __m128i *)((A) + (q)))                 \
                                   : _mm_i32gather_epi32((const int *)((A) + (q)), lanes32, 4))
#define GROUP4_MAX_COLS 160 /* lattice columns of a union window (max_half 64 at stride 1: 129) */
/* All-ones in the lanes j whose lo[j] <= offset <= hi[j], zero elsewhere. */
OCC_AVX2_TARGET static inline __m256d lane_window_mask(i64 offset, const i64 *lo, const i64 *hi) {
    return _mm256_castsi256_pd(_mm256_set_epi64x(
        -(i64)(offset >= lo[3] && offset <= hi[3]), -(i64)(offset >= lo[2] && offset <= hi[2]),
        -(i64)(offset >= lo[1] && offset <= hi[1]), -(i64)(offset >= lo[0] && offset <= hi[0])));
}
/* ball_row_span of four centres (lanes j: the pixels p + j dq of X, Y, Z) at once, for the     */
/* n_rows lattice rows lo_r, lo_r + stride, ...: per row, the lattice columns first..last       */
/* (indexes from the window's first column lo_c, n_cols in all) where a ray passes within reach */
/* of some lane's centre; last < first when none does. first and last have room for n_rows      */
/* rounded up to 4: four rows at a time, the lanes' minima and maxima taken for four rows       */
/* together.                                                                                     */
OCC_AVX2_TARGET static void ball_spans4(const double *X, const double *Y, const double *Z, i64 p, i64 dq,
                                        double fx, double fy, double radius, i64 lo_r, i64 stride,
                                        i64 n_rows, i64 lo_c, i64 n_cols, int32_t *first, int32_t *last) {
    ball_reach R[4];
    for (int j = 0; j < 4; j++) ball_reach_of(X[p + j * dq], Y[p + j * dq], Z[p + j * dq], fx, fy, radius, &R[j]);
#define REACH4(f) _mm256_set_pd(R[3].f, R[2].f, R[1].f, R[0].f)
    const __m256d uy = REACH4(uy), d2 = REACH4(d2), d1 = REACH4(d1), d0 = REACH4(d0);
    const __m256d m1 = REACH4(m1), m0 = REACH4(m0), e = REACH4(e);
#undef REACH4
    const __m256d whole = _mm256_castsi256_pd(_mm256_set_epi64x(-(i64)R[3].whole, -(i64)R[2].whole,
                                                                -(i64)R[1].whole, -(i64)R[0].whole));
    const __m256d zero = _mm256_setzero_pd(), inf = _mm256_set1_pd(INFINITY), ninf = _mm256_set1_pd(-INFINITY);
    const double inv_fy = 1.0 / fy;
    const __m256d vlo_c = _mm256_set1_pd((double)lo_c), vinv_s = _mm256_set1_pd(1.0 / (double)stride);
    const __m256d top_first = _mm256_set1_pd((double)n_cols), top_last = _mm256_set1_pd((double)(n_cols - 1));
    const __m256d minus_one = _mm256_set1_pd(-1.0);
    for (i64 i = 0; i < n_rows; i += 4) {
        __m256d lo[4], hi[4];
        for (int t = 0; t < 4; t++) {
            const __m256d v = _mm256_add_pd(uy, _mm256_set1_pd((double)(lo_r + (i + t) * stride) * inv_fy));
            const __m256d D = _mm256_add_pd(_mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(d2, v), d1), v), d0);
            const __m256d valid = _mm256_cmp_pd(D, zero, _CMP_GE_OQ);
            const __m256d half = _mm256_mul_pd(e, _mm256_sqrt_pd(_mm256_max_pd(D, zero))); /* <= 0 */
            const __m256d middle = _mm256_add_pd(_mm256_mul_pd(m1, v), m0);
            lo[t] = _mm256_blendv_pd(_mm256_blendv_pd(inf, _mm256_add_pd(middle, half), valid), ninf, whole);
            hi[t] = _mm256_blendv_pd(_mm256_blendv_pd(ninf, _mm256_sub_pd(middle, half), valid), inf, whole);
        }
        /* per row the minimum of lo over the lanes, of four rows at once: [r0 r1 r2 r3] */
        const __m256d l01 = _mm256_min_pd(_mm256_unpacklo_pd(lo[0], lo[1]), _mm256_unpackhi_pd(lo[0], lo[1]));
        const __m256d l23 = _mm256_min_pd(_mm256_unpacklo_pd(lo[2], lo[3]), _mm256_unpackhi_pd(lo[2], lo[3]));
        const __m256d L = _mm256_min_pd(_mm256_permute2f128_pd(l01, l23, 0x20), _mm256_permute2f128_pd(l01, l23, 0x31));
        const __m256d h01 = _mm256_max_pd(_mm256_unpacklo_pd(hi[0], hi[1]), _mm256_unpackhi_pd(hi[0], hi[1]));
        const __m256d h23 = _mm256_max_pd(_mm256_unpacklo_pd(hi[2], hi[3]), _mm256_unpackhi_pd(hi[2], hi[3]));
        const __m256d H = _mm256_max_pd(_mm256_permute2f128_pd(h01, h23, 0x20), _mm256_permute2f128_pd(h01, h23, 0x31));
        /* lattice indexes: first = ceil of (L - lo_c) / stride within [0, n_cols], last = floor */
        /* of (H - lo_c) / stride within [-1, n_cols - 1] */
        const __m256d fl = _mm256_min_pd(_mm256_max_pd(_mm256_mul_pd(_mm256_sub_pd(L, vlo_c), vinv_s), zero), top_first);
        const __m256d fh = _mm256_min_pd(_mm256_max_pd(_mm256_mul_pd(_mm256_sub_pd(H, vlo_c), vinv_s), minus_one), top_last);
        _mm_storeu_si128((__m128i *)(first + i), _mm256_cvtpd_epi32(_mm256_round_pd(fl, _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC)));
        _mm_storeu_si128((__m128i *)(last + i), _mm256_cvtpd_epi32(_mm256_round_pd(fh, _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC)));
    }
}

/* The four lanes' sums over the lattice rows (ball_group4): lane j reads pixel q + j dq. A     */
/* function of its own so that the common cases, adjacent pixels (dq 1) or blocks (dq 2) with  */
/* one window for all four lanes and no segment test, compile without the tests of the others  */
/* in the loop (DQ, UNIFORM, OWN constants; DQ 0: dq at run time). The count is summed as an   */
/* integer: the same number as the scalar loop's sum of ones, which is exact below 2^53.      */
OCC_AVX2_TARGET static inline __attribute__((always_inline)) void ball_lattice4(
        const double *X, const double *Y, const double *Z, const int32_t *label, i64 w, i64 p,
        i64 row, i64 ra, i64 ca, i64 stride, i64 n_rows, const int32_t *first_col,
        const int32_t *last_col, const i64 *lo_r, const i64 *hi_r, const __m256d *col_in,
        double radius, const int DQ, i64 dq_rt, const int UNIFORM, const int OWN, double acc[10][4]) {
    const i64 dq = DQ ? DQ : dq_rt;
    const __m256i lanes = _mm256_set_epi64x(3 * dq, 2 * dq, dq, 0);
    const __m128i lanes32 = _mm_set_epi32((int)(3 * dq), (int)(2 * dq), (int)dq, 0);
    const __m256d cx = LANES_PD(X, p), cy = LANES_PD(Y, p), cz = LANES_PD(Z, p);
    const __m256d r2 = _mm256_set1_pd(radius * radius);
    const __m128i lp = LANES_EPI32(label, p);
    __m256i a0 = _mm256_setzero_si256();
    __m256d a1 = _mm256_setzero_pd(), a2 = a1, a3 = a1, a4 = a1, a5 = a1, a6 = a1, a7 = a1, a8 = a1, a9 = a1;
    for (i64 i = 0, rr = ra; i < n_rows; i++, rr += stride) {
        if (last_col[i] < first_col[i]) continue;
        const __m256d row_in = UNIFORM ? _mm256_setzero_pd() : lane_window_mask(rr - row, lo_r, hi_r);
        i64 t = first_col[i];
        for (i64 q = rr * w + ca + t * stride, qe = rr * w + ca + last_col[i] * stride; q <= qe;
             q += stride, t++) {
            const __m256d x = _mm256_sub_pd(LANES_PD(X, q), cx);
            const __m256d y = _mm256_sub_pd(LANES_PD(Y, q), cy);
            const __m256d z = _mm256_sub_pd(LANES_PD(Z, q), cz);
            const __m256d d2 = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)),
                                             _mm256_mul_pd(z, z));
            __m256d m = _mm256_cmp_pd(d2, r2, _CMP_LT_OQ); /* false for NaN: off the support */
            if (!UNIFORM) m = _mm256_and_pd(m, _mm256_and_pd(row_in, col_in[t]));
            if (OWN) {
                const __m128i l = LANES_EPI32(label, q);
                m = _mm256_and_pd(m, _mm256_castsi256_pd(_mm256_cvtepi32_epi64(_mm_cmpeq_epi32(l, lp))));
            }
            const __m256d mx = _mm256_and_pd(m, x), my = _mm256_and_pd(m, y), mz = _mm256_and_pd(m, z);
            a0 = _mm256_sub_epi64(a0, _mm256_castpd_si256(m)); /* all-ones lanes are -1 */
            a1 = _mm256_add_pd(a1, mx);
            a2 = _mm256_add_pd(a2, my);
            a3 = _mm256_add_pd(a3, mz);
            a4 = _mm256_add_pd(a4, _mm256_mul_pd(mx, mx));
            a5 = _mm256_add_pd(a5, _mm256_mul_pd(mx, my));
            a6 = _mm256_add_pd(a6, _mm256_mul_pd(mx, mz));
            a7 = _mm256_add_pd(a7, _mm256_mul_pd(my, my));
            a8 = _mm256_add_pd(a8, _mm256_mul_pd(my, mz));
            a9 = _mm256_add_pd(a9, _mm256_mul_pd(mz, mz));
        }
    }
    int64_t count[4];
    _mm256_storeu_si256((__m256i *)count, a0);
    for (int j = 0; j < 4; j++) acc[0][j] = (double)count[j];
    _mm256_storeu_pd(acc[1], a1); _mm256_storeu_pd(acc[2], a2); _mm256_storeu_pd(acc[3], a3);
    _mm256_storeu_pd(acc[4], a4); _mm256_storeu_pd(acc[5], a5); _mm256_storeu_pd(acc[6], a6);
    _mm256_storeu_pd(acc[7], a7); _mm256_storeu_pd(acc[8], a8); _mm256_storeu_pd(acc[9], a9);
}

#define DEFINE_BALL_GROUP4(SUFFIX, T)                                                               \
OCC_AVX2_TARGET                                                                                     \
static int ball_group4_##SUFFIX(const T *xyz, const double *X, const double *Y, const double *Z,    \
                                i64 h, i64 w, const int32_t *label, i64 p, double fx, double fy,    \
                                double radius, i64 min_count, i64 max_half, i64 sample_half,        \
                                i64 own_label, i64 dq, double *nrm, int *ok) {                      \
    const i64 row = p / w, col = p % w;                                                             \
    if (col + 3 * dq >= w) return -1;                                                               \
    /* each lane's lattice offsets from its centre: rows lo_r..hi_r, columns lo_c..hi_c, all    */ \
    /* multiples of the one stride; the loop runs over their union (usually all the same) and   */ \
    /* masks each lane to its own window                                                        */ \
    i64 stride = 0, lo_r[4], hi_r[4], lo_c[4], hi_c[4];                                             \
    int uniform = 1;                                                                                \
    for (int j = 0; j < 4; j++) {                                                                   \
        const i64 q = p + j * dq;                                                                   \
        const double cx = X[q], cy = Y[q], cz = Z[q];                                               \
        if (!(cz > 0) || !isfinite(cx) || !isfinite(cy) || !isfinite(cz)) return -1;                \
        i64 u, v, s;                                                                                \
        ball_window(cx, cy, cz, fx, fy, radius, max_half, sample_half, &u, &v, &s);                 \
        if (j == 0) stride = s;                                                                     \
        else if (s != stride) return -1;                                                            \
        lo_r[j] = -(v / s) * s; hi_r[j] = v; lo_c[j] = -(u / s) * s; hi_c[j] = u;                   \
        if (j > 0 && (u != hi_c[0] || v != hi_r[0])) uniform = 0;                                   \
    }                                                                                               \
    i64 LR = lo_r[0], HR = hi_r[0], LC = lo_c[0], HC = hi_c[0];                                     \
    for (int j = 1; j < 4; j++) {                                                                   \
        if (lo_r[j] < LR) LR = lo_r[j];                                                             \
        if (hi_r[j] > HR) HR = hi_r[j];                                                             \
        if (lo_c[j] < LC) LC = lo_c[j];                                                             \
        if (hi_c[j] > HC) HC = hi_c[j];                                                             \
    }                                                                                               \
    const i64 ra = row + LR, ca = col + LC;                                                         \
    if (ra < 0 || ca < 0 || row + HR > h - 1 || col + 3 * dq + HC > w - 1) return -1;              \
    const i64 n_cols = (HC - LC) / stride + 1;                                                      \
    if (n_cols > GROUP4_MAX_COLS) return -1;                                                        \
    __m256d col_in[GROUP4_MAX_COLS];                                                                \
    if (!uniform)                                                                                   \
        for (i64 t = 0; t < n_cols; t++) col_in[t] = lane_window_mask(LC + t * stride, lo_c, hi_c); \
    const i64 n_rows = (HR - LR) / stride + 1;                                                      \
    if (n_rows > GROUP4_MAX_COLS) return -1;                                                        \
    int32_t first_col[GROUP4_MAX_COLS + 4], last_col[GROUP4_MAX_COLS + 4];                          \
    ball_spans4(X, Y, Z, p, dq, fx, fy, radius, LR, stride, n_rows, LC, n_cols, first_col, last_col); \
    double acc[10][4];                                                                              \
    if (uniform && !own_label && dq == 1)                                                           \
        ball_lattice4(X, Y, Z, label, w, p, row, ra, ca, stride, n_rows, first_col, last_col, lo_r, \
                      hi_r, col_in, radius, 1, dq, 1, 0, acc);                                      \
    else if (uniform && !own_label && dq == 2)                                                      \
        ball_lattice4(X, Y, Z, label, w, p, row, ra, ca, stride, n_rows, first_col, last_col, lo_r, \
                      hi_r, col_in, radius, 2, dq, 1, 0, acc);                                      \
    else                                                                                            \
        ball_lattice4(X, Y, Z, label, w, p, row, ra, ca, stride, n_rows, first_col, last_col, lo_r, \
                      hi_r, col_in, radius, 0, dq, uniform, own_label != 0, acc);                   \
    /* each lane's covariance, scaled (as smallest_eigenvector does), its eigenvalue in the     */ \
    /* four lanes, its vector alone; a lane too sparse at this stride is rescanned at stride 1  */ \
    double cov[6][4], lambda[4];                                                                    \
    int todo[4], any = 0;                                                                           \
    for (int j = 0; j < 4; j++) {                                                                   \
        double lane[10], a[6] = {1.0, 0.0, 0.0, 1.0, 0.0, 1.0};                                     \
        for (int t = 0; t < 10; t++) lane[t] = acc[t][j];                                           \
        todo[j] = 0;                                                                                \
        if (lane[0] < (double)min_count - 0.5 && stride > 1)                                        \
            ok[j] = ball_normal_##SUFFIX(xyz, h, w, label, p + j * dq, fx, fy, radius, min_count,   \
                                         max_half, sample_half, own_label, nrm + 3 * j);            \
        else if (ball_cov_of(lane, min_count, a) != 0 || eig_scale(a) != 0)                         \
            ok[j] = -1;                                                                             \
        else                                                                                        \
            todo[j] = any = 1;                                                                      \
        for (int t = 0; t < 6; t++) cov[t][j] = todo[j] ? a[t] : (t == 0 || t == 3 || t == 5);     \
    }                                                                                               \
    if (any) eig_newton4((const double (*)[4])cov, lambda);                                         \
    for (int j = 0; j < 4; j++)                                                                     \
        if (todo[j]) {                                                                              \
            const double a[6] = {cov[0][j], cov[1][j], cov[2][j], cov[3][j], cov[4][j], cov[5][j]}; \
            ok[j] = eig_vector(a, lambda[j], nrm + 3 * j, NULL);                                    \
        }                                                                                           \
    return 0;                                                                                       \
}
DEFINE_BALL_GROUP4(f32, float)
DEFINE_BALL_GROUP4(f64, double)
#endif

/* Whether the grid-radius normals may take the four-centre kernel (on by default; tests turn
 * it off to compare it with the one-centre loop). */
static int ball_vectors_on = 1;
int occ_set_ball_vectors(int on) { int was = ball_vectors_on; ball_vectors_on = on != 0; return was; }

#if OCC_AVX2
#define BALL_GROUP4(SUFFIX, ...) ball_group4_##SUFFIX(__VA_ARGS__)
#else
#define BALL_GROUP4(SUFFIX, ...) (-1)
#endif

/* centre_step > 1: the pixels of each centre_step x centre_step block of the image that belong */
/* to one segment (segment, or one segment for all when NULL) share the normal of the block's   */
/* first pixel, computed once, where that pixel's ball centre is near: where the block's far    */
/* corner, (centre_step - 1) pixels along both axes, lies at most share_within_m from the      */
/* first pixel at its depth (share_within_m < 0: at any depth). A pixel whose block pixel is    */
/* not usable or too far gets its own normal. centre_step 1: every pixel its own. Pixels with   */
/* their own normal go four at a time where the CPU allows.                                    */
#define DEFINE_BALL_NORMALS_AT(SUFFIX, T)                                                           \
static inline i64 block_source_##SUFFIX(const T *xyz, i64 w, const int32_t *label,                  \
                                        const int32_t *segment, i64 p, i64 row, i64 col, i64 step,   \
                                        int shift, double span_per_z, double share_within_m) {       \
    /* (row, col) of p; shift: log2 step for a power of two (the default 2), else -1 */             \
    const i64 q = shift >= 0 ? ((row >> shift) << shift) * w + ((col >> shift) << shift)          \
                             : (row - row % step) * w + (col - col % step);                         \
    if (label[q] < 0 || (segment != NULL && segment[q] != segment[p])) return -1;                   \
    if (share_within_m >= 0 && !(span_per_z * (double)xyz[3*q+2] <= share_within_m)) return -1;          \
    return q;                                                                                       \
}                                                                                                   \
int occ_ball_normals_at_##SUFFIX(const T *xyz, i64 h, i64 w, const int32_t *label,                  \
                                 const int32_t *segment, const i64 *index, i64 k, double fx,        \
                                 double fy, double radius, i64 min_count, i64 max_half,             \
                                 i64 sample_half, i64 own_label, i64 centre_step,                   \
                                 double share_within_m, const double *viewpoint, double *out) {        \
    const i64 step = centre_step > 1 ? centre_step : 1;                                             \
    const i64 lh = (h + step - 1) / step, lw = (w + step - 1) / step;                               \
    int shift = -1; /* divisions by the step as shifts where it is a power of two */                \
    for (int t = 0; t < 62; t++) if (((i64)1 << t) == step) shift = t;                              \
    /* metres between a block's first pixel and its far corner, per metre of depth */               \
    const double span_per_z = (double)(step - 1) * sqrt(1.0 / (fx * fx) + 1.0 / (fy * fy));         \
    double *cache = NULL;                                                                           \
    uint8_t *state = NULL; /* per block: 0 not computed, 1 normal cached, 2 no normal there */      \
    if (step > 1) {                                                                                 \
        cache = (double *)malloc(sizeof(double) * 3 * lh * lw);                                     \
        state = (uint8_t *)calloc((size_t)(lh * lw), 1);                                            \
        if (!cache || !state) { free(cache); free(state); return -1; }                              \
    }                                                                                               \
    double *X = NULL, *Y = NULL, *Z = NULL; /* double planes for the four-centre kernel */        \
    int group4 = 0;                                                                                 \
    if (OCC_AVX2 && ball_vectors_on && k >= 4 && __builtin_cpu_supports("avx2")) {                  \
        X = (double *)malloc(sizeof(double) * (3 * h * w + 8)); /* + 8: evens_pd's last load */     \
        if (X) {                                                                                    \
            Y = X + h * w; Z = Y + h * w; group4 = 1;                                               \
            /* only the rows a window of the wanted pixels can reach are read */                    \
            i64 q0 = index[0], q1 = index[0]; /* the rows of the first and last pixel */           \
            for (i64 i = 1; i < k; i++) {                                                           \
                if (index[i] < q0) q0 = index[i];                                                   \
                if (index[i] > q1) q1 = index[i];                                                   \
            }                                                                                       \
            i64 r0 = q0 / w, r1 = q1 / w;                                                           \
            r0 = r0 - max_half < 0 ? 0 : r0 - max_half;                                             \
            r1 = r1 + max_half > h - 1 ? h - 1 : r1 + max_half;                                     \
            for (i64 q = r0 * w; q < (r1 + 1) * w; q++) {                                           \
                const int off = label[q] < 0;                                                       \
                X[q] = off ? NAN : (double)xyz[3*q]; Y[q] = off ? NAN : (double)xyz[3*q+1];         \
                Z[q] = off ? NAN : (double)xyz[3*q+2];                                              \
            }                                                                                       \
        }                                                                                           \
    }                                                                                               \
    for (i64 i = 0; i < k; i++) {                                                                   \
        const i64 p = index[i], row = p / w, col = p - row * w;                                     \
        double nrm[12];                                                                             \
        int ok[4] = {-1, -1, -1, -1}, lanes = 1;                                                    \
        const i64 src = step > 1 ? block_source_##SUFFIX(xyz, w, label, segment, p, row, col, step, shift, span_per_z, share_within_m) : -1; \
        if (src < 0 && group4 && i + 3 < k && index[i+1] == p + 1 && index[i+2] == p + 2           \
            && index[i+3] == p + 3 && col + 3 < w                                                   \
            && (step == 1 || (block_source_##SUFFIX(xyz, w, label, segment, p + 1, row, col + 1, step, shift, span_per_z, share_within_m) < 0 \
                              && block_source_##SUFFIX(xyz, w, label, segment, p + 2, row, col + 2, step, shift, span_per_z, share_within_m) < 0 \
                              && block_source_##SUFFIX(xyz, w, label, segment, p + 3, row, col + 3, step, shift, span_per_z, share_within_m) < 0)) \
            && BALL_GROUP4(SUFFIX, xyz, X, Y, Z, h, w, label, p, fx, fy, radius, min_count,         \
                           max_half, sample_half, own_label, 1, nrm, ok) == 0) {                    \
            lanes = 4;                                                                              \
        } else if (src >= 0) {                                                                      \
            const i64 b = shift >= 0 ? (row >> shift) * lw + (col >> shift) : (row / step) * lw + col / step; \
            /* this block and the next three of its row, when their normals come from their     */  \
            /* first pixels for this row's pixels too: computed together, cached for later      */  \
            if (state[b] == 0 && group4 && col + 3 * step < w                                      \
                && state[b+1] == 0 && state[b+2] == 0 && state[b+3] == 0                            \
                && block_source_##SUFFIX(xyz, w, label, segment, p + step, row, col + step, step, shift, span_per_z, share_within_m) == src + step \
                && block_source_##SUFFIX(xyz, w, label, segment, p + 2 * step, row, col + 2 * step, step, shift, span_per_z, share_within_m) == src + 2 * step \
                && block_source_##SUFFIX(xyz, w, label, segment, p + 3 * step, row, col + 3 * step, step, shift, span_per_z, share_within_m) == src + 3 * step) { \
                double bn[12];                                                                      \
                int bok[4];                                                                         \
                if (BALL_GROUP4(SUFFIX, xyz, X, Y, Z, h, w, label, src, fx, fy, radius, min_count,  \
                                max_half, sample_half, own_label, step, bn, bok) == 0)              \
                    for (int j = 0; j < 4; j++) {                                                   \
                        memcpy(cache + 3 * (b + j), bn + 3 * j, 3 * sizeof(double));                \
                        state[b+j] = bok[j] == 0 ? 1 : 2;                                           \
                    }                                                                               \
            }                                                                                       \
            if (state[b] == 0) {                                                                    \
                int got = ball_normal_##SUFFIX(xyz, h, w, label, src, fx, fy, radius, min_count,    \
                                               max_half, sample_half, own_label, cache + 3 * b);    \
                state[b] = got == 0 ? 1 : 2;                                                        \
            }                                                                                       \
            if (state[b] == 1) { nrm[0] = cache[3*b]; nrm[1] = cache[3*b+1]; nrm[2] = cache[3*b+2]; ok[0] = 0; }\
        }                                                                                           \
        if (lanes == 1 && ok[0] != 0)                                                               \
            ok[0] = ball_normal_##SUFFIX(xyz, h, w, label, p, fx, fy, radius, min_count, max_half,  \
                                         sample_half, own_label, nrm);                              \
        for (int j = 0; j < lanes; j++) {                                                           \
            const i64 o = i + j, pj = p + j;                                                        \
            double *n = nrm + 3 * j;                                                                \
            out[3*o] = out[3*o+1] = out[3*o+2] = NAN;                                               \
            if (ok[j] != 0) continue;                                                               \
            double vx = viewpoint[0] - (double)xyz[3*pj], vy = viewpoint[1] - (double)xyz[3*pj+1];  \
            double vz = viewpoint[2] - (double)xyz[3*pj+2];                                         \
            if (vx * n[0] + vy * n[1] + vz * n[2] < 0) { n[0] = -n[0]; n[1] = -n[1]; n[2] = -n[2]; }\
            out[3*o] = n[0]; out[3*o+1] = n[1]; out[3*o+2] = n[2];                                  \
        }                                                                                           \
        i += lanes - 1;                                                                             \
    }                                                                                               \
    free(cache); free(state); free(X);                                                              \
    return 0;                                                                                       \
}

/* Range crop: out[i] = 1 when the point is finite and zmin <= z <= zmax (PCL's PassThrough,  */
/* both limits inclusive). Returns the number kept; *n_finite (unless NULL) = the number of    */
/* finite points (the crop's warning and the batch's frame rows need it: no second pass).     */
/* The loop tests without branches (finite: |v| < inf, false for NaN), so that it vectorises, */
/* with AVX2 where the CPU has it.                                                             */
#define DEFINE_RANGE_MASK_LOOP(NAME, ATTR, T)                                                      \
ATTR static i64 NAME(const T *xyz, i64 n, double zmin, double zmax, uint8_t *out, i64 *n_finite) { \
    i64 kept = 0, finite = 0;                                                                       \
    for (i64 i = 0; i < n; i++) {                                                                   \
        double x = (double)xyz[3*i], y = (double)xyz[3*i+1], z = (double)xyz[3*i+2];                \
        int fin = (fabs(x) < INFINITY) & (fabs(y) < INFINITY) & (fabs(z) < INFINITY);              \
        int in = fin & (z >= zmin) & (z <= zmax);                                                   \
        out[i] = (uint8_t)in; kept += in; finite += fin;                                            \
    }                                                                                               \
    *n_finite = finite;                                                                             \
    return kept;                                                                                    \
}
DEFINE_RANGE_MASK_LOOP(range_mask_f32, , float)
DEFINE_RANGE_MASK_LOOP(range_mask_f64, , double)
#if OCC_AVX2
DEFINE_RANGE_MASK_LOOP(range_mask_f32_avx2, OCC_AVX2_TARGET, float)
DEFINE_RANGE_MASK_LOOP(range_mask_f64_avx2, OCC_AVX2_TARGET, double)
#define RANGE_MASK_AVX2(SUFFIX) range_mask_##SUFFIX##_avx2
#else
#define RANGE_MASK_AVX2(SUFFIX) range_mask_##SUFFIX
#endif
#define DEFINE_RANGE_MASK(SUFFIX, T)                                                               \
i64 occ_range_mask_##SUFFIX(const T *xyz, i64 n, double zmin, double zmax, uint8_t *out, i64 *n_finite) { \
    i64 (*loop)(const T *, i64, double, double, uint8_t *, i64 *) = range_mask_##SUFFIX;          \
    if (OCC_AVX2 && __builtin_cpu_supports("avx2")) loop = RANGE_MASK_AVX2(SUFFIX);                 \
    i64 finite = 0;                                                                                 \
    const i64 kept = loop(xyz, n, zmin, zmax, out, &finite);                                        \
    if (n_finite) *n_finite = finite;                                                               \
    return kept;                                                                                    \
}

/* Distance of each point from the sensor, in double: ((x-sx)^2 + (y-sy)^2) + (z-sz)^2 under  */
/* the root, the order numpy's column-at-a-time version sums in (NaN where a coordinate is).  */
/* The loop vectorises only with AVX2 (0.95 -> 0.39 ms for a VGA frame of float32 points);    */
/* the root is correctly rounded in every lane, so both copies give the same numbers.         */
#define DEFINE_SENSOR_DISTANCE_LOOP(NAME, ATTR, T)                                                 \
ATTR static void NAME(const T *xyz, i64 n, double sx, double sy, double sz, double *out) {         \
    for (i64 i = 0; i < n; i++) {                                                                   \
        double dx = (double)xyz[3*i] - sx, dy = (double)xyz[3*i+1] - sy, dz = (double)xyz[3*i+2] - sz; \
        double total = dx * dx;                                                                     \
        total += dy * dy;                                                                           \
        total += dz * dz;                                                                           \
        out[i] = sqrt(total);                                                                       \
    }                                                                                               \
}
DEFINE_SENSOR_DISTANCE_LOOP(sensor_distance_f32, , float)
DEFINE_SENSOR_DISTANCE_LOOP(sensor_distance_f64, , double)
#if OCC_AVX2
DEFINE_SENSOR_DISTANCE_LOOP(sensor_distance_f32_avx2, OCC_AVX2_TARGET, float)
DEFINE_SENSOR_DISTANCE_LOOP(sensor_distance_f64_avx2, OCC_AVX2_TARGET, double)
#define SENSOR_DISTANCE_AVX2(SUFFIX, ...)                                                          \
    if (__builtin_cpu_supports("avx2")) { sensor_distance_##SUFFIX##_avx2(__VA_ARGS__); return; }
#else
#define SENSOR_DISTANCE_AVX2(SUFFIX, ...)
#endif
#define DEFINE_SENSOR_DISTANCE(SUFFIX, T)                                                          \
void occ_sensor_distance_##SUFFIX(const T *xyz, i64 n, double sx, double sy, double sz, double *out) { \
    SENSOR_DISTANCE_AVX2(SUFFIX, xyz, n, sx, sy, sz, out)                                           \
    sensor_distance_##SUFFIX(xyz, n, sx, sy, sz, out);                                              \
}

/* How many points of a (n, 3) have a point of b (m, 3, sorted by x) nearer than r: the       */
/* question a k-d tree query with distance_upper_bound = r answers (scipy's cKDTree: squared */
/* distance below r*r, summed x, y, z, and its root below r), by a sweep over b's points in   */
/* x within r of each point of a (a binary search, then a scan that stops at the first hit). */
/* For the few hundred points of two views of one object this is several times a tree's     */
/* build plus query. With a box (lo, hi: 3 doubles each) only the points of a inside it       */
/* (inclusive) are queried: what a caller that first cuts a to the box would count. Returns  */
/* -1 when b is not sorted by x.                                                              */
static inline int near_pair(double ax, double ay, double az, const double *q, double r, double r2) {
    double dx = ax - q[0], dy = ay - q[1], dz = az - q[2];
    double d2 = dx * dx;
    d2 += dy * dy;
    d2 += dz * dz;
    return d2 < r2 && sqrt(d2) < r;
}

i64 occ_count_near(const double *a, i64 n, const double *b, i64 m, double r, const double *box_lo,
                   const double *box_hi) {
    const double r2 = r * r, reach = r * (1.0 + 1e-9);
    for (i64 j = 1; j < m; j++)
        if (b[3*j] < b[3*j - 3]) return -1;                 /* b must be sorted by x */
    i64 near = 0;
    for (i64 i = 0; i < n; i++) {
        const double ax = a[3*i], ay = a[3*i+1], az = a[3*i+2];
        /* outside the box (inclusive, when given): not queried, so not counted */
        if (box_lo && !(ax >= box_lo[0] && ay >= box_lo[1] && az >= box_lo[2] &&
                        ax <= box_hi[0] && ay <= box_hi[1] && az <= box_hi[2]))
            continue;
        i64 lo = 0, hi = m;                                  /* first j with b_x >= ax */
        while (lo < hi) {
            i64 mid = lo + (hi - lo) / 2;
            if (b[3*mid] < ax) lo = mid + 1; else hi = mid;
        }
        /* the points within reach of ax in x, nearest in x first, outward both ways (the same
           points as a scan from ax - reach to ax + reach: whether one is near does not depend on
           the order, and the near one of two overlapping views is usually at about the same x) */
        i64 left = lo - 1, right = lo;
        int hit = 0, open = 1;
        while (!hit && open) {
            open = 0;
            if (right < m && b[3*right] <= ax + reach) { hit = near_pair(ax, ay, az, b + 3*right, r, r2); right++; open = 1; }
            if (!hit && left >= 0 && b[3*left] >= ax - reach) { hit = near_pair(ax, ay, az, b + 3*left, r, r2); left--; open = 1; }
        }
        near += hit;
    }
    return near;
}

/* The tracker's other k-d tree questions, answered by the same sweep over points sorted by   */
/* x, with scipy's cKDTree arithmetic (p = 2: squared differences summed in coordinate order, */
/* from 0.0; tests/track/test_near_kernels.py compares both with cKDTree):                   */
/*  - occ_nearest_sq: per point of a (n, dims), the smallest squared distance to a point of  */
/*    b (m, dims, sorted by x), +inf when m = 0 (cKDTree.query's distance is its root). Each  */
/*    side of the sweep stops where the x difference alone squares beyond the best so far:   */
/*    differences of sorted values grow (rounding is monotone), so no farther point is nearer.*/
/*  - occ_near_flags: per point of a (n, 3), whether a point of b (m, 3, sorted by x) lies at */
/*    a squared distance of at most r * r (cKDTree.query_ball_point's test, inclusive).      */
/* Both return -1 when b is not sorted by x, else 0.                                         */
static inline double squared_gap(const double *a, const double *q, int dims) {
    double d2 = 0.0;
    for (int k = 0; k < dims; k++) {
        const double d = q[k] - a[k];
        d2 += d * d;
    }
    return d2;
}

static i64 first_at_or_after(const double *b, i64 m, int dims, double x) {
    i64 lo = 0, hi = m;
    while (lo < hi) {
        const i64 mid = lo + (hi - lo) / 2;
        if (b[dims * mid] < x) lo = mid + 1; else hi = mid;
    }
    return lo;
}

int occ_nearest_sq(const double *a, i64 n, const double *b, i64 m, i64 dims, double *out) {
    const int k = (int)dims;
    for (i64 j = 1; j < m; j++)
        if (b[k * j] < b[k * j - k]) return -1;
    for (i64 i = 0; i < n; i++) {
        const double *p = a + k * i, ax = p[0];
        double best = INFINITY;
        const i64 start = first_at_or_after(b, m, k, ax);
        for (i64 j = start; j < m; j++) {
            const double dx = b[k * j] - ax;
            if (dx * dx > best) break;
            const double d2 = squared_gap(p, b + k * j, k);
            if (d2 < best) best = d2;
        }
        for (i64 j = start - 1; j >= 0; j--) {
            const double dx = b[k * j] - ax;
            if (dx * dx > best) break;
            const double d2 = squared_gap(p, b + k * j, k);
            if (d2 < best) best = d2;
        }
        out[i] = best;
    }
    return 0;
}

int occ_near_flags(const double *a, i64 n, const double *b, i64 m, double r, uint8_t *out) {
    const double r2 = r * r, reach = r * (1.0 + 1e-9);
    for (i64 j = 1; j < m; j++)
        if (b[3 * j] < b[3 * j - 3]) return -1;
    for (i64 i = 0; i < n; i++) {
        const double *p = a + 3 * i, ax = p[0];
        const i64 start = first_at_or_after(b, m, 3, ax);
        int hit = 0;
        /* beyond reach in x no point is within r, whatever the rounding of its squared distance */
        for (i64 j = start; !hit && j < m && b[3 * j] <= ax + reach; j++) hit = squared_gap(p, b + 3 * j, 3) <= r2;
        for (i64 j = start - 1; !hit && j >= 0 && b[3 * j] >= ax - reach; j--) hit = squared_gap(p, b + 3 * j, 3) <= r2;
        out[i] = (uint8_t)hit;
    }
    return 0;
}

/* ---------------------------------------------------------------------------------------- */
/* The tracker's view of a frame (track/observe.py): segment outlines and the occluders in the */
/* gaps between two segments, read in the segments' bounding boxes on the (h, w) label image  */
/* (int32, -1 = none), depth image (double, NaN = no return) and floor mask (uint8).          */
/* ---------------------------------------------------------------------------------------- */
/* Outline pixel pairs of each label ids[j] in its box (r0, r1, c0, c1, inclusive): an own    */
/* pixel and a 4-neighbour that is not (beyond the border counts as not). total[j] = their    */
/* number, free[j] = those whose neighbour is inside the image, not a finite non-floor surface */
/* nearer than the own depth minus margin, and (with cut_by_other) not another label.        */
void occ_outline_counts(const int32_t *labels, i64 h, i64 w, const double *depth, const uint8_t *plane,
                        const i64 *ids, const i64 *boxes, i64 k, double margin, i64 cut_by_other,
                        i64 *free_out, i64 *total_out) {
    static const int dr[4] = {0, 0, 1, -1}, dc[4] = {1, -1, 0, 0};
    for (i64 j = 0; j < k; j++) {
        const int32_t id = (int32_t)ids[j];
        const i64 r0 = boxes[4 * j], r1 = boxes[4 * j + 1], c0 = boxes[4 * j + 2], c1 = boxes[4 * j + 3];
        i64 free = 0, total = 0;
        for (i64 r = r0; r <= r1; r++)
            for (i64 c = c0; c <= c1; c++) {
                const i64 p = r * w + c;
                if (labels[p] != id) continue;
                const double limit = depth[p] - margin;
                for (int d = 0; d < 4; d++) {
                    const i64 rr = r + dr[d], cc = c + dc[d];
                    const int inside = rr >= 0 && rr < h && cc >= 0 && cc < w;
                    const i64 q = rr * w + cc;
                    if (inside && labels[q] == id) continue;
                    total++;
                    int blocked = !inside;
                    if (inside) {
                        const double other = depth[q];
                        blocked = (isfinite(other) && !plane[q] && other < limit) || (cut_by_other && labels[q] >= 0);
                    }
                    free += !blocked;
                }
            }
        free_out[j] = free;
        total_out[j] = total;
    }
}

/* The lines (rows; columns when by_columns) that hold pixels of both labels a and b with a   */
/* gap of other pixels between them, and how many of those gaps are at least half covered by  */
/* occluders: pixels not on the floor and nearer than threshold (so finite). Boxes as above;  */
/* only the lines both boxes span can hold both. Writes lines[0] and covered[0].              */
static void gap_lines_one(const int32_t *labels, i64 h, i64 w, const double *depth, const uint8_t *plane,
                          i64 a, i64 b, const i64 *box_a, const i64 *box_b, double threshold, i64 by_columns,
                          i64 *lines, i64 *covered) {
    (void)h;
    /* along a line: index t in [lo_x, hi_x] of each box; the line index s in [lo_s, hi_s] */
    const int L = by_columns ? 2 : 0, X = by_columns ? 0 : 2;
    const i64 lo_s = box_a[L] > box_b[L] ? box_a[L] : box_b[L];
    const i64 hi_s = box_a[L + 1] < box_b[L + 1] ? box_a[L + 1] : box_b[L + 1];
    const i64 step_s = by_columns ? 1 : w, step_x = by_columns ? w : 1;
    i64 n_lines = 0, n_covered = 0;
    for (i64 s = lo_s; s <= hi_s; s++) {
        i64 fa = -1, la = -1, fb = -1, lb = -1;
        for (i64 t = box_a[X]; t <= box_a[X + 1]; t++)
            if (labels[s * step_s + t * step_x] == a) { if (fa < 0) fa = t; la = t; }
        if (fa < 0) continue;
        for (i64 t = box_b[X]; t <= box_b[X + 1]; t++)
            if (labels[s * step_s + t * step_x] == b) { if (fb < 0) fb = t; lb = t; }
        if (fb < 0) continue;
        i64 start, stop; /* the gap [start, stop) */
        if (la < fb) { start = la + 1; stop = fb; }
        else if (lb < fa) { start = lb + 1; stop = fa; }
        else continue;
        if (stop <= start) continue;
        n_lines++;
        i64 occ = 0;
        for (i64 t = start; t < stop; t++) {
            const i64 q = s * step_s + t * step_x;
            occ += !plane[q] && depth[q] < threshold;
        }
        n_covered += 2 * occ >= stop - start;
    }
    lines[0] = n_lines;
    covered[0] = n_covered;
}

/* The gap lines of k requests in one call (what the module calls): labels pair[2j] and      */
/* pair[2j+1] in boxes[8j..8j+3] and boxes[8j+4..8j+7], threshold[j], by_columns[j]; writes   */
/* lines[j] and covered[j].                                                                   */
void occ_gap_lines_many(const int32_t *labels, i64 h, i64 w, const double *depth, const uint8_t *plane,
                        i64 k, const i64 *pair, const i64 *boxes, const double *threshold,
                        const i64 *by_columns, i64 *lines, i64 *covered) {
    for (i64 j = 0; j < k; j++)
        gap_lines_one(labels, h, w, depth, plane, pair[2 * j], pair[2 * j + 1], boxes + 8 * j, boxes + 8 * j + 4,
                      threshold[j], by_columns[j], lines + j, covered + j);
}

/* The first (at most) need of the n candidates (indices into flags, m of them) whose flag is */
/* set, in order, written to out; returns how many, or -1 for a candidate outside 0..m-1.     */
i64 occ_take_flagged(const i64 *candidates, i64 n, const uint8_t *flags, i64 m, i64 need, i64 *out) {
    i64 k = 0;
    for (i64 i = 0; i < n && k < need; i++) {
        const i64 c = candidates[i];
        if (c < 0 || c >= m) return -1;
        if (flags[c]) out[k++] = c;
    }
    return k;
}

/* Ground-plane cell keys of points (n rows of `cols` doubles, x and y first): the sorted    */
/* unique values of (floor(x / cell) + offset) * stride + (floor(y / cell) + offset), what   */
/* numpy's floor, int64 cast and unique give, written to keys (n). Marked in a bitmap of the  */
/* cells' bounding box when it is small (it is for one object's footprint), else sorted.      */
/* Returns the number of keys, or -1 (the caller falls back to numpy) for a coordinate that  */
/* is not finite or a cell index outside 0 .. stride - 1 after the offset (where the keys'   */
/* numeric order would not be the cells' (i, j) order).                                      */
static int cmp_i64(const void *a, const void *b) {
    const i64 x = *(const i64 *)a, y = *(const i64 *)b;
    return (x > y) - (x < y);
}

i64 occ_cell_keys(const double *pts, i64 n, i64 cols, double cell, i64 offset, i64 stride, i64 *keys) {
    if (n == 0) return 0;
    i64 imin = 0, imax = 0, jmin = 0, jmax = 0;
    for (i64 k = 0; k < n; k++) {
        const double fi = floor(pts[k * cols] / cell), fj = floor(pts[k * cols + 1] / cell);
        if (!(fi > -1e15 && fi < 1e15 && fj > -1e15 && fj < 1e15)) return -1;  /* NaN, inf, or far out */
        const i64 i = (i64)fi + offset, j = (i64)fj + offset;
        if (i < 0 || i >= stride || j < 0 || j >= stride) return -1;
        if (k == 0 || i < imin) imin = i;
        if (k == 0 || i > imax) imax = i;
        if (k == 0 || j < jmin) jmin = j;
        if (k == 0 || j > jmax) jmax = j;
        keys[k] = i * stride + j;
    }
    const i64 ni = imax - imin + 1, nj = jmax - jmin + 1;
    if (ni <= (8 * n + 4096) / nj) {                          /* ni * nj cells, no overflow */
        uint8_t *seen = calloc((size_t)(ni * nj), 1);
        if (!seen) return -1;
        for (i64 k = 0; k < n; k++) {
            const i64 i = keys[k] / stride, j = keys[k] % stride;
            seen[(i - imin) * nj + (j - jmin)] = 1;
        }
        i64 m = 0;
        for (i64 c = 0; c < ni * nj; c++)
            if (seen[c]) keys[m++] = (imin + c / nj) * stride + (jmin + c % nj);
        free(seen);
        return m;
    }
    qsort(keys, (size_t)n, sizeof(i64), cmp_i64);
    i64 m = 1;
    for (i64 k = 1; k < n; k++)
        if (keys[k] != keys[m - 1]) keys[m++] = keys[k];
    return m;
}

/* The pixels of each label 0..k-1 of the (h, w) int32 image (other values: no label): their  */
/* flat indices in raster order, label after label (starts: k + 1 offsets into pixels), each  */
/* label's bounding box (first and last row, first and last column; -1 when it has none), and */
/* the median of depth at its pixels (NaN when one is NaN or it has none): np.median's value, */
/* the middle one of an odd count, the mean of the middle two of an even one. Returns the     */
/* number of labelled pixels, or -1 when the scratch memory could not be had.                 */
static void swap_d(double *a, double *b) { double t = *a; *a = *b; *b = t; }

/* the kth smallest of v[0..n-1] to v[kth], smaller ones before it (v is reordered) */
static void select_kth(double *v, i64 n, i64 kth) {
    i64 lo = 0, hi = n - 1;
    while (hi > lo) {
        const i64 mid = lo + (hi - lo) / 2;            /* median of three as the pivot */
        if (v[mid] < v[lo]) swap_d(v + mid, v + lo);
        if (v[hi] < v[lo]) swap_d(v + hi, v + lo);
        if (v[hi] < v[mid]) swap_d(v + hi, v + mid);
        const double pivot = v[mid];
        i64 i = lo, j = hi;
        while (i <= j) {
            while (v[i] < pivot) i++;
            while (v[j] > pivot) j--;
            if (i <= j) { swap_d(v + i, v + j); i++; j--; }
        }
        if (kth <= j) hi = j;
        else if (kth >= i) lo = i;
        else return;
    }
}

i64 occ_label_index(const int32_t *labels, i64 h, i64 w, i64 k, const double *depth, i64 *starts, i64 *boxes,
                    i64 *pixels, double *medians) {
    const i64 n = h * w;
    for (i64 j = 0; j <= k; j++) starts[j] = 0;
    for (i64 j = 0; j < k; j++) { boxes[4*j] = boxes[4*j + 2] = -1; boxes[4*j + 1] = boxes[4*j + 3] = -1; }
    for (i64 p = 0; p < n; p++) {
        const int32_t l = labels[p];
        if (l >= 0 && l < k) starts[l + 1]++;
    }
    i64 largest = 0;
    for (i64 j = 0; j < k; j++) {
        if (starts[j + 1] > largest) largest = starts[j + 1];
        starts[j + 1] += starts[j];
    }
    i64 *next = malloc((size_t)(k > 0 ? k : 1) * sizeof(i64));
    double *scratch = malloc((size_t)(largest > 0 ? largest : 1) * sizeof(double));
    if (!next || !scratch) { free(next); free(scratch); return -1; }
    for (i64 j = 0; j < k; j++) next[j] = starts[j];
    for (i64 r = 0; r < h; r++)
        for (i64 c = 0; c < w; c++) {
            const i64 p = r * w + c;
            const int32_t l = labels[p];
            if (l < 0 || l >= k) continue;
            i64 *b = boxes + 4 * l;
            if (b[0] < 0) { b[0] = r; b[2] = c; b[3] = c; }
            b[1] = r;
            if (c < b[2]) b[2] = c;
            if (c > b[3]) b[3] = c;
            pixels[next[l]++] = p;
        }
    for (i64 j = 0; j < k; j++) {
        const i64 m = starts[j + 1] - starts[j];
        medians[j] = NAN;
        if (m == 0) continue;
        int nan = 0;
        for (i64 q = 0; q < m; q++) {
            scratch[q] = depth[pixels[starts[j] + q]];
            nan |= isnan(scratch[q]);
        }
        if (nan) continue;
        const i64 half = m / 2;
        select_kth(scratch, m, half);
        if (m % 2) { medians[j] = scratch[half]; continue; }
        double below = scratch[0];                     /* the largest of those before the kth */
        for (i64 q = 1; q < half; q++) if (scratch[q] > below) below = scratch[q];
        medians[j] = (below + scratch[half]) / 2.0;
    }
    free(next);
    free(scratch);
    return starts[k];
}

/* Components (n) int64 ids (>= 0; negative = none) renumbered by size, largest first, ties by */
/* the smallest point index, sizes outside [min_size, max_size] (max_size < 0: no limit) as -1, */
/* into out (n) int32: what segment/euclidean.py's order_labels computes with numpy. One pass   */
/* over the points writes -1 or the old id and lists the points with one, counting sizes and   */
/* first points in tables indexed by id (grown as ids come); the listed points then get their  */
/* new number. Returns the number of numbered components, -2 when an id is too large for a     */
/* table (beyond 4 n + 1024: the caller sorts instead), or -1 when out of memory.              */
typedef struct { i64 size, first, id; } component_rank;
static int cmp_component_rank(const void *a, const void *b) {
    const component_rank *x = (const component_rank *)a, *y = (const component_rank *)b;
    if (x->size != y->size) return x->size > y->size ? -1 : 1; /* larger first */
    return (x->first > y->first) - (x->first < y->first);
}
i64 occ_order_labels(const int64_t *comp, i64 n, i64 min_size, i64 max_size, int32_t *out) {
    if (n > INT32_MAX) return -2; /* points listed as int32 */
    const i64 limit = 4 * n + 1024 < INT32_MAX ? 4 * n + 1024 : INT32_MAX;
    i64 cap = 1024, top = -1, kept = -1, n_listed = 0;
    i64 *count = (i64 *)calloc((size_t)cap, sizeof(i64)), *first = (i64 *)malloc((size_t)cap * sizeof(i64));
    int32_t *listed = (int32_t *)malloc((size_t)(n > 0 ? n : 1) * sizeof(int32_t)); /* touched as used */
    int32_t *new_id = NULL;
    component_rank *ranks = NULL;
    if (!count || !first || !listed) goto done;
    for (i64 i = 0; i < n; i++) {
        const int64_t c = comp[i];
        if (c < 0) { out[i] = -1; continue; }
        if (c >= cap) {
            if (c >= limit) { kept = -2; goto done; }
            i64 grown = cap;
            while (grown <= c) grown *= 2;
            i64 *more = (i64 *)realloc(count, (size_t)grown * sizeof(i64));
            if (!more) goto done;
            count = more;
            memset(count + cap, 0, (size_t)(grown - cap) * sizeof(i64));
            more = (i64 *)realloc(first, (size_t)grown * sizeof(i64));
            if (!more) goto done;
            first = more;
            cap = grown;
        }
        if (c > top) top = c;
        if (count[c]++ == 0) first[c] = i;
        out[i] = (int32_t)c;
        listed[n_listed++] = (int32_t)i;
    }
    new_id = (int32_t *)malloc((size_t)(top + 1 > 0 ? top + 1 : 1) * sizeof(int32_t));
    ranks = (component_rank *)malloc((size_t)(top + 1 > 0 ? top + 1 : 1) * sizeof(component_rank));
    if (!new_id || !ranks) goto done;
    kept = 0;
    for (i64 c = 0; c <= top; c++)
        if (count[c] > 0 && count[c] >= min_size && (max_size < 0 || count[c] <= max_size)) {
            ranks[kept].size = count[c]; ranks[kept].first = first[c]; ranks[kept].id = c;
            kept++;
        }
    qsort(ranks, (size_t)kept, sizeof(component_rank), cmp_component_rank);
    for (i64 c = 0; c <= top; c++) new_id[c] = -1;
    for (i64 r = 0; r < kept; r++) new_id[ranks[r].id] = (int32_t)r;
    for (i64 r = 0; r < n_listed; r++) out[listed[r]] = new_id[out[listed[r]]];
done:
    free(count); free(first); free(listed); free(new_id); free(ranks);
    return kept;
}

/* Per-label point count, coordinate sums, minima and maxima (labels int32, -1 = none).      */
#define DEFINE_LABEL_STATS(SUFFIX, T)                                                              \
void occ_label_stats_##SUFFIX(const T *xyz, i64 n, const int32_t *labels, i64 L, i64 *count,      \
                              double *sum, double *lo, double *hi) {                               \
    for (i64 l = 0; l < L; l++) {                                                                   \
        count[l] = 0;                                                                               \
        for (int a = 0; a < 3; a++) { sum[3*l+a] = 0.0; lo[3*l+a] = INFINITY; hi[3*l+a] = -INFINITY; } \
    }                                                                                               \
    for (i64 i = 0; i < n; i++) {                                                                   \
        int32_t l = labels[i];                                                                      \
        if (l < 0 || l >= L) continue;                                                              \
        count[l]++;                                                                                 \
        for (int a = 0; a < 3; a++) {                                                               \
            double v = (double)xyz[3*i+a];                                                          \
            sum[3*l+a] += v;                                                                        \
            if (v < lo[3*l+a]) lo[3*l+a] = v;                                                       \
            if (v > hi[3*l+a]) hi[3*l+a] = v;                                                       \
        }                                                                                           \
    }                                                                                               \
}

/* The body, inlined once for each combination of colours and normals so that the feature    */
/* count is a constant and the loops over the features unroll (the same sums, in order).      */
/* BODY(args..., has_rgb, has_nrm) with the two flags as constants, so that each feature set   */
/* compiles its own loop (d known, the rows unrolled).                                          */
#define BY_FEATURE_SET(rgb, nrm, BODY, ...)                                                        \
    do {                                                                                            \
        if ((rgb) && (nrm)) BODY(__VA_ARGS__, 1, 1);                                                \
        else if (rgb) BODY(__VA_ARGS__, 1, 0);                                                      \
        else if (nrm) BODY(__VA_ARGS__, 0, 1);                                                      \
        else BODY(__VA_ARGS__, 0, 0);                                                               \
    } while (0)

/* The features f of row r ([x y z (r g b) (nx ny nz)]); 0 when one is not finite. */
#define SEGMENT_MOMENTS_BODY(SUFFIX, T)                                                            \
static inline __attribute__((always_inline)) int segment_features_##SUFFIX(                      \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 r, double *f,   \
        const int has_rgb, const int has_nrm) {                                                     \
    const i64 i = index[r], d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0);                          \
    i64 c = 0;                                                                                      \
    f[c++] = (double)xyz[3*i]; f[c++] = (double)xyz[3*i+1]; f[c++] = (double)xyz[3*i+2];            \
    if (has_rgb) { f[c++] = rgb[3*i]; f[c++] = rgb[3*i+1]; f[c++] = rgb[3*i+2]; }                   \
    if (has_nrm) { f[c++] = nrm[3*r]; f[c++] = nrm[3*r+1]; f[c++] = nrm[3*r+2]; }                   \
    int ok = 1;                                                                                     \
    for (i64 a = 0; a < d; a++) ok &= isfinite(f[a]) != 0;                                          \
    return ok;                                                                                      \
}                                                                                                   \
static inline __attribute__((always_inline)) void segment_moments_body_##SUFFIX(                  \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 k,              \
        const i64 *labels, i64 L, i64 *count, double *mean, double *scatter, double *max_abs,      \
        const int has_rgb, const int has_nrm) {                                                     \
    const i64 d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0);                                        \
    double f[9], g[9];                                                                              \
    for (int pass = 0; pass < 2; pass++) {                                                          \
        for (i64 r = 0; r < k; r++) {                                                               \
            i64 l = labels[r];                                                                      \
            if (l < 0 || l >= L) continue;                                                          \
            if (!segment_features_##SUFFIX(xyz, rgb, nrm, index, r, f, has_rgb, has_nrm)) continue; \
            if (pass == 0) {                                                                        \
                count[l]++;                                                                         \
                for (i64 a = 0; a < d; a++) mean[l * d + a] += f[a];                                \
                for (int a = 0; a < 3; a++) {                                                       \
                    double v = fabs(f[a]);                                                          \
                    if (v > max_abs[3 * l + a]) max_abs[3 * l + a] = v;                             \
                }                                                                                   \
                continue;                                                                           \
            }                                                                                       \
            for (i64 a = 0; a < d; a++) g[a] = f[a] - mean[l * d + a];                              \
            double *s = scatter + l * d * d;                                                        \
            for (i64 a = 0; a < d; a++)                                                             \
                for (i64 b = a; b < d; b++) s[a * d + b] += g[a] * g[b];                            \
        }                                                                                           \
        if (pass == 0)                                                                              \
            for (i64 l = 0; l < L; l++)                                                             \
                if (count[l])                                                                       \
                    for (i64 a = 0; a < d; a++) mean[l * d + a] /= (double)count[l];                \
    }                                                                                               \
}                                                                                                   \
SEGMENT_SCATTER4(SUFFIX, T)

/* The scatter pass with AVX2: row a of a point's products, g[a] g[b] for b = a..d-1, in vectors */
/* of four (g padded with zeros to 12), each summed into its own vector of sums per label (15   */
/* vectors for d = 9 instead of 45 scalar sums). Every sum still adds its own products in row   */
/* order, as the scalar loop, so the scatter is the same bit for bit (tested); the scalar loop   */
/* compiled for SSE2 ran its variable-length rows two at a time.                                */
#if OCC_AVX2
#define SCATTER4_VECTORS(d) ((d) == 9 ? 15 : (d) == 6 ? 8 : 3)
#define SEGMENT_SCATTER4(SUFFIX, T)                                                                \
/* The means pass with AVX2: the features' sums in vectors of four per label (sums: 12 L       */ \
/* doubles, zero), the largest |x|, |y|, |z| in one more (maxes: 4 L, zero); each sum adds its  */ \
/* feature in row order, as the scalar loop, and a maximum of finite values is order-free.     */ \
OCC_AVX2_TARGET static inline __attribute__((always_inline)) void segment_means4_body_##SUFFIX(   \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 k,              \
        const i64 *labels, i64 L, i64 *count, double *sums, double *maxes, const int has_rgb,      \
        const int has_nrm) {                                                                        \
    const i64 d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0);                                        \
    double f[12] = {0};                                                                             \
    const __m256d sign = _mm256_set1_pd(-0.0);                                                      \
    for (i64 r = 0; r < k; r++) {                                                                   \
        const i64 l = labels[r];                                                                    \
        if (l < 0 || l >= L) continue;                                                              \
        if (!segment_features_##SUFFIX(xyz, rgb, nrm, index, r, f, has_rgb, has_nrm)) continue;     \
        count[l]++;                                                                                 \
        double *acc = sums + 12 * l;                                                                \
        for (i64 a = 0; a < d; a += 4)                                                              \
            _mm256_storeu_pd(acc + a, _mm256_add_pd(_mm256_loadu_pd(acc + a), _mm256_loadu_pd(f + a))); \
        /* lanes 0-2: |x| |y| |z|; lane 3 (a colour, a normal or the padding) is not read */        \
        double *m = maxes + 4 * l;                                                                  \
        _mm256_storeu_pd(m, _mm256_max_pd(_mm256_andnot_pd(sign, _mm256_loadu_pd(f)), _mm256_loadu_pd(m))); \
    }                                                                                               \
}                                                                                                   \
OCC_AVX2_TARGET static void segment_means4_##SUFFIX(                                               \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 k,              \
        const i64 *labels, i64 L, i64 *count, double *mean, double *max_abs, double *work) {       \
    const int has_rgb = rgb != NULL, has_nrm = nrm != NULL;                                         \
    const i64 d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0);                                        \
    double *sums = work, *maxes = work + 12 * L;                                                    \
    BY_FEATURE_SET(has_rgb, has_nrm, segment_means4_body_##SUFFIX, xyz, rgb, nrm, index, k, labels, L, \
                   count, sums, maxes);                                                             \
    for (i64 l = 0; l < L; l++) {                                                                   \
        for (i64 a = 0; a < d; a++) mean[l * d + a] = count[l] ? sums[12 * l + a] / (double)count[l] : 0.0; \
        for (int a = 0; a < 3; a++) max_abs[3 * l + a] = maxes[4 * l + a];                          \
    }                                                                                               \
}                                                                                                   \
OCC_AVX2_TARGET static inline __attribute__((always_inline)) void segment_scatter4_body_##SUFFIX( \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 k,              \
        const i64 *labels, i64 L, const double *mean, double *sums, const int has_rgb,             \
        const int has_nrm) {                                                                        \
    const i64 d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0), nv = SCATTER4_VECTORS(d);             \
    double f[9], g[12] = {0};                                                                       \
    for (i64 r = 0; r < k; r++) {                                                                   \
        const i64 l = labels[r];                                                                    \
        if (l < 0 || l >= L) continue;                                                              \
        if (!segment_features_##SUFFIX(xyz, rgb, nrm, index, r, f, has_rgb, has_nrm)) continue;     \
        for (i64 a = 0; a < d; a++) g[a] = f[a] - mean[l * d + a];                                  \
        double *acc = sums + 4 * nv * l;                                                            \
        for (i64 a = 0; a < d; a++) {                                                               \
            const __m256d ga = _mm256_set1_pd(g[a]);                                                \
            for (i64 b = a; b < d; b += 4, acc += 4)                                                \
                _mm256_storeu_pd(acc, _mm256_add_pd(_mm256_loadu_pd(acc),                          \
                                                    _mm256_mul_pd(ga, _mm256_loadu_pd(g + b))));   \
        }                                                                                           \
    }                                                                                               \
}                                                                                                   \
/* sums: 4 SCATTER4_VECTORS(d) L zeros */                                                          \
OCC_AVX2_TARGET static void segment_scatter4_##SUFFIX(                                             \
        const T *xyz, const uint8_t *rgb, const double *nrm, const i64 *index, i64 k,              \
        const i64 *labels, i64 L, const double *mean, double *sums, double *scatter) {             \
    const int has_rgb = rgb != NULL, has_nrm = nrm != NULL;                                         \
    const i64 d = 3 + (has_rgb ? 3 : 0) + (has_nrm ? 3 : 0), nv = SCATTER4_VECTORS(d);             \
    BY_FEATURE_SET(has_rgb, has_nrm, segment_scatter4_body_##SUFFIX, xyz, rgb, nrm, index, k, labels, L, \
                   mean, sums);                                                                     \
    /* the upper triangle out of the vectors, in the same row order */                              \
    for (i64 l = 0; l < L; l++) {                                                                   \
        const double *acc = sums + 4 * nv * l;                                                      \
        double *s = scatter + l * d * d;                                                            \
        for (i64 a = 0; a < d; a++)                                                                 \
            for (i64 b = a; b < d; b += 4, acc += 4)                                                \
                for (i64 j = 0; j < 4 && b + j < d; j++) s[a * d + b + j] = acc[j];                 \
    }                                                                                               \
}
#define SCATTER4(SUFFIX, ...) segment_scatter4_##SUFFIX(__VA_ARGS__)
#define MEANS4(SUFFIX, ...) segment_means4_##SUFFIX(__VA_ARGS__)
#else
#define SCATTER4_VECTORS(d) 1
#define SEGMENT_SCATTER4(SUFFIX, T)
#define SCATTER4(SUFFIX, ...) ((void)0)
#define MEANS4(SUFFIX, ...) ((void)0)
#endif

/* Per-segment moments of the descriptor features straight from the frame: for the rows k of  */
/* index (k points of the cloud), the features f = [x y z (r g b) (nx ny nz)] (colours when   */
/* rgb is given, normals (k, 3) when nrm is), rows with a non-finite feature left out; per     */
/* label 0..L-1 (labels (k) int64, negative = none) the count, mean (L, d), scatter (L, d, d)  */
/* exactly as occ_label_scatter computes them from the gathered features (same sums in the    */
/* same order), and the largest |x|, |y|, |z| (L, 3; 0 for no row). Saves gathering a (k, 9)  */
/* feature table and a per-row maximum in numpy for each validity set.                        */
#define DEFINE_SEGMENT_MOMENTS(SUFFIX, T)                                                          \
SEGMENT_MOMENTS_BODY(SUFFIX, T)                                                                    \
void occ_segment_moments_##SUFFIX(const T *xyz, const uint8_t *rgb, const double *nrm,            \
                                  const i64 *index, i64 k, const i64 *labels, i64 L, i64 *count,    \
                                  double *mean, double *scatter, double *max_abs) {                 \
    const i64 d = 3 + (rgb ? 3 : 0) + (nrm ? 3 : 0);                                                \
    memset(count, 0, sizeof(i64) * L);                                                              \
    memset(mean, 0, sizeof(double) * L * d);                                                        \
    memset(scatter, 0, sizeof(double) * L * d * d);                                                 \
    memset(max_abs, 0, sizeof(double) * L * 3);                                                     \
    /* the AVX2 passes' vectors of sums: the scatter's, then the means' and maxima's; none     */  \
    /* (no AVX2, switched off, out of memory): the scalar loop */                                   \
    double *sums = NULL;                                                                            \
    const i64 n_scatter = 4 * SCATTER4_VECTORS(d) * L;                                              \
    if (OCC_AVX2 && moment_vectors_on && L > 0 && __builtin_cpu_supports("avx2"))                   \
        sums = (double *)calloc((size_t)(n_scatter + 16 * L), sizeof(double));                      \
    if (sums) {                                                                                     \
        MEANS4(SUFFIX, xyz, rgb, nrm, index, k, labels, L, count, mean, max_abs, sums + n_scatter); \
        SCATTER4(SUFFIX, xyz, rgb, nrm, index, k, labels, L, mean, sums, scatter);                  \
        free(sums);                                                                                 \
    } else                                                                                          \
        BY_FEATURE_SET(rgb != NULL, nrm != NULL, segment_moments_body_##SUFFIX, xyz, rgb, nrm, index, k, \
                       labels, L, count, mean, scatter, max_abs);                                   \
    for (i64 l = 0; l < L; l++) {                                                                   \
        double *s = scatter + l * d * d;                                                            \
        for (i64 a = 0; a < d; a++)                                                                 \
            for (i64 b = 0; b < a; b++) s[a * d + b] = s[b * d + a];                                \
    }                                                                                               \
}

/* The points that go with a support plane (segment/support.py): beneath it (height < 0), or  */
/* above it by less than the depth-noise margin min(distance, sigmas sigma_z(max(z, 0))) when  */
/* also closer than distance. Written out as numpy computes it there, so that the decision is */
/* the same bit for bit: the height in float32 (coordinates and plane rounded to float32,     */
/* summed left to right), the margin in the points' own type T (noise = a, b, z0 of the axial */
/* model, the quantisation step per z^2 and its divisor, as xtion.depth_sigma_m). Only points */
/* with mask set (all when mask is NULL) can be removed. out (n) uint8; returns the count.    */
/* The loop has no branch, so that it vectorises (eight float32 points to an AVX2 vector):   */
/* every point's margin is computed, the same operations in the same order as when only the  */
/* points just above computed theirs (square root and division are correctly rounded in every */
/* lane), and the decision is (h < 0) | (h < distance & h < margin), as the branches decided. */
/* r = point i's decision (0 or 1), from the loop's constants. */
#define SUPPORT_REMOVED_POINT(T, SQRT, r)                                                           \
    do {                                                                                            \
        float h = (float)xyz[3*i] * pa + (float)xyz[3*i+1] * pb;                                    \
        h = h + (float)xyz[3*i+2] * pc;                                                             \
        h = h + pd;                                                                                 \
        T z = xyz[3*i+2] > (T)0 ? xyz[3*i+2] : (T)0;                                                \
        T t = z - nz0;                                                                              \
        T axial = na + nb * (t * t);                                                                \
        T q = (z * z) * step / divisor;                                                             \
        T sigma = SQRT(axial * axial + (q * q) / twelve);                                          \
        T margin = k * sigma;                                                                       \
        margin = margin > dist ? dist : margin;                                                     \
        r = (uint8_t)((h < 0.0f) | ((h < dist32) & ((T)h < margin)));                              \
    } while (0)
#define DEFINE_SUPPORT_REMOVED_LOOP(NAME, ATTR, T, SQRT)                                           \
ATTR static i64 NAME(const T *xyz, i64 n, const uint8_t *mask, const double *plane,               \
                     double distance, double sigmas, const double *noise, uint8_t *out) {           \
    const float pa = (float)plane[0], pb = (float)plane[1], pc = (float)plane[2], pd = (float)plane[3]; \
    const float dist32 = (float)distance;                                                           \
    const T na = (T)noise[0], nb = (T)noise[1], nz0 = (T)noise[2], step = (T)noise[3];              \
    const T divisor = (T)noise[4], twelve = (T)12.0, k = (T)sigmas, dist = (T)distance;            \
    i64 removed = 0;                                                                                \
    if (mask) {                                                                                     \
        for (i64 i = 0; i < n; i++) {                                                               \
            uint8_t r;                                                                              \
            SUPPORT_REMOVED_POINT(T, SQRT, r);                                                      \
            r &= (uint8_t)(mask[i] != 0);                                                           \
            out[i] = r; removed += r;                                                               \
        }                                                                                           \
    } else {                                                                                        \
        for (i64 i = 0; i < n; i++) {                                                               \
            uint8_t r;                                                                              \
            SUPPORT_REMOVED_POINT(T, SQRT, r);                                                      \
            out[i] = r; removed += r;                                                               \
        }                                                                                           \
    }                                                                                               \
    return removed;                                                                                 \
}
DEFINE_SUPPORT_REMOVED_LOOP(support_removed_f32, , float, sqrtf)
DEFINE_SUPPORT_REMOVED_LOOP(support_removed_f64, , double, sqrt)
#if OCC_AVX2
DEFINE_SUPPORT_REMOVED_LOOP(support_removed_f32_avx2, OCC_AVX2_SELECT_TARGET, float, sqrtf)
DEFINE_SUPPORT_REMOVED_LOOP(support_removed_f64_avx2, OCC_AVX2_SELECT_TARGET, double, sqrt)
#define SUPPORT_REMOVED_AVX2(SUFFIX) support_removed_##SUFFIX##_avx2
#else
#define SUPPORT_REMOVED_AVX2(SUFFIX) support_removed_##SUFFIX
#endif
#define DEFINE_SUPPORT_REMOVED(SUFFIX, T)                                                           \
i64 occ_support_removed_##SUFFIX(const T *xyz, i64 n, const uint8_t *mask, const double *plane,    \
                                 double distance, double sigmas, const double *noise, uint8_t *out) { \
    i64 (*loop)(const T *, i64, const uint8_t *, const double *, double, double, const double *, uint8_t *) = \
        support_removed_##SUFFIX;                                                                   \
    if (OCC_AVX2 && __builtin_cpu_supports("avx2")) loop = SUPPORT_REMOVED_AVX2(SUFFIX);            \
    return loop(xyz, n, mask, plane, distance, sigmas, noise, out);                                 \
}

DEFINE_GRID_NORMALS_AT(f32, float)
DEFINE_GRID_NORMALS_AT(f64, double)
DEFINE_BALL_NORMALS_AT(f32, float)
DEFINE_BALL_NORMALS_AT(f64, double)
DEFINE_RANGE_MASK(f32, float)
DEFINE_RANGE_MASK(f64, double)
DEFINE_SENSOR_DISTANCE(f32, float)
DEFINE_SENSOR_DISTANCE(f64, double)
DEFINE_LABEL_STATS(f32, float)
DEFINE_LABEL_STATS(f64, double)
DEFINE_SEGMENT_MOMENTS(f32, float)
DEFINE_SEGMENT_MOMENTS(f64, double)
DEFINE_SUPPORT_REMOVED(f32, float)
DEFINE_SUPPORT_REMOVED(f64, double)

/* The module's Python functions are the LZF decoder (lzf.c: it returns a bytes object) and the
 * CRC-32 of the MCAP reader (crc32.c), both releasing the GIL; the kernels above have no
 * Python API and are called through ctypes. */
static PyMethodDef native_methods[] = {
    {"lzf_decompress", occ_py_lzf_decompress, METH_VARARGS,
     "lzf_decompress(data, size) -> bytes: LZF data decoded to exactly size bytes (ValueError if corrupt)."},
    {"crc32", occ_py_crc32, METH_VARARGS,
     "crc32(data, value=0, simd=True) -> int: zlib.crc32(data, value), folded with PCLMULQDQ where the CPU has it."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef native_module = {PyModuleDef_HEAD_INIT, "_native",
                                           "occlude's compiled kernels (called through ctypes), LZF decoder and CRC-32.", -1,
                                           native_methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&native_module); }

/* ---------------------------------------------------------------------------------------- */
/* Class probabilities from pairwise ones: libsvm's multiclass_probability (Wu, Lin & Weng   */
/* 2004, method 2), operation by operation and in its order (every sum sequential), for n    */
/* samples of k classes. r (n, k (k - 1) / 2): P(i | i or j) for the pairs i < j in order     */
/* (0,1), (0,2), .., (1,2), ..; out (n, k). Returns the number of samples that reached the   */
/* iteration limit (max(100, k)), -1 when out of memory.                                     */
/* ---------------------------------------------------------------------------------------- */
i64 occ_pairwise_coupling(const double *r, i64 n, i64 k, double *out) {
    double *R = (double *)malloc(sizeof(double) * (size_t)(2 * k * k + k));
    if (!R) return -1;
    double *Q = R + k * k, *Qp = Q + k * k;
    const i64 n_pairs = k * (k - 1) / 2, max_iter = k > 100 ? k : 100;
    const double eps = 0.005 / (double)k;
    i64 limited = 0;
    for (i64 s = 0; s < n; s++) {
        const double *rs = r + s * n_pairs;
        double *p = out + s * k;
        i64 pair = 0;
        for (i64 i = 0; i < k; i++) {
            R[i * k + i] = 0.0;
            for (i64 j = i + 1; j < k; j++, pair++) {
                R[i * k + j] = rs[pair];
                R[j * k + i] = 1.0 - rs[pair];
            }
        }
        for (i64 t = 0; t < k; t++) {
            p[t] = 1.0 / (double)k;
            Q[t * k + t] = 0.0;
            for (i64 j = 0; j < t; j++) {
                Q[t * k + t] += R[j * k + t] * R[j * k + t];
                Q[t * k + j] = Q[j * k + t];
            }
            for (i64 j = t + 1; j < k; j++) {
                Q[t * k + t] += R[j * k + t] * R[j * k + t];
                Q[t * k + j] = -R[j * k + t] * R[t * k + j];
            }
        }
        i64 iter = 0;
        for (; iter < max_iter; iter++) {
            double pQp = 0.0;
            for (i64 t = 0; t < k; t++) {
                Qp[t] = 0.0;
                for (i64 j = 0; j < k; j++) Qp[t] += Q[t * k + j] * p[j];
                pQp += p[t] * Qp[t];
            }
            double max_error = 0.0;
            for (i64 t = 0; t < k; t++) {
                const double error = fabs(Qp[t] - pQp);
                if (error > max_error) max_error = error;
            }
            if (max_error < eps) break;
            for (i64 t = 0; t < k; t++) {
                const double diff = (-Qp[t] + pQp) / Q[t * k + t];
                p[t] += diff;
                pQp = (pQp + diff * (diff * Q[t * k + t] + 2 * Qp[t])) / (1 + diff) / (1 + diff);
                for (i64 j = 0; j < k; j++) {
                    Qp[j] = (Qp[j] + diff * Q[t * k + j]) / (1 + diff);
                    p[j] /= (1 + diff);
                }
            }
        }
        limited += iter >= max_iter;
    }
    free(R);
    return limited;
}

/* ---------------------------------------------------------------------------------------- */
/* A PointCloud2 blob's coordinates and packed colour, in one pass over its n records of     */
/* `step` bytes: x, y, z (little-endian float32 at offsets ox, oy, oz) copied bit for bit   */
/* into xyz (n, 3); when orgb >= 0, the little-endian packed colour at orgb (bytes B, G, R,  */
/* A) into rgb (n, 3) R, G, B and alpha (n). numpy's field views copy the same bytes in     */
/* five strided passes (1.7 ms for a VGA frame of 32-byte records).                         */
/* ---------------------------------------------------------------------------------------- */
/* A PCD file's columns (binary_compressed stores each field apart) as a cloud's arrays, in one
 * pass: float32 x, y, z (n each) -> xyz (n, 3), bytes copied as they are (a signalling NaN
 * stays what it was), and the colour's bytes B, G, R, A (n, 4), when given, -> rgb (n, 3). */
void occ_columns_xyz_rgb(const float *x, const float *y, const float *z, const uint8_t *bgra, i64 n,
                         float *xyz, uint8_t *rgb) {
    for (i64 i = 0; i < n; i++) {
        memcpy(xyz + 3 * i, x + i, 4);
        memcpy(xyz + 3 * i + 1, y + i, 4);
        memcpy(xyz + 3 * i + 2, z + i, 4);
    }
    if (!bgra) return;
    for (i64 i = 0; i < n; i++) {
        rgb[3 * i] = bgra[4 * i + 2];
        rgb[3 * i + 1] = bgra[4 * i + 1];
        rgb[3 * i + 2] = bgra[4 * i];
    }
}

void occ_gather_xyz_rgb(const uint8_t *rec, i64 n, i64 step, i64 ox, i64 oy, i64 oz, i64 orgb, float *xyz,
                        uint8_t *rgb, uint8_t *alpha) {
    if (orgb < 0) {
        for (i64 i = 0; i < n; i++) {
            const uint8_t *r = rec + i * step;
            memcpy(xyz + 3 * i, r + ox, 4);
            memcpy(xyz + 3 * i + 1, r + oy, 4);
            memcpy(xyz + 3 * i + 2, r + oz, 4);
        }
        return;
    }
    for (i64 i = 0; i < n; i++) { /* one pass over the records: they are read once */
        const uint8_t *r = rec + i * step;
        memcpy(xyz + 3 * i, r + ox, 4);
        memcpy(xyz + 3 * i + 1, r + oy, 4);
        memcpy(xyz + 3 * i + 2, r + oz, 4);
        const uint8_t *c = r + orgb;
        rgb[3 * i] = c[2];
        rgb[3 * i + 1] = c[1];
        rgb[3 * i + 2] = c[0];
        alpha[i] = c[3];
    }
}

/* ---------------------------------------------------------------------------------------- */
/* Squared Euclidean distances between the rows of x (n, d) and y (m, d), float64: out (n, m). */
/* Each sum runs over the d coordinates in order from zero, (x - y) * (x - y) a term, which   */
/* is the loop of scipy's cdist(x, y, "sqeuclidean") (tested equal bit for bit), so the SVM's */
/* kernel needs no scipy at prediction time.                                                  */
/* ---------------------------------------------------------------------------------------- */
void occ_squared_distances(const double *x, i64 n, const double *y, i64 m, i64 d, double *out) {
    for (i64 i = 0; i < n; i++) {
        const double *xi = x + i * d;
        double *row = out + i * m;
        for (i64 j = 0; j < m; j++) {
            const double *yj = y + j * d;
            double sum = 0.0;
            for (i64 k = 0; k < d; k++) {
                double diff = xi[k] - yj[k];
                sum += diff * diff;
            }
            row[j] = sum;
        }
    }
}
