#version 450
// GTAO (Jimenez, Wu, Pesce, Jarabo 2016) at ssao_torch's defaults, written as the fragment
// shader an engine would run: one fragment per pixel, the slice loop and the tap loop
// inside it. It ports, operation for operation in float32, what method "gtao" computes
// before its blur (src/ssao_torch/methods/gtao.py with slices.py, taps.py, falloff.py):
//
//   * quality "accurate": SLICES slices x STEPS taps per side, search_scale 1,
//     sample_power 1, falloff 0 (a hard cut at the radius), intensity 1,
//     nearest_texel off, thin_occluder_compensation 0, solid_behind off;
//   * slice s of pixel (u, v) is rotated by psi = pi (s + xi) / SLICES about the view
//     vector, xi = interleaved gradient noise (Jimenez 2014) computed in double precision
//     as ssao_torch.noise does; the step jitter is ssao_torch.noise.pixel_noise (the
//     lowbias32 hash, C. Wellons), in uint arithmetic;
//   * the slice frame (t1, t2, v), the projected normal's angle n and length |pn|, the
//     screen direction and the search radius in pixels (projected radius, at most
//     max_px) as slices.py builds them;
//   * tap j of side +-1 lies (j + frac(jitter + R1(s + STEPS j))) / STEPS of the search
//     radius along the screen line; its depth and foreground mask are read bilinearly
//     by hand (texelFetch, the same unnormalisation, clamp and weights as
//     grid_sample(align_corners=False, padding_mode="border") on the CPU, whatever a
//     driver's GL_LINEAR precision; llvmpipe's GL_LINEAR read gives the same values) and its
//     surface point is placed on its own eye ray; a tap nearer than 0.01 px is moved two
//     radii behind the point; a tap counts (weight 1) when it is on screen (before the
//     outermost texel centre along the line), on a foreground pixel (mask > 0.5) and
//     nearer than the radius, else its cosine is the hemisphere's edge;
//   * each side's horizon cosine is the largest, turned into an angle by acos; the
//     occluded arcs have the closed form of gtao.py's _occluded_arcs (eq. 10).
//
// Departures: the inputs are what the library has built before the method runs (its
// Frame): the filled depth with the foreground mask (tap_tex, RG32F), the view-space
// points with the mask (point_tex, RGBA32F) and the normals reconstructed from depth
// (normal_tex, RGB32F); the normal reconstruction itself is not ported. The depth-aware
// blur and the final clamp are the second and third pass (gtao_denoise.frag). Output:
// the visibility before the blur (R32F), 1 on background pixels (which the blur gives no
// weight). The library reads the taps in bands of rows, its normalised coordinates relative
// to the band; the shader's are the whole image's (a rounding difference). Transcendentals
// are llvmpipe's, not torch's: the two agree to float rounding,
// except where a tap lies within rounding of a threshold (the radius, the screen edge).

#define SLICES 8
#define STEPS 8

uniform sampler2D tap_tex;     // (depth, foreground mask) per texel, the library's tap image
uniform sampler2D point_tex;   // (x, y, z, mask): view-space point of each pixel
uniform sampler2D normal_tex;  // unit normal facing the camera
uniform mat3 k_inv;            // K^-1; GLSL indexes columns first: k_inv[col][row] = K^-1[row][col]
uniform vec3 focal;            // (fx, skew, fy) of K
uniform float radius;          // world radius, in the library's internal unit
uniform float max_px;          // largest screen search radius, pixels
uniform float pi_over_slices;  // float32(pi / SLICES)
uniform float golden;          // float32 R1 step 0.618...
uniform uint seed_word;        // pixel_noise's per-seed word, seed * 0x9E3779B1 mod 2^32
uniform dvec2 ign_shift;       // interleaved gradient noise's seed offset (u, v)
out float vis_out;

uint hash32(uint x) {          // lowbias32 (C. Wellons), ssao_torch.noise._hash32
    x ^= x >> 16; x *= 0x7FEB352Du; x ^= x >> 15; x *= 0x846CA68Bu; x ^= x >> 16;
    return x;
}

// One bilinear read of tap_tex at grid_sample's normalised coordinates (gx, gy):
// unnormalise, clamp to the texel centres, weight the four texels.
vec2 bilinear(float gx, float gy, ivec2 size) {
    float x = (gx + 1.0) * (float(size.x) * 0.5) - 0.5;
    float y = (gy + 1.0) * (float(size.y) * 0.5) - 0.5;
    x = min(float(size.x - 1), max(x, 0.0));
    y = min(float(size.y - 1), max(y, 0.0));
    float xw = floor(x), yn = floor(y);
    float w = x - xw, e = 1.0 - w, n = y - yn, s = 1.0 - n;
    ivec2 i0 = ivec2(int(xw), int(yn));
    ivec2 i1 = min(i0 + 1, size - 1);
    vec2 nw = texelFetch(tap_tex, i0, 0).rg, ne = texelFetch(tap_tex, ivec2(i1.x, i0.y), 0).rg;
    vec2 sw = texelFetch(tap_tex, ivec2(i0.x, i1.y), 0).rg, se = texelFetch(tap_tex, i1, 0).rg;
    return nw * (s * e) + ne * (s * w) + sw * (n * e) + se * (n * w);
}

// Pixels from texel coordinate c along +-dir to the outermost texel centre (taps.py's _exits).
vec2 exits(float c, float dir, int size) {
    float scale = 1.0 / max(abs(dir), 1e-12);
    float up = ((float(size - 1) - c) + 1e-6) * scale, down = (c + 1e-6) * scale;
    return dir > 0.0 ? vec2(up, down) : vec2(down, up);
}

