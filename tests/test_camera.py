"""Camera model: intrinsics follow resize/crop/flip of real image operations; distortion round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pseudo_rgbd.camera import Camera

CAM = Camera(520.0, 515.0, 318.3, 242.7, 640, 480)
DIST = (-0.28, 0.09, 0.0012, -0.0007, -0.01)


def _blob_image(w, h, uv, sigma=6.0):
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.exp(-((u - uv[0]) ** 2 + (v - uv[1]) ** 2) / (2 * sigma**2)).astype(np.float32)


def _centroid(img):
    img = img.astype(np.float64)
    v, u = np.mgrid[: img.shape[0], : img.shape[1]]
    return np.array([(img * u).sum(), (img * v).sum()]) / img.sum()


@pytest.mark.parametrize("size,interp", [((320, 240), cv2.INTER_AREA), ((416, 128), cv2.INTER_LINEAR),
                                         ((1000, 700), cv2.INTER_LINEAR)])
def test_scaled_matches_cv2_resize(size, interp):
    """A point's blob in the resized image sits where the scaled camera projects the point."""
    X = np.array([[0.31, -0.12, 2.0]])
    uv, _ = CAM.project(X)
    img = _blob_image(640, 480, uv[0], sigma=12.0)
    small = cv2.resize(img, size, interpolation=interp)
    cam_s = CAM.scaled(*size)
    uv_s, _ = cam_s.project(X)
    assert cam_s.size == size
    assert np.allclose(_centroid(small), uv_s[0], atol=0.03)


def test_scaled_round_trip_and_bf():
    cam = Camera(707.0912, 707.0912, 601.8873, 183.1104, 1226, 370, bf=379.8145)
    back = cam.scaled(416, 128).scaled(1226, 370)
    assert np.allclose(back.K, cam.K) and back.size == cam.size and back.bf == pytest.approx(cam.bf)
    s = cam.scaled(613, 185)
    assert s.bf == pytest.approx(379.8145 / 2) and s.fx == pytest.approx(707.0912 / 2)
    # the baseline in metres (bf / fx) does not change with the resize
    assert s.bf / s.fx == pytest.approx(cam.bf / cam.fx)


def test_cropped_matches_array_crop():
    X = np.array([[0.2, 0.1, 1.5], [-0.3, -0.2, 3.0]])
    x0, y0, w, h = 40, 25, 500, 400
    img = _blob_image(640, 480, CAM.project(X[:1])[0][0])
    crop = img[y0:y0 + h, x0:x0 + w]
    cam_c = CAM.cropped(x0, y0, w, h)
    assert cam_c.size == (w, h)
    assert np.allclose(_centroid(crop), cam_c.project(X[:1])[0][0], atol=1e-3)
    assert np.allclose(cam_c.project(X)[0], CAM.project(X)[0] - [x0, y0])
    with pytest.raises(ValueError, match="outside image"):
        CAM.cropped(200, 0, 500, 480)


def test_flipped_matches_mirrored_image():
    X = np.array([[0.25, -0.1, 2.0]])
    img = _blob_image(640, 480, CAM.project(X)[0][0])
    mirrored = img[:, ::-1]
    X_m = X * [-1, 1, 1]  # the mirrored camera sees the point at -x
    assert np.allclose(_centroid(mirrored), CAM.flipped().project(X_m)[0][0], atol=1e-3)
    assert CAM.flipped().flipped() == CAM


def test_project_backproject_round_trip():
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, (50, 2)), rng.uniform(0.5, 10, 50)]
    uv, z = CAM.project(X)
    assert np.allclose(CAM.unproject(uv, z), X)
    D = rng.uniform(0.5, 5, (480, 640))
    P = CAM.backproject_depth(D)
    v, u = 123, 456
    assert np.allclose(P[v, u], CAM.unproject(np.array([[u, v]], float), np.array([D[v, u]]))[0])
    assert np.allclose(CAM.project(P.reshape(-1, 3))[0].reshape(480, 640, 2)[v, u], [u, v])


