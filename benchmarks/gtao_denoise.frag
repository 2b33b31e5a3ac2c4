#version 450
// One pass of ssao_torch.denoise.depth_aware_blur (a separable cross-bilateral blur) as a
// fragment shader, operation for operation in float32: along `axis` (1, 0) for the rows'
// pass, then (0, 1) for the columns'; reads are whole texels with edge clamping (the
// replicate padding); a background neighbour gets no weight; a background pixel keeps its
// value. With `finish` = 1 (the second pass) the result is also clamped to [0, 1] and set
// to 1 on background pixels, the library's common tail (api.finish).
// Inputs: value_tex = the previous pass (R32F); point_tex = (x, y, z, mask), of which z
// is the filled depth and w the foreground mask; spatial = the Gaussian weights of the
// offsets -RADIUS..RADIUS as the library computes them (float32).

#define RADIUS 2

uniform sampler2D value_tex;
uniform sampler2D point_tex;
uniform ivec2 axis;
uniform float sigma;            // relative depth scale (the blur's depth_sigma)
uniform float spatial[2 * RADIUS + 1];
uniform int finish;
out float value_out;

void main() {
    ivec2 size = textureSize(value_tex, 0);
    ivec2 pix = ivec2(gl_FragCoord.xy);
    float value = texelFetch(value_tex, pix, 0).r;
    vec4 centre = texelFetch(point_tex, pix, 0);
    bool valid = centre.w > 0.5;
    float result = value;
    if (valid) {
        float scale = 1.0 / (sigma * centre.z);
        float offset = -centre.z * scale;
        float num = 0.0, den = 0.0;
        for (int k = 0; k <= 2 * RADIUS; ++k) {
            ivec2 q = clamp(pix + (k - RADIUS) * axis, ivec2(0), size - 1);
            vec4 other = texelFetch(point_tex, q, 0);
            float rel = offset + other.z * scale;
            float wgt = other.w > 0.5 ? exp(-0.5 * rel * rel) : 0.0;
            num = num + spatial[k] * wgt * texelFetch(value_tex, q, 0).r;
            den = den + spatial[k] * wgt;
        }
        result = num / max(den, 1e-12);
    }
    if (finish == 1) result = valid ? clamp(result, 0.0, 1.0) : 1.0;
    value_out = result;
}
