/* Method "auerbach" (M. Auerbach 2008, the depth-ratio kernel), hard mode, float32, with a
 * world radius or the 2008 shader's pixel radii: auerbach.py's sixteen taps in one pass of C
 * per row, for the calls that need no gradient (built and loaded by ssao_torch.native;
 * called by ssao_torch.methods.auerbach_native).
 *
 * Per pixel (u, v) of stored depth D: the jitter d = ((u + 1/2) mod 8) + ((v + 1/2) mod 8) + 1
 * times the pixel's scale (the radius in pixels over 32, or 1 without a radius); for each of the 8 offsets
 * o = j (cos a, sin a) d, the opposite taps q+ = sqrt(D(t + o)), q- = sqrt(D(t - o)) (the
 * buffer read bilinearly, clamp-to-edge, then the root) and the ratio r = p / q+ - q- / p,
 * p = sqrt(D(t)); 30 r where 0.001 < r < 0.05; the visibility is 1 - strength occ / 16,
 * clamped to [0, 1]. In the tensor code's order of float32 operations (no fused
 * multiply-adds: -ffp-contract=off), so that the two agree to float rounding.
 */
#include "point_kernel.h"

/* The buffer (H, W) at pixel coordinates (x, y) (point_kernel.h's bilinear read). */
static inline float read_buffer(const float *restrict depth, int h, int w, float x, float y) {
    const Bilinear t = bilinear_at(h, w, x, y);
    return bilinear_read(depth, &t);
}

/* depth: (H, W) the stored depth (finite, > 0); scale: (H, W) each pixel's offset factor
 * (1: the 2008 shader's pixel radii); unit: (16, 2) the offsets per pixel of jitter, the q+
 * taps then the q- taps; strength; raw: 1 for the accumulated occlusion occ itself
 * (api.py's auerbach_occlusion), 0 for the visibility; rows [r0, r1) of out (H, W), before
 * the blur. Returns 0, or 1 where memory for a row was refused. */
BAND_FUNCTION auerbach_rows_band(const float *restrict depth, const float *restrict scale, const float *restrict unit,
                                 int h, int w, float strength, int raw, int r0, int r1, float *restrict out) {
    float *occ = malloc(sizeof(float) * (size_t)w);
    if (occ == NULL)
        return 1;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        const float fv = (float)v;
        const float dv_part = (float)(v & 7) + 0.5f;
        for (int u = 0; u < w; ++u)
            occ[u] = 0.0f;
        for (int k = 0; k < 8; ++k) {
            const float ax = unit[2 * k], ay = unit[2 * k + 1], bx = unit[2 * (k + 8)], by = unit[2 * (k + 8) + 1];
#pragma GCC ivdep
            for (int u = 0; u < w; ++u) {  /* occ, the one store, aliases no input: it vectorises */
                const float fu = (float)u;
                const float du_part = (float)(u & 7) + 0.5f;  /* (u + 1/2) mod 8, exactly */
                const float jitter = ((du_part + dv_part) + 1.0f) * scale[row + u];
                const float p = sqrtf(depth[row + u]);
                const float q_plus = sqrtf(read_buffer(depth, h, w, fu + ax * jitter, fv + ay * jitter));
                const float q_minus = sqrtf(read_buffer(depth, h, w, fu + bx * jitter, fv + by * jitter));
                const float r = p / q_plus - q_minus / p;
                const float in_window = (r > 0.001f) & (r < 0.05f) ? 1.0f : 0.0f;
                occ[u] = occ[u] + (30.0f * r) * in_window;
            }
        }
        for (int u = 0; u < w; ++u)
            out[row + u] = raw ? occ[u] : min_f(max_f(1.0f - strength * occ[u] / 16.0f, 0.0f), 1.0f);
    }
    free(occ);
    return 0;
}

/* auerbach_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int auerbach_rows(const float *restrict depth, const float *restrict scale, const float *restrict unit, int h, int w,
                  float strength, int raw, int r0, int r1, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               auerbach_rows_band(depth, scale, unit, h, w, strength, raw, band_r0, band_r1, out));
    return status;
}