void main() {
    ivec2 size = textureSize(tap_tex, 0);
    ivec2 pix = ivec2(gl_FragCoord.xy);
    float u = float(pix.x), v = float(pix.y);
    vec4 pt = texelFetch(point_tex, pix, 0);
    if (pt.w < 0.5) { vis_out = 1.0; return; }
    vec3 nrm = texelFetch(normal_tex, pix, 0).rgb;
    // The pixel's ray K^-1 (u, v, 1) and the view vector.
    float rx = (k_inv[0][0] * u + k_inv[1][0] * v) + k_inv[2][0];
    float ry = (k_inv[0][1] * u + k_inv[1][1] * v) + k_inv[2][1];
    float neg_inv = -inversesqrt((rx * rx + 1.0) + ry * ry);
    float vx = rx * neg_inv, vy = ry * neg_inv, vz = neg_inv;
    // The frame (t1, t2, v) and the normal in it.
    float q = 1.0 - vx * vx;
    float inv = inversesqrt(max(q, 1e-30));
    float neg_vx = -vx * inv;
    vec3 t1 = vec3(q * inv, neg_vx * vy, neg_vx * vz);
    vec2 t2 = vec2(vz * inv, -vy * inv);
    float n_v = (nrm.x * vx + nrm.y * vy) + nrm.z * vz;
    float n_t1 = (nrm.x - vx * n_v) * inv;
    float n_t2 = (nrm.y * vz - nrm.z * vy) * inv;
    // Noise: interleaved gradient noise (double, as the library) and the white step jitter.
    double iu = double(pix.x) + ign_shift.x, iv = double(pix.y) + ign_shift.y;
    float xi = float(fract(52.9829189LF * fract(0.06711056LF * iu + 0.00583715LF * iv)));
    uint key = hash32(hash32(hash32(seed_word) ^ (uint(pix.y) * 0x85EBCA6Bu)) ^ (uint(pix.x) * 0xC2B2AE35u));
    float jitter = float(key >> 8) / 16777216.0;
    // What every tap shares: the screen extent and the texel-centre exits.
    float inv_z = 1.0 / pt.z;
    float occlusion = 0.0;
    for (int s = 0; s < SLICES; ++s) {
        float psi = (float(s) + xi) * pi_over_slices;
        float c = cos(psi), sn = sin(psi);
        vec3 d = vec3(c * t1.x, c * t1.y + sn * t2.x, c * t1.z + sn * t2.y);
        float gx = (d.x - rx * d.z) * inv_z, gy = (d.y - ry * d.z) * inv_z;
        float gu = focal.x * gx + focal.y * gy, gv = focal.z * gy;
        float speed = max(sqrt(gu * gu + gv * gv), 1e-12);
        float wanted = radius * speed;
        float radius_px = max_px - max(max_px - wanted, 0.0);
        float n_d = c * n_t1 + sn * n_t2;
        float n = atan(n_d, n_v);
        float len = sqrt(max(n_v * n_v + n_d * n_d, 1e-30));
        float su = gu / speed, sv = gv / speed;
        float drx = k_inv[0][0] * su + k_inv[1][0] * sv;
        float dry = k_inv[0][1] * su + k_inv[1][1] * sv;
        vec2 eu = exits(u, su, size.x), ev = exits(v, sv, size.y);
        vec2 exit = min(eu, ev);                  // (+ side, - side)
        float sin_n = sin(n);
        vec2 edge = vec2(-sin_n, sin_n);          // cos(n +- pi/2): the hemisphere's edges
        vec2 horizon = edge;
        float gsu = su * (2.0 / float(size.x)), gsv = sv * (2.0 / float(size.y));
        float base_u = (2.0 * u + 1.0) / float(size.x) - 1.0, base_v = (2.0 * v + 1.0) / float(size.y) - 1.0;
        for (int j = 0; j < STEPS; ++j) {
            float fj = float(j);
            float frac_j = (fj + fract(jitter + golden * (float(s) + float(STEPS) * fj))) / float(STEPS);
            float reach = frac_j * radius_px;
            for (int side = 0; side < 2; ++side) {
                float dist = side == 0 ? reach : -reach;
                vec2 tap = bilinear(base_u + dist * gsu, base_v + dist * gsv, size);
                float z = reach < 0.01 ? 2.0 * radius + pt.z : tap.x;
                float trx = rx + dist * drx, try_ = ry + dist * dry;
                float dx = -pt.x + z * trx, dy = -pt.y + z * try_, dz = z - pt.z;
                float dist2 = (dx * dx + dy * dy) + dz * dz;
                float along = (dx * vx + dy * vy) + dz * vz;
                float distance = sqrt(dist2);
                float cosine = along / distance;
                bool counts = exit[side] - reach > 0.0 && tap.y > 0.5 && radius > distance;
                horizon[side] = max(horizon[side], counts ? cosine : edge[side]);
            }
        }
        const float lim = 1.0 - 16.0 * 1.1920928955078125e-07;
        vec2 ch = 1.0 - max(1.0 - horizon, 0.0);
        float h_pos = acos(clamp(ch.x, -lim, lim));
        float h_neg = -acos(clamp(ch.y, -lim, lim));
        float occluded = (2.0 * sin_n * ((2.0 * n - h_pos) - h_neg) + 2.0 * cos(n)
                          + cos(2.0 * h_pos - n) + cos(2.0 * h_neg - n)) * 0.25;
        occlusion = occlusion + len * occluded;
    }
    vis_out = 1.0 - occlusion / float(SLICES);
}
