/* A slice's taps in C, forward and backward: what taps.py's slice_taps computes for a chunk
 * of steps with a perspective camera and no MIP levels (each tap's bilinear read of the
 * depth and the foreground mask, the tap near the pixel moved behind it, the nearest texel
 * across a depth edge, the view-space offsets, the on-screen margin and the ray), and the
 * vector-Jacobian product of that chain, for the calls that differentiate it (built and
 * loaded by ssao_torch.native; called by ssao_torch.methods.taps_native).
 *
 * Per tap t of pixel p (side s = +1 for the first half of the taps, -1 for the other, step
 * j), with the pixel's planes below and tau the temperature:
 *     reach = frac_j rpx, dist = s reach, (x, y) = (u, v) + dist (su, sv),
 *     z, fg = the bilinear reads of the depth and the mask at (x, y) (clamp to edge),
 *     z = 2 r - npz where reach < MIN_REACH (no gradient to the read),
 *     rx = rx0 + dist drx, ry = ry0 + dist dry, margin = exit_s - reach;
 * with the nearest texel (two candidates): o = dist (su, sv), n = floor(o) + snap(o - floor(o)),
 *     zn, fgn = the reads at (u, v) + n, gap = sqrt((zn - z)^2 (rx^2 + ry^2 + 1) + (1e-12 r)^2),
 *     use = step(reach - centre; 1) step(gap - EDGE r; r), candidate 1 = candidate 0 + use (n - 0);
 * and per candidate c: offset = (npx + z_c rx, npy + z_c ry, z_c + npz).
 * Soft mode: step(x; s) = sigmoid(x / (tau s)) and snap(f) the sigmoid of f - 1/2 rescaled
 * to go from 0 to 1 (depth_mip.py's snap_weight); hard mode: comparisons, without gradient;
 * straight-through: hard mode's values with soft mode's slopes.
 *
 * Layout: the image (B, 2, H, W) (depth, mask); a pixel's planes (B, PIXEL_PLANES, P) for the
 * P pixels of a band of rows starting at image row r0; the fractions (1 or B, steps, P); a
 * candidate's outputs (C, B, T, P), a tap's (B, T, P); view b, pixels [p0, p1) per call. The
 * backward pass recomputes the chain per tap, adds each pixel's gradients over its taps and
 * candidates (each pixel is one band's), and scatters the depth's gradient into its band's
 * own copy of the depth plane (bands, B, H, W), which the caller sums in order: the same
 * result in every run with as many threads, and up to the order of float additions with
 * any other number.
 */
#include "slice_kernel.h"

/* A pixel's planes: the screen direction, the search radius in pixels, the ray and its
 * change per pixel along the line, minus the point, the exits on both sides, the centre. */
enum { P_SU, P_SV, P_RPX, P_RX0, P_RY0, P_DRX, P_DRY, P_NPX, P_NPY, P_NPZ, P_EXIT_POS, P_EXIT_NEG, P_CENTRE,
       PIXEL_PLANES };

#define MIN_REACH 0.01f /* taps.py's _MIN_REACH, pixels */
#define EDGE_GAP 0.5f   /* taps.py's _EDGE_GAP, radii */

/* A bilinear read's texels and weights, clamp to edge as grid_sample's border padding, and
 * whether the coordinate has a gradient (strictly inside the texel centres, as grid_sample's). */
typedef struct {
    int i00, i01, i10, i11;
    float wx, wy, inside_x, inside_y;
} Texels;

#define INLINE static inline __attribute__((always_inline))

