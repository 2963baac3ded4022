"""Synthetic sequences: determinism, exact depth, multi-view consistency, paths, ORB corners,
moving objects, writers/readers round trips, CLI."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest

from pseudo_rgbd.cli.main import main as cli_main
from pseudo_rgbd.geometry.transforms import inv_T, rotation_angle
from pseudo_rgbd.io.sequences import open_sequence
from pseudo_rgbd.io.trajectory import read_trajectory
from pseudo_rgbd.synth import generate, write_tum_folder, write_video
from pseudo_rgbd.synth.paths import room_path
from pseudo_rgbd.synth.scene import Mesh


@pytest.fixture(scope="module")
def room():
    return generate("room", 300, seed=0)


@pytest.fixture(scope="module")
def room_moving():
    return generate("room", 300, seed=0, moving_objects=3)


@pytest.fixture(scope="module")
def street():
    return generate("street", 100, seed=0, moving_objects=2)


def world_points(seq, i, mask=None):
    """World points (N,3) of the valid pixels (depth > 0, and ``mask``) of frame i, with their depths."""
    f = seq[i]
    valid = f.depth > 0 if mask is None else (f.depth > 0) & mask
    Xc = seq.camera.backproject_depth(f.depth.astype(np.float64))[valid]
    return Xc @ f.pose_gt[:3, :3].T + f.pose_gt[:3, 3], f.depth[valid].astype(np.float64), valid


def on_mesh(points: np.ndarray, mesh: Mesh, tol: np.ndarray, bary_eps: float = 1e-6) -> np.ndarray:
    """(N,) bool: the point lies (float64, within tol metres of the plane) inside some triangle of mesh."""
    V, F = mesh.vertices, mesh.triangles
    a, e0, e1 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    n = np.cross(e0, e1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
    den = d00 * d11 - d01 * d01
    out = np.zeros(len(points), bool)
    for s in range(0, len(points), 64):
        p = points[s:s + 64, None, :] - a[None]  # (P,F,3)
        dist = np.abs((p * n).sum(-1))
        d20, d21 = (p * e0).sum(-1), (p * e1).sum(-1)
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        inside = (bv >= -bary_eps) & (bw >= -bary_eps) & (bv + bw <= 1 + bary_eps)
        out[s:s + 64] = np.any(inside & (dist <= tol[s:s + 64, None]), axis=1)
    return out


# ----------------------------------------------------------------------------- determinism


def test_same_seed_same_frames_other_seed_differs():
    a = generate("room", 20, width=160, height=120, seed=0, moving_objects=1)
    b = generate("room", 20, width=160, height=120, seed=0, moving_objects=1)
    c = generate("room", 20, width=160, height=120, seed=1, moving_objects=1)
    fa, fb, fc = a[7], b[7], c[7]
    assert np.array_equal(fa.image, fb.image) and np.array_equal(fa.depth, fb.depth)
    assert np.array_equal(a.moving_mask(7), b.moving_mask(7))
    assert np.array_equal(a.gt_poses(), b.gt_poses())
    assert np.abs(fa.image.astype(int) - fc.image).mean() > 10
    assert not np.allclose(a.gt_poses(), c.gt_poses())
    # the sequence pickles (DataLoader workers) and renders the same frame after unpickling
    assert np.array_equal(pickle.loads(pickle.dumps(a))[7].image, fa.image)


def test_street_deterministic():
    a = generate("street", 5, width=96, height=64, seed=3)[4]
    b = generate("street", 5, width=96, height=64, seed=3)[4]
    assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth)


# ----------------------------------------------------------------------------- exact depth


def test_room_depth_lies_on_walls_floor_ceiling(room):
    """Every pixel of the closed room has depth; wall/floor/ceiling pixels satisfy their plane equation."""
    hx, hy, H = room.scene.extent
    names = [o.name for o in room.scene.objects]
    planes = {"floor": (2, 0.0), "ceiling": (2, H), "wall0": (1, -hy), "wall1": (0, hx), "wall2": (1, hy),
              "wall3": (0, -hx)}
    for i in (0, 150):
        X, z, valid = world_points(room, i)
        assert valid.all(), "the room is closed: every ray hits"
        obj = room.render(i).object_id[valid]
        checked = 0
        for name, (axis, value) in planes.items():
            m = obj == names.index(name)
            checked += m.sum()
            if m.any():
                assert np.abs(X[m, axis] - value).max() < 1e-6 + 1e-7 * z[m].max(), name
        assert checked > 0.3 * len(obj)


@pytest.mark.parametrize("kind", ["room", "street"])
def test_depth_backprojects_onto_scene_mesh(kind, room, street):
    """Back-projected pixels (camera + gt pose + depth) lie on the scene's triangles (float64 check)."""
    seq = room if kind == "room" else street
    mesh, owner = seq.scene.static_mesh()
    rng = np.random.default_rng(0)
    for i in (0, 41):
        X, z, valid = world_points(seq, i, ~seq.moving_mask(i))
        obj = seq.render(i).object_id[valid]
        pick = rng.choice(len(X), 400, replace=False)
        ok = np.zeros(len(pick), bool)
        for o in np.unique(obj[pick]):  # search the triangles of the object hit (a wrong id can only fail)
            sel = obj[pick] == o
            sub = Mesh(mesh.vertices, mesh.triangles[owner == o])
            ok[sel] = on_mesh(X[pick][sel], sub, 1e-6 + 2e-7 * z[pick][sel], bary_eps=1e-5)
        assert ok.mean() >= 0.995, f"{kind} frame {i}: {ok.mean():.4f} of the points on the mesh"
    # the street has sky: no hit -> depth 0 exactly, and the top of the image is mostly sky
    if kind == "street":
        d = seq[0].depth
        assert (d == 0).mean() > 0.05 and (d[0] == 0).mean() > 0.3


