/* bitmask's soft tap ranges in C, forward and backward: each tap candidate's occluded range
 * (lo, hi) in sector units and its weight, from its view-space offset, as the tensor code
 * computes them in soft mode with falloff 0 (occluders.py's occluder_in_ball, falloff.py's
 * tap_weight, slice_integrals.py's horizon_angle, bitmask.py's _tap_ranges), and the
 * vector-Jacobian product of that chain, for the calls that differentiate it (built and
 * loaded by ssao_torch.native; called by ssao_torch.methods.bitmask_ranges).
 *
 * Per tap candidate (c, t) of a pixel p, with tau the temperature:
 *     ray u = (rx, ry, 1) / len, along = offset . u, dist2 = |offset|^2,
 *     disc = relu(along^2 - dist2 + r^2; r^2), root = sqrt(max(disc, 1e-30)),
 *     end = min(L len, relu(root - along; r)), near_t = min(L len, relu(-along; r)),
 *     begin = min(end, relu(-along - root; r)),
 *     front = (offset . d + begin u . d, offset . v + begin u . v), back likewise with end,
 *     near = sqrt(max(dist2 + near_t (2 along + near_t), 1e-30)),
 *     weight = step(margin; rpx) step(fg - 1/2; 1) step(r - near; r),
 *     x = (side atan2(|. d|, . v) - start) / pi for front and back,
 *     (lo, hi) = (x_front, x_back) on the positive side, (x_back, x_front) on the other,
 * with relu(x; s) = tau s softplus(x / (tau s)), min(a, b) = a - relu(a - b; r),
 * step(x; s) = sigmoid(x / (tau s)) (ops.py's soft forms) and L the thickness in scene units.
 *
 * Layout: a candidate's arrays (C, B, T, P), a tap's (B, T, P), a pixel's (B, P), a view's
 * (B): P pixels of a band of rows, view b, pixels [p0, p1) per call. The loops run over the
 * pixels innermost (contiguous, vectorised); exp, log and atan2 are slice_kernel.h's
 * polynomials (a few ulp from torch's), sqrt the instruction. The backward pass recomputes
 * the chain and accumulates each gradient over what the input was broadcast along: a tap's
 * over its candidates, a pixel's over its taps and candidates, a view's per pixel (summed by
 * the caller), so the result is the same on any number of threads.
 */
#include "slice_kernel.h"

/* The forward chain's values of one tap candidate, the backward pass's inputs. */
typedef struct {
    float len, inv, ux, uy, uz, along, dist2, a1, z1, sp1, sg1, disc, root;
    float z_e0, sp_e0, sg_e0, e0, z_n0, sp_n0, sg_n0, n0, length;
    float z_e, sp_e, sg_e, end, z_nt, sp_nt, sg_nt, near_t, z_b0, sp_b0, sg_b0, b0, z_bg, sp_bg, sg_bg, begin;
    float dd, dv, rd, rv, fd, fv, bd, bv, nd2, near, sm, sg, sn, x_front, x_back;
} Chain;

