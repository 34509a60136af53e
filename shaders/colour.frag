// Display colour of every texel of a baked page: tone mapping of the final
// luminance (tonemap.glsl) or a false-colour band of its photometric Y
// (falsecolor.glsl). Input: the float page (rgb = L in cd/m2, gutters filled).
uniform sampler2D u_lum;
#ifdef FALSECOLOR
#include "falsecolor.glsl"
uniform vec3 u_y_weights;
#else
#include "tonemap.glsl"
#endif

#ifdef DITHER
// ordered dither, the twin of gpubake.post.dither_to_uint8: (BAYER8[row % 8][col % 8] + 0.5) / 64
uniform float u_bayer[64];
#endif

layout(location = 0) out vec4 o_color;

void main() {
    ivec2 ij = ivec2(gl_FragCoord.xy);
    vec3 L = texelFetch(u_lum, ij, 0).rgb;
#ifdef FALSECOLOR
    vec3 c = falsecolor(dot(L, u_y_weights));
#else
    vec3 c = tonemap_rgb(L);
#endif
#ifdef OUTPUT_8BIT
    // written to an 8-bit UNORM target: q / 255 converts back to exactly q
#ifdef DITHER
    float t = u_bayer[(ij.y % 8) * 8 + (ij.x % 8)];
#else
    float t = 0.5;
#endif
    c = clamp(floor(clamp(c, 0.0, 1.0) * 255.0 + t), 0.0, 255.0) / 255.0;
#endif
    o_color = vec4(c, 1.0);
}
