/* The depth-aware blur of denoise.py in C: one 1-D pass of the separable cross-bilateral
 * filter over rows [r0, r1) of one view, for the calls that need no gradient (built and
 * loaded by ssao_torch.native; called by ssao_torch.denoise_native).
 *
 * Output pixel p, neighbour q = p + k - radius along the pass's axis (clamped into the
 * view, as replicate padding clamps it):
 *     weight = spatial[k] * valid[q] * exp(-1/2 ((z[q] - z[p]) / (sigma z[p]))^2),
 *     out[p] = sum weight * values[q] / max(sum weight, 1e-12) on the foreground, values[p]
 *              on the background.
 * The taps are k-major: for each k, one loop over the row's pixels with contiguous reads
 * (the neighbours of a row pass come from a copy of the row padded at both ends, those of a
 * column pass are whole rows), which the compiler vectorises; exp is slice_kernel.h's
 * polynomial, within a few float roundings of torch.exp.
 */
#include "methods/slice_kernel.h"

/* The exponent below which a weight is 0: exp(-40) = 4e-18 times the spatial weights, summed
 * over at most 129 taps, is below half an ulp of a foreground pixel's sum of weights (at
 * least 1, its own), so no float32 result changes, and no weight, product or sum becomes a
 * subnormal number (whose arithmetic is many times slower). */
#define WEIGHT_CUT -40.0f

/* |relative depth difference| beyond which the weight is 0 anyway: keeps rel^2 finite */
#define REL_LIMIT 1e4f

/* Adds tap k of one output row: per pixel, scale = 1 / (sigma z) and offset = -z scale of
 * its centre depth z (rel = nz scale + offset, the tensor code's order), the neighbours'
 * values (channels planes of stride plane), depths and 0/1 mask as rows aligned with the
 * output (element u is pixel u's neighbour). */
static inline void add_tap(float *restrict num, float *restrict den, const float *restrict offset,
                           const float *restrict scale, const float *restrict values, long plane, int channels,
                           const float *restrict nz, const float *restrict nm, float spatial, int w) {
    float *restrict weight = den + w;  /* scratch after den */
    for (int u = 0; u < w; ++u) {
        const float rel = min_f(max_f(offset[u] + nz[u] * scale[u], -REL_LIMIT), REL_LIMIT);
        const float arg = -0.5f * (rel * rel), e = exp_f(arg);  /* computed, then selected: it vectorises */
        weight[u] = nm[u] * (arg < WEIGHT_CUT ? 0.0f : e);
        den[u] = den[u] + spatial * weight[u];
    }
    for (int c = 0; c < channels; ++c) {
        const float *restrict v = values + c * plane;
        float *restrict n = num + (long)c * w;
        for (int u = 0; u < w; ++u)
            n[u] = n[u] + spatial * weight[u] * v[u];
    }
}

/* The row's result from its sums: out (channels planes) on the foreground, the input there
 * on the background. */
static inline void finish_blur_row(const float *restrict num, const float *restrict den, const float *restrict mask,
                                   const float *restrict values, long plane, int channels, int w,
                                   float *restrict out) {
    for (int c = 0; c < channels; ++c)
        for (int u = 0; u < w; ++u) {
            const float blurred = num[(long)c * w + u] / max_f(den[u], 1e-12f);
            out[c * plane + u] = mask[u] != 0.0f ? blurred : values[c * plane + u];
        }
}

/* One pass. values: (channels, H, W); depth: (H, W), finite, > 0 on the foreground; mask:
 * (H, W) 1.0 on the foreground, 0.0 on the background; spatial: (2 radius + 1) weights;
 * sigma: the relative depth difference of weight exp(-1/2); columns: 1 blurs along rows of
 * the image (neighbours in the same row), 0 along columns; out: (channels, H, W), not
 * values. Returns 0, or 1 where the row arrays could not be allocated. */
BAND_FUNCTION blur_rows_band(const float *restrict values, int channels, const float *restrict depth,
                             const float *restrict mask, int h, int w, int radius, const float *restrict spatial,
                             float sigma, int columns, int r0, int r1, float *restrict out) {
    const long plane = (long)h * w;
    const int padded = w + 2 * radius;
    /* num (channels rows), den, weight, scale, offset; a padded copy of the row's values, depth, mask */
    float *arrays = malloc(sizeof(float) * ((size_t)(channels + 4) * w + (size_t)(channels + 2) * padded));
    if (arrays == NULL)
        return 1;
    float *num = arrays, *den = num + (long)channels * w, *scale = den + 2 * w, *offset = scale + w;
    float *pv = offset + w, *pz = pv + (long)channels * padded, *pm = pz + padded;
    for (int v = r0; v < r1; ++v) {
        const float *z = depth + (long)v * w;
        for (int u = 0; u < w; ++u) {
            scale[u] = 1.0f / (sigma * z[u]);
            offset[u] = -z[u] * scale[u];
        }
        memset(num, 0, sizeof(float) * (size_t)channels * w);
        memset(den, 0, sizeof(float) * (size_t)w);
        if (columns) {
            for (int i = 0; i < padded; ++i) {  /* replicate padding */
                const int q = (long)v * w + min_i(max_i(i - radius, 0), w - 1);
                pz[i] = depth[q], pm[i] = mask[q];
                for (int c = 0; c < channels; ++c)
                    pv[(long)c * padded + i] = values[c * plane + q];
            }
            for (int k = 0; k <= 2 * radius; ++k)
                add_tap(num, den, offset, scale, pv + k, padded, channels, pz + k, pm + k, spatial[k], w);
        } else {
            for (int k = 0; k <= 2 * radius; ++k) {
                const long q = (long)min_i(max_i(v + k - radius, 0), h - 1) * w;
                add_tap(num, den, offset, scale, values + q, plane, channels, depth + q, mask + q, spatial[k], w);
            }
        }
        finish_blur_row(num, den, mask + (long)v * w, values + (long)v * w, plane, channels, w, out + (long)v * w);
    }
    free(arrays);
    return 0;
}

/* blur_rows_band over bands of rows [r0, r1) on `threads` threads (OVER_BANDS). */
int blur_rows(const float *restrict values, int channels, const float *restrict depth, const float *restrict mask,
              int h, int w, int radius, const float *restrict spatial, float sigma, int columns, int r0, int r1,
              float *restrict out, int threads) {
    int status;
    OVER_BANDS(status, r0, r1, threads,
               blur_rows_band(values, channels, depth, mask, h, w, radius, spatial, sigma, columns, band_r0, band_r1,
                              out));
    return status;
}
