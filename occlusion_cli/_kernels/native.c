/* Compiled kernels of occlude's fast paths (organized-grid normals, grid connectivity, plane
 * scoring, per-segment moments).
 *
 * Plain C functions over contiguous arrays, called through ctypes by
 * occlusion_cli/_kernels/__init__.py, which checks every shape and dtype before the call. The
 * file is built as an (otherwise empty) extension module by the normal `pip install`, so that
 * no run-time compiler or JIT is needed. Everything is single-threaded: one frame, one core.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef int64_t i64;

/* ---------------------------------------------------------------------------------------- */
/* Smallest-eigenvalue eigenvector of a symmetric 3x3 matrix (a00 a01 a02 a11 a12 a22).      */
/* The matrix is scaled by its largest entry; the eigenvalue comes from the trigonometric    */
/* closed form, the vector from the largest cross product of two rows of A - lambda I (as    */
/* PCL's eigen33). Returns 0 and writes n when defined, -1 for an all-zero matrix.           */
/* ---------------------------------------------------------------------------------------- */
static int smallest_eigenvector(double a00, double a01, double a02, double a11, double a12,
                                double a22, double *n, double *curvature) {
    double scale = fabs(a00);
    double v[5] = {a01, a02, a11, a12, a22};
    for (int i = 0; i < 5; i++)
        if (fabs(v[i]) > scale) scale = fabs(v[i]);
    if (!(scale > 0.0) || !isfinite(scale)) return -1;
    a00 /= scale; a01 /= scale; a02 /= scale; a11 /= scale; a12 /= scale; a22 /= scale;
    double trace = a00 + a11 + a22;
    double q = trace / 3.0;
    double b00 = a00 - q, b11 = a11 - q, b22 = a22 - q;
    double p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12);
    double lambda;
    if (p2 <= 1e-30) {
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

/* Exposed for tests: the normal of one covariance. */
int occ_smallest_eigenvector(const double *cov, double *normal) {
    return smallest_eigenvector(cov[0], cov[1], cov[2], cov[4], cov[5], cov[8], normal, NULL);
}

/* ---------------------------------------------------------------------------------------- */
/* Organized-grid normals from box sums (integral images).                                   */
/*                                                                                          */
/* xyz (h*w, 3) double, row-major pixels; label (h*w) int32: pixels with label >= 0 are the  */
/* support, and only pixels of the centre's own label enter its window (a label can be one   */
/* segment, or 0 for "every support pixel"); want (h*w) uint8: pixels that need a normal     */
/* (must be support pixels). The window at a pixel of depth z is the box of half sizes       */
/* radius*fx/z by radius*fy/z pixels (the metric radius at that depth), shrunk to the        */
/* chessboard distance to the nearest depth-change edge when depth_change_factor > 0: a      */
/* support pixel is an edge when a 4-neighbour of the same label differs in depth by more    */
/* than depth_change_factor * z (PCL's IntegralImageNormalEstimation does the same with its  */
/* depth-change map). Edge pixels themselves get NaN, as in PCL. Normals are flipped toward  */
/* viewpoint; pixels with fewer than min_count window points get NaN.                        */
/* Returns 0, or -1 when out of memory.                                                      */
/* ---------------------------------------------------------------------------------------- */
int occ_grid_normals(const double *xyz, i64 h, i64 w, const int32_t *label, const uint8_t *want,
                     double fx, double fy, double radius, double depth_change_factor,
                     i64 min_count, i64 max_half, const double *viewpoint, double *out) {
    const i64 n = h * w;
    for (i64 i = 0; i < 3 * n; i++) out[i] = NAN;
    int32_t max_label = -1;
    for (i64 i = 0; i < n; i++)
        if (want[i] && label[i] > max_label) max_label = label[i];
    if (max_label < 0) return 0;
    const i64 L = (i64)max_label + 1;
    i64 *bb = (i64 *)malloc(sizeof(i64) * 4 * L); /* r0 r1 c0 c1 inclusive over support */
    uint8_t *has_want = (uint8_t *)calloc(L, 1);
    int32_t *dist = NULL;
    if (!bb || !has_want) { free(bb); free(has_want); return -1; }
    for (i64 l = 0; l < L; l++) { bb[4 * l] = h; bb[4 * l + 1] = -1; bb[4 * l + 2] = w; bb[4 * l + 3] = -1; }
    for (i64 r = 0; r < h; r++)
        for (i64 c = 0; c < w; c++) {
            int32_t l = label[r * w + c];
            if (l < 0 || l >= L) continue;
            i64 *b = bb + 4 * l;
            if (r < b[0]) b[0] = r;
            if (r > b[1]) b[1] = r;
            if (c < b[2]) b[2] = c;
            if (c > b[3]) b[3] = c;
            if (want[r * w + c]) has_want[l] = 1;
        }
    if (depth_change_factor > 0) {
        /* chessboard distance to the nearest edge pixel (two raster passes) */
        dist = (int32_t *)malloc(sizeof(int32_t) * n);
        if (!dist) { free(bb); free(has_want); return -1; }
        const int32_t BIG = 1 << 29;
        for (i64 r = 0; r < h; r++)
            for (i64 c = 0; c < w; c++) {
                i64 p = r * w + c;
                int32_t l = label[p];
                int edge = 0;
                if (l >= 0) {
                    double z = xyz[3 * p + 2], lim = depth_change_factor * fabs(z);
                    i64 nb[4] = {c > 0 ? p - 1 : -1, c + 1 < w ? p + 1 : -1, r > 0 ? p - w : -1, r + 1 < h ? p + w : -1};
                    for (int k = 0; k < 4; k++)
                        if (nb[k] >= 0 && label[nb[k]] == l && fabs(xyz[3 * nb[k] + 2] - z) > lim) edge = 1;
                }
                dist[p] = edge ? 0 : BIG;
            }
        for (i64 r = 0; r < h; r++)
            for (i64 c = 0; c < w; c++) {
                i64 p = r * w + c;
                int32_t d = dist[p];
                if (c > 0 && dist[p - 1] + 1 < d) d = dist[p - 1] + 1;
                if (r > 0) {
                    if (dist[p - w] + 1 < d) d = dist[p - w] + 1;
                    if (c > 0 && dist[p - w - 1] + 1 < d) d = dist[p - w - 1] + 1;
                    if (c + 1 < w && dist[p - w + 1] + 1 < d) d = dist[p - w + 1] + 1;
                }
                dist[p] = d;
            }
        for (i64 r = h - 1; r >= 0; r--)
            for (i64 c = w - 1; c >= 0; c--) {
                i64 p = r * w + c;
                int32_t d = dist[p];
                if (c + 1 < w && dist[p + 1] + 1 < d) d = dist[p + 1] + 1;
                if (r + 1 < h) {
                    if (dist[p + w] + 1 < d) d = dist[p + w] + 1;
                    if (c + 1 < w && dist[p + w + 1] + 1 < d) d = dist[p + w + 1] + 1;
                    if (c > 0 && dist[p + w - 1] + 1 < d) d = dist[p + w - 1] + 1;
                }
                dist[p] = d;
            }
    }
    i64 max_area = 0;
    for (i64 l = 0; l < L; l++) {
        if (!has_want[l]) continue;
        i64 area = (bb[4 * l + 1] - bb[4 * l] + 2) * (bb[4 * l + 3] - bb[4 * l + 2] + 2);
        if (area > max_area) max_area = area;
    }
    double *S = (double *)malloc(sizeof(double) * 10 * max_area);
    if (!S) { free(bb); free(has_want); free(dist); return -1; }
    for (i64 l = 0; l < L; l++) {
        if (!has_want[l]) continue;
        const i64 r0 = bb[4 * l], r1 = bb[4 * l + 1], c0 = bb[4 * l + 2], c1 = bb[4 * l + 3];
        const i64 bh = r1 - r0 + 1, bw = c1 - c0 + 1, W = bw + 1;
        /* shift by one point of the label so the sums stay well conditioned */
        double sx = 0, sy = 0, sz = 0;
        for (i64 r = r0, found = 0; r <= r1 && !found; r++)
            for (i64 c = c0; c <= c1; c++)
                if (label[r * w + c] == l) { i64 p = r * w + c; sx = xyz[3 * p]; sy = xyz[3 * p + 1]; sz = xyz[3 * p + 2]; found = 1; break; }
        memset(S, 0, sizeof(double) * 10 * W); /* first row of the integral image */
        for (i64 r = 0; r < bh; r++) {
            double acc[10] = {0};
            double *row = S + 10 * (r + 1) * W, *up = S + 10 * r * W;
            for (int k = 0; k < 10; k++) row[k] = 0.0;
            for (i64 c = 0; c < bw; c++) {
                i64 p = (r + r0) * w + (c + c0);
                if (label[p] == l) {
                    double x = xyz[3 * p] - sx, y = xyz[3 * p + 1] - sy, z = xyz[3 * p + 2] - sz;
                    acc[0] += 1.0; acc[1] += x; acc[2] += y; acc[3] += z;
                    acc[4] += x * x; acc[5] += x * y; acc[6] += x * z;
                    acc[7] += y * y; acc[8] += y * z; acc[9] += z * z;
                }
                double *o = row + 10 * (c + 1);
                const double *u = up + 10 * (c + 1);
                for (int k = 0; k < 10; k++) o[k] = u[k] + acc[k];
            }
        }
        for (i64 r = r0; r <= r1; r++)
            for (i64 c = c0; c <= c1; c++) {
                i64 p = r * w + c;
                if (label[p] != l || !want[p]) continue;
                double z = xyz[3 * p + 2];
                if (!(z > 0) || !isfinite(z)) continue;
                double hu = floor(radius * fx / z), hv = floor(radius * fy / z);
                if (hu > (double)max_half) hu = (double)max_half;
                if (hv > (double)max_half) hv = (double)max_half;
                i64 ku = (i64)hu, kv = (i64)hv;
                if (ku < 1) ku = 1;
                if (kv < 1) kv = 1;
                if (dist) {
                    i64 d = dist[p];
                    if (d < 1) continue; /* on a depth-change edge: NaN, as PCL */
                    if (ku > d) ku = d;
                    if (kv > d) kv = d;
                }
                i64 ra = r - r0 - kv, rb = r - r0 + kv + 1, ca = c - c0 - ku, cb = c - c0 + ku + 1;
                if (ra < 0) ra = 0;
                if (ca < 0) ca = 0;
                if (rb > bh) rb = bh;
                if (cb > bw) cb = bw;
                const double *A = S + 10 * (rb * W + cb), *B = S + 10 * (ra * W + cb);
                const double *C = S + 10 * (rb * W + ca), *D = S + 10 * (ra * W + ca);
                double s[10];
                for (int k = 0; k < 10; k++) s[k] = A[k] - B[k] - C[k] + D[k];
                double cnt = s[0];
                if (cnt < (double)min_count - 0.5) continue;
                double mx = s[1] / cnt, my = s[2] / cnt, mz = s[3] / cnt;
                double nrm[3];
                if (smallest_eigenvector(s[4] / cnt - mx * mx, s[5] / cnt - mx * my, s[6] / cnt - mx * mz,
                                         s[7] / cnt - my * my, s[8] / cnt - my * mz, s[9] / cnt - mz * mz,
                                         nrm, NULL) != 0)
                    continue;
                double vx = viewpoint[0] - xyz[3 * p], vy = viewpoint[1] - xyz[3 * p + 1], vz = viewpoint[2] - z;
                if (vx * nrm[0] + vy * nrm[1] + vz * nrm[2] < 0) { nrm[0] = -nrm[0]; nrm[1] = -nrm[1]; nrm[2] = -nrm[2]; }
                out[3 * p] = nrm[0]; out[3 * p + 1] = nrm[1]; out[3 * p + 2] = nrm[2];
            }
    }
    free(S); free(bb); free(has_want); free(dist);
    return 0;
}

/* Grid connectivity: Euclidean chaining with candidate neighbours looked up on the image.   */
/*                                                                                          */
/* Two masked pixels are linked when their points are strictly closer than tol (the strict  */
/* test of PCL's radius search) and                                                         */
/*  - they are within `window` pixels of each other (Chebyshev), or                          */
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
void occ_plane_counts(const double *pts, i64 m, const double *planes, i64 k, double dist, i64 *counts) {
    for (i64 j = 0; j < k; j++) {
        const double a = planes[4 * j], b = planes[4 * j + 1], c = planes[4 * j + 2], d = planes[4 * j + 3];
        i64 cnt = 0;
        for (i64 i = 0; i < m; i++) {
            double e = a * pts[3 * i] + b * pts[3 * i + 1] + c * pts[3 * i + 2] + d;
            cnt += (e < dist) & (e > -dist);
        }
        counts[j] = cnt;
    }
}

/* Inliers of one plane (strict |distance| < dist) over all points, written to inliers (m)   */
/* uint8, and their moments: mom = [count, sx, sy, sz, sxx, sxy, sxz, syy, syz, szz] about   */
/* the point shift (3). Returns how many inlier flags changed from the previous contents.   */
i64 occ_plane_inliers(const double *pts, i64 m, const double *plane, double dist, const double *shift,
                      uint8_t *inliers, double *mom) {
    const double a = plane[0], b = plane[1], c = plane[2], d = plane[3];
    for (int k = 0; k < 10; k++) mom[k] = 0.0;
    i64 changed = 0;
    for (i64 i = 0; i < m; i++) {
        double x = pts[3 * i], y = pts[3 * i + 1], z = pts[3 * i + 2];
        double e = a * x + b * y + c * z + d;
        uint8_t in = (e < dist) & (e > -dist);
        changed += in != inliers[i];
        inliers[i] = in;
        if (in) {
            x -= shift[0]; y -= shift[1]; z -= shift[2];
            mom[0] += 1.0; mom[1] += x; mom[2] += y; mom[3] += z;
            mom[4] += x * x; mom[5] += x * y; mom[6] += x * z; mom[7] += y * y; mom[8] += y * z; mom[9] += z * z;
        }
    }
    return changed;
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

/* The file is an extension module only so that `pip install` builds it; it has no Python API. */
static struct PyModuleDef native_module = {PyModuleDef_HEAD_INIT, "_native",
                                           "occlude's compiled kernels (called through ctypes).", -1,
                                           NULL, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&native_module); }