static inline Chain chain(float x, float y, float z, float fg, float rx, float ry, float margin, float rpx, float d0,
                          float d1, float d2, float v0, float v1, float v2, float start, float r, float thick,
                          float tau, float side) {
    Chain c;
    const float tau_r = tau * r, tau_rr = tau * (r * r);
    /* constants of the call: a multiplication by their reciprocals instead of a division per candidate */
    const float inv_tau_r = 1.0f / tau_r, inv_tau_rr = 1.0f / tau_rr, inv_tau = 1.0f / tau, inv_pi = 1.0f / PI_F;
    c.len = sqrtf((rx * rx + ry * ry) + 1.0f);
    c.inv = 1.0f / c.len;
    c.ux = rx * c.inv;
    c.uy = ry * c.inv;
    c.uz = c.inv;
    c.along = (x * c.ux + y * c.uy) + z * c.uz;
    c.dist2 = (x * x + y * y) + z * z;
    c.a1 = (c.along * c.along - c.dist2) + r * r;
    c.z1 = c.a1 * inv_tau_rr;
    c.sp1 = softplus_slope(c.z1, &c.sg1);
    c.disc = tau_rr * c.sp1;
    c.root = sqrtf(max_f(c.disc, 1e-30f));
    c.z_e0 = (c.root - c.along) * inv_tau_r;
    c.sp_e0 = softplus_slope(c.z_e0, &c.sg_e0);
    c.e0 = tau_r * c.sp_e0;
    c.z_n0 = -c.along * inv_tau_r;
    c.sp_n0 = softplus_slope(c.z_n0, &c.sg_n0);
    c.n0 = tau_r * c.sp_n0;
    c.length = thick * c.len;
    c.z_e = (c.length - c.e0) * inv_tau_r;
    c.sp_e = softplus_slope(c.z_e, &c.sg_e);
    c.end = c.length - tau_r * c.sp_e;
    c.z_nt = (c.length - c.n0) * inv_tau_r;
    c.sp_nt = softplus_slope(c.z_nt, &c.sg_nt);
    c.near_t = c.length - tau_r * c.sp_nt;
    c.z_b0 = (-c.along - c.root) * inv_tau_r;
    c.sp_b0 = softplus_slope(c.z_b0, &c.sg_b0);
    c.b0 = tau_r * c.sp_b0;
    c.z_bg = (c.end - c.b0) * inv_tau_r;
    c.sp_bg = softplus_slope(c.z_bg, &c.sg_bg);
    c.begin = c.end - tau_r * c.sp_bg;
    c.dd = (x * d0 + y * d1) + z * d2;
    c.dv = (x * v0 + y * v1) + z * v2;
    c.rd = (c.ux * d0 + c.uy * d1) + c.uz * d2;
    c.rv = (c.ux * v0 + c.uy * v1) + c.uz * v2;
    c.fd = c.dd + c.begin * c.rd;
    c.fv = c.dv + c.begin * c.rv;
    c.bd = c.dd + c.end * c.rd;
    c.bv = c.dv + c.end * c.rv;
    c.nd2 = c.dist2 + c.near_t * (2.0f * c.along + c.near_t);
    c.near = sqrtf(max_f(c.nd2, 1e-30f));
    c.sm = sigmoid_f(margin / (tau * rpx));
    c.sg = sigmoid_f((fg - 0.5f) * inv_tau);
    c.sn = sigmoid_f((r - c.near) * inv_tau_r);
    c.x_front = (side * atan2_upper(fabsf(c.fd), c.fv) - start) * inv_pi;
    c.x_back = (side * atan2_upper(fabsf(c.bd), c.bv) - start) * inv_pi;
    return c;
}

/* A candidate's input arrays, a tap's, a pixel's (see the layout above), all of one view. */
#define RANGE_INPUTS                                                                                      \
    const float *restrict ox, const float *restrict oy, const float *restrict oz, const float *restrict fg, \
        const float *restrict rx, const float *restrict ry, const float *restrict margin,                 \
        const float *restrict rpx, const float *restrict dir, const float *restrict view,                 \
        const float *restrict start, const float *restrict views, int candidates, int b, int taps, int pixels, \
        float tau

/* Offsets of view b's arrays: candidate c and tap t, tap t, the pixel planes. */
#define CANDIDATE_AT(c, t) ((((long)(c) * views_ + b) * taps + (t)) * pixels)
#define TAP_AT(t) (((long)b * taps + (t)) * pixels)
#define PIXEL_AT(k) (((long)b * (k)) * pixels)

BAND_FUNCTION ranges_band(RANGE_INPUTS, int views_, int p0, int p1, float *restrict lo, float *restrict hi,
                          float *restrict weight) {
    const float r = views[2 * b], thick = views[2 * b + 1];
    const float *restrict d0 = dir + PIXEL_AT(3), *restrict d1 = d0 + pixels, *restrict d2 = d1 + pixels;
    const float *restrict v0 = view + PIXEL_AT(3), *restrict v1 = v0 + pixels, *restrict v2 = v1 + pixels;
    const float *restrict s0 = start + PIXEL_AT(1), *restrict q0 = rpx + PIXEL_AT(1);
    for (int c = 0; c < candidates; ++c)
        for (int t = 0; t < taps; ++t) {
            const long at = CANDIDATE_AT(c, t), tap = TAP_AT(t);
            const float side = t < taps / 2 ? 1.0f : -1.0f;
            for (int p = p0; p < p1; ++p) {
                const Chain k = chain(ox[at + p], oy[at + p], oz[at + p], fg[at + p], rx[tap + p], ry[tap + p],
                                      margin[tap + p], q0[p], d0[p], d1[p], d2[p], v0[p], v1[p], v2[p], s0[p], r,
                                      thick, tau, side);
                lo[at + p] = side > 0.0f ? k.x_front : k.x_back;
                hi[at + p] = side > 0.0f ? k.x_back : k.x_front;
                weight[at + p] = (k.sm * k.sg) * k.sn;
            }
        }
    return 0;
}

