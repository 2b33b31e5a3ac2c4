/* Method "hemisphere" (Chapman 2011), hard mode, perspective camera, float32: hemisphere.py's
 * samples (steps 3-6 of its docstring) in one pass of C per row, for the calls that need no
 * gradient (built and loaded by ssao_torch.native; called by
 * ssao_torch.methods.hemisphere_native).
 *
 * Per pixel p (depth z_p, normal n, its tangent frame turned by the pixel's angle) and kernel
 * sample s_k: q = p + R TBN s_k, projected and read bilinearly (point_kernel.h); occluded
 * where the buffer lies in front of q by more than the bias, range-checked by
 * smoothstep(0, 1, R / |z_p - z_b|); the visibility (1 - strength * mean) clamped to [0, 1],
 * to the power. In the tensor code's order of float32 operations (no fused multiply-adds:
 * -ffp-contract=off), so that the two agree to float rounding.
 */
#include "point_kernel.h"

/* depth: (H, W) the buffer (background filled); points, normals: (3, H, W); turn: (2, H, W)
 * the cosine and sine of each pixel's angle; k: K's fx, skew, cx, fy, cy; radius: R in the
 * frame's unit; kernel: (samples, 3); params: bias (a fraction of R), strength, power; rows
 * [r0, r1) of out (H, W), the visibility before the blur. Returns 0, or 1 where memory for
 * a row was refused. */
BAND_FUNCTION hemisphere_rows_band(const float *restrict depth, const float *restrict points,
                                   const float *restrict normals, const float *restrict turn, int h, int w,
                                   const float *restrict k, float radius, const float *restrict kernel, int samples,
                                   const float *restrict params, int r0, int r1, float *restrict out) {
    const long plane = (long)h * w;
    const Camera camera = make_camera(k);
    const float bias_r = params[0] * radius, strength = params[1], power = params[2];
    float *occlusion = malloc(sizeof(float) * (size_t)w);
    if (occlusion == NULL)
        return 1;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        for (int u = 0; u < w; ++u)
            occlusion[u] = 0.0f;
        for (int s = 0; s < samples; ++s) {
            const float sx = kernel[3 * s], sy = kernel[3 * s + 1], sz = kernel[3 * s + 2];
#pragma GCC ivdep
            for (int u = 0; u < w; ++u) {  /* occlusion, the one store, aliases no input: it vectorises */
                const long i = row + u;
                const float nx = normals[i], ny = normals[plane + i], nz = normals[2 * plane + i];
                float t0[3], b0[3];
                tangent_frame(nx, ny, nz, t0, b0);
                const float ca = turn[i], sa = turn[plane + i];  /* hemisphere.py's tangent_frames */
                const float tx = ca * t0[0] + sa * b0[0], ty = ca * t0[1] + sa * b0[1], tz = ca * t0[2] + sa * b0[2];
                const float bx = ca * b0[0] - sa * t0[0], by = ca * b0[1] - sa * t0[1], bz = ca * b0[2] - sa * t0[2];
                const float ox = (sx * tx + sy * bx) + sz * nx;
                const float oy = (sx * ty + sy * by) + sz * ny;
                const float oz = (sx * tz + sy * bz) + sz * nz;
                const float zp = depth[i];
                const float qx = points[i] + radius * ox, qy = points[plane + i] + radius * oy;
                const float qz = points[2 * plane + i] + radius * oz;
                const float zb = depth_at_point(depth, h, w, &camera, qx, qy, qz, zp);
                const float occluded = (qz - zb) - bias_r > 0.0f ? 1.0f : 0.0f;
                /* smoothstep(0, 1, R / |dz|), R / |dz| clamped to 1 as R / max(|dz|, R) */
                const float x = radius / (radius + max_f(fabsf(zp - zb) - radius, 0.0f));
                occlusion[u] = occlusion[u] + occluded * ((x * x) * (3.0f - 2.0f * x));
            }
        }
        for (int u = 0; u < w; ++u) {
            const float mean = occlusion[u] / (float)samples;
            out[row + u] = min_f(max_f(1.0f - strength * mean, 0.0f), 1.0f);
        }
        if (power != 1.0f)  /* the guard of a positive base, then the power */
            for (int u = 0; u < w; ++u)
                out[row + u] = powf(max_f(out[row + u], 1e-12f), power);
    }
    free(occlusion);
    return 0;
}

/* hemisphere_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int hemisphere_rows(const float *restrict depth, const float *restrict points, const float *restrict normals,
                    const float *restrict turn, int h, int w, const float *restrict k, float radius,
                    const float *restrict kernel, int samples, const float *restrict params, int r0, int r1,
                    float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               hemisphere_rows_band(depth, points, normals, turn, h, w, k, radius, kernel, samples, params, band_r0,
                                    band_r1, out));
    return status;
}
