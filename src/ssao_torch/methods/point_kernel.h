/* What the point-tap methods' native kernels share ("learned": learned_kernel.c,
 * "hemisphere": hemisphere_kernel.c, "crytek": crytek_kernel.c, "sao": sao_kernel.c,
 * "auerbach": auerbach_kernel.c): the bilinear read, a normal's tangent frame (camera.py's
 * orthonormal_basis, Duff et al. 2017) and the projection of a view-space point with K and
 * the bilinear, clamp-to-edge read of the depth buffer there (point_taps.py's depth_at), in
 * the tensor code's order of float32 operations. The helpers of slice_kernel.h (min_f,
 * exp_f, ...) come with it.
 */
#ifndef SSAO_TORCH_POINT_KERNEL_H
#define SSAO_TORCH_POINT_KERNEL_H

#include "slice_kernel.h"

/* K's entries of a perspective camera: fx, skew, cx (its first row), fy, cy. */
typedef struct {
    float fx, skew, cx, fy, cy;
} Camera;

static inline Camera make_camera(const float *k) {
    Camera c = {k[0], k[1], k[2], k[3], k[4]};
    return c;
}

/* The tangent t and bitangent b of the unit normal n: (t, b, n) right-handed, orthonormal,
 * no division by zero for any normal. */
static inline void tangent_frame(float nx, float ny, float nz, float *t, float *b) {
    const float sign = nz >= 0.0f ? 1.0f : -1.0f;
    const float a = -1.0f / (sign + nz);
    const float c = (nx * ny) * a;
    t[0] = 1.0f + ((sign * nx) * nx) * a, t[1] = sign * c, t[2] = -sign * nx;
    b[0] = c, b[1] = sign + (ny * ny) * a, b[2] = -ny;
}

/* A bilinear, clamp-to-edge read at pixel coordinates (x, y) of an (H, W) image: its four
 * texels and weights, the indices clamped as integers too, so that no rounding (or NaN)
 * reads outside the view. */
typedef struct {
    int i00, i01, i10, i11;
    float nw, ne, sw, se;
} Bilinear;

static inline Bilinear bilinear_at(int h, int w, float x, float y) {
    x = min_f((float)(w - 1), max_f(x, 0.0f)), y = min_f((float)(h - 1), max_f(y, 0.0f));
    const int x0 = max_i(0, min_i((int)x, w - 1)), y0 = max_i(0, min_i((int)y, h - 1));
    const float wx = x - (float)x0, wy = y - (float)y0;
    const int x1 = min_i(x0 + 1, w - 1), y1 = min_i(y0 + 1, h - 1);
    Bilinear t = {y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1,
                  (1.0f - wx) * (1.0f - wy), wx * (1.0f - wy), (1.0f - wx) * wy, wx * wy};
    return t;
}

static inline float bilinear_read(const float *restrict image, const Bilinear *t) {
    return ((image[t->i00] * t->nw + image[t->i01] * t->ne) + image[t->i10] * t->sw) + image[t->i11] * t->se;
}

/* The depth buffer (H, W) at the projection of view-space point q of a pixel of depth zp
 * (q's z guarded at 1e-3 zp, a numerical guard), read by bilinear_at. */
static inline float depth_at_point(const float *restrict depth, int h, int w, const Camera *c, float qx, float qy,
                                   float qz, float zp) {
    const float inv_z = 1.0f / max_f(qz, 1e-3f * zp);
    const float pu = (c->fx * qx + c->skew * qy) * inv_z + c->cx, pv = c->fy * qy * inv_z + c->cy;
    const Bilinear t = bilinear_at(h, w, pu, pv);
    return bilinear_read(depth, &t);
}

#endif
