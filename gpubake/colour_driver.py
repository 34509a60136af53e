"""The colour stage's driver: float pages to 8-bit display colours.

Tone mapping of the final luminance (``colour.frag`` on the GL backend, the NumPy
twins of :mod:`gpubake.colour` on the reference backend), or false colours of its
photometric Y (:mod:`gpubake.falsecolor`).
"""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from .options import BakeOptions


class Colourer:
    """Turns a float page into 8-bit display colours: tone mapping of the final L, or
    false colours of its photometric Y. The GL backend runs colour.frag; the reference
    backend runs the NumPy twins."""

    def __init__(self, opts: BakeOptions, stats, table, gl=None) -> None:
        """gl: the GL session the bake owns (GL backend only)."""
        from . import colour, falsecolor

        self.opts = opts
        self.stats = stats
        self.table = table
        self.params = None
        self.gl = None
        if table is None:
            self.params = replace(colour.default_params(opts.tonemap), **opts.tonemap_params)
            if opts.tonemap == "exposure" and opts.exposure is not None:
                self.params = replace(self.params, scale=opts.exposure)
        if opts.backend == "gl":
            from .gl.colour import GLColour

            if table is None:
                setup = colour.shader_setup(opts.tonemap, stats, self.params)
                self.gl = GLColour(gl, {setup.define: True}, setup.uniforms, setup.lut,
                                   output="dither")
            else:
                defs: dict[str, object] = {"FALSECOLOR": True}
                if table.smooth:
                    defs["FALSECOLOR_SMOOTH"] = True
                u = dict(falsecolor.shader_setup(table))
                u["u_y_weights"] = colour.y_weights(opts.primaries)
                self.gl = GLColour(gl, defs, u,
                                   output="float" if opts.fc_contours else "round")

    def __call__(self, lum: np.ndarray, covered: np.ndarray) -> np.ndarray:
        """lum: (H, W, 3) float L, or (H, W, 4) whose first three channels are L (a
        page store's RGBA array: the GL backend uploads it as it is)."""
        from . import colour, falsecolor, post

        rgba, lum = lum, lum[:, :, :3]
        if self.gl is not None:
            disp = self.gl.apply(rgba)
            if disp.dtype == np.uint8:
                return disp  # dithered / rounded in the shader
        elif self.table is None:
            disp = colour.tonemap_rgb(lum, None, self.opts.tonemap, self.stats, self.params)
        else:
            y = colour.luminance(lum.astype(np.float64), self.opts.primaries)
            disp = falsecolor.false_color(y, None, self.table)
        if self.table is None:
            return post.dither_to_uint8(disp)
        if self.opts.fc_contours:
            y = colour.luminance(lum.astype(np.float64), self.opts.primaries)
            m = falsecolor.contour_mask(y, covered, self.table)
            disp = disp.copy()
            disp[m] = 0.0
        return post.quantize_uint8(disp)  # exact band colours: no dither

    def display(self, lum: np.ndarray) -> np.ndarray:
        """Display values of L in 8-bit steps (floats, before dither): the NumPy twin."""
        from . import colour, falsecolor

        if self.table is None:
            return colour.tonemap_rgb(lum, None, self.opts.tonemap, self.stats,
                                      self.params).astype(np.float64) * 255.0
        y = colour.luminance(np.asarray(lum, np.float64), self.opts.primaries)
        return falsecolor.false_color(y, None, self.table).astype(np.float64) * 255.0

    def describe(self) -> dict:
        if self.table is None:
            return {"mode": "tonemap", "operator": self.opts.tonemap,
                    "parameters": asdict(self.params), "primaries": self.stats.primaries,
                    "statistics": stats_dict(self.stats), "dither": "ordered (Bayer 8x8)",
                    "encoding": "sRGB (IEC 61966-2-1 piecewise)"}
        return {"mode": "false-color", "table": self.table.to_dict(),
                "primaries": self.opts.primaries, "contours": self.opts.fc_contours,
                "legend": "legend.png", "statistics": stats_dict(self.stats)}


def stats_dict(stats) -> dict:
    d = {k: getattr(stats, k) for k in ("primaries", "texels", "area", "zero_texels",
                                         "zero_area", "log_mean", "y_min", "y_max",
                                         "hist_lo", "hist_hi")}
    d["log_average"] = float(np.exp(stats.log_mean)) if np.isfinite(stats.log_mean) else 0.0
    d["histogram"] = np.asarray(stats.hist).tolist() if stats.has_histogram else None
    return d


__all__ = ["Colourer", "stats_dict"]