INLINE Texels texels_at(float x, float y, int w, int h) {
    Texels q;
    const float last_x = (float)(w - 1), last_y = (float)(h - 1);
    q.inside_x = ((x > 0.0f) & (x < last_x)) ? 1.0f : 0.0f;
    q.inside_y = ((y > 0.0f) & (y < last_y)) ? 1.0f : 0.0f;
    const float cx = min_f(last_x, max_f(x, 0.0f)), cy = min_f(last_y, max_f(y, 0.0f));
    /* cx, cy >= 0: truncation is the floor; clamped again as integers (a NaN never indexes outside) */
    const int x0 = max_i(0, min_i((int)cx, w - 1)), y0 = max_i(0, min_i((int)cy, h - 1));
    const int x1 = min_i(x0 + 1, w - 1), y1 = min_i(y0 + 1, h - 1);
    q.wx = cx - (float)x0, q.wy = cy - (float)y0;
    q.i00 = y0 * w + x0, q.i01 = y0 * w + x1, q.i10 = y1 * w + x0, q.i11 = y1 * w + x1;
    return q;
}

INLINE float read_at(const float *restrict plane, const Texels *q) {
    const float wx = q->wx, wy = q->wy;
    return ((plane[q->i00] * ((1.0f - wx) * (1.0f - wy)) + plane[q->i01] * (wx * (1.0f - wy)))
            + plane[q->i10] * ((1.0f - wx) * wy)) + plane[q->i11] * (wx * wy);
}

/* The read's derivatives by x and by y (0 where the coordinate is clamped). */
INLINE void read_slopes(const float *restrict plane, const Texels *q, float *dx, float *dy) {
    const float a = plane[q->i00], b = plane[q->i01], c = plane[q->i10], d = plane[q->i11];
    *dx = q->inside_x * ((1.0f - q->wy) * (b - a) + q->wy * (d - c));
    *dy = q->inside_y * ((1.0f - q->wx) * (c - a) + q->wx * (d - b));
}

/* The read's gradient g scattered into its four texels. */
static inline void scatter(float *restrict plane, const Texels *q, float g) {
    const float wx = q->wx, wy = q->wy;
    plane[q->i00] += g * ((1.0f - wx) * (1.0f - wy));
    plane[q->i01] += g * (wx * (1.0f - wy));
    plane[q->i10] += g * ((1.0f - wx) * wy);
    plane[q->i11] += g * (wx * wy);
}

/* The modes: hard (comparisons, no slope), soft (sigmoids) and straight-through (the hard
 * value, the sigmoid's slope: ops.py's straight_through). */
enum { HARD, SOFT, STRAIGHT };

/* The mode's step and its slope (d step / d x, the scale's 1 / (tau s) included); soft is
 * a constant in each copy of a loop. */
INLINE float step_of(const int soft, float tau, float x, float scale, float *slope) {
    if (soft == HARD) {
        *slope = 0.0f;
        return x > 0.0f ? 1.0f : 0.0f;
    }
    const float inv = 1.0f / (tau * scale);
    const float s = sigmoid_f(x * inv);
    *slope = s * (1.0f - s) * inv;
    return soft == SOFT ? s : (x > 0.0f ? 1.0f : 0.0f);
}

/* The nearest texel's weight of the upper neighbour at fraction f (depth_mip.py's
 * snap_weight): end0 = sigmoid(-1 / (2 tau)), inv_ends = 1 / (sigmoid(1 / (2 tau)) - end0)
 * in soft mode; straight-through steps the two ends too, so there 0 and 1. */
INLINE float snap_of(const int soft, float tau, float end0, float inv_ends, float f, float *slope) {
    if (soft == HARD) {
        *slope = 0.0f;
        return f > 0.5f ? 1.0f : 0.0f;
    }
    float ds;
    const float s = step_of(soft, tau, f - 0.5f, 1.0f, &ds);
    *slope = ds * inv_ends;
    return (s - end0) * inv_ends;
}

/* One tap's chain, the backward pass's inputs. */
typedef struct {
    float reach, dist, z, fg, rx, ry, margin, near;
    Texels q, qn;  /* the bilinear read's texels, the nearest texel's */
    float snap_du, snap_dv, zn, fgn, away, away_slope, sg, sg_slope, use, gap, ray2, z1, fg1;
} TapChain;

