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

layout(location = 0) out vec4 o_color;

void main() {
    vec3 L = texelFetch(u_lum, ivec2(gl_FragCoord.xy), 0).rgb;
#ifdef FALSECOLOR
    o_color = vec4(falsecolor(dot(L, u_y_weights)), 1.0);
#else
    o_color = vec4(tonemap_rgb(L), 1.0);
#endif
}
