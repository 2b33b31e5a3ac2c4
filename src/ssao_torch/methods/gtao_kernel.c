/* Method "gtao" (Jimenez, Wu, Pesce, Jarabo 2016), hard and soft mode, perspective camera, float32:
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

enum { HORIZON_POS = SLICE_ARRAYS, HORIZON_NEG, SUM_POS, SUM_NEG, GTAO_ARRAYS };

/* The modes, each a copy of the tap loop: hard; soft with falloff 0 (the radius a sigmoid);
 * soft with a falloff (its soft clamp: two softplus more per tap). */
enum { HARD = 0, SOFT_STEP = 1, SOFT_FADE = 2 };

/* torch.lerp's formula (exact at weight 0 and 1). */
static inline float lerp_f(float start, float end, float weight) {
    return weight < 0.5f ? start + weight * (end - start) : end - (end - start) * (1.0f - weight);
}

/* A candidate's cosine from v, pulled towards the hemisphere's edge by its weight (on
 * screen, on the foreground, and the falloff with distance). soft: HARD for hard mode's
 * steps and clamp, else the sigmoids and softplus clamp of ops.py at temperature tau, in
 * the order of taps.py and falloff.py's products. */
static inline float pulled(float *const *a, int u, float z, float fg, const Tap *t, float radius, float falloff,
                           float thin, float edge, const int soft, const float tau) {
    const float dx = -a[PX][u] + z * t->trx, dy = -a[PY][u] + z * t->try_, dz = z + -a[PZ][u];
    const float along = (dx * a[VX][u] + dy * a[VY][u]) + dz * a[VZ][u];
    const float dist2 = (dx * dx + dy * dy) + dz * dz;
    const float root = sqrtf(dist2);
    const float distance = thin != 0.0f ? sqrtf(dist2 + thin * along * along) : root;
    const float cosine = thin != 0.0f ? along * (1.0f / root) : along / root;
    const float inside = 1.0f - distance / radius;
    float weight;
    if (!soft) {  /* a constant: the caller's copy of the loop */
        const float fade = falloff == 0.0f ? (radius > distance ? 1.0f : 0.0f)
                                           : min_f(max_f(inside, 0.0f), falloff) / falloff;
        weight = ((t->margin > 0.0f) & (fg > 0.5f)) ? fade : 0.0f;
    } else {
        const float seen = sigmoid_f(t->margin / (tau * a[REACH_PX][u])) * sigmoid_f((fg - 0.5f) / tau);
        if (soft == SOFT_STEP)  /* falloff 0: a sigmoid at the radius */
            weight = seen * sigmoid_f((radius - distance) / (tau * radius));
        else  /* the linear fade's soft clamp */
            weight = ((0.0f + tau * softplus_f(inside / tau)) - tau * softplus_f((inside - falloff) / tau)) / falloff
                     * seen;
    }
    return lerp_f(edge, cosine, weight);
}

/* One tap at every pixel of row v on one side of the slice. Hard mode: the running
 * horizon takes the candidate that occludes less (the smaller cosine). Soft mode: the
 * side's smooth maximum tau log sum exp(c / tau) over the edge and its taps, kept as the
 * running maximum m of c / tau (in horizon) and the sum of exp(c / tau - m) (in sum), one
 * exponential per tap: exp(-|c / tau - m|) rescales the sum or is its new term. No call and
 * no branch: it vectorises. */
static inline void tap_row(float *const *a, float *restrict horizon, float *restrict sum, const float *restrict tap,
                           const Layout l, int v, float sign, float falloff, float thin, const int nearest,
                           const int soft, const float tau) {
#pragma GCC ivdep
    for (int u = 0; u < l.w; ++u) {  /* horizon and sum, the stores, alias none of the row's other arrays */
        const Tap t = read_tap(a, tap, &l, u, v, sign, nearest);
        const float edge = -sign * a[SIN_N][u];
        float best = pulled(a, u, t.z, t.fg, &t, l.radius, falloff, thin, edge, soft, tau);
        if (nearest)
            best = min_f(best, pulled(a, u, t.z2, t.fg2, &t, l.radius, falloff, thin, edge, soft, tau));
        if (!soft) {
            horizon[u] = max_f(horizon[u], best);
        } else {
            const float x = best / tau, gap = x - horizon[u];
            const float e = exp_f(-fabsf(gap));
            sum[u] = gap > 0.0f ? sum[u] * e + 1.0f : sum[u] + e;
            horizon[u] = max_f(horizon[u], x);
        }
    }
}

