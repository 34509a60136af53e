// Bilinear texture lookup of the bake (bake.frag; bench/ceiling.frag includes it too):
// the four texels around a continuous pixel coordinate, with the glTF wrap modes
// applied to their integer indices.
//
// g_uvbase is the face's whole-pixel base, already reduced by whole periods on the CPU
// (gpubake.gl.bake.texture_pixel_coords: into [0, n) under REPEAT, [0, 2n) under
// MIRRORED_REPEAT, clipped near [0, n) under CLAMP_TO_EDGE), so the indices here are
// small and non-negative. llvmpipe has no SIMD integer division (GLSL's `%` runs lane
// by lane) and a double division is dear too, so the modulo takes its quotient from a
// float multiply where that is exact, and each axis is wrapped once: the second index
// (i + 1) follows from the first (BENCHMARKS.md, section 10).

// The wrap modes (GL enums for s and t): compile-time constants when the draw's texture
// is known (WRAP_S and WRAP_T defined: gpubake.gl.bake compiles one variant per pair of
// modes), so that only that mode's arithmetic is compiled -- llvmpipe runs every branch
// of wrap_pair for every fragment otherwise (three modes, two of them with a modulo, on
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

// The wrapped indices of i and i + 1 along an axis of n texels (GL wrap enum mode).
ivec2 wrap_pair(int i, int n, int mode) {
    if (mode == 33071) return clamp(ivec2(i, i + 1), 0, n - 1);  // CLAMP_TO_EDGE
    if (mode == 33648) {                                          // MIRRORED_REPEAT
        int m = pmod(i, 2 * n);
        ivec2 mm = ivec2(m, m + 1 == 2 * n ? 0 : m + 1);
        return ivec2(mm.x < n ? mm.x : 2 * n - 1 - mm.x, mm.y < n ? mm.y : 2 * n - 1 - mm.y);
    }
    int m = pmod(i, n);                                           // REPEAT
    return ivec2(m, m + 1 == n ? 0 : m + 1);
}

vec3 sample_bilinear(dvec2 x) {
    ivec2 size = textureSize(u_tex, 0);
    dvec2 f0 = floor(x);
    vec2 f = vec2(x - f0);
    ivec2 i0 = ivec2(f0) + g_uvbase;
    ivec2 xs = wrap_pair(i0.x, size.x, TEX_WRAP.x), ys = wrap_pair(i0.y, size.y, TEX_WRAP.y);
    vec3 t00 = texelFetch(u_tex, ivec2(xs.x, ys.x), 0).rgb;
    vec3 t10 = texelFetch(u_tex, ivec2(xs.y, ys.x), 0).rgb;
    vec3 t01 = texelFetch(u_tex, ivec2(xs.x, ys.y), 0).rgb;
    vec3 t11 = texelFetch(u_tex, ivec2(xs.y, ys.y), 0).rgb;
    return mix(mix(t00, t10, f.x), mix(t01, t11, f.x), f.y);
}
