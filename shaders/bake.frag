// Per-texel rules of the method (METHOD.txt section 2):
//  1. coverage: the texel square and the triangle overlap with positive area
//     (separating-axis test: axes x, y and the three edge normals);
//  2. sample point: the texel centre, or, when outside, the nearest point of
//     the triangle (barycentrics never extrapolated, all >= 0);
//     texture: bilinear, wrap modes applied to integer texel indices;
//  3. interpolation: E+, E- and TEXCOORD_0 = a v1 + b v2 + c v3;
//  4. luminance: L = color tex(uv0) (kd E+ + ktd E-) / pi + color tex(uv0) SelfLum;
//  5. ownership: depth = distance(centre, closed triangle) / 0.75 with GL_LESS
//     (faces drawn in face order), so the nearest triangle wins and equal depths
//     go to the first drawn face, i.e. the lowest face index. The distance is
//     exactly 0 when the centre lies in the closed triangle (owner_dist), so
//     among the faces containing the centre the lowest index wins, as in
//     gpubake.reference; outside it is computed in double from exact inputs, and
//     only the depth buffer's 24-bit quantisation makes distances closer than
//     0.75 * 2^-23 texel equal (then too the first drawn face wins).
flat in vec2 g_p[3];
flat in vec3 g_ep[3];
#ifdef TRANSMISSIVE
flat in vec3 g_en[3];
#endif
#ifdef TEXTURED
flat in dvec2 g_uv[3];  // texture pixel coordinates (u W - 0.5, v H - 0.5) minus g_uvbase
flat in ivec2 g_uvbase;  // whole pixels taken out of g_uv per face (keeps float32 precision)
uniform sampler2D u_tex;  // wrap modes: texture.glsl
#endif
flat in int g_face;
// the face's material row (bake.geom fetches it once per face): (color.rgb, kd) and, for
// the variants that read it, (self_luminance.rgb, ktd)
flat in vec4 g_m0;
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
flat in vec4 g_m1;
#endif

#ifdef OWNED
// the page's owner map from an earlier draw of the same faces (face index + 1 per texel,
// 0 = not covered): every fragment but the owner's is discarded, so the coverage test,
// the ownership distance and the depth test are not needed
uniform isampler2D u_owner;
#endif

layout(location = 0) out vec4 o_lum;
layout(location = 1) out int o_face;

const float INV_PI = 0.318309886183790671538;

// Barycentrics of the point of triangle (r0, r1, r2) nearest to the origin (the
// texel centre; all coordinates are relative to it, so they are small and
// float32 keeps their precision). Inside: the normalised edge functions.
// Outside: the nearest of the three clamped projections onto the edges.
// Projection parameter of the origin onto edge a -> b, clamped to the edge.
float edge_t(vec2 a, vec2 b) {
    vec2 d = b - a;
    float dd = dot(d, d);
    return dd > 0.0 ? clamp(-dot(a, d) / dd, 0.0, 1.0) : 0.0;
}

vec3 nearest_bary(vec2 r0, vec2 r1, vec2 r2, float s) {
    vec3 w = s * vec3(r1.x * r2.y - r1.y * r2.x, r2.x * r0.y - r2.y * r0.x,
                      r0.x * r1.y - r0.y * r1.x);
    if (w.x >= 0.0 && w.y >= 0.0 && w.z >= 0.0) return w / (w.x + w.y + w.z);
    // the three edges written out (constant indices: see bary_dp on llvmpipe and arrays)
    float best = 1e30;
    vec3 bw = vec3(1.0, 0.0, 0.0);
    float t = edge_t(r0, r1);
    vec2 q = r0 + t * (r1 - r0);
    if (dot(q, q) < best) { best = dot(q, q); bw = vec3(1.0 - t, t, 0.0); }
    t = edge_t(r1, r2);
    q = r1 + t * (r2 - r1);
    if (dot(q, q) < best) { best = dot(q, q); bw = vec3(0.0, 1.0 - t, t); }
    t = edge_t(r2, r0);
    q = r2 + t * (r0 - r2);
    if (dot(q, q) < best) { bw = vec3(t, 0.0, 1.0 - t); }
    return bw;
}

// Distance from the texel centre to the closed triangle, for ownership (rule 5).
// R: the corners relative to the centre in double, exact (float32 corner minus
// the centre i + 0.5: the difference of two float32 values fits in a double).
// Inside or on the boundary (the double edge functions all of one sign, not all
// zero) it is exactly 0.0, not the float32 length of an interpolated point whose
// rounding (~1e-7) would pick the owner among the faces containing the centre.
// Outside: the nearest clamped projection onto the three edges, each edge taken
// with its endpoints in lexicographic order, so that faces sharing an edge or a
// corner get bit-identical distances from it (the tie then goes to draw order).
// Squared distance from the origin to the segment a - b, its endpoints taken in
// lexicographic order (the same bits for both faces sharing the edge).
double edge_dist2(dvec2 a, dvec2 b) {
    if (b.x < a.x || (b.x == a.x && b.y < a.y)) { dvec2 t = a; a = b; b = t; }
    dvec2 d = b - a;
    double dd = dot(d, d);
    double t = dd > 0.0lf ? clamp(-dot(a, d) / dd, 0.0lf, 1.0lf) : 0.0lf;
    dvec2 q = a + t * d;
    return dot(q, q);
}

double owner_dist(dvec2 R[3]) {
    dvec3 e = dvec3(R[1].x * R[2].y - R[1].y * R[2].x, R[2].x * R[0].y - R[2].y * R[0].x,
                    R[0].x * R[1].y - R[0].y * R[1].x);
    bool pos = e.x >= 0.0lf && e.y >= 0.0lf && e.z >= 0.0lf;
    bool neg = e.x <= 0.0lf && e.y <= 0.0lf && e.z <= 0.0lf;
    if ((pos || neg) && e.x + e.y + e.z != 0.0lf) return 0.0lf;
    return sqrt(min(min(edge_dist2(R[0], R[1]), edge_dist2(R[1], R[2])),
                    edge_dist2(R[2], R[0])));
}

