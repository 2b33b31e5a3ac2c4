/* Normals reconstructed from view-space points: camera.py's normals_from_depth (with its
 * background mask and far point) in one pass of C per row, for the calls that need no
 * gradient (built and loaded by ssao_torch.native; called by ssao_torch.normals_native).
 *
 * Per pixel and axis, the one-sided difference towards the pixel's own surface: of the
 * forward and the backward difference, the one whose two neighbours predict the pixel's
 * 1 / z (z orthographic) better (Wu 2021), or, next to the border or to background, the
 * one with the smaller depth difference (Turanszki 2019); the first and last pixel have
 * one side. Then n = normalize(dv x du), turned towards the camera. Background points are
 * moved to (far, far, far) first and their normal is -z, as the tensor code does. Every
 * operation follows the tensor code's order of float32 operations (no fused multiply-adds:
 * -ffp-contract=off), so that the two agree to float rounding.
 */
#include "methods/slice_kernel.h"  /* OVER_BANDS, and math.h, stdlib.h */

/* Inlined into each loop copy, so that the loops hold no call (GCC and clang). */
#define INLINE static inline __attribute__((always_inline))

typedef struct {
    float x, y, z;
} V3;

/* The rule of one axis at one pixel: no neighbour, one side only, the smaller depth
 * difference, or the prediction of 1 / z from two neighbours each way. */
enum { ZERO, FORWARD, BACKWARD, SMALLER, PREDICT };

INLINE int axis_rule(int i, int n) {
    if (n < 2)
        return ZERO;
    if (i == 0)
        return FORWARD;
    if (i == n - 1)
        return BACKWARD;
    return (n >= 5 && i >= 2 && i <= n - 3) ? PREDICT : SMALLER;
}

INLINE V3 sub3(V3 a, V3 b) {
    V3 d = {a.x - b.x, a.y - b.y, a.z - b.z};
    return d;
}

INLINE float dot3(V3 a, V3 b) { return (a.x * b.x + a.y * b.y) + a.z * b.z; }

/* Point i of the plane-major (3, H, W) points (px, py, pz: its planes), or (far, far, far)
 * on the background. */
INLINE V3 point_at(const float *restrict px, const float *restrict py, const float *restrict pz,
                   const int *restrict valid, int i, float far) {
    const float x = px[i], y = py[i], z = pz[i];  /* read, then selected */
    const int ok = valid[i] != 0;
    V3 p = {ok ? x : far, ok ? y : far, ok ? z : far};
    return p;
}

/* The one-sided difference at c from its neighbours m2, m1 (before) and p1, p2 (after);
 * around: all four are foreground. Reads beyond the view are clamped by the caller and
 * unused by the rules that have no neighbour there. */
INLINE V3 one_sided(V3 m1, V3 c, V3 p1, float wm2, float wm1, float wc, float wp1, float wp2, int around,
                    const int rule) {
    const V3 forward = sub3(p1, c), backward = sub3(c, m1);
    if (rule == ZERO) {
        V3 zero = {0.0f, 0.0f, 0.0f};
        return zero;
    }
    if (rule == FORWARD)
        return forward;
    if (rule == BACKWARD)
        return backward;
    int pick = fabsf(forward.z) <= fabsf(backward.z);
    if (rule == PREDICT) {
        const float ahead = fabsf((2.0f * wp1 - wp2) - wc), behind = fabsf((2.0f * wm1 - wm2) - wc);
        pick = around ? ahead <= behind : pick;
    }
    const V3 picked = {pick ? forward.x : backward.x, pick ? forward.y : backward.y, pick ? forward.z : backward.z};
    return picked;  /* selected by component: a struct select would be a branch the loop cannot vectorise */
}

/* Pixel (v, u)'s normal into out (3, H, W), its axes' rules given; wz: 1 / z (z for an
 * orthographic camera) of every point (background moved to far) of rows base / w on. */
