/* Method "hbao" (Bavoil, Sainz, Dimitrov 2008), its horizon form, hard mode, perspective
 * camera, float32: the per-pixel loop over slices and taps that hbao.py, hbao_sides.py,
 * slices.py and taps.py write as tensor operations, fused into one pass over each row of
 * pixels (the shared frame, slice and taps in slice_kernel.h). Per side of a slice the
 * running horizon angle starts at the tangent raised by the bias and falls to each tap
 * that rises above it; a tap that lowers it adds its attenuation times the slice measure
 * between the old and the new horizon (cosine-weighted or uniform).
 *
 * The operations follow the tensor code's order in float32, so that the two agree to float
 * rounding, with one departure of that size: sin, cos and atan2 are polynomials within a few
 * ulp (slice_kernel.h), so that the loops vectorise. The slice measure, which needs a
 * cosine per change of the horizon, is taken after a slice's taps, only where the horizon
 * changed (elsewhere the tensor code's term is exactly 0 too).
 *
 * Built and loaded by ssao_torch.native; called by ssao_torch.methods.hbao_native
 * (arguments: ssao_torch.methods.slice_native). One call computes rows [r0, r1) of one view.
 */
#include "slice_kernel.h"

enum { HORIZON_POS = SLICE_ARRAYS, HORIZON_NEG, HBAO_ARRAYS };

#define HALF_PI_F 1.57079632679490f

/* One candidate's angle from v, pulled to the tangent unless it counts (on screen, on the
 * foreground), and its attenuation ramp clamped to [0, 1] (hbao_sides.py's _sides). */
static inline void candidate(float *const *a, int u, float z, float fg, const Tap *t, float tangent, float r2,
                             float falloff, float *angle, float *ramp) {
    const float dx = -a[PX][u] + z * t->trx, dy = -a[PY][u] + z * t->try_, dz = z + -a[PZ][u];
    const float along_d = (dx * a[DX][u] + dy * a[DY][u]) + dz * a[DZ][u];
    const float along_v = (dx * a[VX][u] + dy * a[VY][u]) + dz * a[VZ][u];
    const float dist2 = (dx * dx + dy * dy) + dz * dz;
    const float weight = ((t->margin > 0.0f) & (fg > 0.5f)) ? 1.0f : 0.0f;
    *angle = tangent + weight * (atan2_upper(fabsf(along_d), along_v) - tangent);
    *ramp = min_f(max_f((1.0f - dist2 / r2) / falloff, 0.0f), 1.0f);
}

/* One tap at every pixel of row v on one side (sign) of the slice: the running horizon
 * falls to the tap's angle (of its candidates the one that occludes less, the larger
 * angle); after[u] and atten[u] keep the step's horizon and attenuation. No call and no
 * branch: it vectorises. */
static inline void tap_row(float *const *a, float *restrict horizon, float *restrict after, float *restrict atten,
                           const float *restrict tap, const Layout l, int v, float sign, float falloff,
                           const int nearest) {
    const float r2 = l.radius * l.radius;
#pragma GCC ivdep
    for (int u = 0; u < l.w; ++u) {  /* horizon, after and atten alias none of the row's arrays */
        const Tap t = read_tap(a, tap, &l, u, v, sign, nearest);
        const float tangent = sign * a[ANGLE][u] + HALF_PI_F;
        float angle, ramp, angle2, ramp2;
        candidate(a, u, t.z, t.fg, &t, tangent, r2, falloff, &angle, &ramp);
        if (nearest) {
            candidate(a, u, t.z2, t.fg2, &t, tangent, r2, falloff, &angle2, &ramp2);
            angle = max_f(angle, angle2), ramp = min_f(ramp, ramp2);
        }
        const float fallen = min_f(horizon[u], angle);
        horizon[u] = fallen, after[u] = fallen, atten[u] = ramp;
    }
}

