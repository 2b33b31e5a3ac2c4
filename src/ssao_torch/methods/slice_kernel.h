/* What the native kernels of the slice methods share ("gtao": gtao_kernel.c, "bitmask":
 * bitmask_kernel.c): the per-pixel frame and slice of slices.py, the taps of taps.py (the
 * bilinear read, a tap near the pixel moved behind it, the nearest texel across a depth
 * edge), in the tensor code's order of float32 operations.
 *
 * Layout: per row, the per-pixel state is held in arrays over the row's pixels (enum
 * below), and a tap is one loop over them without calls or branches, which the compiler
 * vectorises (with AVX2, the depth reads become gathers). Division and square root are
 * IEEE operations in scalar and vector form alike, so vectorising changes no value.
 */
#ifndef SSAO_TORCH_SLICE_KERNEL_H
#define SSAO_TORCH_SLICE_KERNEL_H

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* min, max and floor without a call into the C library. The kernels compute on finite
 * numbers for any sane camera; a degenerate one (a principal point at 1e38 pixels) may give
 * NaN values, but every index is clamped as an integer, so never a read outside the view. */
static inline float min_f(float a, float b) { return a < b ? a : b; }
static inline float max_f(float a, float b) { return a > b ? a : b; }
static inline int min_i(int a, int b) { return a < b ? a : b; }
static inline int max_i(int a, int b) { return a > b ? a : b; }
static inline float floor_f(float x) {
    float t = (float)(int)x;
    return t > x ? t - 1.0f : t;
}

#define PI_F 3.14159265358979f

/* atan2(y, x) for y >= 0, in [0, pi], without a call: the octant's reduction to [0, 1],
 * tan(pi/8)'s split, and Cephes' atanf polynomial (S. Moshier), all by selects. */
static inline float atan2_upper(float y, float x) {
    /* Every value computed first, then selected: selects of computed values are what the
     * compiler's if-conversion turns into vector blends. */
    const float ax = fabsf(x);
    const float t = min_f(y, ax) / max_f(max_f(y, ax), 1e-30f);  /* in [0, 1]; 0 for y = x = 0 */
    const float reduced = (t - 1.0f) / (t + 1.0f);
    const int big = t > 0.414213562373095f;
    const float r = big ? reduced : t;
    const float z = r * r;
    const float p = (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f)
                    * z * r + r;
    const float octant = p + 0.785398163397448f;
    const float q = big ? octant : p;
    const float turned = 1.57079632679490f - q;
    const float a = y > ax ? turned : q;
    const float mirrored = PI_F - a;
    return x < 0.0f ? mirrored : a;
}

/* sin and cos of x, |x| < 8192, without a call: Cephes' sinf and cosf (S. Moshier):
 * reduction by pi/4 in three parts, a polynomial each on [-pi/4, pi/4], the octant's
 * selects. Within a few ulp of the C library's, so that the loops that call it vectorise. */
static inline void sin_cos(float x, float *sine, float *cosine) {
    const float ax = fabsf(x);
    int j = (int)(ax * 1.27323954473516f);  /* 4 / pi */
    j = (j + 1) & ~1;  /* the even octant */
    const float y = (float)j;
    const float r = ((ax - y * 0.78515625f) - y * 2.4187564849853515625e-4f) - y * 3.77489497744594108e-8f;
    const float z = r * r;
    const float c = ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z
                    - 0.5f * z + 1.0f;
    const float s = ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * r + r;
    const int swap = (j & 2) != 0;
    const float sin_abs = swap ? c : s, cos_abs = swap ? s : c;
    const float sin_sign = ((j & 4) != 0) != (x < 0.0f) ? -1.0f : 1.0f;
    const float cos_sign = (((j + 2) & 4) != 0) ? -1.0f : 1.0f;
    *sine = sin_sign * sin_abs;
    *cosine = cos_sign * cos_abs;
}

static inline float cos_f(float x) {
    float s, c;
    sin_cos(x, &s, &c);
    return c;
}

/* acos(x) for x in [-1, 1], without a call: Cephes' asinf polynomial on [0, 1/2] and the
 * half-angle identity beyond it. */
