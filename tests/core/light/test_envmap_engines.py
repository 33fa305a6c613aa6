"""The exported maps sampled the way each engine samples them (three.js 0.187's equirectUv and
CubeTexture lookup, Unity's Skybox/Panoramic ToRadialCoords) agree with the SH, and with the
LightProbe / ShadeSH9 exports of the same light; the EXR headers name the frame."""

from __future__ import annotations

import numpy as np
import pytest

from core.directions import fibonacci_sphere
from core.light import envmap as em
from core.light import export as ex
from core.light import sh as shm

#: nearest-texel lookup on a 512x256 map of a smooth (windowed) light: the texel's direction is up
#: to half a texel (0.35 degrees) off, the map changes by far less than this, relative to its max.
LOOKUP_RTOL = 0.01


def _texel(img, u, v_gl):
    """Nearest texel of an (H, W, 3) image at GL texture coordinates (u, v), where v = 1 is the
    file's first row (three.js EXRLoader and Unity both put it there)."""
    H, W = img.shape[:2]
    col = np.clip(np.floor(u * W).astype(int) % W, 0, W - 1)
    row = np.clip(np.floor((1.0 - v_gl) * H).astype(int), 0, H - 1)
    return img[row, col]


def threejs_equirect_lookup(img, d):
    """three.js common.glsl equirectUv(dir) on engine directions d (N, 3)."""
    u = np.arctan2(d[:, 2], d[:, 0]) / (2 * np.pi) + 0.5
    v = np.arcsin(np.clip(d[:, 1], -1, 1)) / np.pi + 0.5
    return _texel(img, u, v)


def unity_panoramic_lookup(img, d):
    """Unity Skybox/Panoramic ToRadialCoords(dir) on Unity directions d (N, 3)."""
    u = 0.5 - np.arctan2(d[:, 2], d[:, 0]) / (2 * np.pi)
    v = 1.0 - np.arccos(np.clip(d[:, 1], -1, 1)) / np.pi
    return _texel(img, u, v)


def gl_cube_lookup(faces, g):
    """OpenGL cube-map face selection (spec table 8.19) and texel on (6, N, N, 3) faces."""
    N = faces.shape[1]
    out = np.zeros((len(g), 3), dtype=np.float32)
    ax = np.argmax(np.abs(g), axis=1)
    for i, (x, y, z) in enumerate(g):
        a = ax[i]
        if a == 0:
            f, sc, tc, ma = (0, -z, -y, x) if x > 0 else (1, z, -y, -x)
        elif a == 1:
            f, sc, tc, ma = (2, x, z, y) if y > 0 else (3, x, -z, -y)
        else:
            f, sc, tc, ma = (4, x, -y, z) if z > 0 else (5, -x, -y, -z)
        s = (sc / abs(ma) + 1) / 2
        t = (tc / abs(ma) + 1) / 2
        out[i] = faces[f, min(int(t * N), N - 1), min(int(s * N), N - 1)]
    return out


def threejs_cube_lookup(faces, d):
    """three.js samples a CubeTexture (not a render target) at envMapRotation * dir, the rotation
    premultiplied by diag(-1, 1, 1) (WebGLMaterials.refreshUniformsCommon)."""
    return gl_cube_lookup(faces, d * np.array([-1.0, 1.0, 1.0]))


def _light(up):
    d = np.array([0.5, -0.6, 0.62])  # above, right and forward of the first camera
    d /= np.linalg.norm(d)
    l = shm.directional_light(d, np.array([3.0, 2.5, 2.0]))
    l[0] += 1.0
    return l, d


UPS = [None, (0.0, -0.9, -0.44)]


