"""The viewer page (``--format html``, gpubake/exchange/html.py) and ``gpubake view``.

Without a browser: which scene the page shows and with which viewer, ``--format html``
alone, the legend, the offline copies (listed in report.json, so that a later ``-o``
over the folder recognises every file), refused asset folders, the HTTP server (no
escapes, no listings, exit 2 without index.html).

In a real browser (Debian's ``chromium``, driven by Playwright with
``executable_path``, WebGL on SwiftShader): the demo's page, baked with
``--viewer-assets .ci/node_modules`` (X_ITE, local copies, served by ``gpubake view``'s
server), and a glTF + false-colour bake's page (three.js from the pinned jsDelivr URLs,
answered from ``.ci/node_modules`` by Playwright: the Subresource Integrity hashes
are checked by the browser against the npm files). Each page must say
``window.gpubakeReady``; its 640 x 480 screenshot (toolbar and legend hidden) is
compared with :func:`gpubake.render.render` of the exported scene file (parsed back:
the same faces, pages and viewpoint). Tolerance, largest channel difference per
pixel, over every pixel (silhouettes included): mean <= 2, p99 <= 8 (8-bit).
Measured (Debian chromium 156, SwiftShader): X_ITE mean 0.42, p99 4; three.js
(false colours) mean 0.45, p99 1.
Navigation: Examine and Walk switch the viewer's mode; a drag moves the view; Viewpoint
brings back the scene's view.

The browser tests are skipped only where chromium is absent (``.ci/run`` installs it;
with CI=true a missing chromium is a failure).
"""

from __future__ import annotations

import json
import math
import mimetypes
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gpubake.cli import main  # noqa: E402
from gpubake.errors import OptionError  # noqa: E402
from gpubake.exchange import html  # noqa: E402
from gpubake.exchange.export import FORMATS, export  # noqa: E402
from gpubake.outdir import foreign_entries, report_files  # noqa: E402
from gpubake.stages import Camera, ExportMesh  # noqa: E402

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ASSETS = ROOT / ".ci" / "node_modules"
W, H = 640, 480
MEAN_MAX, P99_MAX = 2.0, 8.0
# offline, X_ITE's own user-interface font and context-menu icons are not copied
ALLOWED_MISSING = ("/assets/fonts/", "/assets/images/")
BAKE = ["-q", "--atlas-size", "1024", "--texel-size", "0.05"]


