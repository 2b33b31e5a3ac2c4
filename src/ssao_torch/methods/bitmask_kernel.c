/* Method "bitmask" (Therrien, Levesque, Gilet 2023), hard mode with binary tap weights
 * (falloff 0, at most 62 sectors), a uniform thickness, perspective camera, float32: the
 * per-pixel loop over slices and taps that bitmask.py (its integer-word path), occluders.py,
 * slices.py and taps.py write as tensor operations, fused into one pass over each row of
 * pixels (the shared frame, slice and taps in slice_kernel.h). Per slice and pixel the mask
 * is one 64-bit word: each tap candidate marks the sectors whose centre lies between the
 * angles of the first and last points of its occluder inside the ball, a tap hides what all
 * its candidates hide, and the mask is the OR over the taps, as in the paper's shader.
 *
 * The operations follow the tensor code's order in float32, so that the two agree to float
 * rounding, with two departures of that size: sin, cos and atan2 are polynomials (Cephes',
 * within a few ulp; slice_kernel.h), so that the loops vectorise, and the occluded sectors'
 * cosine-weighted measure is summed per run of set bits (a telescoping sum of the arc's
 * antiderivative) rather than per sector. A tap angle within rounding of a sector's centre,
 * or a tap within rounding of a threshold, may mark one sector differently.
 *
 * Built and loaded by ssao_torch.native; called by ssao_torch.methods.bitmask_native
 * (arguments: ssao_torch.methods.slice_native). One call computes rows [r0, r1) of one view.
 */
#include <stdint.h>

#include "slice_kernel.h"

enum { START = SLICE_ARRAYS, BITMASK_ARRAYS };


/* BELOW[k]: bits 0 .. k - 1 of a 32-bit half word, k in [0, 32] (a table, not a shift by a
 * varying count: with it the tap loop vectorises, the table read becoming a gather). */
static const uint32_t BELOW[33] = {
    0x0u, 0x1u, 0x3u, 0x7u, 0xFu, 0x1Fu, 0x3Fu, 0x7Fu, 0xFFu, 0x1FFu, 0x3FFu, 0x7FFu, 0xFFFu, 0x1FFFu, 0x3FFFu,
    0x7FFFu, 0xFFFFu, 0x1FFFFu, 0x3FFFFu, 0x7FFFFu, 0xFFFFFu, 0x1FFFFFu, 0x3FFFFFu, 0x7FFFFFu, 0xFFFFFFu,
    0x1FFFFFFu, 0x3FFFFFFu, 0x7FFFFFFu, 0xFFFFFFFu, 0x1FFFFFFFu, 0x3FFFFFFFu, 0x7FFFFFFFu, 0xFFFFFFFFu};

/* Bits first .. end - 1 of a word: the sectors whose centre (k + 1/2) / count lies strictly
 * between lo and hi (sector units), bitmask.py's _sector_bits, as two 32-bit halves. */
static inline uint64_t sector_bits(float lo, float hi, int count) {
    const float top = (float)count + 1.0f;  /* clamped before the integer cast, which must not overflow */
    const int first = max_i(0, min_i((int)floor_f(min_f(max_f(lo * (float)count - 0.5f, -1.0f), top)) + 1, count));
    const int end = max_i(0, min_i((int)-floor_f(-min_f(max_f(hi * (float)count - 0.5f, -1.0f), top)), count));
    const uint32_t low = BELOW[min_i(end, 32)] & ~BELOW[min_i(first, 32)];
    const uint32_t high = BELOW[max_i(end - 32, 0)] & ~BELOW[max_i(first - 32, 0)];
    return (uint64_t)low | ((uint64_t)high << 32);
}

/* One candidate's word: its occluder (the segment of `length` along the tap's unit eye ray
 * (ux, uy, uz) from its surface point at depth z), clipped to the ball (occluders.py), its
 * weight (on screen, on the foreground, reaching into the ball) and its angular range. */
static inline uint64_t candidate_word(float *const *a, int u, float z, float fg, const Tap *t, float ux, float uy,
                                      float uz, float ray_d, float ray_v, float length, float sign, float radius,
                                      int sectors) {
    const float dx = -a[PX][u] + z * t->trx, dy = -a[PY][u] + z * t->try_, dz = z + -a[PZ][u];
    const float along = (dx * ux + dy * uy) + dz * uz;
    const float dist2 = (dx * dx + dy * dy) + dz * dz;
    const float disc = max_f((along * along - dist2) + radius * radius, 0.0f);
    const float root = sqrtf(max_f(disc, 1e-30f));
    float end_t = max_f(root - along, 0.0f), near_t = max_f(-along, 0.0f);
    end_t = length - max_f(length - end_t, 0.0f);
    near_t = length - max_f(length - near_t, 0.0f);
    const float begin_t = end_t - max_f(end_t - max_f(-along - root, 0.0f), 0.0f);
    const float delta_d = (dx * a[DX][u] + dy * a[DY][u]) + dz * a[DZ][u];
    const float delta_v = (dx * a[VX][u] + dy * a[VY][u]) + dz * a[VZ][u];
    const float front_d = delta_d + begin_t * ray_d, front_v = delta_v + begin_t * ray_v;
    const float back_d = delta_d + end_t * ray_d, back_v = delta_v + end_t * ray_v;
    const float near = sqrtf(max_f(dist2 + near_t * (2.0f * along + near_t), 1e-30f));
    const int counts = (t->margin > 0.0f) & (fg > 0.5f) & (radius > near);
    const float x_front = (sign * atan2_upper(fabsf(front_d), front_v) - a[START][u]) / PI_F;
    const float x_back = (sign * atan2_upper(fabsf(back_d), back_v) - a[START][u]) / PI_F;
    /* Positive side: the back point is further from v; negative side: mirrored. */
    const float lo = sign > 0.0f ? x_front : x_back, hi = sign > 0.0f ? x_back : x_front;
    const uint64_t keep = (uint64_t)0 - (uint64_t)(counts & (lo < hi));  /* all ones or none: no branch */
    return sector_bits(lo, hi, sectors) & keep;
}

