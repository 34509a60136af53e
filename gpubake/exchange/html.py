"""The viewer page: ``index.html`` beside a baked scene, showing it in a web browser.

Which viewer (README, "The viewer page"): the page shows one scene file of the same bake,
the first of ``STEM.x3d``, ``STEM.x3dv``, ``STEM.wrl``/``.wrz`` (VRML97/X3D, in X_ITE) or
``STEM.glb`` (in three.js). ``--format html`` alone also writes the VRML file it shows.

What it shows: the scene from its viewpoint (the VRML/X3D ``Viewpoint``; the glTF camera,
its smaller field of view on the window's smaller side as VRML does), unlit, black
background; a toolbar with Examine and Walk navigation and Viewpoint (back to the
scene's view); with false colours the legend (``legend.png``) as an overlay. ``?ui=0``
hides the toolbar and legend (screenshots). ``window.gpubakeReady`` becomes true once the
scene and its textures are loaded and drawn; ``window.gpubakeError`` holds the message
of a failure (also shown in the toolbar).

Where the scripts come from: by default jsDelivr, at the pinned versions
:data:`X_ITE_VERSION` and :data:`THREE_VERSION`, with Subresource Integrity hashes of
those files (a changed file is refused). With ``assets`` (``--viewer-assets DIR``: an
``npm install x_ite@... three@...`` folder, or its ``node_modules``) the files the page
needs are copied beside it and the page works offline. gpubake itself ships none of
them (X_ITE and three.js are MIT-licensed; their licence files are copied with them).

Everything is written flat into the output folder through :mod:`gpubake.outdir`'s atomic
writer and returned by name, so that report.json lists it (a later ``-o`` over the folder
recognises it as gpubake's). X_ITE looks for its helpers in ``assets/`` below its
script; the page points it at the flat copies (an import map for the two components a
VRML97 file needs, ``X3D.URLs.getLibraryURL`` for its tangent-space WebAssembly). X_ITE's
own user-interface font and context-menu icons are not copied: offline, its context menu
shows the system font and no icons.

:func:`serve` is ``gpubake view``: the folder over HTTP on 127.0.0.1 (browsers refuse
the scene's requests from a ``file://`` page).
"""

from __future__ import annotations

import html as _html
import http.server
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import OptionError
from ..outdir import LEGEND, write_bytes_atomic

X_ITE_VERSION = "15.0.1"
THREE_VERSION = "0.187.0"
CDN = "https://cdn.jsdelivr.net/npm"
PAGE = "index.html"

# scene files the page can show, in the order it prefers them (X3D XML first: X_ITE needs
# no extra component for the Interchange profile), and the viewer of each
SCENE_KINDS: tuple[tuple[str, str], ...] = (
    (".x3d", "x_ite"), (".x3dv", "x_ite"), (".wrl", "x_ite"), (".wrz", "x_ite"),
    (".glb", "three"),
)
VRML_SUFFIXES = (".wrl", ".wrz")


@dataclass(frozen=True)
class Asset:
    """One file of an npm package the page loads: its path in the package, its name beside
    the page (offline) and the SHA-384 of the pinned version (Subresource Integrity)."""

    package: str
    path: str
    name: str
    integrity: str | None = None

    @property
    def version(self) -> str:
        return VERSIONS[self.package]

    @property
    def cdn_url(self) -> str:
        return f"{CDN}/{self.package}@{self.version}/{self.path}"


VERSIONS = {"x_ite": X_ITE_VERSION, "three": THREE_VERSION}

X_ITE_SCRIPT = Asset("x_ite", "dist/x_ite.min.js", "x_ite.min.js",
                     "sha384-FSg3i9JlMgXnZ8llOraVRw6Au56UrKyTQrvD8e9r5u7cASmL3vT4tXNOHmr2+u8f")
# loaded by X_ITE itself from beside its script (it checks the stylesheet's hash itself)
X_ITE_CSS = Asset("x_ite", "dist/x_ite.css", "x_ite.css")
X_ITE_WASM = Asset("x_ite", "dist/assets/lib/mikktspace_bg.wasm", "mikktspace_bg.wasm")
# the components of the VRML97 profile that are not in x_ite.min.js
X_ITE_VRML_COMPONENTS = tuple(
    Asset("x_ite", f"dist/assets/components/{name}", name, sri) for name, sri in (
        ("ScriptingComponent.min.js",
         "sha384-YvSQAxbIrBNN434RjGCXcz+EZ5ZQGUiBRLz8TKJ3cDpOgYe1GQ609Wv4U8RUHxHs"),
        ("TextComponent.min.js",
         "sha384-jmB2KErJQTCSB/VMavxwrxEIyHIRxPGGYnOWea4ZTJDzPYv4P2J6sL5neSHOrmkC"),
    ))
