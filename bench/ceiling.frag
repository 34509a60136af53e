// Ceiling of the bake (bench/bench_bake.py): the per-texel luminance arithmetic of
// shaders/bake.frag -- barycentrics of the texel centre from the three edge
// functions in double precision (bake.frag's bary_dp inside a face; E+/E- with
// their float32 rounding, the texture coordinate in double), material parameters fetched from the same 2 x M table,
// interpolation of E+ (E-, uv0), bilinear texture lookup with wrap modes on integer
// texel indices, L = color tex (kd E+ + ktd E-)/pi + color tex SelfLum, the same two
// outputs -- but no coverage emulation (no separating-axis test, no nearest point,
// no gl_FragDepth), over two page-sized triangles.
flat in vec2 g_p[3];
flat in vec3 g_ep[3];
#ifdef TRANSMISSIVE
flat in vec3 g_en[3];
#endif
#ifdef TEXTURED
flat in dvec2 g_uv[3];
flat in ivec2 g_uvbase;
uniform sampler2D u_tex;
uniform ivec2 u_wrap;
#endif
flat in int g_face;
flat in int g_mat;
uniform sampler2D u_mats;  // 2 x M: (color.rgb, kd), (self_luminance.rgb, ktd)

layout(location = 0) out vec4 o_lum;
layout(location = 1) out int o_face;

const float INV_PI = 0.318309886183790671538;

#ifdef TEXTURED
int pmod(int i, int n) { return i >= 0 ? i % n : (n - 1) - ((-i - 1) % n); }

int wrap_index(int i, int n, int mode) {
    if (mode == 33071) return clamp(i, 0, n - 1);
    if (mode == 33648) {
        int m = pmod(i, 2 * n);
        return m < n ? m : 2 * n - 1 - m;
    }
    return pmod(i, n);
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
#endif

void main() {
    vec2 c = gl_FragCoord.xy;
    vec2 r0 = g_p[0] - c, r1 = g_p[1] - c, r2 = g_p[2] - c;
    // bake.frag's bary_dp inside a face: double-precision edge functions
    dvec2 a = dvec2(r0), b = dvec2(r1), d = dvec2(r2);
    dvec3 ed = dvec3(b.x * d.y - b.y * d.x, d.x * a.y - d.y * a.x, a.x * b.y - a.y * b.x);
    dvec3 wd = max(ed / (ed.x + ed.y + ed.z), 0.0lf);
    vec3 wf = vec3(wd);
    vec4 m0 = texelFetch(u_mats, ivec2(0, g_mat), 0);
    vec3 e = m0.w * (wf.x * g_ep[0] + wf.y * g_ep[1] + wf.z * g_ep[2]);
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
    vec4 m1 = texelFetch(u_mats, ivec2(1, g_mat), 0);
#endif
#ifdef TRANSMISSIVE
    e += m1.w * (wf.x * g_en[0] + wf.y * g_en[1] + wf.z * g_en[2]);
#endif
    vec3 col = m0.rgb;
#ifdef TEXTURED
    col *= sample_bilinear(wd.x * g_uv[0] + wd.y * g_uv[1] + wd.z * g_uv[2]);
#endif
    vec3 L = col * e * INV_PI;
#ifdef EMISSIVE
    L += col * m1.rgb;
#endif
    o_lum = vec4(L, 1.0);
    o_face = g_face + 1;
}
