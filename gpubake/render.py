"""A small NumPy software renderer of an :class:`~gpubake.stages.ExportMesh`.

It draws the baked faces *unlit* with their page textures, as a VRML/X3D/glTF
viewer shows the exported scene, so that a real viewer's screenshot can be
compared with what the export should look like.

Conventions (the same as the writers in :mod:`gpubake.exchange`):

* Camera: :class:`~gpubake.stages.Camera` (position, target, up, yfov at
  ``aspect``). The image's field of view follows the VRML/X3D rule: the
  camera's smaller field of view (:func:`~gpubake.exchange.common.min_fov`)
  applies to the smaller side of the image. At the camera's own aspect this is
  exactly ``yfov`` vertically (also glTF's convention).
* Pixel ``(i, j)`` (column, row from the top) samples the ray through its
  centre ``(i + 0.5, j + 0.5)``, as OpenGL does without multisampling.
* Triangles are rasterised with homogeneous (2D-homogeneous, Olano & Greer)
  edge functions: no clipping needed for triangles crossing the camera plane;
  barycentrics are perspective-correct; nearest depth wins (ties: lower face
  index). Both sides are drawn (``solid FALSE``/``doubleSided``) unless
  ``cull_back=True``.
* Texture lookup: clamp-to-edge, texel ``(x, y)`` at ``(u * W - 0.5, v * H - 0.5)``
  with v down from the top; bilinear where the texture is magnified, trilinear
  (LINEAR_MIPMAP_LINEAR) over a 2 x 2 box-filtered mip pyramid where it is
  minified, the level of detail from the exact screen-space derivatives of
  (u, v) (a GPU approximates them per 2 x 2 pixel quad and builds its own
  pyramid, so minified areas agree less closely than magnified ones).
  ``mipmap=False`` samples level 0 only.
  Interpolation is done on the stored (sRGB-encoded) values, as a viewer
  without sRGB texture formats does; the output is those values.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from .exchange.common import camera_frame, fovs_for_window, min_fov
from .stages import Camera, ExportMesh


def load_image(path: str) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1] of an image file, values as stored (no colour
    conversion), row 0 = top; grey is replicated, alpha dropped."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise OSError(f"{path}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        px = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
        if px is None:
            raise OSError(f"{path}: {inp.geterror()}")
    finally:
        inp.close()
    px = np.asarray(px, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if spec.nchannels >= 3:
        return np.ascontiguousarray(px[:, :, :3])
    return np.ascontiguousarray(np.repeat(px[:, :, :1], 3, axis=2))


def load_pages(mesh: ExportMesh, folder: str) -> list[np.ndarray]:
    """The page images of ``mesh`` (paths relative to ``folder``), see :func:`load_image`."""
    return [load_image(os.path.join(folder, f)) for f in mesh.page_files]


def sample_bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, clamp-to-edge lookup of ``img`` (H, W, C) at normalised (u, v), v down."""
    h, w = img.shape[:2]
    x = np.clip(np.asarray(u, np.float64) * w - 0.5, 0.0, w - 1.0)
    y = np.clip(np.asarray(v, np.float64) * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 1)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 1)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0)[..., None]
    fy = (y - y0)[..., None]
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def mip_pyramid(img: np.ndarray) -> list[np.ndarray]:
    """Mip levels of ``img`` down to 1 x 1: each level the 2 x 2 box average of
    the previous one (an odd last row/column is averaged into the one before)."""
    levels = [np.asarray(img, np.float64)]
    while max(levels[-1].shape[:2]) > 1:
        a = levels[-1]
        h, w = a.shape[:2]
        if w > 1:
            b = a[:, 0 : w // 2 * 2 : 2] + a[:, 1 : w // 2 * 2 : 2]
            b = b / 2
            if w % 2:
                b[:, -1] = (2 * b[:, -1] + a[:, -1]) / 3
            a = b
        if h > 1:
            b = (a[0 : h // 2 * 2 : 2] + a[1 : h // 2 * 2 : 2]) / 2
            if h % 2:
                b[-1] = (2 * b[-1] + a[-1]) / 3
            a = b
        levels.append(a)
    return levels


def sample_trilinear(
    levels: list[np.ndarray], u: np.ndarray, v: np.ndarray, lod: np.ndarray
) -> np.ndarray:
    """LINEAR_MIPMAP_LINEAR lookup: bilinear on level 0 where ``lod <= 0``
    (magnification), else a blend of the two levels around ``lod``."""
    lod = np.clip(np.nan_to_num(lod, nan=0.0, posinf=len(levels) - 1.0), 0.0, len(levels) - 1.0)
    out = np.empty(u.shape + (levels[0].shape[2],))
    lo = np.floor(lod).astype(np.int64)
    frac = (lod - lo)[:, None]
    for k in np.unique(lo):
        sel = lo == k
        a = sample_bilinear(levels[k], u[sel], v[sel])
        if k + 1 < len(levels):
            b = sample_bilinear(levels[k + 1], u[sel], v[sel])
            a = a * (1 - frac[sel]) + b * frac[sel]
        out[sel] = a
    return out


def render(
    mesh: ExportMesh,
    pages: Sequence[np.ndarray] | str,
    width: int,
    height: int,
    camera: Camera | None = None,
    *,
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
    near: float = 1e-3,
    cull_back: bool = False,
    mipmap: bool = True,
    as_uint8: bool = True,
    return_ids: bool = False,
):
    """Render ``mesh`` unlit from ``camera`` (default ``mesh.camera``).

    gpubake's exports are ``solid`` (a two-sided surface is two faces, one reversed, at
    the same depth): pass ``cull_back=True`` to see what a viewer shows; without it the
    unlit other side can win the depth ties.

    pages: the page images ((H, W, 3) arrays in [0, 1], or uint8) or the folder
    holding ``mesh.page_files``. background: colour where no face is hit (the
    VRML/X3D writers emit a black Background; view3dscene shows glTF scenes on
    its own 0.1 grey). Returns (height, width, 3) uint8 (``as_uint8``)
    or float64 in [0, 1]; with ``return_ids`` also the (height, width) int64
    face index buffer (-1 where no face).
    """
    cam = camera if camera is not None else mesh.camera
    if cam is None:
        raise ValueError("render needs a camera (mesh.camera is None)")
    if isinstance(pages, (str, os.PathLike)):
        pages = load_pages(mesh, os.fspath(pages))
    pages = [
        (np.asarray(p, np.float64) / 255.0)
        if np.asarray(p).dtype == np.uint8
        else np.asarray(p, np.float64)
        for p in pages
    ]
    pyramids: dict[int, list[np.ndarray]] = {}
    right, up, fwd = camera_frame(cam)
    hfov, vfov = fovs_for_window(min_fov(cam), width, height)
    tx, ty = math.tan(hfov / 2), math.tan(vfov / 2)

    # camera space: x right, y up, z forward (depth)
    basis = np.stack([right, up, fwd])  # (3, 3)
    rel = np.asarray(mesh.positions, np.float64) - np.asarray(cam.position, np.float64)
    cv = rel @ basis.T  # (F, 3 corners, 3)

    # pixel rays (z = 1)
    xs = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tx
    ys = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * ty

    zbuf = np.full((height, width), np.inf)
    ids = np.full((height, width), -1, np.int64)
    bary = np.zeros((height, width, 3))

    for f in range(cv.shape[0]):
        v = cv[f]  # rows = corners
        m = v.T  # columns = corners: m @ w' = ray
        det = np.linalg.det(m)
        if not abs(det) > 1e-18 * max(1.0, float(np.abs(m).max()) ** 3):
            continue  # degenerate, or its plane passes through the eye: invisible
        if cull_back and det < 0:
            # (right, up, forward) is left-handed: corners counter-clockwise seen
            # from the camera <=> det(v0, v1, v2) > 0 in camera space
            continue
        z = v[:, 2]
        if (z < near).all():
            continue
        if (z > near).all():
            sx = v[:, 0] / z
            sy = v[:, 1] / z
            i0 = max(0, int(math.floor(((sx.min() / tx) + 1) * 0.5 * width - 1)))
            i1 = min(width, int(math.ceil(((sx.max() / tx) + 1) * 0.5 * width + 1)))
            j0 = max(0, int(math.floor((1 - sy.max() / ty) * 0.5 * height - 1)))
            j1 = min(height, int(math.ceil((1 - sy.min() / ty) * 0.5 * height + 1)))
            if i0 >= i1 or j0 >= j1:
                continue
        else:
            i0, i1, j0, j1 = 0, width, 0, height
        minv = np.linalg.inv(m)
        # w' = minv @ (x, y, 1) for every pixel of the box
        wx = minv[:, 0][None, None, :] * xs[i0:i1][None, :, None]
        wy = minv[:, 1][None, None, :] * ys[j0:j1][:, None, None]
        w = wx + wy + minv[:, 2][None, None, :]
        inside = (w >= 0).all(axis=2)
        s = w.sum(axis=2)
        inside &= s > 0
        if not inside.any():
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(inside, 1.0 / s, np.inf)
        zb = zbuf[j0:j1, i0:i1]
        win = inside & (depth >= near) & (depth < zb)
        if not win.any():
            continue
        zb[win] = depth[win]
        ids[j0:j1, i0:i1][win] = f
        bary[j0:j1, i0:i1][win] = w[win] / s[win][:, None]

    img = np.empty((height, width, 3))
    img[:] = np.asarray(background, np.float64)
    hit = ids >= 0
    if hit.any():
        fid = ids[hit]
        page_uv = np.asarray(mesh.page_uv, np.float64)[fid]
        uv = np.einsum("nk,nkc->nc", bary[hit], page_uv)
        page = np.asarray(mesh.page)[fid]
        if mipmap:
            # (u, v) one pixel to the right and one down, on the same face's plane
            jj, ii = np.nonzero(hit)
            mats = np.linalg.inv(np.transpose(cv[fid], (0, 2, 1)))
            px = 2.0 * tx / width
            py = 2.0 * ty / height

            def uv_at(x, y):
                ray = np.stack([x, y, np.ones_like(x)], axis=1)
                w = np.einsum("nij,nj->ni", mats, ray)
                return np.einsum("nk,nkc->nc", w / w.sum(axis=1, keepdims=True), page_uv)

            x0, y0 = xs[ii], ys[jj]
            du_dx = uv_at(x0 + px, y0) - uv
            du_dy = uv_at(x0, y0 - py) - uv
        col = np.empty((fid.size, 3))
        for p in np.unique(page):
            sel = page == p
            tex = pages[int(p)]
            if mipmap:
                size = np.array([tex.shape[1], tex.shape[0]], np.float64)
                rho = np.maximum(
                    np.linalg.norm(du_dx[sel] * size, axis=1),
                    np.linalg.norm(du_dy[sel] * size, axis=1),
                )
                with np.errstate(divide="ignore"):
                    lod = np.log2(rho)
                col[sel] = sample_trilinear(_pyramid(tex, pyramids), uv[sel, 0], uv[sel, 1], lod)[
                    :, :3
                ]
            else:
                col[sel] = sample_bilinear(tex, uv[sel, 0], uv[sel, 1])[:, :3]
        img[hit] = col
    out = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8) if as_uint8 else img
    return (out, ids) if return_ids else out


def _pyramid(tex: np.ndarray, cache: dict[int, list[np.ndarray]]) -> list[np.ndarray]:
    key = id(tex)
    if key not in cache:
        cache[key] = mip_pyramid(tex)
    return cache[key]