@pytest.mark.parametrize("kind,gap", [("room", 5), ("street", 2)])
def test_multiview_depth_consistency(kind, gap, room, street):
    """A pixel of frame i, back-projected and projected into frame j, meets frame j's depth there."""
    seq = room if kind == "room" else street
    cam = seq.camera
    i, j = 20, 20 + gap
    rj = seq.render(j)
    X, _, _ = world_points(seq, i, ~seq.moving_mask(i))
    X = X[::3]
    Xj = X @ inv_T(seq[j].pose_gt)[:3, :3].T + inv_T(seq[j].pose_gt)[:3, 3]
    uv, zp = cam.project(Xj)
    inside = (zp > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < cam.width - 1) & (uv[:, 1] < cam.height - 1)
    uv, zp = uv[inside], zp[inside]
    u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    fu, fv = uv[:, 0] - u0, uv[:, 1] - v0
    D, obj = rj.depth.astype(np.float64), rj.object_id
    nb = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
    d4 = np.stack([D[v, u] for v, u in nb], 1)
    o4 = np.stack([obj[v, u] for v, u in nb], 1)
    smooth = (d4.min(1) > 0) & (o4 == o4[:, :1]).all(1) & (d4.max(1) < 1.05 * d4.min(1))
    smooth &= ~np.stack([rj.moving_mask[v, u] for v, u in nb], 1).any(1)
    w4 = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], 1)
    # inverse depth is affine in the pixel coordinates on a plane: bilinear interpolation is exact there
    zi = 1.0 / (w4 * (1.0 / np.where(d4 > 0, d4, 1.0))).sum(1)
    rel = np.abs(zp - zi)[smooth] / zi[smooth]
    assert smooth.sum() > 0.3 * len(X)
    assert np.median(rel) < 1e-5
    assert (rel < 1e-3).mean() > 0.9, f"only {(rel < 1e-3).mean():.3f} consistent (occlusions allowed for 10%)"


# ----------------------------------------------------------------------------- paths


def _yaw(R):
    return np.arctan2(R[..., 1, 2], R[..., 0, 2])  # heading of the optical axis (camera z) in the z-up world


def test_room_path_closed_loop_strong_rotation(room):
    P = room.gt_poses()
    t = P[:, :3, 3]
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    assert 0.02 <= np.median(steps) <= 0.05 and steps.max() < 0.08
    length = steps.sum()
    assert np.linalg.norm(t[-1] - t[0]) <= 2 * steps.max() < 0.02 * length
    assert rotation_angle(P[-1, :3, :3].T @ P[0, :3, :3]) <= 2 * max(
        rotation_angle(P[k, :3, :3].T @ P[k + 1, :3, :3]) for k in range(len(P) - 1))
    # look direction relative to the walking direction sweeps more than +-50 deg; yaw range > 60 deg
    vel = np.gradient(t, axis=0)
    rel = np.angle(np.exp(1j * (_yaw(P[:, :3, :3]) - np.arctan2(vel[:, 1], vel[:, 0]))))
    assert np.rad2deg(rel.max() - rel.min()) > 100
    yaw = np.unwrap(_yaw(P[:, :3, :3]))
    assert np.rad2deg(yaw.max() - yaw.min()) > 60
    # pitch/roll wobble: the optical axis leaves the horizontal by several degrees
    pitch = np.rad2deg(np.arcsin(-P[:, 2, 2]))
    assert pitch.max() - pitch.min() > 10
    # still a handheld (smooth) motion: < 6 deg between consecutive frames
    assert max(rotation_angle(P[k, :3, :3].T @ P[k + 1, :3, :3]) for k in range(len(P) - 1)) < np.deg2rad(6)