static inline float acos_f(float x) {
    const float ax = fabsf(x);
    const int far = ax > 0.5f;
    const float z = far ? 0.5f * (1.0f - ax) : ax * ax;
    const float t = far ? sqrtf(z) : ax;
    const float p = ((((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z + 7.4953002686e-2f) * z
                     + 1.6666752422e-1f) * z * t + t;  /* asin(t) */
    const float acos_abs = far ? 2.0f * p : 1.57079632679490f - p;  /* acos(|x|) */
    return x < 0.0f ? PI_F - acos_abs : acos_abs;
}

/* atan2(y, x) for any y, without a call. */
static inline float atan2_f(float y, float x) {
    const float a = atan2_upper(fabsf(y), x);
    return y < 0.0f ? -a : a;
}

/* A float's bits and back (memcpy: the one cast C defines; it compiles to nothing). */
static inline int bits_of(float x) {
    int i;
    memcpy(&i, &x, sizeof i);
    return i;
}
static inline float float_of(int i) {
    float x;
    memcpy(&x, &i, sizeof x);
    return x;
}

/* exp(x) without a call: Cephes' expf (S. Moshier): x = k ln 2 + r, |r| <= ln 2 / 2, a
 * polynomial in r, 2^k from its exponent bits. x is clamped to [-87, 87], where 2^k is a
 * normal float: exp(-87) = 1.6e-38 stands for every smaller value (a sigmoid's or a sum's
 * term that rounds away beside 1 anyway). */
static inline float exp_f(float x) {
    x = min_f(max_f(x, -87.0f), 87.0f);
    const float k = floor_f(x * 1.44269504088896341f + 0.5f);
    const float r = (x - k * 0.693359375f) - k * -2.12194440e-4f;
    const float z = r * r;
    const float p = (((((1.9875691500e-4f * r + 1.3981999507e-3f) * r + 8.3334519073e-3f) * r + 4.1665795894e-2f) * r
                      + 1.6666665459e-1f) * r + 5.0000001201e-1f) * z + r + 1.0f;
    return p * float_of(((int)k + 127) << 23);
}

/* log(x) for a positive normal float x, without a call: Cephes' logf (S. Moshier): the
 * exponent from the bits, the mantissa moved into [sqrt(1/2), sqrt(2)), a polynomial. */
static inline float log_f(float x) {
    const int bits = bits_of(x);
    const int exponent = ((bits >> 23) & 0xff) - 126;
    const float mantissa = float_of((bits & 0x007fffff) | 0x3f000000);  /* in [1/2, 1) */
    const int low = mantissa < 0.707106781186547524f;
    const float e = (float)(low ? exponent - 1 : exponent);
    const float m = low ? (mantissa + mantissa) - 1.0f : mantissa - 1.0f;
    const float z = m * m;
    float y = ((((((((7.0376836292e-2f * m - 1.1514610310e-1f) * m + 1.1676998740e-1f) * m - 1.2420140846e-1f) * m
                   + 1.4249322787e-1f) * m - 1.6668057665e-1f) * m + 2.0000714765e-1f) * m - 2.4999993993e-1f) * m
               + 3.3333331174e-1f) * m * z;
    y = y + -2.12194440e-4f * e;
    y = y + -0.5f * z;
    return (m + y) + 0.693359375f * e;
}

/* torch's softplus, log(1 + exp(x)), and x itself above 20 (its threshold); log1p of the
 * exponential by Goldberg's u = 1 + y, log(u) y / (u - 1), exact to rounding for small y.
 * Its slope (torch's softplus backward: 1 above the threshold, else y / (1 + y)) into *slope. */
static inline float softplus_slope(float x, float *slope) {
    const float y = exp_f(min_f(x, 20.0f));
    const float u = 1.0f + y;
    const float log1p = u == 1.0f ? y : log_f(u) * (y / (u - 1.0f));
    *slope = x > 20.0f ? 1.0f : y / u;
    return x > 20.0f ? x : log1p;
}

static inline float softplus_f(float x) {
    float slope;  /* unused: the compiler drops it */
    return softplus_slope(x, &slope);
}

/* torch's sigmoid, 1 / (1 + exp(-x)). */
static inline float sigmoid_f(float x) { return 1.0f / (1.0f + exp_f(-x)); }

/* Per-pixel arrays of one row (W floats each): the frame, the slice, the step. A kernel
 * numbers its own arrays from SLICE_ARRAYS on. */
enum { PX, PY, PZ, RX, RY, VX, VY, VZ, NV, NT1, NT2, T1X, T1Y, T1Z, T2Y, T2Z, DX, DY, DZ, SU, SV, DRX, DRY,
       EXIT_POS, EXIT_NEG, CENTRE, OVER, REACH_PX, FRAC, ANGLE, SIN_N, LENGTH, OCCLUSION, SLICE_ARRAYS };

/* Rows [r0, r1) in bands, `status = band_call` for each band (an int, 0 for success; the
 * band's rows are band_r0 .. band_r1 in it), the bands shared among `threads` OpenMP threads
 * (built with -fopenmp by ssao_torch.native: the threads of torch's own OpenMP runtime, the
 * library it already loaded; without OpenMP, or with threads <= 1, in the calling thread).
 * Rows are computed independently, so the result is the same on any number of threads.
 * status: the OR of the bands' statuses. */
#define OVER_BANDS(status, r0, r1, threads, band_call)                                                   \
    do {                                                                                                 \
        const int rows_ = (r1) - (r0), threads_ = (threads) > 1 ? (threads) : 1;                        \
        const int count_ = threads_ > 1 ? min_i(rows_, 8 * threads_) : 1; /* a few bands per thread */  \
        int status_ = 0;                                                                                 \
        _Pragma("omp parallel for schedule(dynamic, 1) num_threads(threads_) reduction(| : status_)")    \
        for (int i_ = 0; i_ < count_; ++i_) {                                                            \
            const int band_r0 = (r0) + (int)((long)rows_ * i_ / count_);                                 \
            const int band_r1 = (r0) + (int)((long)rows_ * (i_ + 1) / count_);                           \
            status_ |= (band_call);                                                                      \
        }                                                                                                \
        (status) = status_;                                                                              \
    } while (0)

/* A kernel's band function, called by OVER_BANDS: never inlined into the OpenMP region
 * (compiled there, its pointers would lose their restrict and its loops their vectors). */
#define BAND_FUNCTION static __attribute__((noinline)) int

/* A slice kernel's arguments, one signature for every method (documented in
 * ssao_torch.methods.slice_native): rows [r0, r1) of one view into out. */
#define SLICE_ARGS                                                                                        \
    const float *restrict tap, const float *restrict points, const float *restrict normals,              \
        const float *restrict xi, const float *restrict jitter, int h, int w, const float *restrict k,   \
        float radius, const float *restrict params, int slices, int steps, int nearest, int r0, int r1, \
        float *restrict out

/* A slice kernel: the exported `name(SLICE_ARGS, threads)` runs the band function that
 * follows the macro, `name_band(SLICE_ARGS)`, over bands of its rows (OVER_BANDS). */
#define SLICE_KERNEL(name)                                                                                \
    BAND_FUNCTION name##_band(SLICE_ARGS);                                                                \
    int name(SLICE_ARGS, int threads) {                                                                   \
        int status;                                                                                       \
        OVER_BANDS(status, r0, r1, threads, name##_band(tap, points, normals, xi, jitter, h, w, k, radius, \
                                                         params, slices, steps, nearest, band_r0, band_r1, \
                                                         out));                                           \
        return status;                                                                                    \
    }                                                                                                     \
    BAND_FUNCTION name##_band(SLICE_ARGS)

/* The layout of one image's slices and taps. */
typedef struct {
    int h, w, slices, steps;
    float radius, search_scale, max_px, power, golden, slice_step, min_reach, edge_gap;
    float k00, k01, k02, k10, k11, k12, fx, skew, fy;  /* K^-1's first two rows; K's fx, skew, fy */
} Layout;

/* params: search_scale, max_px, sample_power, golden, slice_step (pi / slices),
 * min_reach, edge_gap; k: K^-1 row-major (9), then K's fx, skew, fy. */
static inline Layout make_layout(int h, int w, int slices, int steps, float radius, const float *params, const float *k) {
    Layout l = {h, w, slices, steps, radius, params[0], params[1], params[2], params[3], params[4], params[5],
                params[6], k[0], k[1], k[2], k[3], k[4], k[5], k[9], k[10], k[11]};
    return l;
}

/* The row's arrays, count of them, then `extra` bytes more for a kernel's own buffer (at
 * *more, 8-byte aligned; none where extra is 0), in one allocation to free: NULL where
 * refused. */
static inline float *row_arrays(float **a, int count, int w, size_t extra, void **more) {
    const size_t floats = ((size_t)count * (size_t)w + 1) & ~(size_t)1;  /* even: the extra part 8-aligned */
    float *store = malloc(sizeof(float) * floats + extra);
    for (int i = 0; store != NULL && i < count; ++i)
        a[i] = store + (size_t)i * w;
    if (store != NULL && more != NULL)
        *more = store + floats;
    return store;
}

/* Row v's frame: the point, its ray K^-1 (u, v, 1), the view vector, the frame (t1, t2, v)
 * and the normal in it (slices.py's slices before its loop). points and normals: (3, H, W). */
static inline void frame_row(float *const *a, const float *restrict points, const float *restrict normals, const Layout *l,
                      int v) {
    const long plane = (long)l->h * l->w, row = (long)v * l->w;
    const float fv = (float)v;
#pragma GCC ivdep
    for (int u = 0; u < l->w; ++u) {  /* each array stored is none read */
        const long i = row + u;
        const float fu = (float)u;
        const float nx = normals[i], ny = normals[plane + i], nz = normals[2 * plane + i];
        const float rx = (l->k00 * fu + l->k01 * fv) + l->k02, ry = (l->k10 * fu + l->k11 * fv) + l->k12;
        const float neg_inv = -(1.0f / sqrtf((rx * rx + 1.0f) + ry * ry));
        const float vx = rx * neg_inv, vy = ry * neg_inv, vz = neg_inv;
        const float q = 1.0f - vx * vx;
        const float inv = 1.0f / sqrtf(max_f(q, 1e-30f));
        const float neg_vx = -vx * inv;
        const float n_v = (nx * vx + ny * vy) + nz * vz;
        a[PX][u] = points[i], a[PY][u] = points[plane + i], a[PZ][u] = points[2 * plane + i];
        a[RX][u] = rx, a[RY][u] = ry, a[VX][u] = vx, a[VY][u] = vy, a[VZ][u] = vz;
        a[T1X][u] = q * inv, a[T1Y][u] = neg_vx * vy, a[T1Z][u] = neg_vx * vz;
        a[T2Y][u] = vz * inv, a[T2Z][u] = -vy * inv;
        a[NV][u] = n_v, a[NT1][u] = (nx + -vx * n_v) * inv, a[NT2][u] = (ny * vz + -nz * vy) * inv;
        a[OCCLUSION][u] = 0.0f;
    }
}

/* Slice s of row v: its direction d, screen direction and search radius in pixels, the
 * texel-centre exits on both sides, the projected normal's angle, sine and length (slices.py
 * and taps.py's line_geometry). noise: the row's interleaved gradient noise. The search
 * radius is hard mode's min(wanted, max_px) = max_px - relu(max_px - wanted); OVER keeps
 * max_px - wanted for soft mode's (soft_reach_row). */
static inline void slice_row(float *const *a, const float *restrict noise, const Layout *l, int v, int s) {
    const float fv = (float)v, last_u = (float)(l->w - 1), last_v = (float)(l->h - 1);
    const float scaled_radius = l->search_scale * l->radius;
#pragma GCC ivdep
    for (int u = 0; u < l->w; ++u) {  /* no call, and each array stored is none read: it vectorises */
        const float fu = (float)u;
        const float psi = ((float)s + noise[u]) * l->slice_step;
        float sn, c;
        sin_cos(psi, &sn, &c);
        const float dx = c * a[T1X][u], dy = c * a[T1Y][u] + sn * a[T2Y][u];
        const float dz = c * a[T1Z][u] + sn * a[T2Z][u];
        const float inv_z = 1.0f / a[PZ][u];
        const float gx = (dx + -a[RX][u] * dz) * inv_z, gy = (dy + -a[RY][u] * dz) * inv_z;
        const float gu = l->fx * gx + l->skew * gy, gv = l->fy * gy;
        const float speed = max_f(sqrtf(gu * gu + gv * gv), 1e-12f);
        const float wanted = scaled_radius * speed;
        const float n_d = c * a[NT1][u] + sn * a[NT2][u];
        const float n_v = a[NV][u];
        const float n = atan2_f(n_d, n_v);
        const float su = gu / speed, sv = gv / speed;
        const float scale_u = 1.0f / max_f(fabsf(su), 1e-12f), scale_v = 1.0f / max_f(fabsf(sv), 1e-12f);
        const float up_u = ((last_u - fu) + 1e-6f) * scale_u, down_u = (fu + 1e-6f) * scale_u;
        const float up_v = ((last_v - fv) + 1e-6f) * scale_v, down_v = (fv + 1e-6f) * scale_v;
        a[DX][u] = dx, a[DY][u] = dy, a[DZ][u] = dz;
        a[SU][u] = su, a[SV][u] = sv;
        a[DRX][u] = l->k00 * su + l->k01 * sv, a[DRY][u] = l->k10 * su + l->k11 * sv;
        a[EXIT_POS][u] = min_f(su > 0.0f ? up_u : down_u, sv > 0.0f ? up_v : down_v);
        a[EXIT_NEG][u] = min_f(su > 0.0f ? down_u : up_u, sv > 0.0f ? down_v : up_v);
        a[CENTRE][u] = 0.5f / max_f(fabsf(su), fabsf(sv));
        const float over = l->max_px - wanted;
        a[OVER][u] = over, a[REACH_PX][u] = l->max_px - max_f(over, 0.0f);
        float sin_n, cos_n;
        sin_cos(n, &sin_n, &cos_n);
        a[ANGLE][u] = n, a[SIN_N][u] = sin_n;
        a[LENGTH][u] = sqrtf(max_f(n_v * n_v + n_d * n_d, 1e-30f));
    }
}

/* Soft mode's search radius of the slice: max_px - tau_px softplus((max_px - wanted) / tau_px)
 * (ops.py's relu with tau_px = temperature * max_px), after slice_row. */
static inline void soft_reach_row(float *const *a, const Layout *l, float tau_px) {
    for (int u = 0; u < l->w; ++u)
        a[REACH_PX][u] = l->max_px - tau_px * softplus_f(a[OVER][u] / tau_px);
}

/* Step j of slice s: each pixel's stratified, jittered fraction of the search radius,
 * (j + frac(jitter + golden (s + steps j))) / steps, to the power sample_power. */
static inline void fraction_row(float *const *a, const float *restrict jitter, const Layout *l, int s, int j) {
    const float fj = (float)j;
    const float phase = l->golden * ((float)l->steps * fj + (float)s);
    float *restrict fraction = a[FRAC];
    for (int u = 0; u < l->w; ++u) {
        float offset = jitter[u] + phase;
        offset = offset - (float)(int)offset;  /* frac: offset > 0 */
        fraction[u] = (fj + offset) / (float)l->steps;
    }
    if (l->power != 1.0f)
        for (int u = 0; u < l->w; ++u)
            fraction[u] = powf(fraction[u], l->power);
}

/* Row v's visibility 1 - intensity * occlusion / slices, 1 on background pixels. */
static inline void finish_row(float *const *a, const float *restrict tap, const Layout *l, int v, float intensity,
                       float *restrict out) {
    const long row = (long)v * l->w;
    for (int u = 0; u < l->w; ++u) {
        const float vis = 1.0f - intensity * a[OCCLUSION][u] / (float)l->slices;
        out[row + u] = tap[row + u] > 0.0f ? vis : 1.0f;
    }
}

/* One tap of pixel u of row v on one side (sign +1 or -1) of its slice: its distance along
 * the screen line, its ray, its on-screen margin, and its candidates' depth and mask. */
typedef struct {
    float reach, z, fg, z2, fg2, trx, try_, margin;
} Tap;

/* tap: (H, W), per pixel its depth (> 0, the background filled) signed by its foreground
 * mask: positive on the foreground, negated on the background, so that one read gives both
 * (the mask's bilinear read sums the weights of the positive texels, as grid_sample's read
 * of a 0/1 mask sums its weights times 1). With nearest, the second candidate (z2, fg2) is
 * the nearest texel across a depth edge, else the first. */
static inline Tap read_tap(float *const *a, const float *restrict tap, const Layout *l, int u, int v, float sign,
                           const int nearest) {
    const int w = l->w, h = l->h;
    Tap t;
    const float reach = a[FRAC][u] * a[REACH_PX][u];
    const float dist = sign * reach;
    const float su = a[SU][u], sv = a[SV][u];
    /* The bilinear read of (depth, mask), clamp-to-edge, as grid_sample's. */
    const float x = min_f((float)(w - 1), max_f((float)u + dist * su, 0.0f));
    const float y = min_f((float)(h - 1), max_f((float)v + dist * sv, 0.0f));
    /* x, y >= 0: truncation is the floor; clamped again as integers, so that no rounding of
     * the bound (or a NaN from a degenerate camera) can index outside the view */
    const int x0 = max_i(0, min_i((int)x, w - 1)), y0 = max_i(0, min_i((int)y, h - 1));
    const float wx = x - (float)x0, wy = y - (float)y0;
    const int x1 = min_i(x0 + 1, w - 1), y1 = min_i(y0 + 1, h - 1);
    const float nw = (1.0f - wx) * (1.0f - wy), ne = wx * (1.0f - wy);
    const float sw = (1.0f - wx) * wy, se = wx * wy;
    const int i00 = y0 * w + x0, i01 = y0 * w + x1, i10 = y1 * w + x0, i11 = y1 * w + x1;
    const float d00 = tap[i00], d01 = tap[i01], d10 = tap[i10], d11 = tap[i11];  /* four reads, not eight */
    const float z = fabsf(d00) * nw + fabsf(d01) * ne + fabsf(d10) * sw + fabsf(d11) * se;
    t.fg = (d00 > 0.0f ? nw : 0.0f) + (d01 > 0.0f ? ne : 0.0f) + (d10 > 0.0f ? sw : 0.0f) + (d11 > 0.0f ? se : 0.0f);
    /* A tap (almost) on the pixel tells nothing: two radii behind the point. */
    t.z = reach < l->min_reach ? 2.0f * l->radius + a[PZ][u] : z;
    t.trx = a[RX][u] + dist * a[DRX][u], t.try_ = a[RY][u] + dist * a[DRY][u];
    t.margin = a[sign > 0.0f ? EXIT_POS : EXIT_NEG][u] - reach;
    t.reach = reach;
    t.z2 = t.z, t.fg2 = t.fg;
    if (nearest) {  /* a constant: the caller's copy of the loop */
        const float ou = dist * su, ov = dist * sv;
        const float wu = floor_f(ou), wv = floor_f(ov);
        const int tu = max_i(0, min_i(u + (int)(wu + (ou - wu > 0.5f ? 1.0f : 0.0f)), w - 1));
        const int tv = max_i(0, min_i(v + (int)(wv + (ov - wv > 0.5f ? 1.0f : 0.0f)), h - 1));
        const float dn = tap[tv * w + tu];
        const float zn = fabsf(dn), fgn = dn > 0.0f ? 1.0f : 0.0f;
        const float ray2 = (t.trx * t.trx + t.try_ * t.try_) + 1.0f;
        const float tiny = 1e-12f * l->radius;
        const float gap = sqrtf((zn - t.z) * (zn - t.z) * ray2 + tiny * tiny);
        const float use = ((reach - a[CENTRE][u] > 0.0f) & (gap - l->edge_gap * l->radius > 0.0f)) ? 1.0f : 0.0f;
        t.z2 = t.z + use * (zn - t.z), t.fg2 = t.fg + use * (fgn - t.fg);
    }
    return t;
}

#endif
