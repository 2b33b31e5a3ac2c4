/* Method "gtao" (Jimenez, Wu, Pesce, Jarabo 2016), hard mode, perspective camera, float32:
 * the per-pixel loop over slices and taps that gtao.py, slices.py, taps.py and falloff.py
 * write as tensor operations, fused into one pass over each row of pixels, as an engine's
 * shader runs it (the shared frame, slice and taps in slice_kernel.h). Every operation
 * follows the tensor code's order of float32 operations, so that the two agree to float
 * rounding (sin, cos, acos and atan2 are Cephes' polynomials within a few ulp, so that every
 * loop vectorises; the bilinear read is computed in pixel coordinates instead of
 * grid_sample's normalised ones); a tap within rounding of a threshold (the radius, the
 * screen edge, a depth edge) may count on one side only.
 *
 * Built and loaded by ssao_torch.native (-ffp-contract=off: no fused multiply-adds, which
 * the tensor code does not use either); called by ssao_torch.methods.gtao_native
 * (arguments: ssao_torch.methods.slice_native). One call computes rows [r0, r1) of one image.
 */
#include "slice_kernel.h"

enum { HORIZON_POS = SLICE_ARRAYS, HORIZON_NEG, GTAO_ARRAYS };

/* torch.lerp's formula (exact at weight 0 and 1). */
static inline float lerp_f(float start, float end, float weight) {
    return weight < 0.5f ? start + weight * (end - start) : end - (end - start) * (1.0f - weight);
}

/* A candidate's cosine from v, pulled towards the hemisphere's edge by its weight (on
 * screen, on the foreground, and the falloff with distance). */
static inline float pulled(float *const *a, int u, float z, float fg, const Tap *t, float radius, float falloff,
                           float thin, float edge) {
    const float dx = -a[PX][u] + z * t->trx, dy = -a[PY][u] + z * t->try_, dz = z + -a[PZ][u];
    const float along = (dx * a[VX][u] + dy * a[VY][u]) + dz * a[VZ][u];
    const float dist2 = (dx * dx + dy * dy) + dz * dz;
    const float root = sqrtf(dist2);
    const float distance = thin != 0.0f ? sqrtf(dist2 + thin * along * along) : root;
    const float cosine = thin != 0.0f ? along * (1.0f / root) : along / root;
    const float inside = 1.0f - distance / radius;
    const float fade = falloff == 0.0f ? (radius > distance ? 1.0f : 0.0f)
                                       : min_f(max_f(inside, 0.0f), falloff) / falloff;
    const float weight = ((t->margin > 0.0f) & (fg > 0.5f)) ? fade : 0.0f;
    return lerp_f(edge, cosine, weight);
}

/* One tap at every pixel of row v on one side of the slice: the running horizon takes the
 * candidate that occludes less (the smaller cosine). No call and no branch: it vectorises. */
static inline void tap_row(float *const *a, float *restrict horizon, const float *restrict tap, const Layout l, int v,
                           float sign, float falloff, float thin, const int nearest) {
#pragma GCC ivdep
    for (int u = 0; u < l.w; ++u) {  /* horizon, the one store, aliases none of the row's other arrays */
        const Tap t = read_tap(a, tap, &l, u, v, sign, nearest);
        const float edge = -sign * a[SIN_N][u];
        float best = pulled(a, u, t.z, t.fg, &t, l.radius, falloff, thin, edge);
        if (nearest)
            best = min_f(best, pulled(a, u, t.z2, t.fg2, &t, l.radius, falloff, thin, edge));
        horizon[u] = max_f(horizon[u], best);
    }
}

/* params: the Layout's seven (slice_kernel.h), then falloff, intensity, thin (2 c + c^2)
 * and lim (the acos guard). The other arguments: slice_kernel.h (SLICE_KERNEL, read_tap).
 * Returns 0, or 1 where memory for the row's arrays was refused. */
SLICE_KERNEL(gtao_rows) {
    const Layout l = make_layout(h, w, slices, steps, radius, params, k);
    const float falloff = params[7], intensity = params[8], thin = params[9], lim = params[10];
    float *a[GTAO_ARRAYS];
    float *store = row_arrays(a, GTAO_ARRAYS, w, 0, NULL);
    if (store == NULL)
        return 1;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        frame_row(a, points, normals, &l, v);
        for (int s = 0; s < slices; ++s) {
            slice_row(a, xi + row, &l, v, s);
            for (int u = 0; u < w; ++u)  /* the hemisphere's edges cos(n +- pi/2) */
                a[HORIZON_POS][u] = -a[SIN_N][u], a[HORIZON_NEG][u] = a[SIN_N][u];
            for (int j = 0; j < steps; ++j) {
                fraction_row(a, jitter + row, &l, s, j);
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    float *horizon = a[side == 0 ? HORIZON_POS : HORIZON_NEG];
                    if (nearest)  /* two copies of the loop, each without a branch */
                        tap_row(a, horizon, tap, l, v, sign, falloff, thin, 1);
                    else
                        tap_row(a, horizon, tap, l, v, sign, falloff, thin, 0);
                }
            }
            for (int u = 0; u < w; ++u) {  /* the occluded arcs (eq. 10) */
                const float n = a[ANGLE][u], sin_n = a[SIN_N][u];
                const float c_pos = 1.0f - max_f(1.0f - a[HORIZON_POS][u], 0.0f);
                const float c_neg = 1.0f - max_f(1.0f - a[HORIZON_NEG][u], 0.0f);
                const float h_pos = acos_f(min_f(max_f(c_pos, -lim), lim));
                const float h_neg = -acos_f(min_f(max_f(c_neg, -lim), lim));
                const float occluded = (2.0f * sin_n * ((2.0f * n - h_pos) - h_neg) + 2.0f * cos_f(n)
                                        + cos_f(2.0f * h_pos - n) + cos_f(2.0f * h_neg - n)) * 0.25f;
                a[OCCLUSION][u] = a[OCCLUSION][u] + a[LENGTH][u] * occluded;
            }
        }
        finish_row(a, tap, &l, v, intensity, out);
    }
    free(store);
    return 0;
}
