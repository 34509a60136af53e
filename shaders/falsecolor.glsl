// falsecolor.glsl -- false-colour band lookup (GPU twin of gpubake/falsecolor.py).
// Include file: no #version; the loader prepends "#version 450 core" and defines.
// Uniform values: gpubake.falsecolor.shader_setup(table).  Define FALSECOLOR_SMOOTH
// for smooth tables.  FC_MAX_BANDS / FC_RAMP_SIZE may be defined before inclusion
// (default 64; shader_setup pads its arrays to max_bands=64).
//
//   vec3 falsecolor(float Y)  -> sRGB-encoded colour (exactly the band colour / 255)
//
// Bands are half-open [edge[i], edge[i+1]); Y < edge[0]: under; Y >= edge[n]: over;
// NaN or Y < 0: invalid.  Compared in float32, as the NumPy twin does.

#ifndef FC_MAX_BANDS
#define FC_MAX_BANDS 64
#endif
#ifndef FC_RAMP_SIZE
#define FC_RAMP_SIZE 64
#endif

uniform int   fc_nbands;
uniform float fc_edges[FC_MAX_BANDS + 1];
uniform vec3  fc_colors[FC_MAX_BANDS];  // 8-bit sRGB / 255
uniform vec3  fc_under;
uniform vec3  fc_over;
uniform vec3  fc_invalid;

#ifdef FALSECOLOR_SMOOTH
uniform vec3  fc_ramp[FC_RAMP_SIZE];  // sRGB-encoded, evenly spaced over v in [0,1]
uniform int   fc_ramp_n;
uniform int   fc_log;                 // 1: v on log10 scale
uniform float fc_lo;                  // edge[0] (log10 of it when fc_log)
uniform float fc_hi;                  // edge[n] (log10 of it when fc_log)
#endif

int falsecolor_band(float Y)  // 0..n-1, -1 under, n over, -2 invalid
{
    if (isnan(Y) || Y < 0.0)
        return -2;
    if (Y < fc_edges[0])
        return -1;
    if (Y >= fc_edges[fc_nbands])
        return fc_nbands;
    int band = 0;
    for (int k = 1; k < FC_MAX_BANDS; ++k) {
        if (k >= fc_nbands)
            break;
        if (Y >= fc_edges[k])
            band = k;
    }
    return band;
}

vec3 falsecolor(float Y)
{
    int band = falsecolor_band(Y);
    if (band == -2)
        return fc_invalid;
    if (band == -1)
        return fc_under;
    if (band >= fc_nbands)
        return fc_over;
#ifdef FALSECOLOR_SMOOTH
    float y = fc_log != 0 ? log(max(Y, fc_edges[0])) * 0.43429448190325176 : Y;
    float v = clamp((y - fc_lo) / (fc_hi - fc_lo), 0.0, 1.0);
    float t = v * float(fc_ramp_n - 1);
    int i = min(int(t), fc_ramp_n - 2);
    return mix(fc_ramp[i], fc_ramp[i + 1], t - float(i));
#else
    return fc_colors[band];
#endif
}