def test_room_path_long_sequences_lap_and_close():
    P = room_path(700, seed=2)
    t = P[:, :3, 3]
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    assert 0.02 <= np.median(steps) <= 0.05
    assert np.linalg.norm(t[-1] - t[0]) <= 2 * steps.max()
    assert np.abs(t[:, :2]).max() < 2.0  # stays inside the room, clear of the walls


def test_street_path_drives_forward(street):
    P = street.gt_poses()
    t = P[:, :3, 3]
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    assert np.allclose(steps, 1.0, atol=0.02)  # ~1 m per frame at 10 fps
    fwd = P[:-1, :3, 2]  # optical axes
    assert ((np.diff(t, axis=0) * fwd).sum(1) > 0.98).all()  # moving along the optical axis
    assert np.abs(t[:, 2] - 1.65).max() < 0.05
    assert street.fps == 10 and np.isclose(street[10].timestamp, 1.0)


# ----------------------------------------------------------------------------- ORB corners


def _grid(kp, x0, y0, x1, y1):
    g = np.zeros((4, 4), int)
    for k in kp:
        u, v = k.pt
        if x0 <= u < x1 and y0 <= v < y1:
            g[int((v - y0) * 4 / (y1 - y0)), int((u - x0) * 4 / (x1 - x0))] += 1
    return g


def test_orb_finds_many_well_spread_corners(room, street):
    w, h = room.camera.size
    for i in (0, 75, 150, 225):
        kp = cv2.ORB_create(1000).detect(cv2.cvtColor(room[i].image, cv2.COLOR_RGB2GRAY), None)
        assert len(kp) > 500
        assert (_grid(kp, 0, 0, w, h) > 0).sum() >= 15
        # every cell of the area ORB can detect in (edgeThreshold 31 px from the border)
        assert (_grid(kp, 31, 31, w - 31, h - 31) > 0).all()
    for i in (0, 50):
        kp = cv2.ORB_create(1000).detect(cv2.cvtColor(street[i].image, cv2.COLOR_RGB2GRAY), None)
        assert len(kp) > 500
        assert (_grid(kp, 0, 0, w, h)[1:] > 0).sum() >= 11  # below the sky


# ----------------------------------------------------------------------------- moving objects


def test_moving_objects_masks_depth_and_motion(room, room_moving):
    masks = [room_moving.moving_mask(i) for i in range(0, 300, 25)]
    assert sum(m.any() for m in masks) >= 3
    assert not any(room.moving_mask(i).any() for i in (0, 100))
    n_static = len(room_moving.scene.objects)
    checked = 0
    for i in range(0, 300, 25):
        r = room_moving.render(i)
        m = r.moving_mask
        if not m.any():
            continue
        # moving objects are in front of the static scene, which is unchanged by them
        assert (r.depth[m] < r.static_depth[m] - 1e-3).all()
        static = room.render(i)
        assert np.array_equal(static.depth, r.static_depth)
        assert np.array_equal(static.image[~m], r.image[~m])
        # moving pixels lie on their object's surface, in the object's frame at time i / fps
        X, z, _ = world_points(room_moving, i, m)
        k = r.object_id[m] - n_static
        for obj in np.unique(k):
            mv = room_moving.scene.moving[obj]
            T_ow = inv_T(mv.motion.pose(room_moving.timestamp(i)))
            Xo = X[k == obj] @ T_ow[:3, :3].T + T_ow[:3, 3]
            assert on_mesh(Xo[:300], mv.mesh, 1e-6 + 2e-7 * z[k == obj][:300], bary_eps=1e-5).mean() > 0.99
            checked += 1
    assert checked >= 3
    # objects really move: the same object's pose changes between frames
    mv = room_moving.scene.moving[0].motion
    assert np.linalg.norm(mv.pose(1.0)[:3, 3] - mv.pose(0.0)[:3, 3]) > 0.2


def test_street_moving_car_ahead(street):
    m = street.moving_mask(0)
    r = street.render(0)
    assert m.sum() > 50 and (r.depth[m] < r.static_depth[m] - 1e-3).all()


# ----------------------------------------------------------------------------- writers


