"""core.frames: Intrinsics validation and JSON, scaled() pixel-centre exactness, backproject /
project round trip, sRGB round trip, RGBDFrame shape checks, sanitize_depth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.frames import (
    FrameError,
    Intrinsics,
    RGBDFrame,
    backproject,
    check_shape,
    linear_to_srgb,
    linear_to_srgb8,
    project,
    rotate_vectors,
    sanitize_depth,
    srgb_to_linear,
    transform_points,
)

K = Intrinsics(525.0, 520.0, 319.5, 239.5, 640, 480)

#: float32 round trips of pixel coordinates through metric points: a few ulps of ~640.
PIXEL_ROUND_TRIP_ATOL = 1e-3
#: exact-arithmetic identities done in float64.
EXACT_ATOL = 1e-9


@pytest.mark.parametrize(
    "intr, msg",
    [
        (Intrinsics(0.0, 525.0, 319.5, 239.5, 640, 480), "focal"),
        (Intrinsics(525.0, -1.0, 319.5, 239.5, 640, 480), "focal"),
        (Intrinsics(525.0, 525.0, 640.0, 239.5, 640, 480), "principal point"),
        (Intrinsics(525.0, 525.0, 319.5, -0.6, 640, 480), "principal point"),
        (Intrinsics(525.0, 525.0, 319.5, 239.5, 0, 480), "image size"),
        (Intrinsics(np.nan, 525.0, 319.5, 239.5, 640, 480), "NaN"),
        (Intrinsics(525.0, 525.0, np.inf, 239.5, 640, 480), "NaN"),
    ],
)
def test_validate_rejects_absurd(intr, msg):
    with pytest.raises(FrameError, match=f"cam.json: .*{msg}"):
        intr.validate("cam.json")


def test_validate_accepts_edges():
    assert K.validate() is K
    Intrinsics(1.0, 1.0, -0.5, -0.5, 4, 4).validate()  # the image's outer corner is allowed
    Intrinsics(1.0, 1.0, 3.5, 3.5, 4, 4).validate()


def test_K_matrix():
    np.testing.assert_array_equal(K.K, [[525, 0, 319.5], [0, 520, 239.5], [0, 0, 1]])


def test_open3d_json_round_trip_is_column_major(tmp_path):
    d = K.to_open3d_json()
    assert d["intrinsic_matrix"][6:8] == [319.5, 239.5]  # column-major: cx, cy in the third column
    p = tmp_path / "k.json"
    p.write_text(json.dumps(d))
    assert Intrinsics.load(p) == K
    o3d = K.to_open3d()
    np.testing.assert_allclose(np.asarray(o3d.intrinsic_matrix), K.K)
    with pytest.raises(FrameError, match="9 values"):
        Intrinsics.from_open3d_json({"width": 1, "height": 1, "intrinsic_matrix": [1, 2]})
    with pytest.raises(FrameError, match="not an Open3D"):
        Intrinsics.from_open3d_json({"width": 640})
    p.write_text("{")
    with pytest.raises(FrameError, match="not valid JSON"):
        Intrinsics.load(p)
    with pytest.raises(FrameError, match="not found"):
        Intrinsics.load(tmp_path / "none.json")


@pytest.mark.parametrize("factor", [0.5, 0.25, 2.0, 1 / 3])
def test_scaled_pixel_centre_exact(factor):
    """A 3D point lands on the pixel of the resized image that covers the same continuous image
    position: continuous coordinate (u + 0.5) scales by the size ratio."""
    s = K.scaled(factor)
    assert s.width == round(640 * factor) and s.height == round(480 * factor)
    sx, sy = s.width / K.width, s.height / K.height
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50), rng.uniform(0.5, 4, 50)])
    uv, _ = project(p, K)
    uv_s, _ = project(p, s)
    np.testing.assert_allclose(uv_s[:, 0], (uv[:, 0] + 0.5) * sx - 0.5, atol=EXACT_ATOL)
    np.testing.assert_allclose(uv_s[:, 1], (uv[:, 1] + 0.5) * sy - 0.5, atol=EXACT_ATOL)
    # the image centre stays the image centre
    assert s.cx == pytest.approx((s.width - 1) / 2, abs=EXACT_ATOL)
    assert s.cy == pytest.approx((s.height - 1) / 2, abs=EXACT_ATOL)
    # half size: pixels 0 and 1 (centres 0, 1) map to -0.25 and 0.25, their mean is the new 0
    if factor == 0.5:
        h = K.scaled(0.5)
        assert h.cx == pytest.approx(159.5) and h.cy == pytest.approx(119.5)
        assert s.fx == pytest.approx(262.5)


def test_backproject_project_round_trip(rng):
    depth = rng.uniform(0.3, 5.0, (480, 640)).astype(np.float32)
    depth[::7, ::5] = 0.0
    P = backproject(depth, K)
    assert P.shape == (480, 640, 3) and P.dtype == np.float32
    assert np.all(P[depth == 0] == 0)
    np.testing.assert_array_equal(P[..., 2], depth)
    uv, z = project(P[depth > 0], K)
    vv, uu = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv[:, 0], uu, atol=PIXEL_ROUND_TRIP_ATOL)
    np.testing.assert_allclose(uv[:, 1], vv, atol=PIXEL_ROUND_TRIP_ATOL)
    np.testing.assert_array_equal(z, depth[depth > 0])
    # the principal point is on the optical axis
    assert np.allclose(
        P[239, 319, :2], [-0.5 / 525 * depth[239, 319], -0.5 / 520 * depth[239, 319]]
    )


def test_project_behind_camera_is_not_finite_when_z_zero():
    uv, z = project(np.array([[1.0, 1.0, 0.0]]), K)
    assert not np.all(np.isfinite(uv)) and z[0] == 0


def test_transforms(rng):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [1.0, 2.0, -0.5]
    p = rng.normal(size=(20, 3))
    q = transform_points(T, p)
    np.testing.assert_allclose(q, (T[:3, :3] @ p.T).T + T[:3, 3], atol=EXACT_ATOL)
    np.testing.assert_allclose(transform_points(np.linalg.inv(T), q), p, atol=EXACT_ATOL)
    np.testing.assert_allclose(rotate_vectors(T, p), (T[:3, :3] @ p.T).T, atol=EXACT_ATOL)


def test_srgb_round_trip():
    v = np.arange(256, dtype=np.uint8)
    lin = srgb_to_linear(v)
    assert lin.dtype == np.float32 and lin[0] == 0 and lin[255] == pytest.approx(1.0)
    assert np.all(np.diff(lin) > 0)  # strictly increasing
    np.testing.assert_array_equal(linear_to_srgb8(lin), v)  # all 256 codes survive
    x = np.linspace(0, 1, 1001, dtype=np.float32)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-6)
    # known points: sRGB 0.5 -> 0.2140 linear; the linear segment below 0.04045
    assert srgb_to_linear(np.float32(0.5)) == pytest.approx(0.21404, abs=1e-4)
    assert srgb_to_linear(np.float32(0.04)) == pytest.approx(0.04 / 12.92, rel=1e-6)
    # out-of-range linear values clip
    np.testing.assert_array_equal(linear_to_srgb8(np.array([-1.0, 2.0])), [0, 255])


def test_sanitize_depth():
    raw = np.array([[np.nan, np.inf, -np.inf, -1.0, 0.0, 2.0]], np.float64)
    d = sanitize_depth(raw, 0.5)
    assert d.dtype == np.float32
    np.testing.assert_array_equal(d, [[0, 0, 0, 0, 0, 1.0]])
    u = sanitize_depth(np.array([[0, 5000]], np.uint16), 1 / 5000)
    np.testing.assert_allclose(u, [[0, 1.0]])


def test_rgbdframe_checks():
    c = np.zeros((480, 640, 3), np.uint8)
    d = np.zeros((480, 640), np.float32)
    RGBDFrame(c, d, 0.0, K)
    with pytest.raises(FrameError, match="differ in size"):
        RGBDFrame(c, np.zeros((240, 320), np.float32), 0.0, K, index=7)
    with pytest.raises(FrameError, match="does not match intrinsics"):
        RGBDFrame(c[:240, :320], d[:240, :320], 0.0, K)
    with pytest.raises(ValueError, match="dtype"):
        RGBDFrame(c, d.astype(np.float64), 0.0, K)
    with pytest.raises(ValueError, match="dtype"):
        RGBDFrame(c.astype(np.float32), d, 0.0, K)


def test_check_shape():
    check_shape("a", np.zeros((3, 4)), (None, 4), np.float64)
    with pytest.raises(ValueError, match=r"a: expected shape \(\*, 3\)"):
        check_shape("a", np.zeros((3, 4)), (None, 3))
    with pytest.raises(ValueError, match="expected numpy array"):
        check_shape("a", [1, 2], (2,))


def test_intrinsics_with_implausible_focal_lengths_are_an_error_naming_them():
    from core.frames import FrameError, Intrinsics

    ok = Intrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    assert ok.validate("x") is ok
    Intrinsics(0.05 * 640, 0.05 * 480, 319.5, 239.5, 640, 480).validate()  # 170-degree fish-eye
    Intrinsics(20 * 640, 20 * 480, 319.5, 239.5, 640, 480).validate()  # 3-degree telephoto
    for fx, fy in ((1e9, 525.0), (525.0, 1e-3), (0.04 * 640, 525.0), (525.0, 21 * 480)):
        with pytest.raises(FrameError, match=r"meta\.json: focal lengths .* implausible"):
            Intrinsics(fx, fy, 319.5, 239.5, 640, 480).validate("meta.json")