X_ITE_LICENSE = Asset("x_ite", "dist/LICENSE.md", "x_ite.LICENSE.md")

# three.js modules: (import specifier, asset); the two utilities are imported by
# GLTFLoader.js as "../utils/NAME.js"
THREE_MODULES: tuple[tuple[str, Asset], ...] = (
    ("three", Asset("three", "build/three.module.js", "three.module.js",
                    "sha384-T/E3B9AvPtLn5PKD7aTSFqizQcA4kHDfU0lub7u0fvM4w9BMGcSb3yI7r5LqMAMn")),
    ("", Asset("three", "build/three.core.js", "three.core.js",
               "sha384-drH6BueSlcvoXCwAqWkNJvXwu2Ax3mnGOmZnIXaomedIw+uXSP9Bf/XIUINgLUW+")),
    ("three/addons/loaders/GLTFLoader.js",
     Asset("three", "examples/jsm/loaders/GLTFLoader.js", "GLTFLoader.js",
           "sha384-WH6tljjFikpYMGa2JMqlbJlM1lEMkd/Y6Sqnuog1rX87eShphltUQI5NKByEo4CP")),
    ("three/addons/controls/OrbitControls.js",
     Asset("three", "examples/jsm/controls/OrbitControls.js", "OrbitControls.js",
           "sha384-ZVBN/wmVxgX0mUGjFJXakzzdZrAF4g4aHfKyusbjoF0WsVXSoGpeM/qRaVnXtaFo")),
    ("../utils/BufferGeometryUtils.js",
     Asset("three", "examples/jsm/utils/BufferGeometryUtils.js", "BufferGeometryUtils.js",
           "sha384-NArny884Zj3HwjLRjeY1kbfLZnAHIElzho3N71FW0eMGxxBT+QuLEiSnSgpSaBXh")),
    ("../utils/SkeletonUtils.js",
     Asset("three", "examples/jsm/utils/SkeletonUtils.js", "SkeletonUtils.js",
           "sha384-Pozn8j5+YFr3ak8Pm90ayqDrGYn/DV7vVs/YIIqzJhzeJT0LQksoS1fZQ5lfsYlw")),
)
THREE_LICENSE = Asset("three", "LICENSE", "three.LICENSE")


# ---------------------------------------------------------------- which scene, which files
def page_scene(names: Sequence[str]) -> tuple[str, str] | None:
    """(viewer, file name) the page shows of the files a bake wrote: the first kind of
    :data:`SCENE_KINDS` among ``names``; None when there is none."""
    for suffix, viewer in SCENE_KINDS:
        for n in names:
            if n.lower().endswith(suffix):
                return viewer, n
    return None


def viewer_for_formats(formats: Sequence[str]) -> str:
    """The viewer of a bake's page from its formats (html alone: VRML in X_ITE)."""
    if any(f in ("x3d", "x3dv", "vrml") for f in formats) or "gltf" not in formats:
        return "x_ite"
    return "three"


def page_assets(viewer: str, scene: str) -> list[Asset]:
    """The files the page loads for ``viewer`` showing ``scene`` (offline copies)."""
    if viewer == "three":
        return [a for _, a in THREE_MODULES] + [THREE_LICENSE]
    vrml = scene.lower().endswith(VRML_SUFFIXES)
    return [X_ITE_SCRIPT, X_ITE_CSS, X_ITE_WASM, *(X_ITE_VRML_COMPONENTS if vrml else ()),
            X_ITE_LICENSE]


