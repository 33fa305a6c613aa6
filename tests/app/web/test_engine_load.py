"""The exported EXR files loaded by three.js itself (0.187's EXRLoader, in headless Chromium over
a local HTTP server, as three.js's examples are served) and seen through a camera: the
equirectangular map as an EquirectangularReflectionMapping background and the cube strip's
faces as a CubeTexture agree with the map evaluated along the same camera's rays."""

from __future__ import annotations

import functools
import http.server
import json
import shutil
import threading

import numpy as np
import pytest

from app.errors import UserError
from app.lightfile import write_envmap
from app.web import page, vendor
from core.light import export as sh_export
from core.light import sh as shm
from tests.support import chromium

SIZE = (256, 192)
#: mean |difference| over the view, 8-bit levels (measured: see the test's print).
LOAD_MEAN_LEVELS = 2.0

PAGE = """<!DOCTYPE html><html><body style="margin:0">
<script type="importmap">{"imports": {"three": "./three/build/three.module.js"}}</script>
<script type="module">
import * as THREE from 'three';
import { EXRLoader } from './three/examples/jsm/loaders/EXRLoader.js';
const P = await (await fetch('params.json')).json();
const renderer = new THREE.WebGLRenderer({ preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(P.w, P.h);
renderer.outputColorSpace = THREE.SRGBColorSpace;
document.body.appendChild(renderer.domElement);
const scene = new THREE.Scene();
const loader = new EXRLoader().setDataType(THREE.FloatType);
const tex = await loader.loadAsync(P.file);
if (P.kind === 'equirect') {
  tex.mapping = THREE.EquirectangularReflectionMapping;
  scene.background = tex;
} else {
  // the strip's faces as images (top row first, as CubeTextureLoader gives them); EXRLoader
  // hands the rows over bottom first, so they are turned back
  const N = tex.image.height, W = tex.image.width, src = tex.image.data;
  const faces = [];
  for (let f = 0; f < 6; f++) {
    const d = new Float32Array(N * N * 4);
    for (let y = 0; y < N; y++) for (let x = 0; x < N; x++) for (let c = 0; c < 4; c++)
      d[(y * N + x) * 4 + c] = src[((N - 1 - y) * W + f * N + x) * 4 + c];
    faces.push(new THREE.DataTexture(d, N, N, THREE.RGBAFormat, THREE.FloatType));
  }
  const cube = new THREE.CubeTexture(faces, THREE.CubeReflectionMapping, undefined, undefined,
    THREE.NearestFilter, THREE.NearestFilter, THREE.RGBAFormat, THREE.FloatType);
  cube.generateMipmaps = false;
  cube.colorSpace = THREE.LinearSRGBColorSpace;
  cube.needsUpdate = true;
  scene.background = cube;
}
const camera = new THREE.PerspectiveCamera(P.fov, P.w / P.h, 0.05, 50);
camera.position.fromArray(P.position);
camera.lookAt(new THREE.Vector3().fromArray(P.target));
renderer.render(scene, camera);
document.title = 'rendered';
</script></body></html>
"""


@pytest.fixture
def served(tmp_path):
    """tmp_path served over HTTP on localhost (ES modules and fetch need an http:// origin)."""
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *a, **k: None
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield tmp_path, f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["equirect", "cube"])
def test_threejs_loads_the_exported_maps_the_right_way_round(served, kind):
    try:
        three = vendor.three_dir()
    except UserError as e:
        pytest.skip(f"three.js not vendored: {e}")
    root, base = served
    shutil.copytree(three / "build", root / "three" / "build")
    for sub in ("loaders/EXRLoader.js", "libs/fflate.module.js"):
        (root / "three" / "examples" / "jsm" / sub).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(three / "examples" / "jsm" / sub, root / "three" / "examples" / "jsm" / sub)
    d = np.array([0.5, -0.6, 0.62])
    d /= np.linalg.norm(d)
    l = shm.directional_light(d, np.array([3.0, 2.0, 1.0])) + shm.directional_light(-d, np.array([0.3, 0.8, 1.5]))
    l[0] += 0.8
    up = np.array([0.0, -0.96, -0.28])
    up /= np.linalg.norm(up)
    write_envmap(l, root, floor_normal=up)
    M = sh_export.engine_from_world(up, "right")
    # look towards the light, then beside it: both the bright and the dark side in view
    view = page.make_view(page.piece_mesh("cube")[0], M, *SIZE,
                          azimuth_deg=float(np.degrees(np.arctan2(-(M @ d)[0], -(M @ d)[2]))) + 30,
                          elevation_deg=-25.0)
    (root / "params.json").write_text(json.dumps({
        "file": "envmap.exr" if kind == "equirect" else "envmap_cube.exr", "kind": kind,
        "w": SIZE[0], "h": SIZE[1], "fov": page.FOV_Y_DEG,
        "position": view.position.tolist(), "target": view.target.tolist()}))
    (root / "index.html").write_text(PAGE)
    shot = chromium.screenshot(f"{base}/index.html", root / "shot.png", SIZE)
    expect = page.background(l, view)
    diff = np.abs(shot.astype(int) - expect.astype(int)).max(-1)
    print(f"{kind}: three.js vs the map along the camera's rays: mean {diff.mean():.2f} levels, "
          f"p99 {np.percentile(diff, 99):.0f}, range of the view {int(expect.max()) - int(expect.min())}")
    assert expect.max() - expect.min() > 60  # the view sees the light's gradient
    assert diff.mean() <= LOAD_MEAN_LEVELS
    # the same light a quarter turn about up (the old equirect layout) or mirrored in x (a cube
    # without three.js's flip) is far off
    for R in (np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float), np.diag([-1.0, 1.0, 1.0])):
        wrong = page.background(shm.rotate(l, M.T @ R @ M), view)
        assert np.abs(shot.astype(int) - wrong.astype(int)).max(-1).mean() > 3 * LOAD_MEAN_LEVELS