/* A row's pixel planes from a segment's first pixel on (taps_kernel.c's enum), and the
 * step's fractions there; the image's depth and mask planes. */
#define ROW_INPUTS                                                                                          \
    const float *restrict depth, const float *restrict mask, const float *restrict su_, const float *restrict sv_, \
        const float *restrict rpx_, const float *restrict rx0_, const float *restrict ry0_,               \
        const float *restrict drx_, const float *restrict dry_, const float *restrict npx_,               \
        const float *restrict npy_, const float *restrict npz_, const float *restrict exit_,              \
        const float *restrict centre_, const float *restrict fr_, int count, float u0, float v, float side, \
        float r, int w, int h, float tau, float end0, float inv_ends

#define ROW_ARGS                                                                                            \
    depth, mask, su_, sv_, rpx_, rx0_, ry0_, drx_, dry_, npx_, npy_, npz_, exit_, centre_, fr_, count, u0, v, side, \
        r, w, h, tau, end0, inv_ends

INLINE TapChain tap_chain(const float *restrict depth, const float *restrict mask, float u, float v, float su,
                          float sv, float rpx, float rx0, float ry0, float drx, float dry, float npz, float exit,
                          float centre, float fr, float side, float r, int w, int h, const int candidates,
                          const int soft, float tau, float end0, float inv_ends) {
    TapChain t;
    t.reach = fr * rpx;
    t.dist = side * t.reach;
    t.q = texels_at(u + t.dist * su, v + t.dist * sv, w, h);
    const float z_read = read_at(depth, &t.q);
    t.fg = read_at(mask, &t.q);
    t.near = t.reach < MIN_REACH ? 1.0f : 0.0f;
    t.z = t.reach < MIN_REACH ? 2.0f * r - npz : z_read;
    t.rx = rx0 + t.dist * drx;
    t.ry = ry0 + t.dist * dry;
    t.margin = exit - t.reach;
    t.z1 = t.z, t.fg1 = t.fg;
    if (candidates == 2) {  /* a constant: the caller's copy of the loop */
        const float ou = t.dist * su, ov = t.dist * sv;
        const float whole_u = floor_f(ou), whole_v = floor_f(ov);
        const float nu = whole_u + snap_of(soft, tau, end0, inv_ends, ou - whole_u, &t.snap_du);
        const float nv = whole_v + snap_of(soft, tau, end0, inv_ends, ov - whole_v, &t.snap_dv);
        t.qn = texels_at(u + nu, v + nv, w, h);
        t.zn = read_at(depth, &t.qn);
        t.fgn = read_at(mask, &t.qn);
        t.away = step_of(soft, tau, t.reach - centre, 1.0f, &t.away_slope);
        t.ray2 = (t.rx * t.rx + t.ry * t.ry) + 1.0f;
        const float tiny = 1e-12f * r, dz = t.zn - t.z;
        t.gap = sqrtf((dz * dz) * t.ray2 + tiny * tiny);
        t.sg = step_of(soft, tau, t.gap - EDGE_GAP * r, r, &t.sg_slope);
        t.use = t.away * t.sg;
        t.z1 = t.z + t.use * (t.zn - t.z);
        t.fg1 = t.fg + t.use * (t.fgn - t.fg);
    }
    return t;
}

#define CHAIN_AT(i)                                                                                   \
    tap_chain(depth, mask, u0 + (float)(i), v, su_[i], sv_[i], rpx_[i], rx0_[i], ry0_[i], drx_[i], dry_[i], \
              npz_[i], exit_[i], centre_[i], fr_[i], side, r, w, h, candidates, soft, tau, end0, inv_ends)

/* One tap over a segment of a row's pixels: the candidates' offsets and mask reads, the
 * margin and the ray (every pointer a parameter of its own, so that restrict holds and the
 * loop vectorises). */
