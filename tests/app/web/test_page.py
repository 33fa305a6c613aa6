"""`probeless export-web`: the page's data (frames, light, shadow) and, in headless Chromium
(Debian's package, WebGL by SwiftShader), a screenshot of the page whose shading of the piece
agrees with the project's own render of the same view (reference.png)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.cli import main
from app.errors import UserError
from app.web import page, vendor
from core.light import export as sh_export
from core.light import sh as shm
from core.scene.catalogue import CATALOGUE
from core.scene.mesh import Material
from tests.fixtures_gl import save_triplet
from tests.support import chromium

#: agreement of the page's piece pixels with reference.png (8-bit sRGB levels, max over channels),
#: the silhouette (2 pixels, where MSAA and three.js's antialiasing differ) left out: the mean
#: difference, and the share of pixels within PAGE_LEVEL (the rest: the creases between faces, which
#: the two antialias differently).
PAGE_MEAN_LEVELS = 2.0
PAGE_LEVEL = 4
PAGE_WITHIN = 0.95
SIZE = (320, 240)


def _light():
    """A warm light from the left, above and in front of the first camera, plus ambient."""
    d = np.array([-0.6, -0.7, 0.3])
    d /= np.linalg.norm(d)
    l = shm.directional_light(d, np.array([2.4, 2.1, 1.7]))
    l[0] += np.array([1.4, 1.5, 1.7])
    return l, shm.dominant_direction(l), shm.dominant_radiance(l)


def test_page_data_frames_and_shadow(tmp_path):
    l, d, c = _light()
    up = np.array([0.0, -0.96, -0.28])
    up /= np.linalg.norm(up)
    M = sh_export.engine_from_world(up, "right")
    v = page.piece_mesh("sofa")[0]
    view = page.make_view(v, M, *SIZE)
    data = page.page_data(l, d, c, up, "sofa", view, "test")
    assert np.allclose(data["sh9"], sh_export.to_threejs(l, up), atol=1e-6)
    assert np.allclose(data["dominant"]["direction"], M @ d, atol=1e-6)
    assert 0 < data["dominant"]["shadow_opacity"] < 0.95
    # the OpenCV camera of the reference render sees the target at the image centre
    wfc = view.world_from_camera
    tw = M.T @ view.target
    pc = np.linalg.inv(wfc) @ np.append(tw, 1.0)
    intr = view.intrinsics
    assert pc[2] > 0
    assert abs(intr.fx * pc[0] / pc[2] + intr.cx - (SIZE[0] - 1) / 2) < 1e-6
    assert abs(intr.fy * pc[1] / pc[2] + intr.cy - (SIZE[1] - 1) / 2) < 1e-6
    # world up is the image's up: a point above the target lands on a smaller row
    pa = np.linalg.inv(wfc) @ np.append(tw + 0.3 * up, 1.0)
    assert intr.fy * pa[1] / pa[2] + intr.cy < (SIZE[1] - 1) / 2
    # a light below the floor casts no shadow onto it
    assert page.shadow_opacity(l, -up, c, up) == 0.0
    # the environment map's rows run from the nadir (DataTexture v = 0)
    raw = np.frombuffer(__import__("base64").b64decode(data["env"]["half_rgba_base64"]), np.float16)
    env = raw.reshape(data["env"]["height"], data["env"]["width"], 4)
    assert env.shape == (128, 256, 4) and env[..., :3].min() >= 0 and np.all(env[..., 3] == 1)


@pytest.mark.slow
@pytest.mark.parametrize("piece", ["sofa", "table"])  # fabric (specular 0.03), varnish (0.25)
def test_page_in_chromium_agrees_with_the_project_render(tmp_path, gl_ctx, piece, monkeypatch):
    try:
        vendor.three_dir()
    except UserError as e:
        pytest.skip(f"three.js not vendored: {e}")
    l, d, c = _light()
    up = np.array([0.0, -0.96, -0.28])
    up /= np.linalg.norm(up)
    out = tmp_path / "page"
    az = _azimuth(d, up, piece)
    page.write_page(out, l, d, c, up, piece=piece, size=SIZE, source="test", ctx=gl_ctx, azimuth_deg=az)
    shot = chromium.screenshot((out / "index.html").resolve().as_uri() + "#bare", tmp_path / "shot.png", SIZE, budget_ms=4000)
    ref = cv2.imread(str(out / "reference.png"), cv2.IMREAD_COLOR)[..., ::-1]
    mask = cv2.imread(str(out / "reference_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    assert shot.shape == ref.shape == (SIZE[1], SIZE[0], 3)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert inner.sum() > 0.05 * inner.size  # the piece fills a good part of the view
    diff = np.abs(shot.astype(int) - ref.astype(int)).max(-1)
    mean, within = diff[inner].mean(), (diff[inner] <= PAGE_LEVEL).mean()
    print(f"page vs project render: mean {mean:.2f} levels, {within:.4f} within {PAGE_LEVEL}, "
          f"{(diff[inner] <= 1).mean():.4f} within 1")
    if mean > PAGE_MEAN_LEVELS or within < PAGE_WITHIN:
        folder = save_triplet(f"export_web_page_{piece}", shot, ref)
        pytest.fail(f"page vs project render on the piece: mean {mean:.2f} levels, {within:.4f} within "
                    f"{PAGE_LEVEL} (need <= {PAGE_MEAN_LEVELS}, >= {PAGE_WITHIN}); images in {folder}")
    # the test can fail: the same page against the render of a light from the other side
    ref_other, _ = page.reference_render(shm.directional_light(-d, c) + (l - shm.directional_light(d, c)),
                                         -d, c, up, piece, _view(d, up, piece), gl_ctx)
    if piece == "table":
        # the view sees the table top's highlight, so the page's specular term is tested: the
        # project's render without it differs
        make, mat = CATALOGUE[piece]
        monkeypatch.setitem(CATALOGUE, piece, (make, Material(albedo=mat.albedo)))
        matte, _ = page.reference_render(l, d, c, up, piece, _view(d, up, piece), gl_ctx)
        off = np.abs(matte.astype(int) - ref.astype(int)).max(-1)[inner]
        print(f"highlight: {(off > 8).mean():.4f} of the piece > 8 levels, max {off.max()}")
        assert (off > 8).mean() > 0.02 and off.max() > 40
    assert np.abs(shot.astype(int) - ref_other.astype(int)).max(-1)[inner].mean() > 3 * PAGE_MEAN_LEVELS
    # the dominant light's shadow: floor pixels darker than the shadow-free reference, on the side
    # away from the light
    outside = ~(cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    lum = np.array([0.2126, 0.7152, 0.0722])
    dark = outside & ((ref.astype(float) @ lum) - (shot.astype(float) @ lum) > 15)
    assert dark.sum() > 0.01 * outside.sum(), "no shadow on the page"
    # the background is the environment map the right way round in three.js itself: the page's
    # (three.js equirectUv of the DataTexture) against the map evaluated along the reference
    # camera's rays; the same light turned 90 degrees about up (the old layout) disagrees
    bg = outside & ~dark
    assert bg.sum() > 0.5 * outside.sum()
    bg_diff = np.abs(shot.astype(int) - ref.astype(int)).max(-1)[bg].mean()
    print(f"background: mean {bg_diff:.2f} levels over {bg.sum()} pixels")
    assert bg_diff <= PAGE_MEAN_LEVELS
    R = _turn_about(up, np.pi / 2)
    turned = page.background(shm.rotate(l, R), _view(d, up, piece))
    assert np.abs(shot.astype(int) - turned.astype(int)).max(-1)[bg].mean() > 3 * PAGE_MEAN_LEVELS
    M = sh_export.engine_from_world(up, "right")
    view = _view(d, up, piece)
    proj = _project(view, M.T @ (view.target - 0.5 * (M @ d) * np.array([1, 0, 1])))
    centre = _project(view, M.T @ view.target)
    ys, xs = np.nonzero(dark)
    shadow_dir = np.array([xs.mean(), ys.mean()]) - np.array([np.nonzero(mask)[1].mean(), np.nonzero(mask)[0].mean()])
    assert shadow_dir @ (proj - centre) > 0


def _turn_about(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _azimuth(d, up, piece):
    """The page's own choice for the sofa (the shadow in view); for the table the view towards
    the light, where its top mirrors it."""
    Md = sh_export.engine_from_world(up, "right") @ d
    if piece == "table":
        return float(np.degrees(np.arctan2(-Md[0], -Md[2])))
    return page.camera_azimuth(Md)


def _view(d, up, piece="sofa"):
    M = sh_export.engine_from_world(up, "right")
    v = page.piece_mesh(piece)[0]
    return page.make_view(v, M, *SIZE, azimuth_deg=_azimuth(d, up, piece))


def _project(view, pw):
    pc = np.linalg.inv(view.world_from_camera) @ np.append(pw, 1.0)
    i = view.intrinsics
    return np.array([i.fx * pc[0] / pc[2] + i.cx, i.fy * pc[1] / pc[2] + i.cy])


@pytest.mark.slow
def test_export_web_command(tmp_path, capsys):
    try:
        vendor.three_dir()
    except UserError as e:
        pytest.skip(f"three.js not vendored: {e}")
    l, d, c = _light()
    run = tmp_path / "run"
    run.mkdir()
    frame = {"index": 7, "sh": l.tolist(), "dominant_direction": d.tolist(), "dominant_color": c.tolist()}
    (run / "light.json").write_text(json.dumps({"method": "ART4", "frames": [frame]}))
    (run / "envmap_engines.json").write_text(json.dumps({"up": [0.0, -0.96, -0.28]}))
    assert main(["export-web", str(run), "--out", str(tmp_path / "web"), "--piece", "cube",
                 "--size", "160x120"]) == 0
    out = capsys.readouterr().out
    assert "frame 7" in out and "envmap_engines.json" in out
    for name in (*page.PAGE_FILES, "three/three.js", "three/LICENSE"):
        assert (tmp_path / "web" / name).is_file(), name
    html = (tmp_path / "web" / "index.html").read_text()
    assert "http" not in html.replace("http-equiv", "")  # nothing fetched from the network
    # bad input: one line naming the file and key
    (run / "light.json").write_text(json.dumps({"frames": [{"index": 3, "sh": [[1, 2]]}]}))
    assert main(["export-web", str(run), "--out", str(tmp_path / "web2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "light.json" in err[0] and "frame 3" in err[0] and "'sh'" in err[0]
