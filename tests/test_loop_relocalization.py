"""Relocalisation: PnP RANSAC + refinement recovers a known pose; database-driven relocalize()."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.slam.loop.database import KeyframeDatabase
from pseudo_rgbd.slam.loop.relocalization import RelocKeyframe, pnp_ransac, refine_pose_lm, relocalize
from pseudo_rgbd.slam.loop.vocabulary import train_vocabulary

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
SIZE = (640, 480)


def _project(T_cw, Xw):
    Xc = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv = np.c_[K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2], K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]]
    vis = (Xc[:, 2] > 0.3) & (uv[:, 0] >= 0) & (uv[:, 0] < SIZE[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < SIZE[1])
    return uv, vis


def _noisy(desc, rng, flips=6):
    bits = np.unpackbits(desc, axis=1)
    for r in range(len(bits)):
        bits[r, rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1)


def _err(T, T_ref):
    return np.linalg.norm(T[:3, 3] - T_ref[:3, 3]), np.rad2deg(rotation_angle(T[:3, :3].T @ T_ref[:3, :3]))


def test_pnp_ransac_recovers_a_known_pose_with_outliers():
    rng = np.random.default_rng(0)
    Xw = rng.uniform([-3, -2, 2], [3, 2, 8], (300, 3))
    T_wc = make_T(so3_exp([0.05, -0.2, 0.1]), [0.3, -0.2, 0.5])
    uv, vis = _project(inv_T(T_wc), Xw)
    Xw, uv = Xw[vis], uv[vis] + rng.normal(0, 0.5, (vis.sum(), 2))
    out = rng.permutation(len(uv))[: len(uv) * 4 // 10]
    uv[out] = rng.uniform([0, 0], SIZE, (len(out), 2))
    T_cw, inl = pnp_ransac(Xw, uv, K)
    T_cw, inl = refine_pose_lm(T_cw, Xw, uv, K, 3.0)
    et, er = _err(inv_T(T_cw), T_wc)
    assert et < 0.02 and er < 0.3
    truth = np.ones(len(uv), bool)
    truth[out] = False
    assert (inl & truth).sum() >= 0.95 * truth.sum() and (inl & ~truth).sum() <= 3


def test_relocalize_finds_the_keyframe_and_the_pose_through_the_database():
    rng = np.random.default_rng(1)
    places = []  # three separate places, each with its own points and descriptors
    for p in range(3):
        Xw = rng.uniform([-3, -2, 3], [3, 2, 7], (400, 3)) + [20.0 * p, 0, 0]
        places.append((Xw, rng.integers(0, 256, (400, 32), dtype=np.uint8)))
    all_desc = np.concatenate([d for _, d in places])
    voc = train_vocabulary(np.concatenate([_noisy(all_desc, rng) for _ in range(3)]),
                           np.repeat(np.arange(3 * 3), 400), k=8, levels=3, seed=0)
    db = KeyframeDatabase()
    kfs = {}
    for p, (Xw, desc) in enumerate(places):
        T_wk = make_T(np.eye(3), [20.0 * p, 0, 0])
        _, vis = _project(inv_T(T_wk), Xw)
        d = _noisy(desc[vis], rng)
        bow, nodes = voc.transform(d)
        db.add(p, bow)
        kfs[p] = RelocKeyframe(p, d, Xw[vis], nodes)
    # the lost frame: at place 1, moved 0.4 m and turned 10 deg from its keyframe
    Xw, desc = places[1]
    T_wc = make_T(so3_exp([0.0, 0.17, 0.02]), [20.3, 0.1, 0.25])
    uv, vis = _project(inv_T(T_wc), Xw)
    uv = uv[vis] + rng.normal(0, 0.5, (vis.sum(), 2))
    d = _noisy(desc[vis], rng)
    clutter = rng.integers(0, 256, (200, 32), dtype=np.uint8)
    d = np.concatenate([d, clutter])
    uv = np.concatenate([uv, rng.uniform([0, 0], SIZE, (200, 2))])
    bow, nodes = voc.transform(d)
    r = relocalize(d, uv, K, SIZE, bow, db, kfs.get, covis={}, nodes=nodes)
    assert r is not None and r.kf_id == 1
    et, er = _err(r.T_wc, T_wc)
    assert et < 0.02 and er < 0.3
    assert r.n_inliers >= 50 and (r.point_ids == -1).all() and len(r.point_ids) == len(r.kp_idx)
    # a frame of an unknown place does not relocalise
    Xo = rng.uniform([-3, -2, 3], [3, 2, 7], (400, 3))
    uv_o, vis_o = _project(np.eye(4), Xo)
    d_o = rng.integers(0, 256, (vis_o.sum(), 32), dtype=np.uint8)
    b_o, n_o = voc.transform(d_o)
    assert relocalize(d_o, uv_o[vis_o], K, SIZE, b_o, db, kfs.get, covis={}, nodes=n_o) is None
