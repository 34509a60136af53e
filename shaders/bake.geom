// Conservative rasterization on hardware without the extension.
//
// The polygon emitted is the Minkowski sum of the triangle and a texel square
// (half-size 0.5): the page's bounding box of the triangle grown by 0.5, clipped
// by the triangle's three edge lines each pushed outwards by the square's support
// 0.5 * (|nx| + |ny|). A texel centre lies inside it exactly when the texel
// square touches the triangle; the polygon is grown by COVER_EPS more so that
// float32 rounding can never lose a texel, and the fragment shader decides
// exactly (separating-axis test against the true triangle).
layout(triangles) in;
layout(triangle_strip, max_vertices = 8) out;

in vec2 v_xy[];
in vec3 v_ep[];
flat in int v_mat[];
#ifdef TRANSMISSIVE
in vec3 v_en[];
#endif
#ifdef TEXTURED
flat in dvec2 v_uv[];
flat in ivec2 v_uvbase[];
#endif

uniform vec2 u_page_size;
uniform int u_face_base;

flat out vec2 g_p[3];
flat out vec3 g_ep[3];
#ifdef TRANSMISSIVE
flat out vec3 g_en[3];
#endif
#ifdef TEXTURED
flat out dvec2 g_uv[3];
flat out ivec2 g_uvbase;
#endif
flat out int g_face;
flat out int g_mat;

const float COVER_EPS = 1.0 / 256.0;

float cross2(vec2 a, vec2 b) { return a.x * b.y - a.y * b.x; }

void main() {
    vec2 p0 = v_xy[0], p1 = v_xy[1], p2 = v_xy[2];
    float a2 = cross2(p1 - p0, p2 - p0);
    if (a2 == 0.0) return;  // zero area in the lightmap: covers no texel with area > 0
    float s = a2 > 0.0 ? 1.0 : -1.0;

    vec2 lo = min(min(p0, p1), p2) - vec2(0.5 + COVER_EPS);
    vec2 hi = max(max(p0, p1), p2) + vec2(0.5 + COVER_EPS);
    vec2 poly[8];
    vec2 tmp[8];
    int n = 4;
    poly[0] = lo; poly[1] = vec2(hi.x, lo.y); poly[2] = hi; poly[3] = vec2(lo.x, hi.y);
    vec2 P[3] = vec2[3](p0, p1, p2);
    for (int e = 0; e < 3; ++e) {
        vec2 a = P[e], b = P[(e + 1) % 3];
        vec2 d = b - a;
        vec2 nrm = s * vec2(d.y, -d.x);  // outward normal (not normalised)
        float lim = (0.5 + COVER_EPS) * (abs(nrm.x) + abs(nrm.y)) + dot(nrm, a);
        int m = 0;
        for (int i = 0; i < n; ++i) {
            vec2 q = poly[i], r = poly[(i + 1) % n];
            float fq = dot(nrm, q) - lim, fr = dot(nrm, r) - lim;
            if (fq <= 0.0) tmp[m++] = q;
            if ((fq < 0.0 && fr > 0.0) || (fq > 0.0 && fr < 0.0))
                tmp[m++] = q + (r - q) * (fq / (fq - fr));
        }
        n = m;
        for (int i = 0; i < n; ++i) poly[i] = tmp[i];
    }
    if (n < 3) return;
    // strip order for a convex polygon: 0, 1, n-1, 2, n-2, ...
    int lo_i = 1, hi_i = n - 1;
    for (int k = 0; k < n; ++k) {
        int idx = (k == 0) ? 0 : ((k % 2 == 1) ? lo_i++ : hi_i--);
        g_p[0] = p0; g_p[1] = p1; g_p[2] = p2;
        for (int j = 0; j < 3; ++j) {
            g_ep[j] = v_ep[j];
#ifdef TRANSMISSIVE
            g_en[j] = v_en[j];
#endif
#ifdef TEXTURED
            g_uv[j] = v_uv[j];
#endif
        }
#ifdef TEXTURED
        g_uvbase = v_uvbase[0];
#endif
        g_face = u_face_base + gl_PrimitiveIDIn;
        g_mat = v_mat[0];
        gl_Position = vec4(poly[idx] / u_page_size * 2.0 - 1.0, 0.0, 1.0);
        EmitVertex();
    }
    EndPrimitive();
}
