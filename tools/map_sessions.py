#!/usr/bin/env python
"""Saved-map benchmark on 7-Scenes redkitchen (the issue on maps that outlive the run):

    .venv/bin/python tools/map_sessions.py [--out out/map_sessions] [--only ROW ...] [--runs 3]

Rows:
  localize-sensor  frames 0-799 mapped with --depth sensor and --save-map, then 800-999 with --load-map --localize:
                   localised share, frames/s, ATE SE(3) of 800-999 with the alignment of the mapping run (one
                   alignment for both runs)
  roundtrip        --localize on frames 0-799 with that map: the mapping run's keyframe poses again (within 1 cm?)
  localize-net     the same with models/7scenes (pseudo-RGBD), Sim(3) alignment of the mapping run applied to both
  multi-session    --depth sensor with configs/calib/7scenes-color.yaml: 0-499 saved, then 500-999 with --load-map
                   --save-map; ATE SE(3) of every frame of both sessions (`map export --format tum`), beside --runs
                   single 0-999 runs
Prints a Markdown table and writes OUT/results.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.eval.ate import ate  # noqa: E402
from pseudo_rgbd.io.trajectory import Trajectory, read_tum  # noqa: E402
from pseudo_rgbd.paths import data_dir  # noqa: E402

CLI = [sys.executable, "-m", "pseudo_rgbd"]
COMMON = ["--no-progress", "--rerun", "off"]
COLOR_CALIB = ROOT / "configs" / "calib" / "7scenes-color.yaml"


def run(args: list[str]) -> dict:
    out = Path(args[args.index("--out") + 1])
    p = subprocess.run(CLI + ["run"] + args + COMMON, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"run failed ({p.returncode}): {' '.join(args)}\n{p.stderr[-2000:]}")
    return json.loads((out / "run.json").read_text())


def ate_with(S: np.ndarray, gt: Trajectory, est: Trajectory) -> float:
    """RMSE (m) of est against gt after the similarity S (x_gt ~ S x_est, from another run) instead of its own."""
    return float(ate(gt, est, transform=S)["rmse"])


def align(gt: Trajectory, est: Trajectory, kind: str) -> np.ndarray:
    """The similarity that aligns est onto gt (x_gt ~ S x_est)."""
    return ate(gt, est, align=kind)["transform"]


def localize_row(out: Path, seq: str, depth: list[str], kind: str) -> dict:
    m1, m2 = out / "map", out / "loc"
    r1 = run([seq, "--frames", "0:800", "--out", str(out / "mapping"), "--save-map", str(m1)] + depth)
    r2 = run([seq, "--frames", "800:1000", "--out", str(m2), "--load-map", str(m1), "--localize", "--no-dense"] + depth)
    gt1, est1 = read_tum(out / "mapping" / "groundtruth.tum"), read_tum(out / "mapping" / "trajectory.tum")
    gt2, est2 = read_tum(m2 / "groundtruth.tum"), read_tum(m2 / "trajectory.tum")
    S = align(gt1, est1, kind)
    lost = set(r2["lost_frames"])
    idx = np.array([int(round(t * 30)) for t in est2.stamps])  # 7-Scenes stamps: index / 30
    tracked = np.array([i not in lost for i in idx])
    est2_ok = Trajectory(est2.stamps[tracked], est2.poses[tracked])
    n_odo = len(r2["stats"].get("odometry_frames", []))
    return {"mapping_ate": ate_with(S, gt1, est1), "localized": f"{r2['tracked'] - n_odo}/{r2['frames']}",
            "odometry_frames": n_odo,
            "localized_share": r2["tracked"] / max(r2["frames"], 1), "ate": ate_with(S, gt2, est2_ok),
            "ate_all_frames": ate_with(S, gt2, est2), "fps": r2["fps"], "mapping_fps": r1["fps"]}


def roundtrip_row(out: Path, seq: str, cal: list[str]) -> dict:
    """--localize on the frames that built the map (localize-sensor's map): their keyframe poses again?"""
    m1 = out / "map"
    d = out / "own"
    r = run([seq, "--frames", "0:800", "--out", str(d), "--load-map", str(m1), "--localize", "--no-dense",
             "--depth", "sensor"] + cal)
    kf = read_tum(out / "mapping" / "keyframes.tum")
    tr = read_tum(d / "trajectory.tum")
    at = {round(float(t), 6): T for t, T in zip(tr.stamps, tr.poses)}
    err = np.array([np.linalg.norm(at[round(float(t), 6)][:3, 3] - T[:3, 3]) for t, T in zip(kf.stamps, kf.poses)
                    if round(float(t), 6) in at])
    return {"keyframes": len(err), "max_m": float(err.max()), "median_m": float(np.median(err)),
            "within_1cm": int((err <= 0.01).sum()), "tracked": f"{r['tracked']}/{r['frames']}", "fps": r["fps"]}


def multi_row(out: Path, seq: str, runs: int) -> dict:
    base = ["--depth", "sensor", "--calib", str(COLOR_CALIB)]
    run([seq, "--frames", "0:500", "--out", str(out / "s1"), "--save-map", str(out / "map1"), "--no-dense"] + base)
    r2 = run([seq, "--frames", "500:1000", "--out", str(out / "s2"), "--load-map", str(out / "map1"),
              "--save-map", str(out / "map2"), "--no-dense"] + base)
    subprocess.run(CLI + ["map", "export", str(out / "map2"), "--format", "tum", "--out", str(out / "all")],
                   cwd=ROOT, check=True, capture_output=True)
    g1, g2 = read_tum(out / "s1" / "groundtruth.tum"), read_tum(out / "s2" / "groundtruth.tum")
    gt = Trajectory(np.concatenate([g1.stamps, g2.stamps]), np.concatenate([g1.poses, g2.poses]))
    est = read_tum(out / "all" / "trajectory.tum")
    S = align(gt, est, "se3")
    single = []
    for k in range(runs):
        d = out / f"single{k}"
        run([seq, "--out", str(d), "--no-dense"] + base)
        g, e = read_tum(d / "groundtruth.tum"), read_tum(d / "trajectory.tum")
        single.append(ate_with(align(g, e, "se3"), g, e))
    return {"ate": ate_with(S, gt, est), "frames": len(est), "relocalizations_s2": r2["relocalizations"],
            "segments_s2": r2["stats"]["segments"], "loops_s2": r2["loops"], "single_ate": single}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="out/map_sessions")
    ap.add_argument("--only", nargs="+", default=None, choices=("localize-sensor", "roundtrip", "localize-net",
                                                                      "multi-session"))
    ap.add_argument("--runs", type=int, default=3, help="single 0-999 runs beside the multi-session row")
    ap.add_argument("--color-calib", action="store_true",
                    help="the localize rows with configs/calib/7scenes-color.yaml too (default: the dataset's)")
    a = ap.parse_args()
    seq = str(data_dir() / "7scenes-redkitchen")
    out = Path(a.out)
    rows = a.only or ["localize-sensor", "roundtrip", "localize-net", "multi-session"]
    res = {}
    cal = ["--calib", str(COLOR_CALIB)] if a.color_calib else []
    if "localize-sensor" in rows:
        res["localize-sensor"] = localize_row(out / "sensor", seq, ["--depth", "sensor"] + cal, "se3")
    if "roundtrip" in rows:  # needs localize-sensor's map
        res["roundtrip"] = roundtrip_row(out / "sensor", seq, cal)
    if "localize-net" in rows:
        res["localize-net"] = localize_row(out / "net", seq, ["--model", str(ROOT / "models" / "7scenes")] + cal, "sim3")
    if "multi-session" in rows:
        res["multi-session"] = multi_row(out / "multi", seq, a.runs)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    print("| row | result |\n|---|---|")
    for k, v in res.items():
        if k == "roundtrip":
            print(f"| {k} | --localize on 0-799 (the map's own frames, {v['tracked']} tracked): keyframe poses within "
                  f"1 cm {v['within_1cm']}/{v['keyframes']}, median {100 * v['median_m']:.2f} cm, max "
                  f"{100 * v['max_m']:.2f} cm, {v['fps']:.1f} frames/s |")
        elif k.startswith("localize"):
            print(f"| {k} | localised against the map {v['localized']} (+{v['odometry_frames']} by odometry), ATE {v['ate']:.3f} m on the localised frames "
                  f"({v['ate_all_frames']:.3f} m on all), {v['fps']:.1f} frames/s; mapping run ATE "
                  f"{v['mapping_ate']:.3f} m |")
        else:
            sg = ", ".join(f"{x:.3f}" for x in v["single_ate"])
            print(f"| {k} | both sessions {v['frames']} frames ATE {v['ate']:.3f} m (session 2: "
                  f"{v['relocalizations_s2']} relocalisation(s), {v['loops_s2']} loop(s), {v['segments_s2']} "
                  f"segment(s)); single 0-999 runs: {sg} m |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
