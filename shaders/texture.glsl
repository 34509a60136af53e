// Bilinear texture lookup of the bake (bake.frag; bench/ceiling.frag includes it too):
// the four texels around a continuous pixel coordinate, with the glTF wrap modes
// applied to their integer indices.
//
// g_uvbase is the face's whole-pixel base, already reduced by whole periods on the CPU
// (gpubake.gl.bake.texture_pixel_coords: into [0, n) under REPEAT, [0, 2n) under
// MIRRORED_REPEAT, clipped near [0, n) under CLAMP_TO_EDGE), so the indices here are
// small and non-negative. The modulo is computed with a double division, not GLSL's
// integer `%`: llvmpipe has no SIMD integer division and runs `%` lane by lane, which
// made the texture lookup 40 % of a textured page's draw (BENCHMARKS.md, section 10).

// i mod n in [0, n) for any int i: the quotient in double (exact for |i| < 2^31 and
// n < 2^22 when the division is correctly rounded), then one correction step either way
// for implementations whose double division is not
int pmod(int i, int n) {
    int m = i - n * int(floor(double(i) / double(n)));
    return m < 0 ? m + n : (m >= n ? m - n : m);
}

int wrap_index(int i, int n, int mode) {
    if (mode == 33071) return clamp(i, 0, n - 1);          // CLAMP_TO_EDGE
    if (mode == 33648) {                                    // MIRRORED_REPEAT
        int m = pmod(i, 2 * n);
        return m < n ? m : 2 * n - 1 - m;
    }
    return pmod(i, n);                                      // REPEAT
}

vec3 sample_bilinear(dvec2 x) {
    ivec2 size = textureSize(u_tex, 0);
    dvec2 f0 = floor(x);
    vec2 f = vec2(x - f0);
    ivec2 i0 = ivec2(f0) + g_uvbase;
    int xa = wrap_index(i0.x, size.x, u_wrap.x), xb = wrap_index(i0.x + 1, size.x, u_wrap.x);
    int ya = wrap_index(i0.y, size.y, u_wrap.y), yb = wrap_index(i0.y + 1, size.y, u_wrap.y);
    vec3 t00 = texelFetch(u_tex, ivec2(xa, ya), 0).rgb;
    vec3 t10 = texelFetch(u_tex, ivec2(xb, ya), 0).rgb;
    vec3 t01 = texelFetch(u_tex, ivec2(xa, yb), 0).rgb;
    vec3 t11 = texelFetch(u_tex, ivec2(xb, yb), 0).rgb;
    return mix(mix(t00, t10, f.x), mix(t01, t11, f.x), f.y);
}
