// Ceiling of the bake (bench/bench_bake.py): the per-texel luminance arithmetic of
// shaders/bake.frag -- barycentrics of the texel centre from the three edge
// functions in double precision (bake.frag's bary_dp inside a face; E+/E- with
// their float32 rounding, the texture coordinate in double), material parameters read
// once per vertex from the same 2 x M table (bake.geom: once per face),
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
uniform sampler2D u_tex;  // wrap modes: texture.glsl (WRAP_S / WRAP_T or u_wrap)
#endif
flat in int g_face;
flat in vec4 g_m0;  // the material row, read per vertex as bake.geom reads it per face
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
flat in vec4 g_m1;
#endif

layout(location = 0) out vec4 o_lum;
layout(location = 1) out int o_face;

const float INV_PI = 0.318309886183790671538;

#ifdef TEXTURED
#include "texture.glsl"
#endif

void main() {
    vec2 c = gl_FragCoord.xy;
    vec2 r0 = g_p[0] - c, r1 = g_p[1] - c, r2 = g_p[2] - c;
    // bake.frag's bary_dp inside a face: double-precision edge functions
    dvec2 a = dvec2(r0), b = dvec2(r1), d = dvec2(r2);
    dvec3 ed = dvec3(b.x * d.y - b.y * d.x, d.x * a.y - d.y * a.x, a.x * b.y - a.y * b.x);
    dvec3 wd = max(ed / (ed.x + ed.y + ed.z), 0.0lf);
    vec3 wf = vec3(wd);
    vec4 m0 = g_m0;
    vec3 e = m0.w * (wf.x * g_ep[0] + wf.y * g_ep[1] + wf.z * g_ep[2]);
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
    vec4 m1 = g_m1;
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