INLINE void forward_body(ROW_INPUTS, float *restrict ox0, float *restrict oy0, float *restrict oz0,
                         float *restrict ofg0, float *restrict ox1, float *restrict oy1, float *restrict oz1,
                         float *restrict ofg1, float *restrict omargin, float *restrict orx, float *restrict ory,
                         const int candidates, const int soft) {
    for (int i = 0; i < count; ++i) {
        const TapChain k = CHAIN_AT(i);
        ox0[i] = npx_[i] + k.z * k.rx, oy0[i] = npy_[i] + k.z * k.ry, oz0[i] = k.z + npz_[i];
        ofg0[i] = k.fg;
        if (candidates == 2) {
            ox1[i] = npx_[i] + k.z1 * k.rx, oy1[i] = npy_[i] + k.z1 * k.ry, oz1[i] = k.z1 + npz_[i];
            ofg1[i] = k.fg1;
        }
        omargin[i] = k.margin, orx[i] = k.rx, ory[i] = k.ry;
    }
}

#define FORWARD_OUTS                                                                                       \
    float *restrict ox0, float *restrict oy0, float *restrict oz0, float *restrict ofg0, float *restrict ox1, \
        float *restrict oy1, float *restrict oz1, float *restrict ofg1, float *restrict omargin,           \
        float *restrict orx, float *restrict ory
#define FORWARD_OUT_ARGS ox0, oy0, oz0, ofg0, ox1, oy1, oz1, ofg1, omargin, orx, ory

/* The loop's copies, one per mode and candidate count. */
#define FORWARD_COPY(name, candidates, soft)                                                        \
    static __attribute__((noinline)) void name(ROW_INPUTS, FORWARD_OUTS) {                           \
        forward_body(ROW_ARGS, FORWARD_OUT_ARGS, candidates, soft);                                  \
    }
FORWARD_COPY(forward_hard1, 1, HARD)
FORWARD_COPY(forward_hard2, 2, HARD)
FORWARD_COPY(forward_soft1, 1, SOFT)
FORWARD_COPY(forward_soft2, 2, SOFT)

/* The inputs of one view: the image, the pixel planes, the fractions, the views' radii. */
#define TAP_INPUTS                                                                                         \
    const float *restrict image, const float *restrict pixel, const float *restrict fractions,             \
        const float *restrict radius, int h, int w, int r0, int rows, int steps, int fraction_views, int b, \
        int views, int candidates, int soft, float tau, float end0, float inv_ends

#define CANDIDATE_AT(c, t) ((((long)(c) * views + b) * taps + (t)) * n)
#define TAP_AT(t) (((long)b * taps + (t)) * n)

/* Over the row segments of pixels [p0, p1) of view b, and each segment's taps: `body` with
 * the segment's first pixel q, its count, its column u0 and row v; plane(k) is pixel plane k
 * there. The taps inside: a segment's pixel planes (and the backward pass's accumulators)
 * stay in the first cache levels from tap to tap. */
#define OVER_SEGMENTS(...)                                                                                 \
    const long n = (long)rows * w, plane = (long)h * w;                                                   \
    const float *depth = image + (long)b * 2 * plane, *mask = depth + plane;                              \
    const float *px = pixel + (long)b * PIXEL_PLANES * n;                                                 \
    const float *fr_view = fractions + (fraction_views > 1 ? (long)b * steps * n : 0);                    \
    const float r = radius[b];                                                                            \
    const int taps = 2 * steps;                                                                           \
    for (int q = p0; q < p1;) {                                                                           \
        const int row = q / w, col = q - row * w;                                                         \
        const int count = min_i(p1 - q, w - col);                                                         \
        const float u0 = (float)col, v = (float)(r0 + row);                                               \
        for (int t = 0; t < taps; ++t) {                                                                  \
            const int first = t < steps, j = first ? t : t - steps;                                       \
            const float side = first ? 1.0f : -1.0f;                                                      \
            const int exit_plane = first ? P_EXIT_POS : P_EXIT_NEG;                                       \
            const long at0 = CANDIDATE_AT(0, t), at1 = CANDIDATE_AT(candidates - 1, t), tap = TAP_AT(t);  \
            __VA_ARGS__;                                                                                   \
        }                                                                                                 \
        q += count;                                                                                       \
    }

