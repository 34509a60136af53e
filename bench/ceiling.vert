// Ceiling of the bake (bench/bench_bake.py): two page-sized triangles, no geometry
// shader. Every vertex carries its whole triangle (flat varyings from the provoking
// vertex), so the fragment shader sees the same per-triangle inputs as bake.frag.
in vec2 in_p0;
in vec2 in_p1;
in vec2 in_p2;
in vec2 in_pos;
in vec3 in_e0;
in vec3 in_e1;
in vec3 in_e2;
flat out vec2 g_p[3];
flat out vec3 g_ep[3];
#ifdef TRANSMISSIVE
flat out vec3 g_en[3];
#endif
#ifdef TEXTURED
in vec2 in_uv0;
in vec2 in_uv1;
in vec2 in_uv2;
flat out dvec2 g_uv[3];
flat out ivec2 g_uvbase;
#endif
flat out int g_face;
flat out vec4 g_m0;
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
flat out vec4 g_m1;
#endif
uniform sampler2D u_mats;  // 2 x M: (color.rgb, kd), (self_luminance.rgb, ktd)
uniform vec2 u_page_size;
uniform int u_mat;

void main() {
    g_p[0] = in_p0; g_p[1] = in_p1; g_p[2] = in_p2;
    g_ep[0] = in_e0; g_ep[1] = in_e1; g_ep[2] = in_e2;
#ifdef TRANSMISSIVE
    g_en[0] = 0.5 * in_e0; g_en[1] = 0.5 * in_e1; g_en[2] = 0.5 * in_e2;
#endif
#ifdef TEXTURED
    g_uv[0] = dvec2(in_uv0); g_uv[1] = dvec2(in_uv1); g_uv[2] = dvec2(in_uv2);
    g_uvbase = ivec2(-3, 5);
#endif
    g_face = gl_VertexID / 3;
    g_m0 = texelFetch(u_mats, ivec2(0, u_mat), 0);
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
    g_m1 = texelFetch(u_mats, ivec2(1, u_mat), 0);
#endif
    gl_Position = vec4(in_pos / u_page_size * 2.0 - 1.0, 0.0, 1.0);
}
