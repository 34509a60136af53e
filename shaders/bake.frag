// Per-texel rules of the method (METHOD.txt section 2):
//  1. coverage: the texel square and the triangle overlap with positive area
//     (separating-axis test: axes x, y and the three edge normals);
//  2. sample point: the texel centre, or, when outside, the nearest point of
//     the triangle (barycentrics never extrapolated, all >= 0);
//  3. interpolation: E+, E- and TEXCOORD_0 = a v1 + b v2 + c v3;
//  4. luminance: L = color tex(uv0) (kd E+ + ktd E-) / pi + color tex(uv0) SelfLum;
//  5. ownership: depth = distance(centre, triangle) / 0.75 with GL_LESS, so
//     the nearest triangle wins and exact ties go to the first drawn face.
flat in vec2 g_p[3];
flat in vec3 g_ep[3];
#ifdef TRANSMISSIVE
flat in vec3 g_en[3];
#endif
#ifdef TEXTURED
flat in vec2 g_uv[3];
uniform sampler2D u_tex;
uniform ivec2 u_wrap;  // GL wrap enums for s and t
#endif
flat in int g_face;

uniform vec3 u_color;
uniform float u_kd;
#ifdef TRANSMISSIVE
uniform float u_ktd;
#endif
#ifdef EMISSIVE
uniform vec3 u_self_lum;
#endif

layout(location = 0) out vec4 o_lum;
layout(location = 1) out int o_face;

const float INV_PI = 0.318309886183790671538;

// Closest point of triangle (a, b, c) to the origin, as barycentrics
// (Ericson, Real-Time Collision Detection, 5.1.5).
vec3 closest_bary(vec2 a, vec2 b, vec2 c) {
    vec2 ab = b - a, ac = c - a, ap = -a;
    float d1 = dot(ab, ap), d2 = dot(ac, ap);
    if (d1 <= 0.0 && d2 <= 0.0) return vec3(1.0, 0.0, 0.0);
    vec2 bp = -b;
    float d3 = dot(ab, bp), d4 = dot(ac, bp);
    if (d3 >= 0.0 && d4 <= d3) return vec3(0.0, 1.0, 0.0);
    float vc = d1 * d4 - d3 * d2;
    if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
        float v = d1 / (d1 - d3);
        return vec3(1.0 - v, v, 0.0);
    }
    vec2 cp = -c;
    float d5 = dot(ab, cp), d6 = dot(ac, cp);
    if (d6 >= 0.0 && d5 <= d6) return vec3(0.0, 0.0, 1.0);
    float vb = d5 * d2 - d1 * d6;
    if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
        float w = d2 / (d2 - d6);
        return vec3(1.0 - w, 0.0, w);
    }
    float va = d3 * d6 - d5 * d4;
    if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
        float w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return vec3(0.0, 1.0 - w, w);
    }
    float denom = 1.0 / (va + vb + vc);
    float v = vb * denom, w = vc * denom;
    return vec3(1.0 - v - w, v, w);
}

#ifdef TEXTURED
int wrap_index(int i, int n, int mode) {
    if (mode == 33071) return clamp(i, 0, n - 1);          // CLAMP_TO_EDGE
    if (mode == 33648) {                                    // MIRRORED_REPEAT
        int m = ((i % (2 * n)) + 2 * n) % (2 * n);
        return m < n ? m : 2 * n - 1 - m;
    }
    return ((i % n) + n) % n;                               // REPEAT
}

vec3 sample_bilinear(vec2 uv) {
    ivec2 size = textureSize(u_tex, 0);
    vec2 x = uv * vec2(size) - 0.5;
    vec2 f0 = floor(x);
    vec2 f = x - f0;
    ivec2 i0 = ivec2(f0);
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
    vec2 c = gl_FragCoord.xy;  // texel centre (i + 0.5, j + 0.5)
    vec2 r0 = g_p[0] - c, r1 = g_p[1] - c, r2 = g_p[2] - c;
    // separating axes x and y
    vec2 lo = min(min(r0, r1), r2), hi = max(max(r0, r1), r2);
    if (lo.x >= 0.5 || lo.y >= 0.5 || hi.x <= -0.5 || hi.y <= -0.5) discard;
    // separating axes along the three edge normals
    float s = (r1.x - r0.x) * (r2.y - r0.y) - (r1.y - r0.y) * (r2.x - r0.x) > 0.0 ? 1.0 : -1.0;
    vec2 R[3] = vec2[3](r0, r1, r2);
    for (int e = 0; e < 3; ++e) {
        vec2 d = R[(e + 1) % 3] - R[e];
        vec2 n = s * vec2(d.y, -d.x);
        if (-dot(n, R[e]) >= 0.5 * (abs(n.x) + abs(n.y))) discard;
    }
    vec3 w = closest_bary(r0, r1, r2);
    vec2 q = w.x * r0 + w.y * r1 + w.z * r2;
    gl_FragDepth = length(q) * (1.0 / 0.75);

    vec3 e = u_kd * (w.x * g_ep[0] + w.y * g_ep[1] + w.z * g_ep[2]);
#ifdef TRANSMISSIVE
    e += u_ktd * (w.x * g_en[0] + w.y * g_en[1] + w.z * g_en[2]);
#endif
    vec3 col = u_color;
#ifdef TEXTURED
    col *= sample_bilinear(w.x * g_uv[0] + w.y * g_uv[1] + w.z * g_uv[2]);
#endif
    vec3 L = col * e * INV_PI;
#ifdef EMISSIVE
    L += col * u_self_lum;
#endif
    o_lum = vec4(L, 1.0);
    o_face = g_face + 1;
}