/* Forward: lo, hi and weight (C, B, T, P) of view b's pixels [p0, p1) on `threads` threads. */
int ranges_rows(RANGE_INPUTS, int views_, int p0, int p1, float *restrict lo, float *restrict hi,
                float *restrict weight, int threads) {
    int status;
    OVER_BANDS(status, p0, p1, threads,
               ranges_band(ox, oy, oz, fg, rx, ry, margin, rpx, dir, view, start, views, candidates, b, taps, pixels,
                           tau, views_, band_r0, band_r1, lo, hi, weight));
    return status;
}

/* relu(x; s)'s derivatives from its softplus: by x, and by its scale s (times tau: the
 * scale's own derivative is sp - z sg with z = x / (tau s)). */
#define SCALE_SLOPE(sp, z, sg) ((sp) - (z) * (sg))

/* The chain recomputed, then the gradients: of the candidate's offset (3) and fg, its tap's rx, ry and margin, its
 * pixel's rpx, d (3), v (3) and start, its view's r and thickness (per pixel). */
typedef struct {
    float x, y, z, fg, rx, ry, margin, rpx, d0, d1, d2, v0, v1, v2, start, r, thick;
} Grads;

static inline Grads chain_backward(float x, float y, float z, float fg, float rx, float ry, float margin, float rpx,
                                   float d0, float d1, float d2, float v0, float v1, float v2, float start, float r,
                                   float thick, float tau, float side, float g_lo, float g_hi, float g_w) {
    const Chain k = chain(x, y, z, fg, rx, ry, margin, rpx, d0, d1, d2, v0, v1, v2, start, r, thick, tau, side);
    Grads out;
    const float tau_r = tau * r, tau_rr = tau * (r * r);
    const float positive = side > 0.0f ? 1.0f : 0.0f;
    const float g_xf = positive * g_lo + (1.0f - positive) * g_hi;
    const float g_xb = positive * g_hi + (1.0f - positive) * g_lo;
    const float inv_pi = 1.0f / PI_F, inv_tau = 1.0f / tau, inv_tau_r = 1.0f / tau_r;
    const float g_af = side * g_xf * inv_pi, g_ab = side * g_xb * inv_pi;
    out.start = -(g_xf + g_xb) * inv_pi; /* start */
    /* atan2(|f_d|, f_v): d/dy = x / (x^2 + y^2), d/dx = -y / (x^2 + y^2) */
    const float afd = fabsf(k.fd), abd = fabsf(k.bd);
    const float den_f = max_f(afd * afd + k.fv * k.fv, 1e-30f), den_b = max_f(abd * abd + k.bv * k.bv, 1e-30f);
    const float sign_f = k.fd > 0.0f ? 1.0f : (k.fd < 0.0f ? -1.0f : 0.0f);
    const float sign_b = k.bd > 0.0f ? 1.0f : (k.bd < 0.0f ? -1.0f : 0.0f);
    const float g_fd = g_af * k.fv / den_f * sign_f, g_fv = -g_af * afd / den_f;
    const float g_bd = g_ab * k.bv / den_b * sign_b, g_bv = -g_ab * abd / den_b;
    /* the weight: three sigmoids */
    const float dsm = k.sm * (1.0f - k.sm), dsg = k.sg * (1.0f - k.sg), dsn = k.sn * (1.0f - k.sn);
    const float g_sm = g_w * k.sg * k.sn, g_sg = g_w * k.sm * k.sn, g_sn = g_w * k.sm * k.sg;
    out.margin = g_sm * dsm / (tau * rpx);                          /* margin */
    out.rpx = -g_sm * dsm * margin / (tau * rpx * rpx);          /* rpx */
    out.fg = g_sg * dsg * inv_tau;                              /* fg */
    const float g_near = -g_sn * dsn * inv_tau_r;
    float g_r = g_sn * dsn * k.near * (inv_tau_r / r);
    /* near = sqrt(max(nd2, 1e-30)), nd2 = dist2 + near_t (2 along + near_t) */
    const float g_nd2 = k.nd2 > 1e-30f ? g_near / (2.0f * k.near) : 0.0f;
    float g_dist2 = g_nd2;
    float g_nt = g_nd2 * (2.0f * k.along + 2.0f * k.near_t);
    float g_along = g_nd2 * 2.0f * k.near_t;
    /* front and back */
    const float g_dd = g_fd + g_bd, g_dv = g_fv + g_bv;
    const float g_begin = g_fd * k.rd + g_fv * k.rv;
    float g_end = g_bd * k.rd + g_bv * k.rv;
    const float g_rd = g_fd * k.begin + g_bd * k.end, g_rv = g_fv * k.begin + g_bv * k.end;
    /* begin = end - relu(end - b0; r), b0 = relu(-along - root; r) */
    float g_tau_r = -g_begin * SCALE_SLOPE(k.sp_bg, k.z_bg, k.sg_bg);
    g_end += g_begin * (1.0f - k.sg_bg);
    const float g_b0 = g_begin * k.sg_bg;
    g_along -= g_b0 * k.sg_b0;
    float g_root = -g_b0 * k.sg_b0;
    g_tau_r += g_b0 * SCALE_SLOPE(k.sp_b0, k.z_b0, k.sg_b0);
    /* end = length - relu(length - e0; r), near_t = length - relu(length - n0; r) */
    float g_length = g_end * (1.0f - k.sg_e) + g_nt * (1.0f - k.sg_nt);
    const float g_e0 = g_end * k.sg_e, g_n0 = g_nt * k.sg_nt;
    g_tau_r -= g_end * SCALE_SLOPE(k.sp_e, k.z_e, k.sg_e) + g_nt * SCALE_SLOPE(k.sp_nt, k.z_nt, k.sg_nt);
    /* e0 = relu(root - along; r), n0 = relu(-along; r) */
    g_root += g_e0 * k.sg_e0;
    g_along -= g_e0 * k.sg_e0 + g_n0 * k.sg_n0;
    g_tau_r += g_e0 * SCALE_SLOPE(k.sp_e0, k.z_e0, k.sg_e0) + g_n0 * SCALE_SLOPE(k.sp_n0, k.z_n0, k.sg_n0);
    /* length = thickness len */
    float g_len = g_length * thick;
    out.thick = g_length * k.len; /* thickness */
    /* root = sqrt(max(disc, 1e-30)), disc = relu(a1; r^2), a1 = along^2 - dist2 + r^2 */
    const float g_disc = k.disc > 1e-30f ? g_root / (2.0f * k.root) : 0.0f;
    const float g_a1 = g_disc * k.sg1;
    const float g_tau_rr = g_disc * SCALE_SLOPE(k.sp1, k.z1, k.sg1);
    g_along += 2.0f * k.along * g_a1;
    g_dist2 -= g_a1;
    g_r += 2.0f * r * g_a1 + tau * g_tau_r + 2.0f * tau * r * g_tau_rr;
    out.r = g_r;
    /* the projections on d and v */
    const float g_ux = g_along * x + g_rd * d0 + g_rv * v0;
    const float g_uy = g_along * y + g_rd * d1 + g_rv * v1;
    const float g_uz = g_along * z + g_rd * d2 + g_rv * v2;
    out.x = g_along * k.ux + 2.0f * x * g_dist2 + g_dd * d0 + g_dv * v0;
    out.y = g_along * k.uy + 2.0f * y * g_dist2 + g_dd * d1 + g_dv * v1;
    out.z = g_along * k.uz + 2.0f * z * g_dist2 + g_dd * d2 + g_dv * v2;
    out.d0 = g_dd * x + g_rd * k.ux;
    out.d1 = g_dd * y + g_rd * k.uy;
    out.d2 = g_dd * z + g_rd * k.uz;
    out.v0 = g_dv * x + g_rv * k.ux;
    out.v1 = g_dv * y + g_rv * k.uy;
    out.v2 = g_dv * z + g_rv * k.uz;
    /* the unit ray: u = (rx, ry, 1) inv, inv = 1 / len, len = sqrt(rx^2 + ry^2 + 1) */
    const float g_inv = (g_ux * rx + g_uy * ry) + g_uz;
    g_len -= g_inv * k.inv * k.inv;
    const float g_l2 = g_len / (2.0f * k.len);
    out.rx = g_ux * k.inv + 2.0f * rx * g_l2;
    out.ry = g_uy * k.inv + 2.0f * ry * g_l2;
    return out;
}

