// tonemap.glsl -- global tone mapping of final luminance (GPU twin of gpubake/colour.py).
// Include file: no #version; the loader prepends "#version 450 core" and exactly one of
//   TONEMAP_EXPOSURE, TONEMAP_REINHARD (default operator), TONEMAP_DRAGO,
//   TONEMAP_WARD_HISTOGRAM.
// Uniform values come from gpubake.colour.shader_setup(op, stats, params): they are
// computed once per scene on the CPU (float64) and are the same constants the NumPy
// twin uses, so tonemap_rgb() here equals gpubake.colour.tonemap_rgb to +-1 in 8 bits.
//
//   vec3  tonemap_rgb(vec3 L)     L: linear RGB luminance, cd/m2 -> sRGB-encoded [0,1]
//   float tonemap_y(float Y)      world Y (cd/m2) -> display-linear Y in [0,1]
//   vec3  srgb_encode(vec3 c)     piecewise sRGB curve (IEC 61966-2-1), not a 2.2 power

uniform vec3 tm_y_weights;  // CIE Y weights of the RGB primaries (Rec.709 or Radiance)

vec3 srgb_encode(vec3 c)
{
    c = clamp(c, 0.0, 1.0);
    vec3 lo = 12.92 * c;
    vec3 hi = 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055;
    return mix(hi, lo, lessThanEqual(c, vec3(0.0031308)));
}

#if defined(TONEMAP_EXPOSURE)
uniform float tm_exposure_scale;  // manual, or Ward 1994 contrast-based scale / Ldmax

float tonemap_y(float Y)
{
    return clamp(Y * tm_exposure_scale, 0.0, 1.0);
}

#elif defined(TONEMAP_REINHARD)
uniform float tm_reinhard_scale;       // key / Lwa
uniform float tm_reinhard_inv_white2;  // 1 / (key / Lwa * Lwhite)^2

float tonemap_y(float Y)
{
    float lm = max(Y, 0.0) * tm_reinhard_scale;
    // lm (1 + lm/Lwhite^2) / (1 + lm), written so that no intermediate overflows
    return clamp((lm / (1.0 + lm)) * (1.0 + lm * tm_reinhard_inv_white2), 0.0, 1.0);
}

#elif defined(TONEMAP_DRAGO)
uniform float tm_drago_inv_lwa;  // 1 / Lwa
uniform float tm_drago_lmax;     // Lmax / Lwa
uniform float tm_drago_p;        // log(bias) / log(0.5)
uniform float tm_drago_norm;     // Ldmax/100 / log10(Lmax/Lwa + 1)

uniform float tm_drago_top;      // Ldmax/100: the value at Lmax, a cap that keeps it monotonic

float tonemap_y(float Y)
{
    float yw = min(max(Y, 0.0) * tm_drago_inv_lwa, tm_drago_lmax);
    float d = log(2.0 + 8.0 * pow(yw / tm_drago_lmax, tm_drago_p));
    float v = yw >= tm_drago_lmax ? tm_drago_top : min(tm_drago_norm * log(1.0 + yw) / d,
                                                       tm_drago_top);
    return clamp(v, 0.0, 1.0);
}

#elif defined(TONEMAP_WARD_HISTOGRAM)
// 101x1 R32F texture: display brightness ln(Ld) at the 101 histogram bin edges of ln(Y)
// (gpubake.colour.WardLUT.table).  Read with texelFetch and mixed here, never with
// hardware filtering, so that the interpolation is exact float math.
uniform sampler2D tm_ward_lut;
uniform float tm_ward_bmin;          // ln Y of edge 0
uniform float tm_ward_bmax;          // ln Y of edge 100
uniform float tm_ward_ldmin;         // Ldmax / Lddyn, cd/m2
uniform float tm_ward_ldmax;         // Ldmax, cd/m2
uniform int   tm_ward_linear;        // 1: pcond's linear fallback
uniform float tm_ward_linear_scale;  // display-linear per cd/m2 in linear mode

float tonemap_y(float Y)
{
    if (tm_ward_linear != 0)
        return clamp(max(Y, 0.0) * tm_ward_linear_scale, 0.0, 1.0);
    if (Y <= 1e-7)
        return 0.0;
    float b = clamp(log(Y), tm_ward_bmin, tm_ward_bmax);
    float t = 100.0 * (b - tm_ward_bmin) / (tm_ward_bmax - tm_ward_bmin);
    int i = min(int(t), 99);
    float x = t - float(i);
    float bd = mix(texelFetch(tm_ward_lut, ivec2(i, 0), 0).r,
                   texelFetch(tm_ward_lut, ivec2(i + 1, 0), 0).r, x);
    return clamp((exp(bd) - tm_ward_ldmin) / (tm_ward_ldmax - tm_ward_ldmin), 0.0, 1.0);
}

#else
#error "tonemap.glsl: define one of TONEMAP_EXPOSURE, TONEMAP_REINHARD, TONEMAP_DRAGO, TONEMAP_WARD_HISTOGRAM"
#endif

// Colour preserved: RGB * Yd / Y (black where Y <= 0), channels clipped, sRGB-encoded.
vec3 tonemap_rgb(vec3 L)
{
    L = max(L, vec3(0.0));
    float Y = dot(L, tm_y_weights);
    if (!(Y > 0.0))
        return vec3(0.0);
    return srgb_encode(L * (tonemap_y(Y) / Y));
}
