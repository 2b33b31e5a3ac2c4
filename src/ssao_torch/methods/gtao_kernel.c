/* Method "gtao" (Jimenez, Wu, Pesce, Jarabo 2016), hard mode, perspective camera, float32:
 * the per-pixel loop over slices and taps that gtao.py, slices.py, taps.py and falloff.py
 * write as tensor operations, fused into one pass over each row of pixels, as an engine's
 * shader runs it. Every operation follows the tensor code's order of float32 operations,
 * so that the two agree to float rounding (the transcendentals are the C library's, the
 * bilinear read is computed in pixel coordinates instead of grid_sample's normalised ones);
 * a tap within rounding of a threshold (the radius, the screen edge, a depth edge) may
 * count on one side only.
 *
 * Layout: per row, the per-pixel state of a slice is held in arrays over the row's pixels,
 * and each tap is one loop over them without calls or branches, which the compiler
 * vectorises (with AVX2, the depth reads become gathers). Division and square root are
 * IEEE operations in scalar and vector form alike, so vectorising changes no value.
 *
 * Built and loaded by ssao_torch.native (-ffp-contract=off: no fused multiply-adds, which
 * the tensor code does not use either); called by ssao_torch.methods.gtao_native, which
 * documents the arguments. One call computes rows [r0, r1) of one image.
 */
#include <math.h>
#include <stdlib.h>

/* min, max and floor without a call into the C library; the operands are never NaN. */
static inline float min_f(float a, float b) { return a < b ? a : b; }
static inline float max_f(float a, float b) { return a > b ? a : b; }
static inline int min_i(int a, int b) { return a < b ? a : b; }
static inline int max_i(int a, int b) { return a > b ? a : b; }
static inline float floor_f(float x) {
    float t = (float)(int)x;
    return t > x ? t - 1.0f : t;
}

/* torch.lerp's formula (exact at weight 0 and 1). */
static inline float lerp_f(float start, float end, float weight) {
    return weight < 0.5f ? start + weight * (end - start) : end - (end - start) * (1.0f - weight);
}

/* A candidate's cosine from v, pulled towards the hemisphere's edge by its weight (on
 * screen, on the foreground, and the falloff with distance). */
static inline float pulled(float z, float fg, float trx, float try_, float px, float py, float pz, float vx,
                           float vy, float vz, float margin, float radius, float falloff, float thin, float edge) {
    float dx = -px + z * trx, dy = -py + z * try_, dz = z + -pz;
    float along = (dx * vx + dy * vy) + dz * vz;
    float dist2 = (dx * dx + dy * dy) + dz * dz;
    float root = sqrtf(dist2);
    float distance = thin != 0.0f ? sqrtf(dist2 + thin * along * along) : root;
    float cosine = thin != 0.0f ? along * (1.0f / root) : along / root;
    float inside = 1.0f - distance / radius;
    float fade = falloff == 0.0f ? (radius > distance ? 1.0f : 0.0f) : min_f(max_f(inside, 0.0f), falloff) / falloff;
    float weight = ((margin > 0.0f) & (fg > 0.5f)) ? fade : 0.0f;
    return lerp_f(edge, cosine, weight);
}


/* Per-pixel arrays of one row (W floats each). */
enum { PX, PY, PZ, RX, RY, VX, VY, VZ, NV, NT1, NT2, T1X, T1Y, T1Z, T2Y, T2Z, SU, SV, DRX, DRY, EXIT_POS, EXIT_NEG,
       CENTRE, REACH_PX, FRAC, ANGLE, SIN_N, LENGTH, HORIZON_POS, HORIZON_NEG, OCCLUSION, ARRAYS };

/* One tap at every pixel of row v, on one side of the slice (sign +1 or -1): the bilinear
 * read, the candidates and the running horizon; no call and no branch, so it vectorises. */
