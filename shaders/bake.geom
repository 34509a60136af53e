// Conservative rasterization on hardware without the extension.
//
// The region drawn contains the Minkowski sum of the triangle and a texel square
// (half-size 0.5), so that every texel whose square touches the triangle gets a
// fragment; the fragment shader then decides exactly (separating-axis test against
// the true triangle), so the region only has to be large enough, never exact. The
// support lines are the triangle's three edge lines each pushed outwards by the
// square's support 0.5 * (|nx| + |ny|), grown by COVER_EPS more so that float32
// rounding can never lose a texel. Emitted:
//  * the offset triangle (the intersection of the three support half-planes) when
//    its tips stay within TIP_MAX texels of their corners: one primitive;
//  * otherwise (sharp corners, slivers) the exact Minkowski sum: the bounding box
//    grown by 0.5 clipped by the three support lines, a convex polygon of up to 7
//    vertices as a strip.
layout(triangles) in;
layout(triangle_strip, max_vertices = 8) out;

in vec2 v_xy[];
in vec3 v_ep[];
flat in int v_mat[];
flat in int v_shrink[];  // bit e: edge e needs no band (a deep face: all three set)
#ifdef TRANSMISSIVE
in vec3 v_en[];
#endif
#ifdef TEXTURED
flat in dvec2 v_uv[];
flat in ivec2 v_uvbase[];
#endif

uniform vec2 u_page_size;
uniform int u_face_base;
// material table, one row per material: (color.rgb, kd), (self_luminance.rgb, ktd); read
// here once per face, not per fragment (a texel fetch is a function call per 8 fragments
// on llvmpipe: ~5 % of a draw)
uniform sampler2D u_mats;
vec4 mat0;
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
vec4 mat1;
#endif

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
flat out vec4 g_m0;
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
flat out vec4 g_m1;
#endif

const float COVER_EPS = 1.0 / 256.0;
// the push of the edges of a face deep inside the drawn faces
// (gpubake.gl.bake.shrinkable_edges): a texel square touching it has its centre inside
// some face, which owns it at distance 0, so only the centres on the closed triangle need
// fragments; 1/16 texel keeps them clear of the rasteriser's 1/256-texel vertex snapping
// and float32 rounding
const float SHRUNK_EPS = 1.0 / 16.0;
// the offset triangle is used when each of its tips is within this many texels (per
// axis) of its corner: corners of ~20 degrees and wider (its extra area then stays
// small; llvmpipe's cost is per primitive more than per fragment: ~10 % faster bakes)
const float TIP_MAX = 4.0;

float cross2(vec2 a, vec2 b) { return a.x * b.y - a.y * b.x; }

// The face's flat outputs (set again before every vertex: outputs are undefined after
// EmitVertex).
void emit_face(vec2 p0, vec2 p1, vec2 p2) {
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
    g_m0 = mat0;
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
    g_m1 = mat1;
#endif
}

// One vertex of the region, carrying the whole face (flat outputs).
void emit_vertex(vec2 v, vec2 p0, vec2 p1, vec2 p2) {
    emit_face(p0, p1, p2);
    gl_Position = vec4(v / u_page_size * 2.0 - 1.0, 0.0, 1.0);
    EmitVertex();
}

// One convex polygon as a triangle strip (order 0, 1, n-1, 2, n-2, ...), every vertex
// carrying the whole face (flat outputs).
void emit_polygon(vec2 poly[8], int n, vec2 p0, vec2 p1, vec2 p2) {
    int lo_i = 1, hi_i = n - 1;
    for (int k = 0; k < n; ++k) {
        int idx = (k == 0) ? 0 : ((k % 2 == 1) ? lo_i++ : hi_i--);
        emit_face(p0, p1, p2);
        gl_Position = vec4(poly[idx] / u_page_size * 2.0 - 1.0, 0.0, 1.0);
        EmitVertex();
    }
    EndPrimitive();
}

void main() {
    vec2 p0 = v_xy[0], p1 = v_xy[1], p2 = v_xy[2];
    float a2 = cross2(p1 - p0, p2 - p0);
    if (a2 == 0.0) return;  // zero area in the lightmap: covers no texel with area > 0
    float s = a2 > 0.0 ? 1.0 : -1.0;
    mat0 = texelFetch(u_mats, ivec2(0, v_mat[0]), 0);
#if defined(TRANSMISSIVE) || defined(EMISSIVE)
    mat1 = texelFetch(u_mats, ivec2(1, v_mat[0]), 0);
#endif

    vec2 P[3] = vec2[3](p0, p1, p2);
    // the three edge lines pushed outwards by the square's support: dot(N[e], x) = C[e]
    vec2 N[3];
    float S[3], C[3];
    for (int e = 0; e < 3; ++e) {
        vec2 d = P[(e + 1) % 3] - P[e];
        N[e] = s * vec2(d.y, -d.x);  // outward normal (not normalised)
        // support of the texel square (or only SHRUNK_EPS for an edge without a band)
        S[e] = (((v_shrink[0] >> e) & 1) != 0 ? SHRUNK_EPS : 0.5 + COVER_EPS)
               * (abs(N[e].x) + abs(N[e].y));
        C[e] = S[e] + dot(N[e], P[e]);
    }
    // Their intersection is the offset triangle: it contains the Minkowski sum and is
    // one primitive instead of up to five; used unless a sharp corner makes its tip
    // reach far out (then the polygon clipped by the grown bounding box below). Each
    // tip is solved relative to its corner (small numbers: float32 keeps them exact
    // to ~1e-6 texel).
    vec2 V[8];
    bool compact = true;
    for (int k = 0; k < 3; ++k) {
        vec2 na = N[(k + 2) % 3], nb = N[k];  // the edges ending and starting at P[k]
        float sa = S[(k + 2) % 3], sb = S[k];
        float det = na.x * nb.y - na.y * nb.x;
        vec2 t = vec2(sa * nb.y - na.y * sb, na.x * sb - sa * nb.x) / det;
        V[k] = P[k] + t;
        compact = compact && max(abs(t.x), abs(t.y)) <= TIP_MAX;
    }
    if (compact) {
        // three vertices written out: no loop with a dynamic array index per primitive
        emit_vertex(V[0], p0, p1, p2);
        emit_vertex(V[1], p0, p1, p2);
        emit_vertex(V[2], p0, p1, p2);
        EndPrimitive();
        return;
    }
    vec2 lo = min(min(p0, p1), p2) - vec2(0.5 + COVER_EPS);
    vec2 hi = max(max(p0, p1), p2) + vec2(0.5 + COVER_EPS);
    vec2 poly[8];
    vec2 tmp[8];
    int n = 4;
    poly[0] = lo; poly[1] = vec2(hi.x, lo.y); poly[2] = hi; poly[3] = vec2(lo.x, hi.y);
    for (int e = 0; e < 3; ++e) {
        vec2 nrm = N[e];
        float lim = C[e];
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
    emit_polygon(poly, n, p0, p1, p2);
}