#define PLANE(k) (px + (long)(k) * n + q)
#define PLANE_ARGS                                                                                            \
    depth, mask, PLANE(P_SU), PLANE(P_SV), PLANE(P_RPX), PLANE(P_RX0), PLANE(P_RY0), PLANE(P_DRX), PLANE(P_DRY), \
        PLANE(P_NPX), PLANE(P_NPY), PLANE(P_NPZ), PLANE(exit_plane), PLANE(P_CENTRE), fr_view + (long)j * n + q, \
        count, u0, v, side, r, w, h, tau, end0, inv_ends

BAND_FUNCTION taps_band(TAP_INPUTS, int p0, int p1, float *restrict ox, float *restrict oy, float *restrict oz,
                        float *restrict ofg, float *restrict omargin, float *restrict orx, float *restrict ory) {
    OVER_SEGMENTS({
        const long a = at0 + q, c = at1 + q, e = tap + q;
        if (soft == SOFT && candidates == 2)  /* straight-through's values are hard mode's */
            forward_soft2(PLANE_ARGS, ox + a, oy + a, oz + a, ofg + a, ox + c, oy + c, oz + c, ofg + c, omargin + e,
                          orx + e, ory + e);
        else if (soft == SOFT)
            forward_soft1(PLANE_ARGS, ox + a, oy + a, oz + a, ofg + a, ox + c, oy + c, oz + c, ofg + c, omargin + e,
                          orx + e, ory + e);
        else if (candidates == 2)
            forward_hard2(PLANE_ARGS, ox + a, oy + a, oz + a, ofg + a, ox + c, oy + c, oz + c, ofg + c, omargin + e,
                          orx + e, ory + e);
        else
            forward_hard1(PLANE_ARGS, ox + a, oy + a, oz + a, ofg + a, ox + c, oy + c, oz + c, ofg + c, omargin + e,
                          orx + e, ory + e);
    });
    return 0;
}

/* Forward: the candidates' offsets and mask reads (C, B, T, P), the taps' margins and rays
 * (B, T, P), of view b's pixels [p0, p1) on `threads` threads. */
int taps_rows(TAP_INPUTS, int p0, int p1, float *restrict ox, float *restrict oy, float *restrict oz,
              float *restrict ofg, float *restrict omargin, float *restrict orx, float *restrict ory, int threads) {
    int status;
    OVER_BANDS(status, p0, p1, threads,
               taps_band(image, pixel, fractions, radius, h, w, r0, rows, steps, fraction_views, b, views, candidates,
                         soft, tau, end0, inv_ends, band_r0, band_r1, ox, oy, oz, ofg, omargin, orx, ory));
    return status;
}

/* The output gradients of a segment (absent ones point at zeros), the pixel planes'
 * accumulators (PIXEL_PLANES + 1 with the radius's), and the reads' positions and depth
 * gradients for the scatter after the loop. */
#define GRAD_INS                                                                                           \
    const float *restrict gx0, const float *restrict gy0, const float *restrict gz0,                        \
        const float *restrict gfg0, const float *restrict gx1, const float *restrict gy1,                   \
        const float *restrict gz1, const float *restrict gfg1, const float *restrict gmargin,               \
        const float *restrict grx, const float *restrict gry