static inline void tap_row(float *const *a, const float *restrict tap,
                           float *restrict horizon, const float *restrict exits, float sign, int w, int h, int v,
                           float radius, float falloff, float thin, float min_reach, float tiny, float gap_min,
                           const int nearest) {
    const float fv = (float)v, last_u = (float)(w - 1), last_v = (float)(h - 1);
    const float *restrict fraction = a[FRAC];
    for (int u = 0; u < w; ++u) {
        const float fu = (float)u;
        const float reach = fraction[u] * a[REACH_PX][u];
        const float dist = sign * reach;
        const float su = a[SU][u], sv = a[SV][u];
        /* The bilinear read of (depth, mask), clamp-to-edge, as grid_sample's. */
        const float x = min_f(last_u, max_f(fu + dist * su, 0.0f));
        const float y = min_f(last_v, max_f(fv + dist * sv, 0.0f));
        const int x0 = (int)x, y0 = (int)y;  /* x, y >= 0: truncation is the floor */
        const float wx = x - (float)x0, wy = y - (float)y0;
        const int x1 = min_i(x0 + 1, w - 1), y1 = min_i(y0 + 1, h - 1);
        const float nw = (1.0f - wx) * (1.0f - wy), ne = wx * (1.0f - wy);
        const float sw = (1.0f - wx) * wy, se = wx * wy;
        const int i00 = y0 * w + x0, i01 = y0 * w + x1, i10 = y1 * w + x0, i11 = y1 * w + x1;
        float z = tap[2 * i00] * nw + tap[2 * i01] * ne + tap[2 * i10] * sw + tap[2 * i11] * se;
        const float fg = tap[2 * i00 + 1] * nw + tap[2 * i01 + 1] * ne + tap[2 * i10 + 1] * sw + tap[2 * i11 + 1] * se;
        const float pz = a[PZ][u];
        z = reach < min_reach ? 2.0f * radius + pz : z;
        const float trx = a[RX][u] + dist * a[DRX][u], try_ = a[RY][u] + dist * a[DRY][u];
        const float margin = exits[u] - reach;
        const float edge = -sign * a[SIN_N][u];
        const float px = a[PX][u], py = a[PY][u], vx = a[VX][u], vy = a[VY][u], vz = a[VZ][u];
        float best = pulled(z, fg, trx, try_, px, py, pz, vx, vy, vz, margin, radius, falloff, thin,
                            edge);
        if (nearest) {  /* a constant: the caller's copy of the loop */
            /* The nearest texel, kept across a depth edge (the candidate that
             * occludes less: the smaller cosine). */
            const float ou = dist * su, ov = dist * sv;
            const float wu = floor_f(ou), wv = floor_f(ov);
            int tu = u + (int)(wu + (ou - wu > 0.5f ? 1.0f : 0.0f));
            int tv = v + (int)(wv + (ov - wv > 0.5f ? 1.0f : 0.0f));
            tu = max_i(0, min_i(tu, w - 1));
            tv = max_i(0, min_i(tv, h - 1));
            const float zn = tap[2 * (tv * w + tu)], fgn = tap[2 * (tv * w + tu) + 1];
            const float ray2 = (trx * trx + try_ * try_) + 1.0f;
            const float gap = sqrtf((zn - z) * (zn - z) * ray2 + tiny * tiny);
            const float use = ((reach - a[CENTRE][u] > 0.0f) & (gap - gap_min > 0.0f)) ? 1.0f : 0.0f;
            const float other = pulled(z + use * (zn - z), fg + use * (fgn - fg), trx, try_, px, py,
                                       pz, vx, vy, vz, margin, radius, falloff, thin, edge);
            best = min_f(best, other);
        }
        horizon[u] = max_f(horizon[u], best);
    }
}

/* params: search_scale, max_px, sample_power, falloff, intensity, thin (2 c + c^2),
 * golden, lim (the acos guard), slice_step (pi / slices), min_reach, edge_gap.
 * k: K^-1 row-major (9), then K's fx, skew, fy. tap is (H, W, 2): per pixel its depth
 * and foreground mask side by side (one cache line holds both of a tap's reads); points and
 * normals are (3, H, W), xi and jitter (H, W), all row-major. Returns 0, or 1 where memory for the row's arrays was refused. */
