"""Scene summary for `gpubake info` and report.json (no GL, no layout)."""

from __future__ import annotations

import numpy as np

from .stages import Scene


def scene_summary(scene: Scene) -> dict:
    """Counts, features used, degenerate counts, illuminance range (no GL needed)."""
    mats = []
    for i, m in enumerate(scene.materials):
        n = int(np.count_nonzero(scene.material == i))
        mats.append({"index": i, "name": m.name, "triangles": n, "features": list(m.features()),
                     "color": list(m.color), "kd": m.kd, "ktd": m.ktd,
                     "self_luminance": list(m.self_luminance), "double_sided": m.double_sided})
    feats = sorted({f for m in scene.materials for f in m.features()})
    return {
        # where the scene came from: a file, or arrays handed to the Python API
        "source": "arrays" if scene.in_memory else "file",
        "file": None if scene.in_memory else scene.path,
        "triangles": scene.triangle_count,
        "meshes": len(scene.meshes),
        "materials": len(scene.materials),
        "textures": len(scene.textures),
        "features": feats,
        "textured_materials": [m.name for m in scene.materials if m.textured],
        "transmissive_materials": [m.name for m in scene.materials if m.transmissive],
        "self_luminous_materials": [m.name for m in scene.materials if m.emissive],
        "has_texcoord1": any(m.has_uv1 for m in scene.meshes),
        "has_illuminance_neg": any(m.has_e_neg for m in scene.meshes),
        "degenerate_triangles_3d": scene.degenerate_3d,
        "degenerate_triangles_uv0": scene.degenerate_uv0,
        "skipped_primitives": list(scene.skipped_primitives),
        "notes": list(scene.notes),
        "illuminance_pos_lux": [float(scene.e_pos.min()), float(scene.e_pos.max())],
        "illuminance_neg_lux": [float(scene.e_neg.min()), float(scene.e_neg.max())],
        "bounds_m": [scene.positions.reshape(-1, 3).min(0).tolist(),
                     scene.positions.reshape(-1, 3).max(0).tolist()],
        "material_table": mats,
        "mesh_table": [{"name": m.name, "mesh": m.mesh_index, "primitive": m.primitive_index,
                        "node": m.node_index, "material": scene.materials[m.material].name,
                        "triangles": m.triangle_count} for m in scene.meshes],
    }