#define GRAD_IN_ARGS gx0, gy0, gz0, gfg0, gx1, gy1, gz1, gfg1, gmargin, grx, gry
#define ACCUMULATORS                                                                                       \
    float *restrict a_su, float *restrict a_sv, float *restrict a_rpx, float *restrict a_rx0,               \
        float *restrict a_ry0, float *restrict a_drx, float *restrict a_dry, float *restrict a_npx,         \
        float *restrict a_npy, float *restrict a_npz, float *restrict a_exit, float *restrict a_centre,     \
        float *restrict a_r, float *restrict read_x, float *restrict read_y, float *restrict read_g,        \
        float *restrict near_x, float *restrict near_y, float *restrict near_g
#define ACCUMULATOR_ARGS                                                                                   \
    a_su, a_sv, a_rpx, a_rx0, a_ry0, a_drx, a_dry, a_npx, a_npy, a_npz, a_exit, a_centre, a_r, read_x, read_y, \
        read_g, near_x, near_y, near_g

INLINE void backward_body(ROW_INPUTS, GRAD_INS, ACCUMULATORS, const int candidates, const int soft) {
    for (int i = 0; i < count; ++i) {
        const TapChain k = CHAIN_AT(i);
        const float su = su_[i], sv = sv_[i];
        /* the offsets: (npx + z rx, npy + z ry, z + npz) per candidate */
        float g_rx = grx[i] + gx0[i] * k.z, g_ry = gry[i] + gy0[i] * k.z;
        float g_npx = gx0[i], g_npy = gy0[i], g_npz = gz0[i];
        float g_zc = (gx0[i] * k.rx + gy0[i] * k.ry) + gz0[i];  /* the first candidate's depth */
        float g_fgc = gfg0[i];
        float g_dist = 0.0f, g_reach = 0.0f, g_su = 0.0f, g_sv = 0.0f, g_r = 0.0f, g_centre = 0.0f;
        if (candidates == 2) {
            g_rx += gx1[i] * k.z1, g_ry += gy1[i] * k.z1;
            g_npx += gx1[i], g_npy += gy1[i], g_npz += gz1[i];
            const float g_z1 = (gx1[i] * k.rx + gy1[i] * k.ry) + gz1[i];
            const float delta = k.zn - k.z;
            const float g_use = g_z1 * delta + gfg1[i] * (k.fgn - k.fg);
            float g_zn = g_z1 * k.use;
            const float g_fgn = gfg1[i] * k.use;
            g_zc += g_z1 * (1.0f - k.use), g_fgc += gfg1[i] * (1.0f - k.use);
            /* use = away sg: away = step(reach - centre; 1), sg = step(gap - EDGE r; r) */
            const float g_away = g_use * k.sg * k.away_slope, g_gap = g_use * k.away * k.sg_slope;
            g_reach += g_away, g_centre -= g_away;
            const float inv_gap = 1.0f / k.gap;
            /* sg's argument (gap - EDGE r) / (tau r), by r: -gap / (tau r^2) = its slope by gap times -gap / r */
            g_r += g_gap * (1e-24f * r) * inv_gap - g_gap * (k.gap / r);
            const float g_delta = g_gap * delta * k.ray2 * inv_gap;
            const float g_ray2 = g_gap * (delta * delta) * (0.5f * inv_gap);
            g_zn += g_delta, g_zc -= g_delta;
            g_rx += g_ray2 * 2.0f * k.rx, g_ry += g_ray2 * 2.0f * k.ry;
            /* the nearest texel's read: its position floor(o) + snap(o - floor(o)) of o = dist (su, sv) */
            float dzx, dzy, dfx, dfy;
            read_slopes(depth, &k.qn, &dzx, &dzy);
            read_slopes(mask, &k.qn, &dfx, &dfy);
            const float g_ou = (g_zn * dzx + g_fgn * dfx) * k.snap_du;
            const float g_ov = (g_zn * dzy + g_fgn * dfy) * k.snap_dv;
            g_dist += g_ou * su + g_ov * sv, g_su += g_ou * k.dist, g_sv += g_ov * k.dist;
            const float ou = k.dist * su, ov = k.dist * sv;  /* the read's position again, for the scatter */
            const float whole_u = floor_f(ou), whole_v = floor_f(ov);
            float unused;
            near_x[i] = (u0 + (float)i) + (whole_u + snap_of(soft, tau, end0, inv_ends, ou - whole_u, &unused));
            near_y[i] = v + (whole_v + snap_of(soft, tau, end0, inv_ends, ov - whole_v, &unused));
            near_g[i] = g_zn;
        }
        /* the bilinear read at (u, v) + dist (su, sv); a tap near the pixel has no gradient to its depth read */
        const float g_read = (1.0f - k.near) * g_zc;
        float dzx, dzy, dfx, dfy;
        read_slopes(depth, &k.q, &dzx, &dzy);
        read_slopes(mask, &k.q, &dfx, &dfy);
        const float g_u = g_read * dzx + g_fgc * dfx, g_v = g_read * dzy + g_fgc * dfy;
        g_dist += g_u * su + g_v * sv, g_su += g_u * k.dist, g_sv += g_v * k.dist;
        read_x[i] = (u0 + (float)i) + k.dist * su, read_y[i] = v + k.dist * sv, read_g[i] = g_read;
        /* the ray rx0 + dist drx, and the margin exit - reach */
        g_dist += g_rx * drx_[i] + g_ry * dry_[i];
        g_reach += side * g_dist - gmargin[i];
        a_su[i] += g_su, a_sv[i] += g_sv;
        a_rpx[i] += g_reach * fr_[i];
        a_rx0[i] += g_rx, a_ry0[i] += g_ry;
        a_drx[i] += g_rx * k.dist, a_dry[i] += g_ry * k.dist;
        a_npx[i] += g_npx, a_npy[i] += g_npy, a_npz[i] += g_npz;
        a_exit[i] += gmargin[i];
        a_centre[i] += g_centre;
        a_r[i] += g_r;
    }
}

