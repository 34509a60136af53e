"""The scene's up axis: glTF 2.0 is +Y up, and so are VRML97, X3D and every output of
gpubake. A scene written +Z up (many CAD and lighting tools do, without converting) is
turned once when it is loaded, ``(x, y, z) -> (x, z, -y)``: a quarter turn about +X
that takes +Z to +Y and keeps the handedness (winding and sides are unchanged).

The turn only moves and negates coordinates, so it is exact in floating point; a zero
that the negation would make ``-0.0`` is written ``+0.0`` (``0.0 - y``), so that a +Z
up scene turned here and the same scene written +Y up hold the same bits.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..stages import Camera, Scene

#: the up axes a scene may declare (``--up``); "y" is glTF's own
UP_AXES = ("y", "z")


def _check(up: str) -> None:
    if up not in UP_AXES:
        raise ValueError(f"unknown up axis {up!r}; expected one of {', '.join(UP_AXES)}")


def turn_points(points: np.ndarray, up: str) -> np.ndarray:
    """(..., 3) points or directions of a scene whose up axis is ``up``, +Y up."""
    _check(up)
    points = np.asarray(points)
    if up == "y":
        return points
    out = np.empty_like(points)
    out[..., 0] = points[..., 0]
    out[..., 1] = points[..., 2]
    np.subtract(0.0, points[..., 1], out=out[..., 2])  # -y, and +0.0 for y = 0
    return out


def turn_camera(cam: Camera | None, up: str) -> Camera | None:
    """A camera of a scene whose up axis is ``up``, +Y up (position, target and up
    turned like the geometry; field of view and aspect unchanged)."""
    _check(up)
    if cam is None or up == "y":
        return cam

    def turn(v) -> tuple[float, float, float]:
        x, y, z = (float(c) for c in v)
        return (x, z, 0.0 - y)

    # a camera that named no up vector has the file's up axis: +Z here (turned: +Y); it
    # stays a default (a plan view along it gets the writers' choice, camera_frame)
    cam_up = (0.0, 0.0, 1.0) if cam.up_default else cam.up
    return replace(cam, position=turn(cam.position), target=turn(cam.target), up=turn(cam_up))


def turn_scene(scene: Scene, up: str) -> Scene:
    """A loaded scene whose up axis is ``up``, +Y up: its positions and camera turned
    (the loader has already oriented every triangle by its normals, which the turn
    keeps); the same object when ``up`` is "y"."""
    _check(up)
    if up == "y":
        return scene
    return replace(scene, positions=turn_points(scene.positions, up),
                   camera=turn_camera(scene.camera, up))


__all__ = ["UP_AXES", "turn_camera", "turn_points", "turn_scene"]