@pytest.mark.parametrize("up", UPS)
def test_threejs_equirect_and_cube_agree_with_the_sh(tmp_path, up):
    upv = None if up is None else np.array(up) / np.linalg.norm(up)
    l, d = _light(upv)
    paths = em.save_envmaps(l, tmp_path, width=512, cube_size=128, up=upv)
    eq = em.read_exr(paths["equirect_exr"])
    strip = em.read_exr(paths["cube_exr"])
    faces = np.stack(np.split(strip, 6, axis=1))
    lw = em.radiance_sh(l)[0]
    M = ex.engine_from_world(upv, "right")
    w = fibonacci_sphere(400).astype(np.float64)
    e = w @ M.T  # the same directions in three.js axes
    truth = shm.evaluate(lw, w)
    tol = LOOKUP_RTOL * truth.max()
    assert np.abs(threejs_equirect_lookup(eq, e) - truth).max() < tol
    assert np.abs(threejs_cube_lookup(faces, e) - truth).max() < tol
    # and with the LightProbe of the same export: the map's brightest direction is the probe's
    c3 = ex.to_threejs(l, upv)
    probe_peak = e[np.argmax(ex.threejs_get_at(c3, e)[:, 0])]
    map_peak = e[np.argmax(threejs_equirect_lookup(eq, e)[:, 0])]
    cube_peak = e[np.argmax(threejs_cube_lookup(faces, e)[:, 0])]
    assert probe_peak @ map_peak > 0.97 and probe_peak @ cube_peak > 0.97
    assert map_peak @ (M @ d) > 0.97  # and the light's own direction


@pytest.mark.parametrize("up", UPS)
def test_unity_panoramic_agrees_with_the_sh_and_shade_sh9(tmp_path, up):
    upv = None if up is None else np.array(up) / np.linalg.norm(up)
    l, d = _light(upv)
    eq = em.read_exr(em.save_envmaps(l, tmp_path, width=512, up=upv)["equirect_exr"])
    lw = em.radiance_sh(l)[0]
    Mu = ex.engine_from_world(upv, "left")
    w = fibonacci_sphere(400).astype(np.float64)
    e = w @ Mu.T  # Unity axes (left-handed)
    truth = shm.evaluate(lw, w)
    assert np.abs(unity_panoramic_lookup(eq, e) - truth).max() < LOOKUP_RTOL * truth.max()
    sh9 = ex.unity_shade_sh9(ex.unity_shader_constants(ex.to_unity(l, upv)), e)
    assert e[np.argmax(sh9[:, 0])] @ e[np.argmax(unity_panoramic_lookup(eq, e)[:, 0])] > 0.97


def test_a_wrong_lookup_fails():
    """The checks above can fail: the old layout (forward at the centre) or a cube without the
    mirror disagree with the SH by far more than the tolerance."""
    l, _ = _light(None)
    lw = em.radiance_sh(l)[0]
    w = fibonacci_sphere(400).astype(np.float64)
    e = w @ ex.engine_from_world(None, "right").T
    truth = shm.evaluate(lw, w)
    eq = em.radiance_equirect(l, 512, 256)
    rolled = np.roll(eq, 128, axis=1)  # a 90-degree turn about up
    assert np.abs(threejs_equirect_lookup(rolled, e) - truth).max() > 10 * LOOKUP_RTOL * truth.max()
    faces = em.radiance_cube_map(l, 64)
    assert np.abs(gl_cube_lookup(faces, e) - truth).max() > 10 * LOOKUP_RTOL * truth.max()


def test_exr_header_names_the_frame(tmp_path):
    up = np.array([0.0, -0.9, -0.44])
    up /= np.linalg.norm(up)
    paths = em.save_envmaps(np.eye(16, 3), tmp_path, width=32, cube_size=8, up=up)
    for key, layout in (("equirect_exr", em.EQUIRECT_LAYOUT), ("cube_exr", em.CUBE_LAYOUT)):
        h = em.read_exr_header(paths[key])
        assert h["probeless:world"] == em.WORLD and h["probeless:layout"] == layout
        r, u, f = (np.asarray(h[f"probeless:{k}"], dtype=np.float64) for k in ("right", "up", "forward"))
        assert np.allclose(u, up, atol=1e-6)
        assert np.allclose(np.stack([r, u, -f]), ex.engine_from_world(up, "right"), atol=1e-6)
        assert np.allclose(np.cross(r, u), -f, atol=1e-6)  # right-handed: forward = up x right