def test_from_K():
    K = np.array([[585.0, 0, 320], [0, 586, 240], [0, 0, 1]])
    cam = Camera.from_K(K, 640, 480, fps=30.0)
    assert np.array_equal(cam.K, K) and cam.size == (640, 480) and cam.fps == 30.0 and not cam.has_distortion


def test_undistort_points_inverts_opencv_distortion():
    cam = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, 640, 480, dist=DIST)
    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-0.5, 0.5, (200, 2)), np.ones(200)]  # rays within the 640x480 field of view
    ideal, _ = cam.project(X)
    distorted, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    distorted = distorted.reshape(-1, 2)
    assert np.abs(distorted - ideal).max() > 5.0  # the distortion is not negligible
    assert np.allclose(cam.undistort_points(distorted), ideal, atol=1e-6)
    assert np.array_equal(CAM.undistort_points(ideal), ideal)  # no distortion: identity


def test_undistort_maps_point_to_distorted_pixels():
    cam = Camera(CAM.fx, CAM.fy, CAM.cx, CAM.cy, 640, 480, dist=DIST)
    mx, my = cam.undistort_maps()
    assert mx.shape == (480, 640) and my.shape == (480, 640)
    v, u = np.mgrid[0:480:37, 0:640:53]
    rays = np.c_[(u.ravel() - cam.cx) / cam.fx, (v.ravel() - cam.cy) / cam.fy, np.ones(u.size)]
    dist_uv, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    got = np.c_[mx[v, u].ravel(), my[v, u].ravel()]
    assert np.allclose(got, dist_uv.reshape(-1, 2), atol=1e-2)
    # remapping a distorted image of a point puts the point at its pinhole projection
    X = np.array([[0.35, 0.25, 1.0]])
    d_uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist_coeffs)
    distorted_img = _blob_image(640, 480, d_uv.reshape(2), sigma=3.0)
    undist = cv2.remap(distorted_img, mx, my, cv2.INTER_LINEAR)
    peak = np.array(np.unravel_index(np.argmax(undist), undist.shape)[::-1], float)
    assert np.allclose(peak, cam.project(X)[0][0], atol=1.0)
    assert cam.undistorted().dist == (0.0,) * 5 and cam.undistorted().K.tolist() == cam.K.tolist()


def test_register_depth_from_a_narrower_depth_camera(tmp_path):
    """A depth camera with fx 585 seen through a colour camera with fx 525 (same centre): a point keeps its
    depth and lands where the colour camera projects it; borders outside the depth view get 0."""
    from pseudo_rgbd.camera.calib import load_calibration, write_plain_yaml

    cam = Camera(525.0, 525.0, 320.0, 240.0, 640, 480, depth_K=(585.0, 585.0, 320.0, 240.0))
    depth = np.zeros((480, 640), np.float32)
    X = np.array([0.3, -0.2, 2.0])  # a camera-frame point
    ud, vd = 585 * X[0] / X[2] + 320, 585 * X[1] / X[2] + 240
    depth[int(round(vd)) - 3:int(round(vd)) + 4, int(round(ud)) - 3:int(round(ud)) + 4] = 2.0
    reg = cam.register_depth(depth)
    uc, vc = 525 * X[0] / X[2] + 320, 525 * X[1] / X[2] + 240
    assert reg[int(round(vc)), int(round(uc))] == 2.0
    assert reg[int(round(vd)), int(round(ud))] == 0.0  # not at the depth camera's pixel
    full = cam.register_depth(np.ones((480, 640), np.float32))
    assert full[240, 320] == 1 and full[240, 2] == 0 and full[240, 637] == 0 and full[2, 320] == 0
    assert Camera(525.0, 525.0, 320.0, 240.0, 640, 480).register_depth(depth) is depth
    # the calibration round trip keeps depth_K; scaling scales it like K
    write_plain_yaml(cam, tmp_path / "c.yaml")
    back = load_calibration(tmp_path / "c.yaml")
    assert back.depth_K == cam.depth_K
    half = cam.scaled(320, 240)
    assert half.depth_K[0] == pytest.approx(292.5) and half.depth_K[2] == pytest.approx(159.75)