#define BACKWARD_COPY(name, candidates, soft)                                                       \
    static __attribute__((noinline)) void name(ROW_INPUTS, GRAD_INS, ACCUMULATORS) {                 \
        backward_body(ROW_ARGS, GRAD_IN_ARGS, ACCUMULATOR_ARGS, candidates, soft);                   \
    }
BACKWARD_COPY(backward_hard1, 1, HARD)
BACKWARD_COPY(backward_hard2, 2, HARD)
BACKWARD_COPY(backward_soft1, 1, SOFT)
BACKWARD_COPY(backward_soft2, 2, SOFT)
BACKWARD_COPY(backward_straight1, 1, STRAIGHT)
BACKWARD_COPY(backward_straight2, 2, STRAIGHT)

/* The depth gradients of a segment's reads scattered into a thread's copy of the plane. */
static void scatter_reads(float *restrict gd, const float *x, const float *y, const float *g, int count, int w,
                          int h) {
    for (int i = 0; i < count; ++i)
        if (g[i] != 0.0f) {
            const Texels q = texels_at(x[i], y[i], w, h);
            scatter(gd, &q, g[i]);
        }
}

/* An output's gradient at offset `at` of the segment, or the zeros where it has none. */
#define GIVEN(g, at) ((g) != NULL ? (g) + (at) : zeros)

