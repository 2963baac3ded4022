#!/usr/bin/env python
"""Offline place-recognition / loop-verification / relocalisation check on real data (issue 5).

For every STEP-th frame, the BoW database holds the earlier sampled frames except the last EXCLUDE;
the top candidate is a true revisit when the ground-truth poses are within 0.5 m and 30 deg. Reports
precision / recall of the top candidate (score thresholds), query time, how many top-K candidates
pass 3D-3D verification (true / false), and PnP relocalisation against the top candidate.

Depth for verification: the sensor depth (7-Scenes); for KITTI (no depth) keypoint depth is
triangulated from the neighbouring frames with the ground-truth poses (an ideal depth network).

    .venv/bin/python tools/eval_place_recognition.py --vocab models/vocab/orb_k10_L5.npz --dataset 7scenes
    .venv/bin/python tools/eval_place_recognition.py --vocab models/vocab/orb_k10_L5.npz --dataset kitti --step 5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pseudo_rgbd.geometry.transforms import inv_T, rotation_angle  # noqa: E402
from pseudo_rgbd.io.sequences import open_sequence  # noqa: E402
from pseudo_rgbd.paths import data_dir  # noqa: E402
from pseudo_rgbd.slam.loop.database import KeyframeDatabase  # noqa: E402
from pseudo_rgbd.slam.loop.relocalization import RelocKeyframe, relocalize_against  # noqa: E402
from pseudo_rgbd.slam.loop.verification import KeyframeFeatures, VerifyParams, verify_loop  # noqa: E402
from pseudo_rgbd.slam.loop.vocabulary import Vocabulary  # noqa: E402
from pseudo_rgbd.slam.orb_extractor import OrbExtractor  # noqa: E402

CACHE = Path("/tmp/pseudo_rgbd_loop_eval")


def dataset_path(name: str) -> Path:
    if name == "7scenes":
        return data_dir() / "7scenes-redkitchen"
    return data_dir() / "kitti-odometry" / "sequences" / "07"


def load_features(name: str, step: int, n_features: int) -> dict:
    """ORB features (+ per-keypoint depth, gt pose) of every step-th frame, cached under /tmp."""
    CACHE.mkdir(parents=True, exist_ok=True)
    f = CACHE / f"{name}_s{step}_n{n_features}.npz"
    if f.exists():
        z = np.load(f, allow_pickle=True)
        return z["data"].item()
    seq = open_sequence(dataset_path(name))
    cam = seq.camera
    ext = OrbExtractor(n_features)
    frames = []
    idx = list(range(0, len(seq), step))
    feats_all: dict[int, object] = {}

    def feats(i):
        if i not in feats_all:
            fd = seq[i]
            g = cv2.cvtColor(fd.image, cv2.COLOR_RGB2GRAY) if fd.image.ndim == 3 else fd.image
            feats_all[i] = (ext.extract(g, cam), fd)
        return feats_all[i]

    for i in idx:
        ft, fd = feats(i)
        uv = ft.uv_un
        if fd.depth is not None:
            D = fd.depth
            iu = np.clip(np.rint(ft.uv[:, 0]).astype(int), 0, D.shape[1] - 1)
            iv = np.clip(np.rint(ft.uv[:, 1]).astype(int), 0, D.shape[0] - 1)
            z = D[iv, iu].astype(np.float64)
            z[~(z > 0.1)] = np.nan
        else:
            z = triangulated_depth(i, ft, fd.pose_gt, feats, len(seq), cam.K)
        frames.append({"index": i, "uv": uv, "desc": ft.desc, "z": z, "T": fd.pose_gt})
    data = {"frames": frames, "K": cam.K, "size": (cam.width, cam.height)}
    np.savez(f, data=np.array(data, dtype=object))
    return data


def triangulated_depth(i: int, ft, T_wi: np.ndarray, feats, n: int, K: np.ndarray) -> np.ndarray:
    """Keypoint depth of frame i from ORB matches to frames i-2 / i+2, triangulated with gt poses."""
    z = np.full(len(ft.uv), np.nan)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    P_i = K @ inv_T(T_wi)[:3]
    for j in (i + 2, i - 2, i + 4, i - 4):
        if not 0 <= j < n:
            continue
        fj, fdj = feats(j)
        knn = bf.knnMatch(ft.desc, fj.desc, k=2)
        m = [(a.queryIdx, a.trainIdx) for a, b in (x for x in knn if len(x) == 2) if a.distance < 0.8 * b.distance
             and a.distance < 64]
        if not m:
            continue
        qa, qb = np.array(m).T
        P_j = K @ inv_T(fdj.pose_gt)[:3]
        X = cv2.triangulatePoints(P_i, P_j, ft.uv_un[qa].T, fj.uv_un[qb].T)
        X = (X[:3] / X[3]).T
        Xi = X @ inv_T(T_wi)[:3, :3].T + inv_T(T_wi)[:3, 3]
        Xj = X @ inv_T(fdj.pose_gt)[:3, :3].T + inv_T(fdj.pose_gt)[:3, 3]
        ok = (Xi[:, 2] > 0.5) & (Xj[:, 2] > 0.5) & (Xi[:, 2] < 80)
        for Pm, uvm in ((P_i, ft.uv_un[qa]), (P_j, fj.uv_un[qb])):
            pr = np.c_[X, np.ones(len(X))] @ Pm.T
            e = np.hypot(pr[:, 0] / pr[:, 2] - uvm[:, 0], pr[:, 1] / pr[:, 2] - uvm[:, 1])
            ok &= e < 1.5
        # parallax
        ci, cj = T_wi[:3, 3], fdj.pose_gt[:3, 3]
        a = X - ci
        b = X - cj
        cosp = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
        ok &= cosp < np.cos(np.deg2rad(1.0))
        sel = ok & np.isnan(z[qa])
        z[qa[sel]] = Xi[sel, 2]
    return z


def is_revisit(Ta: np.ndarray, Tb: np.ndarray, max_dist: float, max_angle_deg: float) -> bool:
    d = np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])
    ang = np.rad2deg(rotation_angle(Ta[:3, :3].T @ Tb[:3, :3]))
    return bool(d < max_dist and ang < max_angle_deg)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vocab", required=True)
    ap.add_argument("--dataset", choices=["7scenes", "kitti"], default="7scenes")
    ap.add_argument("--step", type=int, default=10, help="query / database every STEP-th frame")
    ap.add_argument("--exclude", type=int, default=50, help="exclude the last EXCLUDE frames from the database")
    ap.add_argument("--features", type=int, default=1000)
    ap.add_argument("--topk", type=int, default=3, help="verify the K best candidates")
    ap.add_argument("--max-dist", type=float, default=0.5)
    ap.add_argument("--max-angle", type=float, default=30.0)
    ap.add_argument("--wrong-dist", type=float, default=0.3, help="a verified loop is wrong beyond this error (m)")
    ap.add_argument("--wrong-angle", type=float, default=10.0, help="... or this rotation error (deg)")
    ap.add_argument("--matcher", choices=["bow", "bruteforce"], default="bruteforce")
    ap.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                    help="override VerifyParams / RansacParams fields, e.g. min_ransac_inliers=15 th_px=4")
    ap.add_argument("--json", default=None, help="write the numbers to this file")
    a = ap.parse_args(argv)

    voc = Vocabulary.load(a.vocab)
    data = load_features(a.dataset, a.step, a.features)
    frames, K, size = data["frames"], data["K"], tuple(data["size"])
    vp = VerifyParams(matcher=a.matcher)
    for kv in a.set:
        k, v = kv.split("=", 1)
        obj = vp if hasattr(vp, k) else vp.ransac
        if not hasattr(obj, k):
            ap.error(f"--set {kv}: unknown parameter")
        setattr(obj, k, type(getattr(obj, k))(v))
    # BoW of every frame
    t0 = time.perf_counter()
    bows = [voc.transform(f["desc"]) for f in frames]
    t_bow = (time.perf_counter() - t0) / len(frames)
    db = KeyframeDatabase()
    rows = []
    t_query = []
    added = 0
    for qi, f in enumerate(frames):
        # add the frames that are old enough
        while added < qi and frames[added]["index"] <= f["index"] - a.exclude:
            db.add(added, bows[added][0])
            added += 1
        if added == 0:
            continue
        t1 = time.perf_counter()
        cands = db.query(bows[qi][0], max_results=a.topk)
        t_query.append(time.perf_counter() - t1)
        has_revisit = any(is_revisit(f["T"], frames[j]["T"], a.max_dist, a.max_angle) for j in range(added))
        top = cands[0] if cands else None
        row = {"frame": f["index"], "has_revisit": has_revisit,
               "top": frames[top.kf_id]["index"] if top else None, "score": top.score if top else 0.0,
               "top_true": bool(top and is_revisit(f["T"], frames[top.kf_id]["T"], a.max_dist, a.max_angle)),
               "verified": []}
        cur = KeyframeFeatures.from_depth(f["desc"], f["uv"], f["z"], K, bows[qi][1])
        for c in cands:
            g = frames[c.kf_id]
            cf = KeyframeFeatures.from_depth(g["desc"], g["uv"], g["z"], K, bows[c.kf_id][1])
            r = verify_loop(cur, cf, K, size, vp)
            true = is_revisit(f["T"], g["T"], a.max_dist, a.max_angle)
            err_t = err_r = None
            if r.ok:
                T_gt = inv_T(g["T"]) @ f["T"]
                err_t = float(np.linalg.norm(r.T_cand_cur[:3, 3] - T_gt[:3, 3]))
                err_r = float(np.rad2deg(rotation_angle(r.T_cand_cur[:3, :3].T @ T_gt[:3, :3])))
            row["verified"].append({"cand": g["index"], "true": true, "ok": r.ok, "inliers": r.n_inliers,
                                    "ransac": r.n_ransac, "matches": r.n_matches, "stage": r.stage,
                                    "err_t": err_t, "err_r_deg": err_r})
        # relocalisation against the top candidate: its keypoints back-projected with depth + gt pose
        if top is not None:
            g = frames[top.kf_id]
            Xc = KeyframeFeatures.from_depth(g["desc"], g["uv"], g["z"], K).Xc
            Xw = Xc @ g["T"][:3, :3].T + g["T"][:3, 3]
            rk = RelocKeyframe(top.kf_id, g["desc"], Xw, bows[top.kf_id][1])
            rr = relocalize_against(f["desc"], f["uv"], K, size, rk, bows[qi][1])
            if rr is not None:
                e = float(np.linalg.norm(rr.T_wc[:3, 3] - f["T"][:3, 3]))
                row["reloc"] = {"ok": True, "inliers": rr.n_inliers, "err_t": e,
                                "err_r_deg": float(np.rad2deg(rotation_angle(rr.T_wc[:3, :3].T @ f["T"][:3, :3])))}
            else:
                row["reloc"] = {"ok": False}
        rows.append(row)

    n_q = len(rows)
    n_pos = sum(r["has_revisit"] for r in rows)
    print(f"{a.dataset}: {n_q} queries (every {a.step}th frame, last {a.exclude} excluded), {n_pos} with a true "
          f"revisit in the database; vocabulary {voc}")
    print(f"  BoW transform {1000 * t_bow:.2f} ms/frame, database query {1000 * np.mean(t_query):.2f} ms "
          f"(max {1000 * np.max(t_query):.2f})")
    scores = np.array([r["score"] for r in rows])
    best_f1 = (0.0, 0.0, 0.0, 0.0)
    for th in [0.0] + sorted(set(np.round(scores, 4))):
        sel = [r for r in rows if r["score"] >= th and r["top"] is not None]
        tp = sum(r["top_true"] for r in sel)
        prec = tp / len(sel) if sel else 1.0
        rec = tp / n_pos if n_pos else 0.0
        f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
        if th == 0.0:
            print(f"  top-1 (no threshold): precision {prec:.3f} recall {rec:.3f} ({tp}/{n_pos})")
        if f1 > best_f1[0]:
            best_f1 = (f1, th, prec, rec)
    if n_pos:
        print(f"  best F1 {best_f1[0]:.3f} at score >= {best_f1[1]:.4f}: precision {best_f1[2]:.3f} "
              f"recall {best_f1[3]:.3f}")
    ver = [v for r in rows for v in r["verified"]]
    v_true = sum(v["ok"] and v["true"] for v in ver)
    v_false = sum(v["ok"] and not v["true"] for v in ver)
    cand_true = sum(v["true"] for v in ver)
    q_loop = sum(any(v["ok"] and v["true"] for v in r["verified"]) for r in rows)
    print(f"  verification of top-{a.topk} ({a.matcher} matching): {len(ver)} candidates, {cand_true} true; "
          f"passed: {v_true} true, {v_false} false; queries with a verified true loop: {q_loop}/{n_pos}")
    errs = [(v["err_t"], v["err_r_deg"]) for v in ver if v["ok"]]
    wrong = [e for e in errs if e[0] > a.wrong_dist or e[1] > a.wrong_angle]
    right_false = sum(v["ok"] and not v["true"] and v["err_t"] <= a.wrong_dist and v["err_r_deg"] <= a.wrong_angle
                      for v in ver)
    print(f"  passed with a wrong transform (> {a.wrong_dist} m or > {a.wrong_angle} deg from ground truth): "
          f"{len(wrong)}; passed 'false' candidates with a correct transform: {right_false}")
    if errs:
        et, er = np.array(errs).T
        print(f"  verified T_cand_cur vs ground truth: translation median {np.median(et):.3f} m (max {et.max():.3f}),"
              f" rotation median {np.median(er):.2f} deg (max {er.max():.2f})")
    fin = [v["inliers"] for v in ver if not v["true"]]
    if fin:
        print(f"  false candidates: final inliers max {max(fin)}, RANSAC inliers max "
              f"{max(v['ransac'] for v in ver if not v['true'])}")
    rel = [r["reloc"] for r in rows if "reloc" in r and r["top_true"]]
    rel_f = [r["reloc"] for r in rows if "reloc" in r and not r["top_true"]]
    if rel or rel_f:
        ok = [x for x in rel if x["ok"]]
        print(f"  relocalisation vs top-1: {len(ok)}/{len(rel)} on true tops, "
              f"{sum(x['ok'] for x in rel_f)}/{len(rel_f)} on false tops", end="")
        if ok:
            print(f"; position error median {np.median([x['err_t'] for x in ok]):.3f} m, "
                  f"max {np.max([x['err_t'] for x in ok]):.3f} m")
        else:
            print()
        bad = [x for x in rel_f if x["ok"]]
        if bad:
            print(f"    relocalised on false tops: position errors {[round(x['err_t'], 3) for x in bad]}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "bow_ms": 1000 * t_bow,
                                            "query_ms": 1000 * float(np.mean(t_query))}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