# ---------------------------------------------------------------- without a browser
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The test_export room as an ExportMesh, its pages written into a folder."""
    from test_export import room_scene

    folder = tmp_path_factory.mktemp("small")
    return folder, room_scene(str(folder))


def _fresh(small, tmp_path, name="out"):
    src, mesh = small
    out = tmp_path / name
    shutil.copytree(src, out)
    return out, mesh


def _config(folder) -> dict:
    text = (Path(folder) / "index.html").read_text()
    start = text.index('id="gpubake-config">') + len('id="gpubake-config">')
    return json.loads(text[start:text.index("</script>", start)])


def test_html_is_a_format():
    assert "html" in FORMATS


@pytest.mark.parametrize("formats, viewer, scene", [
    (("vrml", "html"), "x_ite", "room.wrl"),
    (("html", "gltf", "vrml"), "x_ite", "room.wrl"),
    (("x3d", "vrml", "gltf", "html"), "x_ite", "room.x3d"),
    (("x3dv", "html"), "x_ite", "room.x3dv"),
    (("gltf", "html"), "three", "room.glb"),
    (("html",), "x_ite", "room.wrl"),  # html alone: the VRML it shows too
])
def test_page_shows_one_scene(small, tmp_path, formats, viewer, scene):
    out, mesh = _fresh(small, tmp_path)
    names = export(formats, out, "room", mesh)
    assert names[-1] == "index.html" and scene in names
    assert (out / scene).is_file()
    cfg = _config(out)
    assert (cfg["viewer"], cfg["scene"], cfg["legend"]) == (viewer, scene, None)
    assert html.viewer_for_formats(formats) == viewer
    text = (out / "index.html").read_text()
    if viewer == "x_ite":
        assert f"{html.CDN}/x_ite@{html.X_ITE_VERSION}/dist/x_ite.min.js" in text
        assert "three" not in text.split("<body>")[0]
    else:
        assert f"{html.CDN}/three@{html.THREE_VERSION}/build/three.module.js" in text
        assert "x_ite" not in text
    assert 'integrity="sha384-' in text or '"integrity"' in text
    # nothing but what the exporters wrote, the pages and report.json
    assert sorted(os.listdir(out)) == sorted({*names, *mesh.page_files})


def test_legend_overlay(small, tmp_path):
    out, mesh = _fresh(small, tmp_path)
    (out / "legend.png").write_bytes((out / mesh.page_files[0]).read_bytes())
    export(("gltf", "html"), out, "room", mesh)
    assert _config(out)["legend"] == "legend.png"
    assert '<img id="gpubake-legend" src="legend.png"' in (out / "index.html").read_text()


def test_title_and_names_are_escaped(small, tmp_path):
    out, mesh = _fresh(small, tmp_path)
    stem = 'a<b x="1">&c'
    export(("vrml", "html"), out, stem, mesh)
    text = (out / "index.html").read_text()
    assert "<b x" not in text and "<title>a&lt;b x=&quot;1&quot;&gt;&amp;c" in text
    cfg = _config(out)
    assert cfg["title"] == stem
    assert cfg["scene"] == "a%3Cb%20x%3D%221%22%3E%26c.wrl"


@pytest.fixture(scope="module")
def assets():
    if not (ASSETS / "x_ite" / "package.json").is_file():
        pytest.fail(f"{ASSETS}: the npm packages of .ci/package.json are missing (run "
                    "`npm ci --prefix .ci`, as .ci/run does)", pytrace=False)
    return ASSETS


@pytest.mark.parametrize("formats", [("vrml", "html"), ("x3d", "html"), ("gltf", "html")])
def test_offline_copies_are_listed(small, tmp_path, assets, formats):
    out, mesh = _fresh(small, tmp_path)
    names = export(formats, out, "room", mesh, viewer_assets=str(assets))
    viewer, scene = html.page_scene(names)
    want = [a.name for a in html.page_assets(viewer, scene)]
    assert set(want) <= set(names)
    for a in html.page_assets(viewer, scene):  # verbatim copies
        src = html.package_dir(assets, a.package) / a.path
        assert (out / a.name).read_bytes() == src.read_bytes(), a.name
    comps = {c.name for c in html.X_ITE_VRML_COMPONENTS}
    assert (comps <= set(names)) == (scene.endswith(".wrl"))
    text = (out / "index.html").read_text()
    assert html.CDN not in text and "integrity" not in text
    # a report listing the exporters' files and the pages claims the whole folder
    report = {"gpubake_version": "x", "atlases": {"files": list(mesh.page_files)},
              "outputs": names}
    (out / "report.json").write_text(json.dumps(report))
    assert set(report_files(report)) | {"report.json"} == set(os.listdir(out))
    assert foreign_entries(out) == []


def test_cdn_hashes_are_those_of_the_pinned_packages(assets):
    """The integrity attributes are the SHA-384 of the npm files of .ci/package.json,
    whose versions are the pinned ones."""
    import base64
    import hashlib

    pinned = json.loads((ROOT / ".ci" / "package.json").read_text())["dependencies"]
    assert pinned["x_ite"] == html.X_ITE_VERSION and pinned["three"] == html.THREE_VERSION
    sri = [html.X_ITE_SCRIPT, *html.X_ITE_VRML_COMPONENTS, *(a for _, a in html.THREE_MODULES)]
    for a in sri:
        data = (html.package_dir(assets, a.package) / a.path).read_bytes()
        digest = base64.b64encode(hashlib.sha384(data).digest()).decode()
        assert a.integrity == f"sha384-{digest}", a.path


def test_asset_folder_errors(tmp_path, small):
    out, mesh = _fresh(small, tmp_path)
    with pytest.raises(OptionError, match="not a folder"):
        html.check_viewer_assets(tmp_path / "nope", ("vrml", "html"))
    with pytest.raises(OptionError, match=r"no npm package x_ite .*npm install --prefix"):
        html.check_viewer_assets(tmp_path, ("vrml", "html"))
    old = tmp_path / "npm" / "node_modules" / "three"
    old.mkdir(parents=True)
    (old / "package.json").write_text('{"version": "0.150.0"}')
    with pytest.raises(OptionError, match=r"three 0\.150\.0; the page is made for three@"):
        html.check_viewer_assets(tmp_path / "npm", ("gltf", "html"))
    with pytest.raises(OptionError, match="cannot read"):  # the right version, files missing
        (old / "package.json").write_text(json.dumps({"version": html.THREE_VERSION}))
        export(("gltf", "html"), out, "room", mesh, viewer_assets=str(tmp_path / "npm"))
    assert not (out / "index.html").exists()


# ---------------------------------------------------------------- gpubake view
@pytest.fixture()
def served(tmp_path):
    root = tmp_path / "site"
    root.mkdir()
    (root / "index.html").write_text("<!DOCTYPE html><title>t</title>")
    (root / "a.wasm").write_bytes(b"\0asm")
    (root / "sub").mkdir()
    (tmp_path / "secret.txt").write_text("secret")
    os.symlink(tmp_path / "secret.txt", root / "link.txt")
    server = html.make_server(root)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def _get(url):
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.headers, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers, b""


def test_view_serves_the_folder_only(served):
    status, headers, body = _get(served + "/")
    assert status == 200 and body.startswith(b"<!DOCTYPE html>")
    assert headers["Cache-Control"] == "no-cache"
    status, headers, _ = _get(served + "/a.wasm")
    assert status == 200 and headers["Content-Type"] == "application/wasm"
    for path in ("/link.txt", "/../secret.txt", "/%2e%2e/secret.txt", "/sub/", "/nothing"):
        status, _, body = _get(served + path)
        assert status == 404 and b"secret" not in body, path


def test_view_needs_index_html(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    assert "no index.html" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "nope")]) == 2
    (tmp_path / "index.html").write_text("x")
    assert main(["view", str(tmp_path), "--port", "70000"]) == 2


def test_view_prints_url_and_stops_on_ctrl_c(tmp_path):
    import signal
    import urllib.request

    (tmp_path / "index.html").write_text("hello")
    p = subprocess.Popen([sys.executable, "-m", "gpubake", "view", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline()
        url = line.split(" at ")[1].split()[0]
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.read() == b"hello"
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


# ---------------------------------------------------------------- scenes parsed back
def _rotate(axis, angle, v):
    """Rodrigues: ``v`` rotated by ``angle`` about the unit ``axis``."""
    k = np.asarray(axis, np.float64)
    k = k / np.linalg.norm(k)
    v = np.asarray(v, np.float64)
    return (v * math.cos(angle) + np.cross(k, v) * math.sin(angle)
            + k * np.dot(k, v) * (1 - math.cos(angle)))


def _quat_rotate(q, v):
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, np.float64)
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def _mesh(pos, uv, page, files, sizes, cam) -> ExportMesh:
    pos = np.concatenate(pos)
    return ExportMesh(positions=pos, page_uv=np.concatenate(uv), page=np.concatenate(page),
                      object_id=np.zeros(len(pos), np.int32), object_names=("all",),
                      page_files=tuple(files), page_sizes=np.asarray(sizes, np.int32),
                      camera=cam)


def mesh_from_wrl(folder: Path, name: str, report: dict) -> ExportMesh:
    """The faces, pages and Viewpoint of an exported VRML file (what X_ITE is given)."""
    from tests.helpers.vrml_parse import shapes_from_classic

    files = report["atlases"]["files"]
    nodes, _, shapes = shapes_from_classic((folder / name).read_text())
    vp = next(n["fields"] for n in nodes if n["type"] == "Viewpoint")
    *axis, angle = vp["orientation"]
    position = np.asarray(vp["position"], np.float64)
    fwd = _rotate(axis, angle, (0, 0, -1))
    cam = Camera(tuple(position), tuple(position + fwd), tuple(_rotate(axis, angle, (0, 1, 0))),
                 float(vp["fieldOfView"]), 1.0)  # aspect 1: fieldOfView is the smaller one
    pos, uv, page = [], [], []
    for url, p, t, _ in shapes:
        pos.append(p)
        uv.append(t)
        page.append(np.full(len(p), files.index(url), np.int32))
    return _mesh(pos, uv, page, files, report["atlases"]["sizes"], cam)


def mesh_from_glb(folder: Path, name: str, report: dict) -> ExportMesh:
    """The faces, pages and camera of an exported .glb (what three.js is given)."""
    from tests.helpers.vrml_parse import shapes_from_glb

    files = report["atlases"]["files"]
    doc, prims = shapes_from_glb(str(folder / name))
    node = next(n for n in doc["nodes"] if "camera" in n)
    persp = doc["cameras"][node["camera"]]["perspective"]
    position = np.asarray(node["translation"], np.float64)
    q = node["rotation"]
    cam = Camera(tuple(position), tuple(position + _quat_rotate(q, (0, 0, -1))),
                 tuple(_quat_rotate(q, (0, 1, 0))), float(persp["yfov"]),
                 float(persp["aspectRatio"]))
    pos, uv, page = [], [], []
    for mat, p, t, _ in prims:
        tex = doc["materials"][mat]["pbrMetallicRoughness"]["baseColorTexture"]["index"]
        image = doc["images"][doc["textures"][tex]["source"]]["name"]
        pos.append(p)
        uv.append(t)
        page.append(np.full(len(p), files.index(image), np.int32))
    return _mesh(pos, uv, page, files, report["atlases"]["sizes"], cam)


def diff_stats(shot: np.ndarray, mine: np.ndarray) -> dict:
    d = np.abs(shot.astype(np.int16) - mine.astype(np.int16)).max(axis=2)
    return {"mean": float(d.mean()), "p99": float(np.percentile(d, 99)),
            "p999": float(np.percentile(d, 99.9)), "max": int(d.max())}


# ---------------------------------------------------------------- in a browser
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("CI", "").lower() not in ("1", "true"),
    reason="chromium missing (apt-get install chromium; .ci/run installs it)")


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.fail("chromium missing in CI (.ci/run installs it)", pytrace=False)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--no-sandbox"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def xite_bake(tmp_path_factory, assets):
    """The demo as `gpubake demo` writes it (room.wrl + index.html), scripts copied."""
    out = tmp_path_factory.mktemp("xite") / "demo"
    assert main(["demo", "-o", str(out), *BAKE, "--viewer-assets", str(assets)]) == 0
    return out, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def three_bake(tmp_path_factory):
    """A glTF + false-colour demo bake (room.glb, legend.png, index.html), CDN page."""
    out = tmp_path_factory.mktemp("three") / "demo"
    assert main(["demo", "-o", str(out), *BAKE, "--format", "gltf,html", "--fc-max", "500"]) == 0
    return out, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def xite_url(xite_bake):
    yield from _served(xite_bake[0])


@pytest.fixture(scope="module")
def three_url(three_bake):
    yield from _served(three_bake[0])


def _served(folder: Path):
    """The URL of ``folder`` served by ``gpubake view``'s server while the fixture lives."""
    server = html.make_server(folder)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()
    server.server_close()