int gtao_rows(const float *restrict tap, const float *restrict points,
              const float *restrict normals, const float *restrict xi, const float *restrict jitter, int h, int w,
              const float *restrict k, float radius, const float *restrict params, int slices, int steps,
              int nearest, int r0, int r1, float *restrict out) {
    const float search_scale = params[0], max_px = params[1], power = params[2], falloff = params[3];
    const float intensity = params[4], thin = params[5], golden = params[6], lim = params[7];
    const float slice_step = params[8], min_reach = params[9], edge_gap = params[10];
    const float k00 = k[0], k01 = k[1], k02 = k[2], k10 = k[3], k11 = k[4], k12 = k[5];
    const float fx = k[9], skew = k[10], fy = k[11];
    const long plane = (long)h * w;
    const float scaled_radius = search_scale * radius;
    const float tiny = 1e-12f * radius, gap_min = edge_gap * radius;
    const float last_u = (float)(w - 1), last_v = (float)(h - 1);
    float *store = malloc(sizeof(float) * (size_t)ARRAYS * (size_t)w);
    if (store == NULL)
        return 1;
    float *a[ARRAYS];
    for (int i = 0; i < ARRAYS; ++i)
        a[i] = store + (size_t)i * w;
    for (int v = r0; v < r1; ++v) {
        const long row = (long)v * w;
        const float fv = (float)v;
        const float *restrict noise = xi + row, *restrict jit = jitter + row;
        for (int u = 0; u < w; ++u) {
            const long i = row + u;
            const float fu = (float)u;
            const float nx = normals[i], ny = normals[plane + i], nz = normals[2 * plane + i];
            /* The pixel's ray K^-1 (u, v, 1), the view vector and the frame (t1, t2, v). */
            const float rx = (k00 * fu + k01 * fv) + k02, ry = (k10 * fu + k11 * fv) + k12;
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
        for (int s = 0; s < slices; ++s) {
            for (int u = 0; u < w; ++u) {  /* the slice's frame: a few transcendentals per pixel */
                const float fu = (float)u;
                const float psi = ((float)s + noise[u]) * slice_step;
                const float c = cosf(psi), sn = sinf(psi);
                const float dx = c * a[T1X][u], dy = c * a[T1Y][u] + sn * a[T2Y][u];
                const float dz = c * a[T1Z][u] + sn * a[T2Z][u];
                const float inv_z = 1.0f / a[PZ][u];
                const float gx = (dx + -a[RX][u] * dz) * inv_z, gy = (dy + -a[RY][u] * dz) * inv_z;
                const float gu = fx * gx + skew * gy, gv = fy * gy;
                const float speed = max_f(sqrtf(gu * gu + gv * gv), 1e-12f);
                const float wanted = scaled_radius * speed;
                const float n_d = c * a[NT1][u] + sn * a[NT2][u];
                const float n_v = a[NV][u];
                const float n = atan2f(n_d, n_v);
                const float su = gu / speed, sv = gv / speed;
                /* Pixels to the outermost texel centres along +-(su, sv) (taps.py's _exits). */
                const float scale_u = 1.0f / max_f(fabsf(su), 1e-12f), scale_v = 1.0f / max_f(fabsf(sv), 1e-12f);
                const float up_u = ((last_u - fu) + 1e-6f) * scale_u, down_u = (fu + 1e-6f) * scale_u;
                const float up_v = ((last_v - fv) + 1e-6f) * scale_v, down_v = (fv + 1e-6f) * scale_v;
                const float sin_n = sinf(n);
                a[SU][u] = su, a[SV][u] = sv;
                a[DRX][u] = k00 * su + k01 * sv, a[DRY][u] = k10 * su + k11 * sv;
                a[EXIT_POS][u] = min_f(su > 0.0f ? up_u : down_u, sv > 0.0f ? up_v : down_v);
                a[EXIT_NEG][u] = min_f(su > 0.0f ? down_u : up_u, sv > 0.0f ? down_v : up_v);
                a[CENTRE][u] = 0.5f / max_f(fabsf(su), fabsf(sv));
                a[REACH_PX][u] = max_px - max_f(max_px - wanted, 0.0f);
                a[ANGLE][u] = n, a[SIN_N][u] = sin_n;
                a[LENGTH][u] = sqrtf(max_f(n_v * n_v + n_d * n_d, 1e-30f));
                a[HORIZON_POS][u] = -sin_n, a[HORIZON_NEG][u] = sin_n;  /* cos(n +- pi/2): the edges */
            }
            for (int j = 0; j < steps; ++j) {
                const float fj = (float)j;
                const float phase = golden * ((float)steps * fj + (float)s);
                float *restrict fraction = a[FRAC];
                for (int u = 0; u < w; ++u) {  /* the step's stratified, jittered fraction of the radius */
                    float offset = jit[u] + phase;
                    offset = offset - (float)(int)offset;  /* frac: offset > 0 */
                    fraction[u] = (fj + offset) / (float)steps;
                }
                if (power != 1.0f)
                    for (int u = 0; u < w; ++u)
                        fraction[u] = powf(fraction[u], power);
                for (int side = 0; side < 2; ++side) {
                    const float sign = side == 0 ? 1.0f : -1.0f;
                    float *restrict horizon = a[side == 0 ? HORIZON_POS : HORIZON_NEG];
                    const float *restrict exits = a[side == 0 ? EXIT_POS : EXIT_NEG];
                    if (nearest)  /* two copies of the loop, each without a branch */
                        tap_row(a, tap, horizon, exits, sign, w, h, v, radius, falloff, thin, min_reach,
                                tiny, gap_min, 1);
                    else
                        tap_row(a, tap, horizon, exits, sign, w, h, v, radius, falloff, thin, min_reach,
                                tiny, gap_min, 0);
                }
            }
            for (int u = 0; u < w; ++u) {  /* the occluded arcs (eq. 10) */
                const float n = a[ANGLE][u], sin_n = a[SIN_N][u];
                const float c_pos = 1.0f - max_f(1.0f - a[HORIZON_POS][u], 0.0f);
                const float c_neg = 1.0f - max_f(1.0f - a[HORIZON_NEG][u], 0.0f);
                const float h_pos = acosf(min_f(max_f(c_pos, -lim), lim));
                const float h_neg = -acosf(min_f(max_f(c_neg, -lim), lim));
                const float occluded = (2.0f * sin_n * ((2.0f * n - h_pos) - h_neg) + 2.0f * cosf(n)
                                        + cosf(2.0f * h_pos - n) + cosf(2.0f * h_neg - n)) * 0.25f;
                a[OCCLUSION][u] = a[OCCLUSION][u] + a[LENGTH][u] * occluded;
            }
        }
        for (int u = 0; u < w; ++u) {
            const float vis = 1.0f - intensity * a[OCCLUSION][u] / (float)slices;
            out[row + u] = tap[2 * (row + u) + 1] > 0.5f ? vis : 1.0f;
        }
    }
    free(store);
    return 0;
}