/* One tap at every pixel of row v on one side (sign) of the slice, OR-ed into the words.
 * No call and no branch: it vectorises. */
static inline void tap_row(float *const *a, uint64_t *restrict words, const float *restrict tap, const Layout l,
                           int v, float sign, float thickness, int sectors, const int nearest) {
#pragma GCC ivdep
    for (int u = 0; u < l.w; ++u) {  /* words, the one store, aliases none of the row's arrays */
        const Tap t = read_tap(a, tap, &l, u, v, sign, nearest);
        const float ray_length = sqrtf((t.trx * t.trx + t.try_ * t.try_) + 1.0f);
        const float inv = 1.0f / ray_length;
        const float ux = t.trx * inv, uy = t.try_ * inv, uz = inv;
        const float ray_d = (ux * a[DX][u] + uy * a[DY][u]) + uz * a[DZ][u];
        const float ray_v = (ux * a[VX][u] + uy * a[VY][u]) + uz * a[VZ][u];
        const float length = thickness * ray_length;
        uint64_t word = candidate_word(a, u, t.z, t.fg, &t, ux, uy, uz, ray_d, ray_v, length, sign, l.radius, sectors);
        if (nearest)  /* a tap hides a sector when all its candidates hide it */
            word &= candidate_word(a, u, t.z2, t.fg2, &t, ux, uy, uz, ray_d, ray_v, length, sign, l.radius, sectors);
        words[u] |= word;
    }
}

/* The signed arc sign(h) int_0^h cos(t - n) |sin t| dt at sector edge k of the hemisphere
 * around n (bitmask.py's _sector_edges). */
static inline float edge_arc(float start, float n, float sin_n, float cos_n, int k, float sector_angle) {
    const float h = start + (float)k * sector_angle;
    const float arc = ((cos_n + 2.0f * h * sin_n) - cos_f(2.0f * h - n)) * 0.25f;
    return h > 0.0f ? arc : (h < 0.0f ? -arc : 0.0f);
}

/* params: the Layout's seven (slice_kernel.h), then intensity, thickness (radii of
 * view-space z), sectors and the sector's angle (pi / sectors, rounded once). Returns 0, or 1 where memory
 * for the row's arrays was refused. */
SLICE_KERNEL(bitmask_rows) {
    const Layout l = make_layout(h, w, slices, steps, radius, params, k);
    const float intensity = params[7], thickness = params[8] * radius;  /* scene units of z */
    const int sectors = (int)params[9];
    const float sector_angle = params[10];
    float *a[BITMASK_ARRAYS];
    void *more;  /* per pixel, the slice's mask */
    float *store = row_arrays(a, BITMASK_ARRAYS, w, sizeof(uint64_t) * (size_t)w, &more);
    if (store == NULL)
        return 1;
    uint64_t *words = more;
    for (int v = r0; v < r1; ++v) {
        frame_row(a, points, normals, &l, v);
        for (int s = 0; s < slices; ++s) {
            slice_row(a, xi + (long)v * w, &l, v, s);
            for (int u = 0; u < w; ++u) {
                a[START][u] = a[ANGLE][u] - 1.57079632679490f;  /* the hemisphere's edge n - pi/2 */
                words[u] = 0;
            }
            for (int j = 0; j < steps; ++j) {
                fraction_row(a, jitter + (long)v * w, &l, s, j);
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    if (nearest)  /* two copies of the loop, each without a branch */
                        tap_row(a, words, tap, l, v, sign, thickness, sectors, 1);
                    else
                        tap_row(a, words, tap, l, v, sign, thickness, sectors, 0);
                }
            }
            for (int u = 0; u < w; ++u) {  /* the occluded sectors' cosine-weighted measure, run by run */
                const float n = a[ANGLE][u], sin_n = a[SIN_N][u], cos_n = cos_f(n);
                float occluded = 0.0f;
                uint64_t rest = words[u];
                while (rest != 0) {
                    const int first = __builtin_ctzll(rest);
                    const uint64_t shifted = rest >> first;
                    const int count = shifted == ~(uint64_t)0 ? 64 - first : __builtin_ctzll(~shifted);
                    occluded += edge_arc(a[START][u], n, sin_n, cos_n, first + count, sector_angle)
                                - edge_arc(a[START][u], n, sin_n, cos_n, first, sector_angle);
                    rest &= ~((count >= 64 ? ~(uint64_t)0 : (((uint64_t)1 << count) - 1)) << first);
                }
                a[OCCLUSION][u] = a[OCCLUSION][u] + a[LENGTH][u] * occluded;
            }
        }
        finish_row(a, tap, &l, v, intensity, out);
    }
    free(store);
    return 0;
}