def _cdn_from_npm(assets):
    """A Playwright route handler answering the pinned jsDelivr URLs from the npm files."""
    def handle(route):
        url = route.request.url
        rest = url[len(html.CDN) + 1:]
        spec, _, path = rest.partition("/")
        package, _, version = spec.rpartition("@")
        f = assets / package / path
        if version != html.VERSIONS.get(package) or not f.is_file():
            route.fulfill(status=404, body=f"not pinned: {url}")
            return
        ctype = mimetypes.guess_type(f.name)[0] or "application/octet-stream"
        if f.suffix == ".js":
            ctype = "text/javascript"
        route.fulfill(status=200, body=f.read_bytes(), content_type=ctype,
                      headers={"Access-Control-Allow-Origin": "*"})
    return handle


class Page:
    """One page of the viewer in a 640 x 480 window: its failed requests and errors."""

    def __init__(self, browser, url, cdn_assets=None):
        self.page = browser.new_page(viewport={"width": W, "height": H})
        self.failed, self.errors = [], []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("requestfailed", lambda r: self.failed.append(r.url))
        self.page.on("response",
                     lambda r: self.failed.append(r.url) if r.status >= 400 else None)
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error"
                     and not m.text.startswith("Failed to load resource") else None)
        if cdn_assets is not None:
            self.page.route(html.CDN + "/**", _cdn_from_npm(cdn_assets))
        self.page.goto(url)
        self.page.wait_for_function("window.gpubakeReady === true || !!window.gpubakeError",
                                    timeout=90_000)
        assert self.page.evaluate("window.gpubakeError ?? null") is None

    def shot(self) -> np.ndarray:
        """The view without toolbar and legend, (H, W, 3) uint8."""
        from gpubake.render import load_image

        self.page.evaluate("document.documentElement.classList.add('gpubake-bare')")
        self.page.evaluate("new Promise((r) => requestAnimationFrame(() => "
                           "requestAnimationFrame(r)))")
        data = self.page.screenshot()
        self.page.evaluate("document.documentElement.classList.remove('gpubake-bare')")
        tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"gpubake-shot-{os.getpid()}.png"
        tmp.write_bytes(data)
        try:
            return np.clip(np.rint(load_image(str(tmp)) * 255), 0, 255).astype(np.uint8)
        finally:
            tmp.unlink()

    def drag(self, dx, dy):
        m = self.page.mouse
        m.move(W / 2, H / 2)
        m.down()
        for i in range(1, 11):
            m.move(W / 2 + dx * i / 10, H / 2 + dy * i / 10)
        m.up()

    def close(self):
        self.page.close()