def test_tum_folder_roundtrip(tmp_path):
    seq = generate("room", 6, width=160, height=120, seed=4, moving_objects=2)
    write_tum_folder(seq, tmp_path, progress=False)
    back = open_sequence(tmp_path)
    assert len(back) == 6
    assert back.camera.K.tolist() == seq.camera.K.tolist() and back.camera.size == (160, 120)
    assert back.camera.depth_map_factor == 5000
    for k in (0, 5):
        a, b = seq[k], back[k]
        assert np.array_equal(a.image, b.image)
        assert np.abs(a.depth - b.depth).max() <= 0.5 / 5000 + 1e-6
        assert np.allclose(a.pose_gt, b.pose_gt, atol=1e-9)
        assert abs(a.timestamp - b.timestamp) < 1e-6
        mask = cv2.imread(str(tmp_path / "masks" / f"{round(seq.timestamp(k), 6):.6f}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(mask > 0, seq.moving_mask(k))
    assert np.allclose(back.gt_poses(), seq.gt_poses(), atol=1e-9)


def test_tum_folder_street_keeps_far_depth(tmp_path):
    seq = generate("street", 2, width=96, height=64, seed=0)
    write_tum_folder(seq.select("1:2"), tmp_path, progress=False)
    back = open_sequence(tmp_path)
    assert len(back) == 1 and back.camera.depth_map_factor == 256
    a, b = seq[0], back[0]  # seq is now restricted to source frame 1
    assert a.index == 1 and np.isclose(b.timestamp, 0.1)
    assert a.depth.max() > 20  # beyond the 13.1 m a x5000 PNG can hold
    ok = a.depth < 65535 / 256
    assert np.abs(a.depth - b.depth)[ok].max() <= 0.5 / 256 + 1e-6


@pytest.mark.parametrize("size", [(160, 120), (81, 61)])
def test_video_roundtrip(tmp_path, size):
    seq = generate("room", 10, width=size[0], height=size[1], seed=5)
    path = write_video(seq, tmp_path, progress=False)
    even = (size[0] + size[0] % 2, size[1] + size[1] % 2)
    back = open_sequence(path, calib=tmp_path / "cam.yaml")
    assert len(back) == 10 and back.camera.size == even
    assert (back.camera.fx, back.camera.cx, back.camera.cy) == (seq.camera.fx, seq.camera.cx, seq.camera.cy)
    frames = list(back)
    assert all(f.image.shape == (even[1], even[0], 3) for f in frames)
    err = np.mean([np.mean((f.image[: size[1], : size[0]].astype(float) - seq[f.index].image) ** 2) for f in frames])
    assert 10 * np.log10(255**2 / err) > 22  # lossy mp4v, but the same pictures
    gt = read_trajectory(tmp_path / "groundtruth.txt")
    assert np.allclose(gt.poses, seq.gt_poses(), atol=1e-9) and np.allclose(gt.stamps, np.arange(10) / 30, atol=1e-6)


def test_cli_synth(tmp_path, capsys):
    rc = cli_main(["synth", "street", "--out", str(tmp_path / "s"), "--frames", "3", "--size", "64x48",
                   "--moving", "1", "--format", "both"])
    assert rc == 0
    tum = open_sequence(tmp_path / "s")
    assert len(tum) == 3 and tum.camera.size == (64, 48) and tum.camera.fps == 10
    assert len(open_sequence(tmp_path / "s" / "video.mp4")) == 3
    assert (tmp_path / "s" / "masks").is_dir()
    # 'both' needs an even size (the padded video would not match the TUM images): a one-line error
    assert cli_main(["synth", "room", "--out", str(tmp_path / "o"), "--frames", "2", "--size", "65x48"]) == 1
    assert "must be even" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["synth", "room", "--out", str(tmp_path / "x"), "--size", "big"])


def test_handheld_path_fast_rotation_little_translation():
    from pseudo_rgbd.synth.paths import handheld_path

    for seed in range(3):
        P = handheld_path(300, seed)
        assert np.allclose(P, handheld_path(300, seed))  # a pure function of (n, seed)
        R, t = P[:, :3, :3], P[:, :3, 3]
        step = np.rad2deg([rotation_angle(R[k].T @ R[k + 1]) for k in range(len(P) - 1)])
        assert 1.5 <= step.mean() <= 2.0 and step.max() < 3.0  # ~1.7 deg per frame, ~50 deg/s at 30 fps
        yaw = np.rad2deg(np.unwrap(_yaw(R)))
        pitch = np.rad2deg(np.arcsin(-R[:, 2, 2]))
        assert yaw.max() - yaw.min() > 60 and pitch.max() - pitch.min() > 20
        speed = np.linalg.norm(np.diff(t, axis=0), axis=1) * 30.0
        assert speed.mean() < 0.08 and np.ptp(t, axis=0).max() < 0.15  # a few cm/s, a few cm in all
        assert 0.5 < np.linalg.norm(t[:, :2], axis=1).min() and np.abs(t[:, :2]).max() < 2.0  # clear of pillar, walls


def test_handheld_sequence_renders_the_room():
    seq = generate("handheld", 4, 80, 60, seed=1)
    assert seq.kind == "handheld" and seq.scene.kind == "room" and seq.path.startswith("synth:handheld:")
    f = seq[0]
    assert f.image.shape == (60, 80, 3) and np.isfinite(f.depth).all() and 0.2 < np.median(f.depth) < 6.0