INLINE void pixel_normal(const float *restrict points, const int *restrict valid, const float *restrict wz,
                         long base, int h, int w, float far, int ortho, int v, int u, const int row_rule,
                         const int col_rule, float *restrict out) {
    const long plane = (long)h * w;
    const float *restrict px = points, *restrict py = points + plane, *restrict pz = points + 2 * plane;
    const int i = v * w + u;  /* a view has fewer than 2^31 pixels */
    /* neighbours' indices clamped into the view (a rule that reads them has them) */
    const int um2 = v * w + (u >= 2 ? u - 2 : 0), um1 = v * w + (u >= 1 ? u - 1 : 0);
    const int up1 = v * w + (u + 1 < w ? u + 1 : w - 1), up2 = v * w + (u + 2 < w ? u + 2 : w - 1);
    const int vm2 = (v >= 2 ? v - 2 : 0) * w + u, vm1 = (v >= 1 ? v - 1 : 0) * w + u;
    const int vp1 = (v + 1 < h ? v + 1 : h - 1) * w + u, vp2 = (v + 2 < h ? v + 2 : h - 1) * w + u;
    const V3 c = point_at(px, py, pz, valid, i, far);
    const int col_around = (valid[um2] != 0) & (valid[um1] != 0) & (valid[up1] != 0) & (valid[up2] != 0);
    const int row_around = (valid[vm2] != 0) & (valid[vm1] != 0) & (valid[vp1] != 0) & (valid[vp2] != 0);
    const V3 du = one_sided(point_at(px, py, pz, valid, um1, far), c, point_at(px, py, pz, valid, up1, far),
                            wz[um2 - base], wz[um1 - base], wz[i - base], wz[up1 - base], wz[up2 - base], col_around,
                            col_rule);
    const V3 dv = one_sided(point_at(px, py, pz, valid, vm1, far), c, point_at(px, py, pz, valid, vp1, far),
                            wz[vm2 - base], wz[vm1 - base], wz[i - base], wz[vp1 - base], wz[vp2 - base], row_around,
                            row_rule);
    const V3 n = {dv.y * du.z - dv.z * du.y, dv.z * du.x - dv.x * du.z, dv.x * du.y - dv.y * du.x};
    /* orient_normals: a zero vector faces the eye; normalised; flipped to face the camera */
    const V3 view = {ortho ? 0.0f : c.x, ortho ? 0.0f : c.y, ortho ? 1.0f : c.z};
    const float eps = 1e-12f, eps2 = 1e-24f;
    const float view_length = fmaxf(sqrtf(dot3(view, view)), eps);
    const V3 to_eye = {-view.x / view_length, -view.y / view_length, -view.z / view_length};
    const int degenerate = dot3(n, n) <= eps2;
    V3 safe = {degenerate ? to_eye.x : n.x, degenerate ? to_eye.y : n.y, degenerate ? to_eye.z : n.z};
    const float inv = 1.0f / sqrtf(fmaxf(dot3(safe, safe), eps2));
    safe.x = safe.x * inv, safe.y = safe.y * inv, safe.z = safe.z * inv;
    const float sign = dot3(safe, view) > 0.0f ? -1.0f : 1.0f;
    const int ok = valid[i] != 0;  /* the background's normal faces the camera: -z */
    out[i] = ok ? safe.x * sign : 0.0f, out[plane + i] = ok ? safe.y * sign : 0.0f;
    out[2 * plane + i] = ok ? safe.z * sign : -1.0f;
}

/* One row, its row rule a constant (the caller's copy): the interior columns with one rule
 * in a loop without a branch on it, the two columns at either end by their own. */
INLINE void normal_row(const float *restrict points, const int *restrict valid, const float *restrict wz, long base,
                       int h, int w, float far, int ortho, int v, const int row_rule, float *restrict out) {
    const int inner = w >= 5 ? w - 2 : 2;  /* columns [2, w - 2) predict, when there are five or more */
    for (int u = 0; u < w && u < 2; ++u)
        pixel_normal(points, valid, wz, base, h, w, far, ortho, v, u, row_rule, axis_rule(u, w), out);
    for (int u = 2; u < inner; ++u)
        pixel_normal(points, valid, wz, base, h, w, far, ortho, v, u, row_rule, PREDICT, out);
    for (int u = inner > 2 ? inner : 2; u < w; ++u)
        pixel_normal(points, valid, wz, base, h, w, far, ortho, v, u, row_rule, axis_rule(u, w), out);
}

/* Rows [r0, r1) of one view. points: (3, H, W) view-space positions; valid: (H, W) the
 * foreground mask, ints 0 or 1 (a float loop vectorises with int lanes, not with bytes);
 * far: where background points are moved; ortho: 1 for an orthographic camera (extrapolate
 * z; the view direction +z); out: (3, H, W) unit normals. Returns 0, or 1 where memory for
 * the band's 1 / z was refused. */
BAND_FUNCTION normals_rows_band(const float *restrict points, const int *restrict valid, int h, int w, float far,
                                int ortho, int r0, int r1, float *restrict out) {
    /* 1 / z (z orthographic) of the rows the band reads, two beyond it each way: one division
     * per point instead of one per point and neighbour */
    const int lo = r0 >= 2 ? r0 - 2 : 0, hi = r1 + 2 < h ? r1 + 2 : h;
    const long base = (long)lo * w, count = (long)(hi - lo) * w;
    float *wz = malloc(sizeof(float) * (size_t)(count > 0 ? count : 1));
    if (wz == NULL)
        return 1;
    const float *restrict pz = points + 2 * (long)h * w;
    for (long j = 0; j < count; ++j) {
        const float z = valid[base + j] != 0 ? pz[base + j] : far;
        wz[j] = ortho ? z : 1.0f / z;
    }
    for (int v = r0; v < r1; ++v) {
        switch (axis_rule(v, h)) {
        case ZERO: normal_row(points, valid, wz, base, h, w, far, ortho, v, ZERO, out); break;
        case FORWARD: normal_row(points, valid, wz, base, h, w, far, ortho, v, FORWARD, out); break;
        case BACKWARD: normal_row(points, valid, wz, base, h, w, far, ortho, v, BACKWARD, out); break;
        case SMALLER: normal_row(points, valid, wz, base, h, w, far, ortho, v, SMALLER, out); break;
        default: normal_row(points, valid, wz, base, h, w, far, ortho, v, PREDICT, out); break;
        }
    }
    free(wz);
    return 0;
}

/* normals_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int normals_rows(const float *restrict points, const int *restrict valid, int h, int w, float far, int ortho, int r0,
                 int r1, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               normals_rows_band(points, valid, h, w, far, ortho, band_r0, band_r1, out));
    return status;
}
