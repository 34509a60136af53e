// Pass-through: the geometry shader needs the whole triangle.
in vec2 in_xy;
in vec3 in_ep;
in int in_mat;
in int in_shrink;  // edges without a conservative band (gpubake.gl.bake.shrinkable_edges)
out vec2 v_xy;
out vec3 v_ep;
flat out int v_mat;
flat out int v_shrink;
#ifdef TRANSMISSIVE
in vec3 in_en;
out vec3 v_en;
#endif
#ifdef TEXTURED
in dvec2 in_uv;
in ivec2 in_uvbase;
flat out dvec2 v_uv;
flat out ivec2 v_uvbase;
#endif

void main() {
    v_xy = in_xy;
    v_ep = in_ep;
    v_mat = in_mat;
    v_shrink = in_shrink;
#ifdef TRANSMISSIVE
    v_en = in_en;
#endif
#ifdef TEXTURED
    v_uv = in_uv;
    v_uvbase = in_uvbase;
#endif
    gl_Position = vec4(0.0);
}
