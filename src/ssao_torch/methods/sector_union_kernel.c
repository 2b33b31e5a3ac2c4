/* The soft union of taps' sector coverage (sector_union.py) in C, forward and backward, for
 * the plain soft mode (built and loaded by ssao_torch.native; called by
 * ssao_torch.methods.sector_union_native).
 *
 * A slice's sector k (centre x_k, given) keeps, per pixel,
 *     unoccluded[k] * prod_t (1 - prod_c cover[c, t, k]),
 *     cover[c, t, k] = (sigmoid((x_k - lo) / tau) sigmoid((hi - x_k) / tau)) weight,
 * the products taken in the tensor code's order (candidates, then taps in turn). The
 * backward pass recomputes each sector's windows and keeps, per block of pixels, the mask
 * before each tap (its prefix products: no factor is ever divided out, so a saturated
 * window, 1 - cover = 0, has exact gradients), then runs the taps backwards:
 *     d unoccluded = grad prod_t kept_t, dH_t = -(mask before t) (grad times the later
 *     taps' kept), d cover_c = dH_t prod_{c' != c} cover_c',
 *     d weight += d cover s1 s2, d lo += -d cover weight s1 (1 - s1) s2 / tau,
 *     d hi += d cover weight s1 s2 (1 - s2) / tau,
 * summed over the sectors. One or two candidates per tap.
 *
 * Layout (view b): the mask (B, K, P), the taps' lo, hi, weight (C, B, T, P); pixels [p0,
 * p1) per call, in blocks of BLOCK pixels whose per-sector temporaries stay in the first
 * cache level; the loops over a block's pixels are innermost (vectorised). exp is
 * slice_kernel.h's polynomial, a few ulp from torch's; a window's two sigmoids share one
 * division (sigmoids()).
 */
#include "slice_kernel.h"

#define BLOCK 64

#define UNION_INPUTS                                                                                     \
    const float *restrict unoccluded, const float *restrict lo, const float *restrict hi,              \
        const float *restrict weight, const float *restrict centres, int candidates, int b, int views_, int taps, int sectors, int pixels, \
        float tau

#define CANDIDATE_AT(c, t) ((((long)(c) * views_ + b) * taps + (t)) * pixels)
#define SECTOR_AT(k) (((long)b * sectors + (k)) * pixels)

/* A window's two sigmoids, s1 = sigmoid((x - lo) / tau) and s2 = sigmoid((hi - x) / tau),
 * by one division: 1 / ((1 + e1) (1 + e2)) with e = exp(-argument), each exponent capped at
 * 43 so that the product stays finite (a sigmoid of -43, 2e-19, stands for every smaller one:
 * a cover that rounds away beside 1 either way). inv_tau = 1 / tau. */
static inline void sigmoids(float x, float lo, float hi, float inv_tau, float *s1, float *s2) {
    const float u1 = 1.0f + exp_f(min_f((lo - x) * inv_tau, 43.0f));
    const float u2 = 1.0f + exp_f(min_f((x - hi) * inv_tau, 43.0f));
    const float inv = 1.0f / (u1 * u2);
    *s1 = u2 * inv;
    *s2 = u1 * inv;
}

/* One tap's hidden fraction over a block of n pixels, prod_c cover_c, and each
 * candidate's two sigmoids (s1, s2: C x BLOCK each). */
static inline void hidden_by_tap(const float *restrict l0, const float *restrict h0, const float *restrict w0,
                                 const float *restrict l1, const float *restrict h1, const float *restrict w1,
                                 int two, float x, float inv_tau, int n, float *restrict hidden, float *restrict s1,
                                 float *restrict s2) {
    for (int p = 0; p < n; ++p) {
        float a, c;
        sigmoids(x, l0[p], h0[p], inv_tau, &a, &c);
        s1[p] = a;
        s2[p] = c;
        hidden[p] = (a * c) * w0[p];
    }
    if (two)
        for (int p = 0; p < n; ++p) {
            float a, c;
            sigmoids(x, l1[p], h1[p], inv_tau, &a, &c);
            s1[BLOCK + p] = a;
            s2[BLOCK + p] = c;
            hidden[p] = hidden[p] * ((a * c) * w1[p]);
        }
}

