// The quads of a deferred redraw (bake.frag, DEFERRED): page texel coordinates in.
in vec2 in_xy;
uniform vec2 u_page_size;

void main() {
    gl_Position = vec4(in_xy / u_page_size * 2.0 - 1.0, 0.0, 1.0);
}
