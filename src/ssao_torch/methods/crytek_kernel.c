/* Method "crytek" (Mittring 2007), hard mode, perspective camera, float32: crytek.py's
 * samples in one pass of C per row, for the calls that need no gradient (built and loaded by
 * ssao_torch.native; called by ssao_torch.methods.crytek_native).
 *
 * Per pixel p (depth z_p, its reflection vector m) and kernel sample s_k: the sample
 * reflected about m, s - 2 (s . m) m, placed at q = p + R s, projected and read bilinearly
 * (point_kernel.h); it votes 1 where the buffer lies behind q (within the bias), 0 in front,
 * 0.5 where the occluder lies more than R in front of the pixel; the visibility is
 * 1 - strength (1 - 2 mean vote), clamped to [0, 1]. In the tensor code's order of float32
 * operations (no fused multiply-adds: -ffp-contract=off), so that the two agree to float
 * rounding.
 */
#include "point_kernel.h"

/* depth: (H, W) the buffer (background filled); points: (3, H, W); mirror: (3, H, W) the
 * reflection vectors; k: K's fx, skew, cx, fy, cy; radius: R in the frame's unit; kernel:
 * (samples, 3); params: bias (a fraction of R), strength; rows [r0, r1) of out (H, W), the
 * visibility before the blur. Returns 0, or 1 where memory for a row was refused. */
BAND_FUNCTION crytek_rows_band(const float *restrict depth, const float *restrict points,
                               const float *restrict mirror, int h, int w, const float *restrict k, float radius,
                               const float *restrict kernel, int samples, const float *restrict params, int r0,
                               int r1, float *restrict out) {
    const long plane = (long)h * w;
    const Camera camera = make_camera(k);
    const float bias_r = params[0] * radius, strength = params[1];
    float *access = malloc(sizeof(float) * (size_t)w);
    if (access == NULL)
        return 1;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        for (int u = 0; u < w; ++u)
            access[u] = 0.0f;
        for (int s = 0; s < samples; ++s) {
            const float sx = kernel[3 * s], sy = kernel[3 * s + 1], sz = kernel[3 * s + 2];
#pragma GCC ivdep
            for (int u = 0; u < w; ++u) {  /* access, the one store, aliases no input: it vectorises */
                const long i = row + u;
                const float mx = mirror[i], my = mirror[plane + i], mz = mirror[2 * plane + i];
                const float twice = 2.0f * ((sx * mx + sy * my) + sz * mz);  /* reflect(s, m) */
                const float rx = sx - twice * mx, ry = sy - twice * my, rz = sz - twice * mz;
                const float zp = depth[i];
                const float qx = points[i] + radius * rx, qy = points[plane + i] + radius * ry;
                const float qz = points[2 * plane + i] + radius * rz;
                const float zb = depth_at_point(depth, h, w, &camera, qx, qy, qz, zp);
                const float free = (zb - qz) + bias_r > 0.0f ? 1.0f : 0.0f;
                const float in_range = radius - (zp - zb) > 0.0f ? 1.0f : 0.0f;
                access[u] = access[u] + (0.5f + (free - 0.5f) * in_range);
            }
        }
        for (int u = 0; u < w; ++u) {
            const float occlusion = 1.0f - 2.0f * access[u] / (float)samples;
            out[row + u] = min_f(max_f(1.0f - strength * occlusion, 0.0f), 1.0f);
        }
    }
    free(access);
    return 0;
}

/* crytek_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int crytek_rows(const float *restrict depth, const float *restrict points, const float *restrict mirror, int h, int w,
                const float *restrict k, float radius, const float *restrict kernel, int samples,
                const float *restrict params, int r0, int r1, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               crytek_rows_band(depth, points, mirror, h, w, k, radius, kernel, samples, params, band_r0, band_r1,
                                out));
    return status;
}