/* Gradient outputs: a candidate's (C, B, T, P) offset x, y, z and fg; a tap's (B, T, P) rx,
 * ry and margin; a pixel's (B, P) planes rpx, d (3), v (3), start, r and thickness. */
#define RANGE_GRADS                                                                                       \
    float *restrict gx, float *restrict gy, float *restrict gz, float *restrict gfg, float *restrict grx, \
        float *restrict gry, float *restrict gmargin, float *restrict gpixel

/* One tap candidate's row of pixels [p0, p1): its gradients written, its tap's and pixels'
 * added (every pointer a parameter of its own, so that restrict holds and the loop vectorises). */
static __attribute__((noinline)) void backward_row(
    const float *restrict ox, const float *restrict oy, const float *restrict oz, const float *restrict fg,
    const float *restrict rx, const float *restrict ry, const float *restrict margin, const float *restrict q0,
    const float *restrict d0, const float *restrict d1, const float *restrict d2, const float *restrict v0,
    const float *restrict v1, const float *restrict v2, const float *restrict s0, const float *restrict g_lo,
    const float *restrict g_hi, const float *restrict g_weight, float *restrict gx, float *restrict gy,
    float *restrict gz, float *restrict gfg, float *restrict grx, float *restrict gry, float *restrict gmargin,
    float *restrict a0, float *restrict a1, float *restrict a2, float *restrict a3, float *restrict a4,
    float *restrict a5, float *restrict a6, float *restrict a7, float *restrict a8, float *restrict a9, float r,
    float thick, float tau, float side, int p0, int p1) {
    for (int p = p0; p < p1; ++p) {
        const Grads g = chain_backward(ox[p], oy[p], oz[p], fg[p], rx[p], ry[p], margin[p], q0[p], d0[p], d1[p], d2[p],
                                       v0[p], v1[p], v2[p], s0[p], r, thick, tau, side, g_lo[p], g_hi[p], g_weight[p]);
        gx[p] = g.x;
        gy[p] = g.y;
        gz[p] = g.z;
        gfg[p] = g.fg;
        grx[p] += g.rx;
        gry[p] += g.ry;
        gmargin[p] += g.margin;
        a0[p] += g.rpx;
        a1[p] += g.d0;
        a2[p] += g.d1;
        a3[p] += g.d2;
        a4[p] += g.v0;
        a5[p] += g.v1;
        a6[p] += g.v2;
        a7[p] += g.start;
        a8[p] += g.r;
        a9[p] += g.thick;
    }
}