BAND_FUNCTION taps_backward_band(TAP_INPUTS, int p0, int p1, const float *g_x, const float *g_y, const float *g_z,
                                 const float *g_fg, const float *g_margin, const float *g_rx, const float *g_ry,
                                 float *restrict g_depth, float *restrict g_pixel) {
    /* a row's scratch: the zeros, the two reads' positions and gradients */
    float *scratch = calloc((size_t)7 * (size_t)w, sizeof(float));
    if (scratch == NULL)
        return 1;
    float *zeros = scratch, *rx_ = scratch + w, *ry_ = rx_ + w, *rg = ry_ + w, *nx = rg + w, *ny = nx + w, *ng = ny + w;
    float *gd = g_depth + (long)b * h * w;  /* the band's copy */
    {
        const long n = (long)rows * w;
        float *acc = g_pixel + (long)b * (PIXEL_PLANES + 1) * n;  /* the planes, then the radius */
        for (int i = 0; i <= PIXEL_PLANES; ++i)
            memset(acc + (long)i * n + p0, 0, sizeof(float) * (size_t)(p1 - p0));
    }
    float *acc = g_pixel + (long)b * (PIXEL_PLANES + 1) * ((long)rows * w);
    OVER_SEGMENTS({
        const long a = at0 + q, c = at1 + q, e = tap + q;
#define ACC(k) (acc + (long)(k) * n + q)
#define BACKWARD_CALL(fn)                                                                                          \
    fn(PLANE_ARGS, GIVEN(g_x, a), GIVEN(g_y, a), GIVEN(g_z, a), GIVEN(g_fg, a), GIVEN(g_x, c), GIVEN(g_y, c),       \
       GIVEN(g_z, c), GIVEN(g_fg, c), GIVEN(g_margin, e), GIVEN(g_rx, e), GIVEN(g_ry, e), ACC(P_SU), ACC(P_SV),      \
       ACC(P_RPX), ACC(P_RX0), ACC(P_RY0), ACC(P_DRX), ACC(P_DRY), ACC(P_NPX), ACC(P_NPY), ACC(P_NPZ),             \
       ACC(exit_plane), ACC(P_CENTRE), ACC(PIXEL_PLANES), rx_, ry_, rg, nx, ny, ng)
        if (soft == SOFT && candidates == 2)
            BACKWARD_CALL(backward_soft2);
        else if (soft == SOFT)
            BACKWARD_CALL(backward_soft1);
        else if (soft == STRAIGHT && candidates == 2)
            BACKWARD_CALL(backward_straight2);
        else if (soft == STRAIGHT)
            BACKWARD_CALL(backward_straight1);
        else if (candidates == 2)
            BACKWARD_CALL(backward_hard2);
        else
            BACKWARD_CALL(backward_hard1);
        scatter_reads(gd, rx_, ry_, rg, count, w, h);
        if (candidates == 2)
            scatter_reads(gd, nx, ny, ng, count, w, h);
    });
    free(scratch);
    return 0;
}

/* Backward: from the outputs' gradients (each NULL where it has none), the pixel planes'
 * gradients and the radius's per pixel (B, PIXEL_PLANES + 1, P), and the depth's, scattered
 * into one copy of the plane per band (copies, B, H, W, zeroed by the caller), of view b's
 * pixels [p0, p1): `copies` equal bands, one per thread, so that each copy adds its reads in
 * one order whatever the threads' timing (the caller sums the copies in order). */
int taps_backward_rows(TAP_INPUTS, int p0, int p1, const float *g_x, const float *g_y, const float *g_z,
                       const float *g_fg, const float *g_margin, const float *g_rx, const float *g_ry,
                       float *restrict g_depth, float *restrict g_pixel, int copies, int threads) {
    const int count = copies > 1 ? copies : 1, pixels = p1 - p0;
    int status = 0;
#pragma omp parallel for schedule(static, 1) num_threads(threads > 1 ? threads : 1) reduction(| : status)
    for (int i = 0; i < count; ++i)
        status |= taps_backward_band(image, pixel, fractions, radius, h, w, r0, rows, steps, fraction_views, b, views,
                                     candidates, soft, tau, end0, inv_ends, p0 + (int)((long)pixels * i / count),
                                     p0 + (int)((long)pixels * (i + 1) / count), g_x, g_y, g_z, g_fg, g_margin, g_rx,
                                     g_ry, g_depth + (long)i * views * h * w, g_pixel);
    return status;
}
