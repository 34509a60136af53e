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


FLT_MIN = float(np.finfo(np.float32).tiny)  # 2^-126: float32 flushes results below to zero


def face_magnitude(faces, materials, textures, tex_max: dict | None = None) -> np.ndarray:
    """(F,) float64: the largest luminance any point of each face can take in any
    channel, ``color * max tex * (kd max E+ + ktd max E-) / pi + color * max tex *
    SelfLum`` with the maxima over the face's corners and the texture's pixels. Every
    term of L is >= 0, so it bounds every partial result of the GPU's float32 sum.
    tex_max: a cache of each texture's per-channel maximum (texture index -> (3,))."""
    tex_max = {} if tex_max is None else tex_max
    mat = np.asarray(faces.material)
    ef = np.abs(np.asarray(faces.e_front, np.float64)).max(axis=1)  # (F, 3)
    eb = np.abs(np.asarray(faces.e_back, np.float64)).max(axis=1)
    out = np.zeros(mat.shape[0])
    for mi in np.unique(mat):
        sel = mat == mi
        m = materials[int(mi)]
        col = np.abs(np.asarray(m.color, np.float64))
        if m.texture is not None:
            if m.texture not in tex_max:
                px = np.asarray(textures[m.texture].pixels)
                tex_max[m.texture] = np.abs(px.reshape(-1, px.shape[-1])[:, :3]).max(axis=0)
            col = col * tex_max[m.texture]
        lum = col * (abs(m.kd) * ef[sel] + abs(m.ktd) * eb[sel]) / np.pi + col * np.abs(
            np.asarray(m.self_luminance, np.float64))
        out[sel] = lum.max(axis=1)
    return out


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
                  "tie_rel_max": 0.0, "below_floor": 0, "below_floor_over": 0,
                  "below_floor_abs_max": 0.0, "aligned": 0, "aligned_rel_max": 0.0}
        self.aligned = layout.chart_aligned
        self.worst = (-1.0, None)
        self.worst_floor = (-1.0, None)  # (error / bound, texel) below the relative floor
        self.tex_max: dict = {}

    def add(self, p: int, size, faces, first_face: int, page: BakedPage,
            owners=None) -> None:
        """page: the GPU's, its owner map global face indices; owners: maps the
        reference's (first_face + drawn face index) the same way (ring faces to the
        face they fill, gpubake.layout.PageInputs.owners), identity when None."""
        from . import reference

        L, covered, owner, area = reference.bake_page(
            faces.xy, faces.e_front, faces.e_back, faces.uv0, faces.material,
            self.scene.materials, self.scene.textures, size[0], size[1])
        gown = np.where(owner >= 0, owner + first_face, -1)
        if owners is not None:
            gown = owners(gown)
        side = self.layout.face_side
        for s in (0, 1):
            g = page.covered & (side[np.maximum(page.owner, 0)] == s)
            r = covered & (side[np.maximum(gown, 0)] == s)
            self.n["covered_gpu"][s] += int(g.sum())
            self.n["covered_ref"][s] += int(r.sum())
        mism = page.covered != covered
        self.n["mismatch"] += int(mism.sum())
        if mism.any():
            self.n["mismatch_area_max"] = max(self.n["mismatch_area_max"],
                                              float(area[mism & covered].max(initial=0.0)))
        both = page.covered & covered
        differs = both & (page.owner != gown)
        self.n["owner_differs"] += int(differs.sum())
        err = relative_error(page.luminance, L)
        # ties of the rules (owner decided by a float32 near-tie in distance, or a texel the
        # owner only grazes) are reported apart: the sample point is ambiguous there
        ties = both & (differs | (area < self.tol.tie_area))
        if ties.any():
            self.n["tie_texels"] += int(ties.sum())
            self.n["tie_rel_max"] = max(self.n["tie_rel_max"], float(err[ties].max()))
        bb = both & ~ties
        if bb.any() and self.aligned is not None:
            # texture-aligned charts (texel centres on source texel centres) apart
            al = bb & self.aligned[self.layout.face_chart[np.maximum(page.owner, 0)]]
            self.n["aligned"] += int(al.sum())
            self.n["aligned_rel_max"] = max(self.n["aligned_rel_max"],
                                            float(err[al].max(initial=0.0)))
        if bb.any():
            self.rel.append(err[bb])
            j = np.unravel_index(np.argmax(np.where(bb, err, -1)), err.shape)
            if err[j] > self.worst[0]:
                self.worst = (float(err[j]), {"page": p, "x": int(j[1]), "y": int(j[0]),
                                              "gpu": page.luminance[j].tolist(),
                                              "reference": L[j].tolist()})
            self._below_floor(p, faces, owner, page.luminance, L, bb)

    def _below_floor(self, p, faces, owner, gpu, L, bb) -> None:
        """Texels under the relative floor, whose relative error is measured against the
        floor, not their own value: |gpu - ref| against the absolute bound
        below_floor_abs x (their face's largest value) + 2^-126."""
        mag = np.abs(L).max(axis=2)
        below = bb & (mag < self.tol.rel_floor * float(mag.max(initial=0.0)))
        if not below.any():
            return
        jj, ii = np.nonzero(below)
        fm = face_magnitude(faces, self.scene.materials, self.scene.textures,
                            self.tex_max)[owner[jj, ii]]
        diff = np.abs(np.asarray(gpu[jj, ii], np.float64) - L[jj, ii]).max(axis=1)
        bound = self.tol.below_floor_abs * fm + FLT_MIN
        ratio = diff / bound
        self.n["below_floor"] += int(jj.size)
        self.n["below_floor_over"] += int((~(ratio <= 1.0)).sum())  # NaN counts as over
        self.n["below_floor_abs_max"] = max(self.n["below_floor_abs_max"], float(diff.max()))
        k = int(np.argmax(ratio))
        if ratio[k] > self.worst_floor[0]:
            j = (jj[k], ii[k])
            self.worst_floor = (float(ratio[k]), {
                "page": p, "x": int(ii[k]), "y": int(jj[k]), "gpu": gpu[j].tolist(),
                "reference": L[j].tolist(), "face_max": float(fm[k]),
                "bound": float(bound[k])})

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
            # texels of texture-aligned charts (gpubake.align), compared like the others
            "aligned_texels": self.n["aligned"],
            "aligned_rel_error_max": self.n["aligned_rel_max"],
            # texels below the relative floor (rel_floor x the page's largest value),
            # bounded absolutely: |gpu - ref| <= below_floor_abs x (their face's largest
            # value) + 2^-126; ratio <= 1 and no texel over the bound when they hold
            "below_floor_texels": self.n["below_floor"],
            "abs_error_below_floor_max": self.n["below_floor_abs_max"],
            "abs_error_below_floor_ratio_max": max(self.worst_floor[0], 0.0),
            "below_floor_over_bound": self.n["below_floor_over"],
            "below_floor_worst_texel": self.worst_floor[1],
            "tolerances": asdict(self.tol),
        }


__all__ = ["CheckAccumulator", "face_magnitude", "relative_error"]