/* The slice measure of angles up to h on a side whose normal angle is n_side: the
 * cosine-weighted arc (slice_integrals.py's arc_integral) or -cos h (uniform). */
static inline float measure(float h, float n_side, float sin_n, float cos_n, int cosine) {
    return cosine ? ((cos_n + 2.0f * h * sin_n) - cos_f(2.0f * h - n_side)) * 0.25f : -cos_f(h);
}

/* params: the Layout's seven (slice_kernel.h), then bias (radians), falloff, strength,
 * power and cosine (1: weighting "cosine", 0: "uniform"). Returns 0, or 1 where memory for
 * the row's arrays was refused. */
SLICE_KERNEL(hbao_rows) {
    const Layout l = make_layout(h, w, slices, steps, radius, params, k);
    const float bias = params[7], falloff = params[8], strength = params[9], power = params[10];
    const int cosine = params[11] != 0.0f;
    float *a[HBAO_ARRAYS];
    /* per side and step, each pixel's horizon after the step and the step's attenuation */
    void *more;
    float *store = row_arrays(a, HBAO_ARRAYS, w, sizeof(float) * (size_t)4 * (size_t)steps * (size_t)w, &more);
    if (store == NULL)
        return 1;
    float *history = more;
    for (int v = r0; v < r1; ++v) {
        frame_row(a, points, normals, &l, v);
        for (int s = 0; s < slices; ++s) {
            slice_row(a, xi + (long)v * w, &l, v, s);
            for (int u = 0; u < w; ++u) {  /* the tangent planes raised by the bias */
                a[HORIZON_POS][u] = (a[ANGLE][u] + HALF_PI_F) - bias;
                a[HORIZON_NEG][u] = (-a[ANGLE][u] + HALF_PI_F) - bias;
            }
            for (int j = 0; j < steps; ++j) {
                fraction_row(a, jitter + (long)v * w, &l, s, j);
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    float *after = history + ((size_t)(2 * side) * steps + j) * w;
                    float *atten = history + ((size_t)(2 * side + 1) * steps + j) * w;
                    float *horizon = a[side == 0 ? HORIZON_POS : HORIZON_NEG];
                    if (nearest)  /* two copies of the loop, each without a branch */
                        tap_row(a, horizon, after, atten, tap, l, v, sign, falloff, 1);
                    else
                        tap_row(a, horizon, after, atten, tap, l, v, sign, falloff, 0);
                }
            }
            for (int u = 0; u < w; ++u) {  /* each side's occlusion, where its horizon changed */
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    const float n_side = sign * a[ANGLE][u];
                    float sin_n, cos_n;
                    sin_cos(n_side, &sin_n, &cos_n);
                    float before = (n_side + HALF_PI_F) - bias;
                    float g_before = measure(before, n_side, sin_n, cos_n, cosine);
                    float occlusion = 0.0f;
                    for (int j = 0; j < steps; ++j) {
                        const float now = history[((size_t)(2 * side) * steps + j) * w + u];
                        if (now != before) {
                            const float g_now = measure(now, n_side, sin_n, cos_n, cosine);
                            occlusion += history[((size_t)(2 * side + 1) * steps + j) * w + u] * (g_before - g_now);
                            before = now, g_before = g_now;
                        }
                    }
                    a[OCCLUSION][u] += cosine ? 2.0f * a[LENGTH][u] * occlusion : occlusion;
                }
            }
        }
        for (int u = 0; u < w; ++u) {  /* the mean over the 2 * slices sides, then strength and power */
            const long i = (long)v * w + u;
            const float vis = max_f(1.0f - strength * (a[OCCLUSION][u] / (float)(2 * slices)), 0.0f);
            const float shaped = power == 1.0f ? vis : (vis > 0.0f ? powf(vis, power) : 0.0f);
            out[i] = tap[i] > 0.0f ? shaped : 1.0f;
        }
    }
    free(store);
    return 0;
}
