/* Method "sao" (Alchemy AO, McGuire et al. 2011, with SAO's spiral, McGuire, Mara, Luebke
 * 2012), hard mode, no point pyramid, float32: sao.py's spiral taps in one pass of C per row,
 * for the calls that need no gradient (built and loaded by ssao_torch.native; called by
 * ssao_torch.methods.sao_native).
 *
 * Per pixel C (normal n, bias beta z, screen radius R_px) and spiral tap i: fraction
 * alpha_i = (i + 1/2) / s, angle theta_i = 2 pi alpha_i turns + phi, the view-space point Q
 * read bilinearly (clamp-to-edge) at alpha_i R_px (cos, sin) theta_i pixels away, dropped
 * off screen; v = Q - C adds max(0, v.n - beta z) R / (v.v + eps R^2) where |v| < R; the
 * visibility is max(0, 1 - 2 sigma / s sum) to the power. In the tensor code's order of
 * float32 operations (no fused multiply-adds: -ffp-contract=off; sin and cos are Cephes'
 * polynomials), so that the two agree to float rounding.
 */
#include "point_kernel.h"

/* points, normals: (3, H, W); depth: (H, W) (background filled); radius_px: (H, W) R in
 * pixels at each pixel; rotation: (H, W) phi; radius: R in the frame's unit; params:
 * samples, turns, bias, eps R^2, 2 sigma / s, power; rows [r0, r1) of out (H, W), the
 * visibility before the blur. Returns 0, or 1 where memory for a row was refused. */
BAND_FUNCTION sao_rows_band(const float *restrict points, const float *restrict normals, const float *restrict depth,
                            const float *restrict radius_px, const float *restrict rotation, int h, int w,
                            float radius, const float *restrict params, int r0, int r1, float *restrict out) {
    const long plane = (long)h * w;
    const int samples = (int)params[0];
    const float turns = params[1], bias = params[2], eps = params[3], scale = params[4], power = params[5];
    const float r2 = radius * radius, last_u = (float)w - 0.5f, last_v = (float)h - 0.5f;
    const float *restrict px = points, *restrict py = points + plane, *restrict pz = points + 2 * plane;
    float *total = malloc(sizeof(float) * (size_t)w);
    if (total == NULL)
        return 1;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        const float fv = (float)v;
        for (int u = 0; u < w; ++u)
            total[u] = 0.0f;
        for (int i = 0; i < samples; ++i) {
            const float alpha = ((float)i + 0.5f) / (float)samples;
            const float spin = (6.28318530717958648f * alpha) * turns;
#pragma GCC ivdep
            for (int u = 0; u < w; ++u) {  /* total, the one store, aliases no input: it vectorises */
                const long c = row + u;
                float sn, cs;
                sin_cos(spin + rotation[c], &sn, &cs);
                const float reach = alpha * radius_px[c];
                const float tu = (float)u + reach * cs, tv = fv + reach * sn;
                const int inside = (tu > -0.5f) & (tu < last_u) & (tv > -0.5f) & (tv < last_v);
                const Bilinear t = bilinear_at(h, w, tu, tv);  /* the three coordinates, one set of weights */
                const float qx = bilinear_read(px, &t), qy = bilinear_read(py, &t), qz = bilinear_read(pz, &t);
                const float vx = qx - px[c], vy = qy - py[c], vz = qz - pz[c];
                const float vv = (vx * vx + vy * vy) + vz * vz;
                const float vn = (vx * normals[c] + vy * normals[plane + c]) + vz * normals[2 * plane + c];
                const float term = max_f(vn - bias * depth[c], 0.0f) * radius / (vv + eps);
                const float counted = (r2 - vv > 0.0f) & inside ? term : 0.0f;
                total[u] = total[u] + counted;
            }
        }
        for (int u = 0; u < w; ++u)
            out[row + u] = max_f(1.0f - scale * total[u], 0.0f);
        if (power != 1.0f)  /* safe_power: 0 stays 0 */
            for (int u = 0; u < w; ++u)
                out[row + u] = out[row + u] > 0.0f ? powf(out[row + u], power) : 0.0f;
    }
    free(total);
    return 0;
}

/* sao_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int sao_rows(const float *restrict points, const float *restrict normals, const float *restrict depth,
             const float *restrict radius_px, const float *restrict rotation, int h, int w, float radius,
             const float *restrict params, int r0, int r1, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               sao_rows_band(points, normals, depth, radius_px, rotation, h, w, radius, params, band_r0, band_r1, out));
    return status;
}