/* Sector x's mask over a block of n pixels (pixel q on) through every tap: mask starts as
 * `in` and ends as the mask after the last tap. With `before` given (the backward pass),
 * the mask before each tap and its factor 1 - H are kept (taps x BLOCK each), and each
 * tap's sigmoids at s1 + 2 t BLOCK, s2 + 2 t BLOCK; without, the sigmoids are overwritten. */
static inline void sector_taps(const float *restrict in, const float *restrict lo, const float *restrict hi,
                               const float *restrict weight, int b, int views_, int taps, int pixels, int two, int q,
                               int n, float x, float inv_tau, float *restrict mask, float *restrict before,
                               float *restrict kept, float *restrict s1, float *restrict s2) {
    float hidden[BLOCK];
    for (int p = 0; p < n; ++p)
        mask[p] = in[p];
    for (int t = 0; t < taps; ++t) {
        const long a0 = CANDIDATE_AT(0, t) + q, a1 = two ? CANDIDATE_AT(1, t) + q : a0;
        const long at = before != NULL ? 2L * t * BLOCK : 0;
        hidden_by_tap(lo + a0, hi + a0, weight + a0, lo + a1, hi + a1, weight + a1, two, x, inv_tau, n, hidden,
                      s1 + at, s2 + at);
        if (before == NULL) {
            for (int p = 0; p < n; ++p)
                mask[p] = mask[p] * (1.0f - hidden[p]);
            continue;
        }
        float *restrict b_t = before + (long)t * BLOCK, *restrict k_t = kept + (long)t * BLOCK;
        for (int p = 0; p < n; ++p) {
            b_t[p] = mask[p];
            k_t[p] = 1.0f - hidden[p];
            mask[p] = mask[p] * k_t[p];
        }
    }
}

BAND_FUNCTION union_band(UNION_INPUTS, int p0, int p1, float *restrict out) {
    float s1[2 * BLOCK], s2[2 * BLOCK], mask[BLOCK];
    const int two = candidates > 1;
    const float inv_tau = 1.0f / tau;
    for (int q = p0; q < p1; q += BLOCK) {
        const int n = min_i(BLOCK, p1 - q);
        for (int k = 0; k < sectors; ++k) {
            sector_taps(unoccluded + SECTOR_AT(k) + q, lo, hi, weight, b, views_, taps, pixels, two, q, n, centres[k],
                        inv_tau, mask, NULL, NULL, s1, s2);
            float *restrict o = out + SECTOR_AT(k) + q;
            for (int p = 0; p < n; ++p)
                o[p] = mask[p];
        }
    }
    return 0;
}

/* Forward: the mask after the taps, (B, K, P), of view b's pixels [p0, p1). */
int union_rows(UNION_INPUTS, int p0, int p1, float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, p0, p1, threads,
               union_band(unoccluded, lo, hi, weight, centres, candidates, b, views_, taps, sectors, pixels, tau, band_r0,
                          band_r1, out));
    return status;
}

/* One tap's gradients over a block: d lo, d hi, d weight of each candidate added, from
 * dh = dL/dH (the tap's hidden fraction) and its candidates' sigmoids. */
static inline void tap_backward(const float *restrict dh, const float *restrict s1, const float *restrict s2,
                                const float *restrict w0, const float *restrict w1, int two, float inv_tau, int n,
                                float *restrict gl0, float *restrict gh0, float *restrict gw0, float *restrict gl1,
                                float *restrict gh1, float *restrict gw1) {
    for (int p = 0; p < n; ++p) {
        const float window0 = s1[p] * s2[p];
        const float other = two ? (s1[BLOCK + p] * s2[BLOCK + p]) * w1[p] : 1.0f;  /* the other candidate's cover */
        const float d0 = dh[p] * other;
        gw0[p] += d0 * window0;
        gl0[p] -= d0 * w0[p] * ((s1[p] * (1.0f - s1[p])) * s2[p]) * inv_tau;
        gh0[p] += d0 * w0[p] * (window0 * (1.0f - s2[p])) * inv_tau;
    }
    if (two)
        for (int p = 0; p < n; ++p) {
            const float window1 = s1[BLOCK + p] * s2[BLOCK + p];
            const float d1 = dh[p] * ((s1[p] * s2[p]) * w0[p]);
            gw1[p] += d1 * window1;
            gl1[p] -= d1 * w1[p] * ((s1[BLOCK + p] * (1.0f - s1[BLOCK + p])) * s2[BLOCK + p]) * inv_tau;
            gh1[p] += d1 * w1[p] * (window1 * (1.0f - s2[BLOCK + p])) * inv_tau;
        }
}

