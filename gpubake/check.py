"""``--check``: every page baked again by the float64 reference and compared."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from .stages import BakedPage, Layout, Scene


def relative_error(gpu: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(H, W) relative error of a page: max over channels of |gpu - ref| divided by the
    reference texel's largest channel, floored at TOL.rel_floor x the page's largest value
    (float32 keeps 24 bits relative to a texel's magnitude, not to a channel that is 1e-5
    of the others)."""
    from .tolerances import TOL

    ref = np.asarray(ref, np.float64)
    mag = np.abs(ref).max(axis=2)
    den = np.maximum(mag, TOL.rel_floor * float(mag.max(initial=0.0)))
    diff = np.abs(np.asarray(gpu, np.float64) - ref).max(axis=2)
    return np.divide(diff, den, out=np.zeros_like(diff), where=den > 0)


class CheckAccumulator:
    """Bakes each page again with the float64 reference and compares."""

    def __init__(self, scene: Scene, layout: Layout) -> None:
        from .tolerances import TOL

        self.scene = scene
        self.layout = layout
        self.tol = TOL
        self.rel: list[np.ndarray] = []
        self.n = {"covered_gpu": [0, 0], "covered_ref": [0, 0], "mismatch": 0,
                  "mismatch_area_max": 0.0, "owner_differs": 0, "tie_texels": 0,
                  "tie_rel_max": 0.0}
        self.worst = (-1.0, None)

    def add(self, p: int, size, faces, first_face: int, page: BakedPage) -> None:
        from . import reference

        L, covered, owner, area = reference.bake_page(
            faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material,
            self.scene.materials, self.scene.textures, size[0], size[1])
        side = self.layout.face_side
        for s in (0, 1):
            g = page.covered & (side[np.maximum(page.owner, 0)] == s)
            r = covered & (side[np.maximum(owner + first_face, 0)] == s)
            self.n["covered_gpu"][s] += int(g.sum())
            self.n["covered_ref"][s] += int(r.sum())
        mism = page.covered != covered
        self.n["mismatch"] += int(mism.sum())
        if mism.any():
            self.n["mismatch_area_max"] = max(self.n["mismatch_area_max"],
                                              float(area[mism & covered].max(initial=0.0)))
        both = page.covered & covered
        differs = both & (page.owner != owner + first_face)
        self.n["owner_differs"] += int(differs.sum())
        err = relative_error(page.luminance, L)
        # ties of the rules (owner decided by a float32 near-tie in distance, or a texel the
        # owner only grazes) are reported apart: the sample point is ambiguous there
        ties = both & (differs | (area < self.tol.tie_area))
        if ties.any():
            self.n["tie_texels"] += int(ties.sum())
            self.n["tie_rel_max"] = max(self.n["tie_rel_max"], float(err[ties].max()))
        bb = both & ~ties
        if bb.any():
            self.rel.append(err[bb])
            j = np.unravel_index(np.argmax(np.where(bb, err, -1)), err.shape)
            if err[j] > self.worst[0]:
                self.worst = (float(err[j]), {"page": p, "x": int(j[1]), "y": int(j[0]),
                                              "gpu": page.luminance[j].tolist(),
                                              "reference": L[j].tolist()})

    def result(self) -> dict:
        rel = np.concatenate(self.rel) if self.rel else np.zeros(1)
        return {
            "covered_texels_gpu": {"front": self.n["covered_gpu"][0],
                                   "back": self.n["covered_gpu"][1]},
            "covered_texels_reference": {"front": self.n["covered_ref"][0],
                                         "back": self.n["covered_ref"][1]},
            "coverage_mismatch": self.n["mismatch"],
            "coverage_mismatch_max_area": self.n["mismatch_area_max"],
            "owner_differs": self.n["owner_differs"],
            "tie_texels": self.n["tie_texels"],
            "tie_rel_error_max": self.n["tie_rel_max"],
            "rel_error_max": float(rel.max()),
            "rel_error_p999": float(np.percentile(rel, 99.9)),
            "worst_texel": self.worst[1],
            "tolerances": asdict(self.tol),
        }


__all__ = ["CheckAccumulator", "relative_error"]