BAND_FUNCTION ranges_backward_band(RANGE_INPUTS, int views_, int p0, int p1, const float *restrict g_lo,
                                   const float *restrict g_hi, const float *restrict g_weight, RANGE_GRADS) {
    const float r = views[2 * b], thick = views[2 * b + 1];
    const float *d0 = dir + PIXEL_AT(3), *v0 = view + PIXEL_AT(3), *s0 = start + PIXEL_AT(1), *q0 = rpx + PIXEL_AT(1);
    /* the pixel planes' accumulators: rpx, d (3), v (3), start, r, thickness */
    float *acc = gpixel + PIXEL_AT(10);
    for (int i = 0; i < 10; ++i)
        memset(acc + (long)i * pixels + p0, 0, sizeof(float) * (size_t)(p1 - p0));
    for (int t = 0; t < taps; ++t) {
        const long tap = TAP_AT(t);
        const float side = t < taps / 2 ? 1.0f : -1.0f;
        memset(grx + tap + p0, 0, sizeof(float) * (size_t)(p1 - p0));
        memset(gry + tap + p0, 0, sizeof(float) * (size_t)(p1 - p0));
        memset(gmargin + tap + p0, 0, sizeof(float) * (size_t)(p1 - p0));
        for (int c = 0; c < candidates; ++c) {
            const long at = CANDIDATE_AT(c, t);
            const long n = pixels;
            backward_row(ox + at, oy + at, oz + at, fg + at, rx + tap, ry + tap, margin + tap, q0, d0, d0 + n,
                         d0 + 2 * n, v0, v0 + n, v0 + 2 * n, s0, g_lo + at, g_hi + at, g_weight + at, gx + at, gy + at,
                         gz + at, gfg + at, grx + tap, gry + tap, gmargin + tap, acc, acc + n, acc + 2 * n,
                         acc + 3 * n, acc + 4 * n, acc + 5 * n, acc + 6 * n, acc + 7 * n, acc + 8 * n, acc + 9 * n, r,
                         thick, tau, side, p0, p1);
        }
    }
    return 0;
}

/* Backward: the gradients (RANGE_GRADS) of view b's pixels [p0, p1) from those of lo, hi and
 * weight, on `threads` threads. */
int ranges_backward_rows(RANGE_INPUTS, int views_, int p0, int p1, const float *restrict g_lo,
                         const float *restrict g_hi, const float *restrict g_weight, RANGE_GRADS, int threads) {
    int status;
    OVER_BANDS(status, p0, p1, threads,
               ranges_backward_band(ox, oy, oz, fg, rx, ry, margin, rpx, dir, view, start, views, candidates, b, taps,
                                    pixels, tau, views_, band_r0, band_r1, g_lo, g_hi, g_weight, gx, gy, gz, gfg, grx,
                                    gry, gmargin, gpixel));
    return status;
}
