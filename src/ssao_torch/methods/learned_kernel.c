/* Method "learned"'s per-sample features (learned.py's _tap_features) in one pass of C per
 * row, for the calls that need no gradient, perspective camera, float32 (built and loaded by
 * ssao_torch.native; called by ssao_torch.methods.learned_native).
 *
 * Per pixel p (depth z_p, normal n, its frame t, b from Duff et al. 2017's orthonormal
 * basis) and kernel sample s_k: q = p + R (s_k.x t + s_k.y b + s_k.z n), projected with K
 * and read bilinearly from the depth buffer (clamp-to-edge) as z_b; a = (q_z - z_b) / R and
 * b = (z_p - z_b) / R give tanh(4 a), tanh(a), tanh(b). Every operation follows the tensor
 * code's order of float32 operations (no fused multiply-adds: -ffp-contract=off; tanh and
 * exp are Cephes' polynomials), so that the two agree to float rounding.
 */
#include "point_kernel.h"

/* tanh(x) without a call: Cephes' tanhf (S. Moshier): a polynomial below 0.625, else
 * 1 - 2 / (exp(2 |x|) + 1) with its sign; 1 beyond 9 (float rounding). */
static inline float tanh_f(float x) {
    const float ax = fabsf(x);
    const float z = x * x;
    const float small = ((((-5.70498872745e-3f * z + 2.06390887954e-2f) * z - 5.37397155531e-2f) * z
                          + 1.33314422036e-1f) * z - 3.33332819422e-1f) * z * x + x;
    const float big = 1.0f - 2.0f / (exp_f(2.0f * min_f(ax, 9.0f)) + 1.0f);
    const float signed_big = x < 0.0f ? -big : big;
    return ax < 0.625f ? small : signed_big;
}

/* depth: (H, W) the buffer (background filled); points, normals: (3, H, W); k: K's fx, skew,
 * cx, fy, cy; radius: R in the frame's unit; kernel: (samples, 3); rows [r0, r1) of out:
 * (3 samples, rows, W), sample-major, holding the image's rows [first, first + rows).
 * Returns 0. */
BAND_FUNCTION learned_taps_rows_band(const float *restrict depth, const float *restrict points,
                                     const float *restrict normals, int h, int w, const float *restrict k,
                                     float radius, const float *restrict kernel, int samples, int r0, int r1,
                                     int first, int rows, float *restrict out) {
    const long plane = (long)h * w, band = (long)rows * w;
    const Camera camera = make_camera(k);
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w, at = (long)(v - first) * w;
        for (int s = 0; s < samples; ++s) {
            const float sx = kernel[3 * s], sy = kernel[3 * s + 1], sz = kernel[3 * s + 2];
            float *restrict f0 = out + (3L * s) * band + at, *restrict f1 = f0 + band, *restrict f2 = f1 + band;
#pragma GCC ivdep
            for (int u = 0; u < w; ++u) {  /* the three stores alias no input: it vectorises */
                const long i = row + u;
                const float nx = normals[i], ny = normals[plane + i], nz = normals[2 * plane + i];
                float t[3], b[3];
                tangent_frame(nx, ny, nz, t, b);
                /* the sample's offset and point */
                const float ox = (sx * t[0] + sy * b[0]) + sz * nx;
                const float oy = (sx * t[1] + sy * b[1]) + sz * ny;
                const float oz = (sx * t[2] + sy * b[2]) + sz * nz;
                const float zp = depth[i];
                const float qx = points[i] + radius * ox, qy = points[plane + i] + radius * oy;
                const float qz = points[2 * plane + i] + radius * oz;
                const float zb = depth_at_point(depth, h, w, &camera, qx, qy, qz, zp);
                const float behind = (qz - zb) / radius, in_front = (zp - zb) / radius;
                f0[u] = tanh_f(4.0f * behind), f1[u] = tanh_f(behind), f2[u] = tanh_f(in_front);
            }
        }
    }
    return 0;
}

/* learned_taps_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int learned_taps_rows(const float *restrict depth, const float *restrict points, const float *restrict normals, int h,
                      int w, const float *restrict k, float radius, const float *restrict kernel, int samples, int r0,
                      int r1, int first, int rows, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               learned_taps_rows_band(depth, points, normals, h, w, k, radius, kernel, samples, band_r0, band_r1,
                                      first, rows, out));
    return status;
}