def _box_scene_depth(fx, cx, cy, t, w=640, h=480):
    """Exact depth seen by a camera (fx = fy, centre cx, cy) placed at -t in the depth camera's frame
    (X = X_depth + t): a wall at z = 2 m and a 0.4 m box face at z = 1 m centred on the depth camera's axis."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.full((h, w), 2.0)
    for z in (1.0,):  # the box face occludes the wall
        xd = (u - cx) / fx * z - t[0]
        yd = (v - cy) / fx * z - t[1]
        out[(np.abs(xd) <= 0.2) & (np.abs(yd) <= 0.2)] = z
    return out


def test_register_depth_with_a_baseline_moves_depth_edges_to_the_colour_view():
    """Kinect-like rig: depth camera fx 585, colour camera fx 525 2.5 cm beside it. The splatting
    registration reproduces the depth the colour camera sees (box edges shifted by fx*b/z); the
    same-centre lookup misplaces a band along the box's vertical edges."""
    t = (-0.025, 0.0, 0.0)
    depth = _box_scene_depth(585.0, 320.0, 240.0, (0.0, 0.0, 0.0)).astype(np.float32)
    truth = _box_scene_depth(525.0, 320.0, 240.0, t)
    cam = Camera(525.0, 525.0, 320.0, 240.0, 640, 480, depth_K=(585.0, 585.0, 320.0, 240.0), depth_t=t)
    reg = cam.register_depth(depth)
    inner = np.zeros_like(truth, bool)
    inner[40:440, 60:580] = True  # inside the depth camera's view
    right = np.abs(reg - truth) < 1e-5
    hole = reg == 0  # wall the depth camera cannot see behind the box: no depth rather than a wrong one
    assert (right | hole)[inner].mean() > 0.998  # up to a pixel column of rounding along the box edges
    assert hole[inner].sum() < 1.2 * 525 * 0.025 * (1 / 1.0 - 1 / 2.0) * 211  # the disoccluded band only
    near = inner & (truth == 1.0)
    assert right[near].mean() > 0.995  # the box face itself, not just the wall
    same_centre = Camera(525.0, 525.0, 320.0, 240.0, 640, 480, depth_K=(585.0, 585.0, 320.0, 240.0))
    wrong = np.abs(same_centre.register_depth(depth) - truth) >= 1e-5
    assert wrong[inner].sum() > 2000  # ~ (13 + 6.6 px) x 210 rows misplaced
    assert cam.flipped().depth_t == (0.025, 0.0, 0.0)


def test_depth_baseline_calibration_round_trip(tmp_path):
    from pseudo_rgbd.camera.calib import load_calibration, write_plain_yaml
    from pseudo_rgbd.errors import CalibrationError

    cam = Camera(525.0, 525.0, 320.0, 240.0, 640, 480, depth_K=(585.0, 585.0, 320.0, 240.0),
                 depth_t=(-0.025, 0.0, 0.001))
    write_plain_yaml(cam, tmp_path / "c.yaml")
    assert load_calibration(tmp_path / "c.yaml").depth_t == cam.depth_t
    p = tmp_path / "bad.yaml"
    p.write_text("fx: 525\nfy: 525\ncx: 320\ncy: 240\nwidth: 640\nheight: 480\ndepth_tx: -0.025\n")
    with pytest.raises(CalibrationError, match="depth_fx"):
        load_calibration(p)


def test_partial_depth_intrinsics_is_a_clear_error(tmp_path):
    from pseudo_rgbd.camera.calib import load_calibration
    from pseudo_rgbd.errors import CalibrationError

    p = tmp_path / "c.yaml"
    p.write_text("fx: 525\nfy: 525\ncx: 320\ncy: 240\nwidth: 640\nheight: 480\ndepth_fx: 585\n")
    with pytest.raises(CalibrationError, match="depth_fy"):
        load_calibration(p)