def package_dir(root: str | os.PathLike, package: str) -> Path:
    """The folder of npm package ``package`` at its pinned version in ``root`` (an npm
    project folder or its node_modules); :class:`OptionError` (exit 2) otherwise."""
    root_p = Path(os.fspath(root))
    want = VERSIONS[package]
    hint = f"npm install --prefix {root_p} x_ite@{X_ITE_VERSION} three@{THREE_VERSION}"
    if not root_p.is_dir():
        raise OptionError(f"--viewer-assets {root_p}: not a folder (make one with: {hint})")
    for cand in (root_p / package, root_p / "node_modules" / package):
        try:
            meta = json.loads((cand / "package.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        found = meta.get("version") if isinstance(meta, dict) else None
        if found != want:
            raise OptionError(f"--viewer-assets {root_p}: {cand} is {package} {found}; the "
                              f"page is made for {package}@{want} ({hint})")
        return cand
    raise OptionError(f"--viewer-assets {root_p}: no npm package {package} in it (neither "
                      f"{package}/ nor node_modules/{package}/); install it with: {hint}")


def check_viewer_assets(root: str | os.PathLike, formats: Sequence[str]) -> None:
    """Refuse (exit 2) an assets folder without the package the bake's page needs, before
    any work; the files themselves are checked when they are copied."""
    package_dir(root, viewer_for_formats(formats))


def copy_assets(folder: Path, assets: Sequence[Asset], root: str | os.PathLike) -> list[str]:
    """Copy ``assets`` from the npm folder ``root`` into ``folder`` (flat, atomically);
    their names."""
    dirs: dict[str, Path] = {}
    names = []
    for a in assets:
        if a.package not in dirs:
            dirs[a.package] = package_dir(root, a.package)
        src = dirs[a.package] / a.path
        try:
            data = src.read_bytes()
        except OSError as exc:
            raise OptionError(f"--viewer-assets {root}: cannot read {src} "
                              f"({exc.strerror or exc})") from None
        write_bytes_atomic(folder / a.name, data)
        names.append(a.name)
    return names


# ---------------------------------------------------------------- the exporter
def write_viewer(folder: str | os.PathLike, stem: str, written: Sequence[str], *,
                 assets: str | os.PathLike | None = None, title: str | None = None
                 ) -> list[str]:
    """Write the page for the scene files ``written`` by the other formats of the same bake
    (see :func:`page_scene`), with the offline copies from the npm folder ``assets`` (None:
    the CDN); the names of every file it wrote."""
    folder = Path(folder)
    shown = page_scene(written)
    if shown is None:
        raise ValueError(f"no scene file the viewer page can show among {list(written)}")
    viewer, scene = shown
    copied = copy_assets(folder, page_assets(viewer, scene), assets) if assets else []
    legend = LEGEND if (folder / LEGEND).is_file() else None
    text = page_html(viewer, scene, title=stem if title is None else title, legend=legend,
                     local=bool(assets))
    write_bytes_atomic(folder / PAGE, text.encode("utf-8"))
    return [*copied, PAGE]


# ---------------------------------------------------------------- the page
def _url(name: str) -> str:
    from .common import url_of

    return url_of(name)


def _json(doc) -> str:
    """JSON for a <script> element (no "</" or "<!--" can end or open anything)."""
    return json.dumps(doc, indent=1).replace("<", "\\u003c").replace(">", "\\u003e")


def page_html(viewer: str, scene: str, *, title: str, legend: str | None = None,
              local: bool = False) -> str:
    """The text of ``index.html``: ``viewer`` ("x_ite" or "three") showing ``scene``; local:
    the scripts are beside the page (else jsDelivr at the pinned versions)."""
    from .._version import __version__
    from .common import display_name

    config = {"viewer": viewer, "scene": _url(scene), "legend": legend and _url(legend),
              "title": title, "generator": f"gpubake {__version__}"}
    if viewer == "x_ite":
        head = _x_ite_head(scene, local)
        view = ('<x3d-canvas id="gpubake-view" splashScreen="false" notifications="false" '
                'contextMenu="true" tabindex="0"></x3d-canvas>')
        script = _X_ITE_JS
        credit = f"X_ITE {X_ITE_VERSION}"
    else:
        head = _three_head(local)
        view = '<canvas id="gpubake-view" tabindex="0"></canvas>'
        script = _THREE_JS
        credit = f"three.js {THREE_VERSION}"
    legend_img = (f'<img id="gpubake-legend" src="{_html.escape(_url(legend))}" '
                  f'alt="false-colour legend">' if legend else "")
    t = _html.escape(title)
    gen = _html.escape(config["generator"])
    source = "local copies" if local else f"from {CDN}"
    return f"""<!DOCTYPE html>
<!-- {gen}: viewer page of {_html.escape(display_name(scene))} ({credit}, {source}) -->
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="{gen}">
<title>{t} \u2014 gpubake</title>
<link rel="icon" href="data:,">
<style>{_CSS}</style>
<script type="application/json" id="gpubake-config">{_json(config)}</script>
{head}
</head>
<body>
{view}
<div id="gpubake-ui" role="toolbar" aria-label="navigation">
<span id="gpubake-title">{t}</span>
<button type="button" data-nav="examine" aria-pressed="false"
 title="drag: rotate, wheel: zoom">Examine</button>
<button type="button" data-nav="walk" aria-pressed="false"
 title="drag or arrow keys: walk and turn">Walk</button>
<button type="button" id="gpubake-reset" title="back to the scene's viewpoint">Viewpoint</button>
<span id="gpubake-status" role="status">Loading\u2026</span>
<span id="gpubake-credit">{_html.escape(credit)}</span>
</div>
{legend_img}
<noscript><p id="gpubake-noscript">This page needs JavaScript and WebGL. The scene is
<a href="{_html.escape(_url(scene))}">{_html.escape(display_name(scene))}</a>.</p></noscript>
<script type="module">
{_COMMON_JS}
{script}
</script>
</body>
</html>
"""


def _attr_sri(a: Asset) -> str:
    return f' integrity="{a.integrity}" crossorigin="anonymous"' if a.integrity else ""


def _x_ite_head(scene: str, local: bool) -> str:
    if not local:
        # X_ITE loads its stylesheet, helpers and components from beside its script; the
        # hashes of the components (dynamic imports) go into an import map
        script = f'<script src="{X_ITE_SCRIPT.cdn_url}"{_attr_sri(X_ITE_SCRIPT)}></script>'
        if not scene.lower().endswith(VRML_SUFFIXES):
            return script
        imap = {"imports": {}, "integrity": {c.cdn_url: c.integrity
                                             for c in X_ITE_VRML_COMPONENTS}}
        return f'<script type="importmap">{_json(imap)}</script>\n{script}'
    # flat copies: X_ITE asks for assets/components/NAME and assets/lib/NAME below its
    # script; an import map sends the components' dynamic imports to the copies beside it
    head = ""
    if scene.lower().endswith(VRML_SUFFIXES):
        imports = {f"./assets/components/{c.name}": f"./{c.name}"
                   for c in X_ITE_VRML_COMPONENTS}
        head = f'<script type="importmap">{_json({"imports": imports})}</script>\n'
    return (f'{head}<script src="{X_ITE_SCRIPT.name}"></script>\n'
            "<script>if (window.X3D) X3D.URLs.getLibraryURL = "
            "(file) => new URL(file, document.baseURI).href;</script>")


def _three_head(local: bool) -> str:
    imports: dict[str, str] = {}
    integrity: dict[str, str] = {}
    for spec, a in THREE_MODULES:
        if local:
            if spec:
                imports[spec] = f"./{a.name}"
        else:
            if spec and not spec.startswith("../"):
                imports[spec] = a.cdn_url
            integrity[a.cdn_url] = a.integrity
    doc = {"imports": imports, **({"integrity": integrity} if integrity else {})}
    return f'<script type="importmap">{_json(doc)}</script>'


_CSS = """
html, body { margin: 0; height: 100%; overflow: hidden; background: #000; color: #eee;
  font: 13px/1.4 system-ui, sans-serif; }
#gpubake-view { position: fixed; inset: 0; width: 100%; height: 100%; display: block;
  border: 0; outline: none; }
#gpubake-ui { position: fixed; top: 8px; left: 8px; z-index: 10; display: flex; gap: 6px;
  align-items: center; padding: 4px 8px; border-radius: 6px; background: rgba(0,0,0,.6); }
#gpubake-ui button { font: inherit; color: inherit; cursor: pointer; padding: 2px 9px;
  border: 1px solid rgba(255,255,255,.4); border-radius: 4px; background: rgba(255,255,255,.08); }
#gpubake-ui button[aria-pressed="true"] { background: rgba(255,255,255,.38); color: #000; }
#gpubake-title { font-weight: 600; }
#gpubake-status:empty { display: none; }
#gpubake-status.gpubake-error { color: #ff9a8a; max-width: 60vw; }
#gpubake-credit { opacity: .6; font-size: 11px; }
#gpubake-legend { position: fixed; right: 8px; bottom: 8px; z-index: 10; max-width: 45vw;
  max-height: 75vh; border-radius: 4px; box-shadow: 0 0 6px #000; background: #fff; }
.gpubake-bare #gpubake-ui, .gpubake-bare #gpubake-legend { display: none; }
"""

# the toolbar, the ready flag, errors (both viewers)
_COMMON_JS = r"""
const cfg = JSON.parse(document.getElementById("gpubake-config").textContent);
const byId = (id) => document.getElementById(id);
const view = byId("gpubake-view");
if (new URLSearchParams(location.search).get("ui") === "0")
  document.documentElement.classList.add("gpubake-bare");
function showStatus(text, error = false) {
  const s = byId("gpubake-status");
  s.textContent = text;
  s.classList.toggle("gpubake-error", error);
}
function fail(err) {
  let msg = String((err && err.message) || err || "the scene could not be loaded");
  if (location.protocol === "file:") {
    const dir = decodeURIComponent(location.pathname.replace(/\/[^/]*$/, "")) || ".";
    msg += ` (browsers refuse a file:// page's requests; run: gpubake view ${dir})`;
  }
  window.gpubakeError = msg;
  showStatus(msg, true);
  console.error(err);
}
function markReady() {  // two frames after the scene is complete: it is on the screen
  requestAnimationFrame(() => requestAnimationFrame(() => {
    showStatus("");
    window.gpubakeReady = true;
    document.documentElement.dataset.gpubake = "ready";
  }));
}
function showMode(mode) {
  for (const b of document.querySelectorAll("[data-nav]"))
    b.setAttribute("aria-pressed", String(b.dataset.nav === mode));
}
function onNavigation(setMode, reset) {
  for (const b of document.querySelectorAll("[data-nav]"))
    b.addEventListener("click", () => {
      setMode(b.dataset.nav);
      showMode(b.dataset.nav);
      view.focus();
    });
  byId("gpubake-reset").addEventListener("click", () => { reset(); view.focus(); });
}
window.gpubakeReady = false;
"""

# X_ITE: the scene's own NavigationInfo type is switched; Viewpoint rebinds the first one
_X_ITE_JS = r"""
try {
  if (typeof X3D === "undefined") throw new Error("the X_ITE script could not be loaded");
  const browser = X3D.getBrowser(view);
  browser.setBrowserOption("TextureQuality", "HIGH");  // trilinear mipmaps (MEDIUM: nearest)
  let walkType = "WALK";
  const navType = () => String(browser.activeNavigationInfo?.type?.[0] ?? "EXAMINE").toUpperCase();
  await browser.loadURL(new X3D.MFString(cfg.scene));
  const first = navType();
  if (first === "FLY") walkType = "FLY";  // no collision geometry: no gravity either
  showMode(first === "WALK" || first === "FLY" ? "walk" : "examine");
  onNavigation((mode) => {
    const nav = browser.activeNavigationInfo;
    if (nav) nav.type = new X3D.MFString(mode === "walk" ? walkType : "EXAMINE", "ANY");
  }, () => browser.firstViewpoint());
  markReady();
} catch (err) {
  fail(err);
}
"""

# three.js: the glTF camera (VRML's field-of-view rule), OrbitControls for Examine, a
# VRML-like Walk (drag or keys: forward/back and turn, on the plane of the up axis)
_THREE_JS = r"""
try {
  const THREE = await import("three");
  const { GLTFLoader } = await import("three/addons/loaders/GLTFLoader.js");
  const { OrbitControls } = await import("three/addons/controls/OrbitControls.js");
  const renderer = new THREE.WebGLRenderer({ canvas: view, antialias: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  renderer.setClearColor(0x000000, 1);
  const scene = new THREE.Scene();
  const gltf = await new GLTFLoader().loadAsync(cfg.scene);
  // the pages hold display values: shown as they are, filtered as they are (as VRML/X3D
  // viewers do), not decoded to linear and encoded again
  renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
  gltf.scene.traverse((o) => {
    const map = o.material?.map;
    if (map) { map.colorSpace = THREE.NoColorSpace; map.needsUpdate = true; }
  });
  scene.add(gltf.scene);
  scene.updateMatrixWorld(true);
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const dims = box.isEmpty() ? new THREE.Vector3(1, 1, 1) : box.getSize(new THREE.Vector3());
  const extent = Math.max(dims.x, dims.y, dims.z, 1e-6);
  const centre = box.isEmpty() ? new THREE.Vector3() : box.getCenter(new THREE.Vector3());
  const camera = new THREE.PerspectiveCamera(50, 1, extent * 1e-4, extent * 100);
  let minFov = Math.PI / 4;
  const src = gltf.cameras[0];
  if (src) {
    src.matrixWorld.decompose(camera.position, camera.quaternion, new THREE.Vector3());
    const yfov = THREE.MathUtils.degToRad(src.fov);
    minFov = Math.min(yfov, 2 * Math.atan(Math.tan(yfov / 2) * (src.aspect || 1)));
    camera.near = src.near;
    camera.far = src.far;
  } else {
    camera.position.copy(centre).add(new THREE.Vector3(0, 0, 1.5 * extent));
    camera.lookAt(centre);
  }
  // the up axis of navigation: the world axis nearest to the camera's up
  const up = new THREE.Vector3(0, 1, 0).applyQuaternion(camera.quaternion);
  const axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]].map((a) => new THREE.Vector3(...a));
  const nearest = axes.reduce((b, a) => (Math.abs(a.dot(up)) > Math.abs(b.dot(up)) ? a : b));
  camera.up.copy(nearest).multiplyScalar(Math.sign(nearest.dot(up)) || 1);
  const home = { position: camera.position.clone(), quaternion: camera.quaternion.clone() };
  const forward = () => camera.getWorldDirection(new THREE.Vector3());
  const pivot = () => {  // on the line of sight, as far as the scene's centre
    const d = Math.max(centre.clone().sub(camera.position).dot(forward()), 0.1 * extent);
    return camera.position.clone().addScaledVector(forward(), d);
  };
  let dirty = true;
  const controls = new OrbitControls(camera, view);
  controls.target.copy(pivot());
  camera.position.copy(home.position);  // the constructor aimed the camera at the origin
  camera.quaternion.copy(home.quaternion);
  controls.addEventListener("change", () => { dirty = true; });
  const resize = () => {  // minFov on the window's smaller side (VRML's fieldOfView)
    const w = Math.max(view.clientWidth, 1), h = Math.max(view.clientHeight, 1);
    renderer.setSize(w, h, false);
    const t = Math.tan(minFov / 2);
    camera.fov = THREE.MathUtils.radToDeg(2 * Math.atan(w >= h ? t : (t * h) / w));
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    dirty = true;
  };
  new ResizeObserver(resize).observe(view);
  resize();
  let mode = "examine";
  const speed = Math.min(1.4, Math.max(extent / 5, 1e-3));  // m/s, as the VRML writer's
  const keys = new Set();
  let drag = null;
  view.addEventListener("pointerdown", (e) => {
    if (mode !== "walk") return;
    drag = { x: e.clientX, y: e.clientY, dx: 0, dy: 0 };
    view.setPointerCapture(e.pointerId);
  });
  view.addEventListener("pointermove", (e) => {
    if (drag) { drag.dx = e.clientX - drag.x; drag.dy = e.clientY - drag.y; }
  });
  const stop = () => { drag = null; };
  view.addEventListener("pointerup", stop);
  view.addEventListener("pointercancel", stop);
  const walkKeys = ["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight",
                    "KeyW", "KeyS", "KeyA", "KeyD"];
  view.addEventListener("keydown", (e) => {
    if (walkKeys.includes(e.code)) {
      keys.add(e.code);
      e.preventDefault();
    }
  });
  view.addEventListener("keyup", (e) => keys.delete(e.code));
  view.addEventListener("blur", () => keys.clear());
  const walk = (dt) => {
    let move = 0, turn = 0;
    if (drag) {
      move = -drag.dy / Math.max(view.clientHeight, 1) * 4;
      turn = -drag.dx / Math.max(view.clientWidth, 1) * 3;
    }
    if (keys.has("ArrowUp") || keys.has("KeyW")) move += 1;
    if (keys.has("ArrowDown") || keys.has("KeyS")) move -= 1;
    if (keys.has("ArrowLeft") || keys.has("KeyA")) turn += 1;
    if (keys.has("ArrowRight") || keys.has("KeyD")) turn -= 1;
    if (!move && !turn) return false;
    camera.rotateOnWorldAxis(camera.up, turn * dt);
    const ahead = forward().projectOnPlane(camera.up);
    if (ahead.lengthSq() > 1e-12)
      camera.position.addScaledVector(ahead.normalize(), move * speed * dt);
    return true;
  };
  showMode(mode);
  onNavigation((m) => {
    mode = m;
    controls.enabled = m === "examine";
    if (m === "examine") controls.target.copy(pivot());
  }, () => {
    camera.position.copy(home.position);
    camera.quaternion.copy(home.quaternion);
    controls.target.copy(pivot());
    dirty = true;
  });
  let last = performance.now();
  renderer.setAnimationLoop((now) => {
    const dt = Math.min((now - last) / 1000, 0.1);
    last = now;
    if (mode === "walk" && walk(dt)) dirty = true;
    if (!dirty) return;
    dirty = false;
    renderer.render(scene, camera);
  });
  window.gpubakeThree = { THREE, renderer, scene, camera, controls };
  markReady();
} catch (err) {
  fail(err);
}
"""


# ---------------------------------------------------------------- gpubake view
_TYPES = {".wasm": "application/wasm", ".js": "text/javascript", ".mjs": "text/javascript",
          ".wrl": "model/vrml", ".wrz": "model/vrml", ".x3d": "model/x3d+xml",
          ".x3dv": "model/x3d-vrml", ".glb": "model/gltf-binary", ".md": "text/plain",
          ".LICENSE": "text/plain", ".exr": "image/x-exr"}


class ViewerHandler(http.server.SimpleHTTPRequestHandler):
    """Files of one folder, nothing outside it (symbolic links out of it are refused), no
    folder listings, no caching (a rebake shows on reload)."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, **_TYPES}

    def translate_path(self, path: str) -> str:
        full = super().translate_path(path)
        root = os.path.realpath(self.directory)
        real = os.path.realpath(full)
        if real != root and not real.startswith(root + os.sep):
            return os.path.join(root, ".gpubake-outside")  # does not exist: 404
        return full

    def list_directory(self, path):  # noqa: ANN001 - http.server's signature
        self.send_error(404, "No listing")
        return None

    def end_headers(self) -> None:
        self.send_header("Cache-Control", "no-cache")
        self.send_header("X-Content-Type-Options", "nosniff")
        super().end_headers()

    def log_request(self, code="-", size="-") -> None:  # noqa: ANN001
        try:
            failed = int(code) >= 400
        except (TypeError, ValueError):
            failed = True
        # only what went wrong, but not X_ITE's interface font and icons, never copied
        if failed and not self.path.startswith(("/assets/fonts/", "/assets/images/")):
            super().log_request(code, size)

    def log_error(self, format, *args) -> None:  # noqa: A002 - http.server's signature
        pass  # log_request says it


def make_server(folder: str | os.PathLike, port: int = 0,
                host: str = "127.0.0.1") -> http.server.ThreadingHTTPServer:
    """An HTTP server of ``folder`` (it must hold index.html: :class:`OptionError`)."""
    root = Path(os.fspath(folder))
    if not root.is_dir():
        raise OptionError(f"{root}: not a folder")
    if not (root / PAGE).is_file():
        raise OptionError(f"{root}: no {PAGE} in it; bake with the viewer page, e.g. "
                          f"--format vrml,html (gpubake demo writes one by default)")

    class Handler(ViewerHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(root.resolve()), **kwargs)

    try:
        server = http.server.ThreadingHTTPServer((host, port), Handler)
    except OSError as exc:
        raise OptionError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    server.daemon_threads = True
    return server


def serve(folder: str | os.PathLike, port: int = 0, *, open_browser: bool = False) -> int:
    """Serve ``folder`` on 127.0.0.1 until Ctrl-C (``gpubake view``); exit code 0."""
    server = make_server(folder, port)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    print(f"serving {folder} at {url} (Ctrl-C stops)", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped", flush=True)
    finally:
        server.server_close()
    return 0


__all__ = ["CDN", "PAGE", "THREE_VERSION", "X_ITE_VERSION", "check_viewer_assets",
           "make_server", "page_html", "page_scene", "serve", "viewer_for_formats",
           "write_viewer"]