// The barycentrics used for interpolation, in double precision from the corners
// relative to the texel centre computed in double (exact: float32 minus float32; the
// float32 differences round by up to 2^-24 of the page coordinate, which a
// texture-aligned chart turns into a bilinear weight: a texel next to one 1000x
// brighter would be off by ~1e-3). float32 barycentrics err by ~1e-7 of the face's
// extent, which the interpolation multiplies by the largest corner value
// (illuminance 15 decades apart on one face) and texture coordinates by the face's
// span in texture pixels times the texture's contrast. Inside: the edge functions;
// on an edge (clamped points): the projection parameter again.
dvec3 bary_dp(dvec2 a, dvec2 b, dvec2 c, vec3 w) {
    if (w.x > 0.0 && w.y > 0.0 && w.z > 0.0) {
        dvec3 e = dvec3(b.x * c.y - b.y * c.x, c.x * a.y - c.y * a.x, a.x * b.y - a.y * b.x);
        return e / (e.x + e.y + e.z);
    }
    // on an edge (one weight 0): the projection parameter in double. The edge's corners
    // are picked with selects, not by indexing an array with the per-texel k: llvmpipe
    // spills dynamically indexed arrays to memory lane by lane (that made a page of
    // small triangles 2x slower)
    int k = (w.x == 0.0) ? 1 : ((w.y == 0.0) ? 2 : 0);  // edge k -> k+1
    if ((w.x == 0.0 ? 1 : 0) + (w.y == 0.0 ? 1 : 0) + (w.z == 0.0 ? 1 : 0) >= 2) return dvec3(w);
    dvec2 p = k == 0 ? a : (k == 1 ? b : c);
    dvec2 q = k == 0 ? b : (k == 1 ? c : a);
    dvec2 d = q - p;
    double t = clamp(-dot(p, d) / dot(d, d), 0.0lf, 1.0lf);
    return k == 0 ? dvec3(1.0lf - t, t, 0.0lf)
                  : (k == 1 ? dvec3(0.0lf, 1.0lf - t, t) : dvec3(t, 0.0lf, 1.0lf - t));
}

// Whether the normal of edge a -> b (s: the triangle's orientation) separates the
// triangle from the texel square around the origin (rule 1's test on that axis).
bool edge_separates(vec2 a, vec2 b, float s) {
    vec2 d = b - a;
    vec2 n = s * vec2(d.y, -d.x);
    return -dot(n, a) >= 0.5 * (abs(n.x) + abs(n.y));
}

#ifdef TEXTURED
#include "texture.glsl"
#endif

void main() {
    vec2 c = gl_FragCoord.xy;  // texel centre (i + 0.5, j + 0.5)
#ifdef OWNED
    if (texelFetch(u_owner, ivec2(c), 0).r != g_face + 1) discard;
#endif
    vec2 r0 = g_p[0] - c, r1 = g_p[1] - c, r2 = g_p[2] - c;
    float s = (r1.x - r0.x) * (r2.y - r0.y) - (r1.y - r0.y) * (r2.x - r0.x) > 0.0 ? 1.0 : -1.0;
    dvec2 RD[3] = dvec2[3](dvec2(g_p[0]) - dvec2(c), dvec2(g_p[1]) - dvec2(c),
                           dvec2(g_p[2]) - dvec2(c));
#ifndef OWNED
    // Interior fast path: the texel centre is strictly inside the triangle when its three
    // float32 edge functions (those of nearest_bary) exceed their rounding bound. The
    // corners' float32 differences from the centre and the products each round by at most
    // 2^-24 relative, so the exact edge function is within ~2^-22 (|a b| + |c d|) of the
    // float one; the margin 2^-19 (|a b| + |c d|) keeps 8x of that. Then rules 1 and 5 need
    // no test: a centre inside a triangle (positive area, all exact edge functions of one
    // sign) means a covered texel, and owner_dist's double edge functions (exact corners)
    // have that same sign: distance 0. Same results as the tests below, without them.
    vec3 ef = s * vec3(r1.x * r2.y - r1.y * r2.x, r2.x * r0.y - r2.y * r0.x,
                       r0.x * r1.y - r0.y * r1.x);
    vec3 eb = 1.9073486e-6 * vec3(abs(r1.x * r2.y) + abs(r1.y * r2.x),  // 2^-19
                                  abs(r2.x * r0.y) + abs(r2.y * r0.x),
                                  abs(r0.x * r1.y) + abs(r0.y * r1.x));
    bool interior = ef.x > eb.x && ef.y > eb.y && ef.z > eb.z;
    if (!interior) {
        // separating axes x and y, then the three edge normals (written out: a loop
        // over an array of the corners cost llvmpipe 13 % of a floor page's first draw)
        vec2 lo = min(min(r0, r1), r2), hi = max(max(r0, r1), r2);
        if (lo.x >= 0.5 || lo.y >= 0.5 || hi.x <= -0.5 || hi.y <= -0.5
            || edge_separates(r0, r1, s) || edge_separates(r1, r2, s)
            || edge_separates(r2, r0, s)) discard;
    }
    float depth = 0.0;
    if (!interior) depth = float(owner_dist(RD) / 0.75lf);
    gl_FragDepth = depth;
#endif
    vec3 w = nearest_bary(r0, r1, r2, s);

    dvec3 wd = bary_dp(RD[0], RD[1], RD[2], w);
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
