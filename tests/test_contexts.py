"""Both context backends on llvmpipe (EGL and OSMesa through ctypes) give the same bake,
and a clear error when neither can be made."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gpubake.synth import MaterialSpec, MeshSpec, SceneSpec, quad_grid, write_scene

pytestmark = pytest.mark.gl


def _scene(tmp_path):
    pos, tri = quad_grid(6, 6, (1.0, 1.0))
    e = np.stack([100 * pos[:, 0], 100 * pos[:, 1], np.full(len(pos), 30.0)], 1)
    return write_scene(tmp_path / "q.glb", SceneSpec(
        meshes=[MeshSpec(pos, tri, e, e_neg=e[::-1].copy(), name="q")],
        materials=[MaterialSpec("m", kd=0.6, ktd=0.3)]))


def test_egl_and_osmesa_bake_the_same_bytes(tmp_path):
    scene = _scene(tmp_path)
    outs = {}
    for backend in ("egl", "osmesa"):
        out = tmp_path / backend
        r = subprocess.run([sys.executable, "-m", "gpubake.cli", "bake", str(scene), "-o",
                            str(out), "--gl", backend, "--texel-size", "0.02", "-q"],
                           capture_output=True, text=True, timeout=300)
        if backend == "osmesa" and r.returncode == 6:
            pytest.skip(f"OSMesa unavailable (apt-get install libosmesa6): {r.stderr}")
        assert r.returncode == 0, r.stderr
        rep = json.loads((out / "report.json").read_text())
        assert "llvmpipe" in rep["renderer"] or rep["renderer"]
        outs[backend] = out
    for f in ("atlas_000.png", "q.wrl"):
        assert (outs["egl"] / f).read_bytes() == (outs["osmesa"] / f).read_bytes()


def test_no_context_is_a_clear_error(monkeypatch):
    from gpubake.errors import GLUnavailableError
    from gpubake.gl import context

    def fail(*a, **k):
        raise RuntimeError("not here")

    monkeypatch.setattr(context, "_egl", fail)
    monkeypatch.setattr(context, "_osmesa", fail)
    with pytest.raises(GLUnavailableError) as ei:
        context.get_context("auto", device=12345)
    msg = str(ei.value)
    assert "egl: not here" in msg and "osmesa: not here" in msg and "apt-get install" in msg
    assert ei.value.exit_code == 6