def _keep_shots(name: str, shot: np.ndarray, mine: np.ndarray) -> None:
    """With $GPUBAKE_TEST_SHOTS=DIR, the browser's and the render's pictures go there."""
    folder = os.environ.get("GPUBAKE_TEST_SHOTS")
    if folder:
        from gpubake.exchange.images import write_image

        os.makedirs(folder, exist_ok=True)
        for tag, img in (("browser", shot), ("render", mine)):
            write_image(os.path.join(folder, f"{name}_{tag}.png"),
                        np.asarray(img, np.float32) / 255.0)


@pytest.fixture(scope="module")
def xite_page(browser, xite_url):
    page = Page(browser, xite_url)
    yield page
    page.close()


@pytest.fixture(scope="module")
def three_page(browser, three_url, assets):
    page = Page(browser, three_url, cdn_assets=assets)
    yield page
    page.close()


@needs_chromium
def test_xite_page_matches_render(xite_bake, xite_page):
    from gpubake.render import render

    out, report = xite_bake
    assert report["outputs"][0] == "room.wrl" and report["outputs"][-1] == "index.html"
    assert foreign_entries(out) == []  # a later -o recognises every file
    assert _config(out)["viewer"] == "x_ite"
    mine = render(mesh_from_wrl(out, "room.wrl", report), str(out), W, H, cull_back=True)
    shot = xite_page.shot()
    _keep_shots("xite", shot, mine)
    stats = diff_stats(shot, mine)
    print("X_ITE", json.dumps(stats))
    assert stats["mean"] <= MEAN_MAX and stats["p99"] <= P99_MAX, stats
    missing = [u for u in xite_page.failed if not any(k in u for k in ALLOWED_MISSING)]
    assert missing == [] and xite_page.errors == [], (missing, xite_page.errors)