/* The kernel of both modes (soft: 0 or 1, a constant in each entry point; tau is the soft
 * temperature; nearest only in hard mode). */
static inline int gtao_core(const float *restrict tap, const float *restrict points, const float *restrict normals,
                            const float *restrict xi, const float *restrict jitter, int h, int w,
                            const float *restrict k, float radius, const float *restrict params, int slices,
                            int steps, int nearest, int r0, int r1, float *restrict out, const int soft,
                            const float tau) {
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
            if (soft)
                soft_reach_row(a, &l, tau * l.max_px);
            for (int u = 0; u < w; ++u) {  /* the hemisphere's edges cos(n +- pi/2) */
                const float edge_pos = -a[SIN_N][u], edge_neg = a[SIN_N][u];
                a[HORIZON_POS][u] = !soft ? edge_pos : edge_pos / tau;
                a[HORIZON_NEG][u] = !soft ? edge_neg : edge_neg / tau;
                a[SUM_POS][u] = 1.0f, a[SUM_NEG][u] = 1.0f;
            }
            for (int j = 0; j < steps; ++j) {
                fraction_row(a, jitter + row, &l, s, j);
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    float *horizon = a[side == 0 ? HORIZON_POS : HORIZON_NEG];
                    float *sum = a[side == 0 ? SUM_POS : SUM_NEG];
                    if (soft && falloff == 0.0f)  /* copies of the loop, each without a branch */
                        tap_row(a, horizon, sum, tap, l, v, sign, falloff, thin, 0, SOFT_STEP, tau);
                    else if (soft)
                        tap_row(a, horizon, sum, tap, l, v, sign, falloff, thin, 0, SOFT_FADE, tau);
                    else if (nearest)
                        tap_row(a, horizon, sum, tap, l, v, sign, falloff, thin, 1, HARD, tau);
                    else
                        tap_row(a, horizon, sum, tap, l, v, sign, falloff, thin, 0, HARD, tau);
                }
            }
            for (int u = 0; u < w; ++u) {  /* the occluded arcs (eq. 10) */
                const float n = a[ANGLE][u], sin_n = a[SIN_N][u];
                float c_pos = a[HORIZON_POS][u], c_neg = a[HORIZON_NEG][u];
                if (soft) {  /* the smooth maxima, kept below 1 by 1 - tau softplus((1 - c) / tau) */
                    c_pos = tau * (log_f(a[SUM_POS][u]) + c_pos), c_neg = tau * (log_f(a[SUM_NEG][u]) + c_neg);
                    c_pos = 1.0f - tau * softplus_f((1.0f - c_pos) / tau);
                    c_neg = 1.0f - tau * softplus_f((1.0f - c_neg) / tau);
                } else {
                    c_pos = 1.0f - max_f(1.0f - c_pos, 0.0f), c_neg = 1.0f - max_f(1.0f - c_neg, 0.0f);
                }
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

/* Hard mode. params: the Layout's seven (slice_kernel.h), then falloff, intensity, thin
 * (2 c + c^2) and lim (the acos guard). The other arguments: slice_kernel.h (SLICE_KERNEL,
 * read_tap). Returns 0, or 1 where memory for the row's arrays was refused. */
SLICE_KERNEL(gtao_rows) {
    return gtao_core(tap, points, normals, xi, jitter, h, w, k, radius, params, slices, steps, nearest, r0, r1, out,
                     0, 0.0f);
}

/* Soft mode at temperature params[11] > 0 (ops.py's operators without straight-through),
 * without the nearest texel (nearest is ignored); the other arguments as gtao_rows'. */
SLICE_KERNEL(gtao_soft_rows) {
    (void)nearest;
    return gtao_core(tap, points, normals, xi, jitter, h, w, k, radius, params, slices, steps, 0, r0, r1, out,
                     1, params[11]);
}
