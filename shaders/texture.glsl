// Bilinear texture lookup of the bake (bake.frag; bench/ceiling.frag includes it too):
// the four texels around a continuous pixel coordinate, with the glTF wrap modes
// applied to their integer indices, fetched as one textureGather footprint per channel.
//
// g_uvbase is the face's whole-pixel base, already reduced by whole periods on the CPU
// (gpubake.gl.bake.texture_pixel_coords: into [0, n) under REPEAT, [0, 2n) under
// MIRRORED_REPEAT, clipped near [0, n) under CLAMP_TO_EDGE), so the indices here are
// small and non-negative. llvmpipe has no SIMD integer division (GLSL's `%` runs lane
// by lane) and a double division is dear too, so the modulo takes its quotient from a
// float multiply where that is exact, and each axis is wrapped once: the second index
// (i + 1) follows from the first, as the footprint's second texel (BENCHMARKS.md,
// section 10).

// The wrap modes (GL enums for s and t): compile-time constants when the draw's texture
// is known (WRAP_S and WRAP_T defined: gpubake.gl.bake compiles one variant per pair of
// modes), so that only that mode's arithmetic is compiled -- llvmpipe runs every branch
// of gather_lo for every fragment otherwise (three modes, two of them with a modulo, on
// each axis); else the uniform u_wrap.
#if defined(WRAP_S) && defined(WRAP_T)
const ivec2 TEX_WRAP = ivec2(WRAP_S, WRAP_T);
#else
uniform ivec2 u_wrap;
#define TEX_WRAP u_wrap
#endif

// i mod n in [0, n). For |i| < 2^22 the float quotient i * fl(1/n) is within
// 2^-23 |i / n| < 0.5 / n of i / n, closer than the distance 1 / n between quotients
// of whole numbers, so its truncation (towards zero) is floor(i / n) or one off and the
// one correction step either way below makes it exact, for either sign of i. A draw
// whose faces may reach |i| >= 2^22 (a face spanning millions of texture pixels; the CPU
// checks every face, gpubake.gl.bake.far_texcoords) is compiled with FAR_TEXCOORDS: its
// other indices take the quotient from a double division (exact for |i| < 2^31 when it
// is correctly rounded, one step off otherwise, corrected the same way). Without it the
// double division is not compiled at all: llvmpipe runs both sides of every branch and
// select for every fragment, so an untaken path costs as much as a taken one.
int pmod(int i, int n) {
#ifdef FAR_TEXCOORDS
    int q = (i >= 0 && i < 4194304) ? int(float(i) * (1.0 / float(n)))
                                    : int(floor(double(i) / double(n)));
#else
    int q = int(float(i) * (1.0 / float(n)));
#endif
    int m = i - n * q;
    return m < 0 ? m + n : (m >= n ? m - n : m);
}

// The wrapped indices of i and i + 1 along an axis of n texels (GL wrap enum mode) as a
// 2-texel footprint of textureGather: (lo, swap) such that the sampler's footprint
// (lo, lo + 1) -- wrapped by the sampler: REPEAT under REPEAT, else CLAMP_TO_EDGE
// (gpubake.gl.bake sets it per texture) -- is the pair, in that order or, with swap,
// reversed. CLAMP_TO_EDGE: (clamp(i), clamp(i + 1)). REPEAT: (i mod n, (i + 1) mod n).
// MIRRORED_REPEAT: m = i mod 2n; below n the pair is (m, m + 1) (clamped at n - 1:
// (n - 1, n - 1)); from n on it runs backwards, (a, a - 1) with a = 2n - 1 - m (clamped
// at 0: (0, 0)).
ivec2 gather_lo(int i, int n, int mode) {
    if (mode == 33071) return ivec2(clamp(i, -1, n - 1), 0);      // CLAMP_TO_EDGE
    if (mode == 33648) {                                          // MIRRORED_REPEAT
        int m = pmod(i, 2 * n);
        return m < n ? ivec2(m, 0) : ivec2(2 * n - 2 - m, 1);
    }
    return ivec2(pmod(i, n), 0);                                  // REPEAT
}

// Bilinear lookup at continuous pixel coordinate x (minus the face's base g_uvbase):
// the four texels by three textureGather calls (R, G, B of the 2 x 2 footprint; four
// texelFetch calls cost llvmpipe 5 - 6 % more of a textured draw), the same values and
// the same float arithmetic as four texelFetch of the pairs' indices.
vec3 sample_bilinear(dvec2 x) {
    ivec2 size = textureSize(u_tex, 0);
    dvec2 f0 = floor(x);
    vec2 f = vec2(x - f0);
    ivec2 i0 = ivec2(f0) + g_uvbase;
    ivec2 gx = gather_lo(i0.x, size.x, TEX_WRAP.x), gy = gather_lo(i0.y, size.y, TEX_WRAP.y);
    // the footprint's centre: texel lo + 1 / 2 + 1 / 2 (|lo| < 2^22: float32 keeps the
    // sampler's floor(u size - 1 / 2) = lo by a wide margin)
    vec2 u = (vec2(gx.x, gy.x) + 1.0) / vec2(size);
    // gather order: (lo_x, lo_y + 1), (lo_x + 1, lo_y + 1), (lo_x + 1, lo_y), (lo_x, lo_y);
    // as (00, 10, 01, 11) of the footprint, then reversed per swapped axis
    vec4 r = textureGather(u_tex, u, 0).wzxy, g = textureGather(u_tex, u, 1).wzxy,
         b = textureGather(u_tex, u, 2).wzxy;
    if (gx.y != 0) { r = r.yxwz; g = g.yxwz; b = b.yxwz; }
    if (gy.y != 0) { r = r.zwxy; g = g.zwxy; b = b.zwxy; }
    vec3 t00 = vec3(r.x, g.x, b.x), t10 = vec3(r.y, g.y, b.y);
    vec3 t01 = vec3(r.z, g.z, b.z), t11 = vec3(r.w, g.w, b.w);
    return mix(mix(t00, t10, f.x), mix(t01, t11, f.x), f.y);
}