@needs_chromium
def test_xite_navigation(xite_page):
    p = xite_page.page
    nav = "X3D.getBrowser(document.getElementById('gpubake-view')).activeNavigationInfo.type[0]"
    assert p.evaluate(nav) == "WALK"
    assert p.get_attribute("[data-nav=walk]", "aria-pressed") == "true"
    before = xite_page.shot()
    p.click("[data-nav=examine]")
    assert p.evaluate(nav) == "EXAMINE"
    assert p.get_attribute("[data-nav=examine]", "aria-pressed") == "true"
    xite_page.drag(120, 40)
    p.wait_for_timeout(300)
    moved = xite_page.shot()
    assert diff_stats(moved, before)["mean"] > 5  # the view turned
    p.click("#gpubake-reset")
    p.wait_for_timeout(1500)  # the viewpoint's transition
    assert diff_stats(xite_page.shot(), before)["mean"] <= 1
    p.click("[data-nav=walk]")
    assert p.evaluate(nav) == "WALK"


@needs_chromium
def test_three_page_matches_render(three_bake, three_page):
    from gpubake.render import render

    out, report = three_bake
    assert set(report["outputs"]) == {"room.glb", "index.html"}
    assert (out / "legend.png").is_file() and foreign_entries(out) == []
    cfg = _config(out)
    assert (cfg["viewer"], cfg["legend"]) == ("three", "legend.png")
    p = three_page.page
    legend = p.evaluate("(() => { const i = document.getElementById('gpubake-legend');"
                        " const r = i.getBoundingClientRect();"
                        " return [i.complete, i.naturalWidth, r.width, r.height]; })()")
    assert legend[0] and legend[1] > 0 and legend[2] > 0 and legend[3] > 0, legend
    mine = render(mesh_from_glb(out, "room.glb", report), str(out), W, H, cull_back=True)
    stats = diff_stats(three_page.shot(), mine)
    print("three.js", json.dumps(stats))
    assert stats["mean"] <= MEAN_MAX and stats["p99"] <= P99_MAX, stats
    assert three_page.failed == [] and three_page.errors == [], (three_page.failed,
                                                                 three_page.errors)


@needs_chromium
def test_three_navigation(three_page):
    p = three_page.page
    pos = "gpubakeThree.camera.position.toArray()"
    assert p.get_attribute("[data-nav=examine]", "aria-pressed") == "true"
    before, start = three_page.shot(), p.evaluate(pos)
    three_page.drag(120, 40)  # examine: orbit
    assert diff_stats(three_page.shot(), before)["mean"] > 5
    p.click("#gpubake-reset")
    assert diff_stats(three_page.shot(), before)["mean"] <= 0.5
    p.click("[data-nav=walk]")
    assert p.get_attribute("[data-nav=walk]", "aria-pressed") == "true"
    p.keyboard.down("ArrowUp")  # walk forward, on the plane of the up axis
    p.wait_for_timeout(400)
    p.keyboard.up("ArrowUp")
    now = np.asarray(p.evaluate(pos))
    up = np.asarray(p.evaluate("gpubakeThree.camera.up.toArray()"))
    step = now - np.asarray(start)
    assert np.linalg.norm(step) > 0.05 and abs(float(step @ up)) < 1e-6, (step, up)
    p.click("#gpubake-reset")
    assert np.allclose(p.evaluate(pos), start)