BAND_FUNCTION union_backward_band(UNION_INPUTS, int p0, int p1, const float *restrict grad,
                                  float *restrict g_unoccluded, float *restrict g_lo, float *restrict g_hi,
                                  float *restrict g_weight) {
    const int two = candidates > 1, c_count = two ? 2 : 1;
    const float inv_tau = 1.0f / tau;
    /* per tap of one sector: the mask before it, its factor 1 - H, its candidates' sigmoids */
    float *before = malloc(sizeof(float) * (size_t)taps * BLOCK * 6);
    if (before == NULL)
        return 1;
    float *kept = before + (long)taps * BLOCK, *s1 = kept + (long)taps * BLOCK, *s2 = s1 + 2L * taps * BLOCK;
    float mask[BLOCK], later[BLOCK], dh[BLOCK];
    for (int q = p0; q < p1; q += BLOCK) {
        const int n = min_i(BLOCK, p1 - q);
        for (int c = 0; c < c_count; ++c)
            for (int t = 0; t < taps; ++t) {
                const long at = CANDIDATE_AT(c, t) + q;
                memset(g_lo + at, 0, sizeof(float) * (size_t)n);
                memset(g_hi + at, 0, sizeof(float) * (size_t)n);
                memset(g_weight + at, 0, sizeof(float) * (size_t)n);
            }
        for (int k = 0; k < sectors; ++k) {
            sector_taps(unoccluded + SECTOR_AT(k) + q, lo, hi, weight, b, views_, taps, pixels, two, q, n, centres[k],
                        inv_tau, mask, before, kept, s1, s2);
            const float *restrict g = grad + SECTOR_AT(k) + q;
            for (int p = 0; p < n; ++p)
                later[p] = g[p];
            for (int t = taps - 1; t >= 0; --t) {
                const long a0 = CANDIDATE_AT(0, t) + q, a1 = two ? CANDIDATE_AT(1, t) + q : a0;
                const float *restrict b_t = before + (long)t * BLOCK, *restrict k_t = kept + (long)t * BLOCK;
                for (int p = 0; p < n; ++p) {
                    dh[p] = -(b_t[p] * later[p]);
                    later[p] = later[p] * k_t[p];
                }
                tap_backward(dh, s1 + 2L * t * BLOCK, s2 + 2L * t * BLOCK, weight + a0, weight + a1, two, inv_tau, n,
                             g_lo + a0, g_hi + a0, g_weight + a0, g_lo + a1, g_hi + a1, g_weight + a1);
            }
            float *restrict o = g_unoccluded + SECTOR_AT(k) + q;
            for (int p = 0; p < n; ++p)
                o[p] = later[p];
        }
    }
    free(before);
    return 0;
}

/* Backward: the gradients of the incoming mask (B, K, P) and of the taps' lo, hi and weight
 * (C, B, T, P), view b's pixels [p0, p1), from the result's gradient (B, K, P). */
int union_backward_rows(UNION_INPUTS, int p0, int p1, const float *restrict grad, float *restrict g_unoccluded,
                        float *restrict g_lo, float *restrict g_hi, float *restrict g_weight, int threads) {
    int status;
    OVER_BANDS(status, p0, p1, threads,
               union_backward_band(unoccluded, lo, hi, weight, centres, candidates, b, views_, taps, sectors, pixels, tau,
                                   band_r0, band_r1, grad, g_unoccluded, g_lo, g_hi, g_weight));
    return status;
}
