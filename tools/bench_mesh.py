#!/usr/bin/env python
"""Benchmark of the dense-map goals (issue 6) on 7-Scenes redkitchen: mesh accuracy vs a reference, dense fps cost.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python tools/bench_mesh.py [--out out/bench_mesh] [--frames 0:1000]
        [--ref-frames 0:1000:10] [--model models/7scenes] [--only sensor sensor-color net] [--no-fps] [--reuse]

Steps (one heavy process at a time, sequentially):
1. reference mesh: the dataset's own depth + ground-truth poses fused by tools/reference_mesh.py's build(),
   with DenseConfig() -- the config the run's DenseObserver uses (pseudo_rgbd/observers.py);
2. per case (sensor: `--depth sensor`; sensor-color: the same with configs/calib/7scenes-color.yaml; net:
   pseudo-RGBD with --model): `pseudo-rgbd run` with the dense map,
   then (unless --no-fps) the same input again with --no-dense; fps from both run.json files, with the
   1-minute load average before each run;
3. `eval mesh` logic (dense.evaluate_mesh): the run's mesh.ply moved into the reference frame by the trajectory
   alignment of trajectory.tum onto groundtruth.tum (SE(3) for sensor depth; Sim(3) for network depth, whose
   mesh and trajectory are both in model units -- the Sim(3) scale applies to both);
4. diagnosis (unless --no-diagnose): the run's keyframes (keyframes.tum stamps -> frame numbers) fused again
   with (a) the same depth and the ground-truth poses, (b) the same depth and the run's keyframe poses, all in
   metres with DenseConfig(). For the net case the network depth is made metric (a) by the median over
   keyframes of median(sensor depth / network depth), (a') by each keyframe's own such scale, (b) by the
   trajectory's Sim(3) scale. (a) isolates depth/fusion/frame-selection errors from pose errors.
Writes OUT/bench_mesh.json and prints goal lines (>= 90 % of vertices within 3 cm; fps drop <= 15 %).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))
from pseudo_rgbd.paths import CONFIGS_DIR, MODELS_DIR, data_dir  # noqa: E402

# the CLI of this checkout (python -m from ROOT), so that a frozen copy of the tree benchmarks its own code
CLI = [sys.executable, "-m", "pseudo_rgbd.cli.main"]
GOAL_ACC, GOAL_DIST, GOAL_FPS_DROP = 0.90, 0.03, 0.15


def loadavg() -> list[float]:
    return [float(x) for x in open("/proc/loadavg").read().split()[:3]]


def sh(cmd: list[str], log: Path) -> tuple[float, float]:
    """Run a command (stdout/stderr to log); returns (wall s, CPU s of it and its waited-for children)."""
    import resource

    print("$ " + " ".join(cmd), flush=True)
    env = dict(os.environ, OMP_WAIT_POLICY=os.environ.get("OMP_WAIT_POLICY", "PASSIVE"))
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.call(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, env=env)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if rc != 0:
        raise SystemExit(f"command failed (rc {rc}), see {log}")
    return dt, (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)


def reference(seq_path: Path, frames: str, out: Path, reuse: bool) -> dict:
    from reference_mesh import build, open_input

    from pseudo_rgbd.dense import DenseConfig

    js = out / "reference_mesh.json"
    if reuse and js.is_file():
        return json.loads(js.read_text())
    la = loadavg()
    stats = build(open_input(seq_path, frames, None, direct=False), DenseConfig(), out)
    stats["loadavg_before"] = la
    js.write_text(json.dumps(stats, indent=2))
    return stats


def run_case(name: str, seq_path: Path, run_args: list[str], frames: str | None, out: Path, dense: bool,
             reuse: bool, rep: int = 0) -> dict:
    d = out / ((name if dense else f"{name}-nodense") + (f"-r{rep + 1}" if rep else ""))
    if not (reuse and (d / "run.json").is_file()):
        d.mkdir(parents=True, exist_ok=True)
        cmd = [*CLI, "run", str(seq_path), *run_args, "--out", str(d), "--rerun", "off", "--no-progress"]
        if frames:
            cmd += ["--frames", frames]
        if not dense:
            cmd.append("--no-dense")
        la = loadavg()
        wall, cpu = sh(cmd, d / "run.log")
        (d / "bench.json").write_text(json.dumps({"cmd": cmd, "loadavg_before": la, "loadavg_after": loadavg(),
                                                  "process_wall_s": wall, "process_cpu_s": cpu}))
    r = json.loads((d / "run.json").read_text())
    b = json.loads((d / "bench.json").read_text()) if (d / "bench.json").is_file() else {}
    ds = json.loads((d / "dense_stats.json").read_text()) if (d / "dense_stats.json").is_file() else None
    return {"dir": str(d), "dense_stats": ds, "fps": r["fps"], "wall_s": r["wall_s"], "keyframes": r["keyframes"],
            "tracked": r["tracked"], "frames": r["frames"], "loops": r.get("loops"), "timing_ms": r["timing_ms"],
            **b}


def mesh_eval(ref_mesh, run_dir: Path, align: str) -> dict:
    from pseudo_rgbd.eval.mesh import evaluate_mesh, load_mesh
    from pseudo_rgbd.io.trajectory import read_trajectory

    ev = evaluate_mesh(ref_mesh, load_mesh(run_dir / "mesh.ply", "run mesh"),
                       read_trajectory(run_dir / "groundtruth.tum"), read_trajectory(run_dir / "trajectory.tum"),
                       align=align, dist=GOAL_DIST)
    return ev.as_dict()


def diagnose(ref_mesh, seq_path: Path, run_dir: Path, S: np.ndarray, net_model: Path | None) -> dict:
    """Re-fuse the run's keyframes with GT poses and with the run's own keyframe poses (see module doc)."""
    from pseudo_rgbd.dense import DenseConfig, TSDFMap
    from pseudo_rgbd.eval.mesh import compare_meshes
    from pseudo_rgbd.io.sequences import open_sequence
    from pseudo_rgbd.io.trajectory import read_trajectory

    kfs = read_trajectory(run_dir / "keyframes.tum")
    seq = open_sequence(str(seq_path))
    fps = 30.0  # 7-Scenes stamps are frame number / 30
    idx = np.rint(kfs.stamps * fps).astype(int)
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    model = None
    if net_model is not None:
        from pseudo_rgbd.learning.onnx_model import load_model

        model = load_model(net_model)
    frames, net_scale = [], []
    for i in idx:
        f = seq[int(i)]
        if model is None:
            depth = f.depth
        else:  # network depth (model units); its own metric scale per keyframe from the sensor depth
            depth = model.predict_depth(f.image).astype(np.float32)
            ok = (f.depth > 0.1) & (depth > 0)
            net_scale.append(float(np.median(f.depth[ok] / depth[ok])))
        frames.append((f.image, depth, f.pose_gt))
    # run keyframe poses in the reference frame (metric): S @ T with the scale taken out of the rotation
    est = []
    for T in kfs.poses:
        A = S @ T
        A[:3, :3] /= s
        est.append(A)
    pos_err = np.array([np.linalg.norm(e[:3, 3] - f[2][:3, 3]) for e, f in zip(est, frames)])
    out = {"keyframes": len(idx), "kf_pos_err_mean": float(pos_err.mean()),
           "kf_pos_err_median": float(np.median(pos_err)), "kf_pos_err_max": float(pos_err.max()),
           "kf_pos_err_frac_over_3cm": float(np.mean(pos_err > 0.03)), "trajectory_scale": s}
    gt_poses = [f[2] for f in frames]
    if model is None:
        variants = [("gt_poses", gt_poses, [f[1] for f in frames]), ("run_poses", est, [f[1] for f in frames])]
    else:
        ds = float(np.median(net_scale))
        out.update(depth_scale=ds, depth_scale_p10=float(np.percentile(net_scale, 10)),
                   depth_scale_p90=float(np.percentile(net_scale, 90)))
        print(f"  network depth scale (sensor/net, per keyframe): median {ds:.3f}, p10-p90 "
              f"{out['depth_scale_p10']:.3f}-{out['depth_scale_p90']:.3f}; trajectory Sim(3) scale {s:.3f}")
        variants = [("gt_poses", gt_poses, [f[1] * ds for f in frames]),
                    ("gt_poses_frame_scale", gt_poses, [f[1] * k for f, k in zip(frames, net_scale)]),
                    ("run_poses", est, [f[1] * s for f in frames])]
    cfg = DenseConfig()
    for label, poses, depths in variants:
        t = TSDFMap(cfg, seq.camera)
        for k, ((img, _, _), d, T) in enumerate(zip(frames, depths, poses)):
            t.integrate(k, img, d, T)
        c = compare_meshes(t.extract_mesh(), ref_mesh, dist=GOAL_DIST)
        out[label] = c.as_dict()
        print(f"  keyframes fused with {label}: accuracy {c.accuracy:.3f} completeness {c.completeness:.3f} "
              f"(median {c.accuracy_median:.4f} m)", flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--sequence", type=Path, default=None, help="7-Scenes folder (default: shared redkitchen)")
    ap.add_argument("--frames", default=None, help="frames of the runs (default: all)")
    ap.add_argument("--ref-frames", default="0:1000:10", help="frames fused into the reference mesh (0:1000:10)")
    ap.add_argument("--model", type=Path, default=MODELS_DIR / "7scenes", help="model of the net case")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_mesh")
    ap.add_argument("--only", nargs="*", default=["sensor", "net"], choices=["sensor", "sensor-color", "net"])
    ap.add_argument("--no-fps", action="store_true", help="skip the --no-dense runs")
    ap.add_argument("--repeat", type=int, default=1, help="runs each of dense / --no-dense for the fps (default 1)")
    ap.add_argument("--no-diagnose", action="store_true", help="skip the keyframe re-fusion diagnosis")
    ap.add_argument("--reuse", action="store_true", help="reuse outputs already in --out")
    a = ap.parse_args()
    import open3d as o3d

    seq = a.sequence or data_dir() / "7scenes-redkitchen"
    a.out.mkdir(parents=True, exist_ok=True)
    print(f"cpus={os.cpu_count()} loadavg={loadavg()}", flush=True)
    ref = reference(seq, a.ref_frames, a.out / "reference", a.reuse)
    print(f"reference: {ref['frames']} frames, {ref['vertices']} vertices, integrate {ref['integrate_ms_per_frame']} "
          f"ms/frame", flush=True)
    ref_mesh = o3d.io.read_triangle_mesh(ref["mesh"])
    cases = {"sensor": (["--depth", "sensor"], "se3", None),
             # sensor depth registered into the colour camera (its own intrinsics; configs/calib/7scenes-color.yaml)
             "sensor-color": (["--depth", "sensor", "--calib", str(CONFIGS_DIR / "calib" / "7scenes-color.yaml")],
                              "se3", None),
             "net": (["--model", str(a.model)], "sim3", a.model)}
    report = {"reference": ref, "cases": {}}
    for name in a.only:
        args, align, model = cases[name]
        c = {"dense": run_case(name, seq, args, a.frames, a.out, True, a.reuse)}
        print(f"[{name}] dense run: {c['dense']['fps']} fps, load {c['dense'].get('loadavg_before')}", flush=True)
        if not a.no_fps:
            # alternate dense / --no-dense (A B B A ...) so that a load trend hits both alike
            runs = {True: [c["dense"]], False: []}
            order = [False] + [x for k in range(1, a.repeat) for x in ((True, False) if k % 2 == 0 else (False, True))]
            for dense in order:
                rep = len(runs[dense])
                r = run_case(name, seq, args, a.frames, a.out, dense, a.reuse, rep)
                runs[dense].append(r)
                print(f"[{name}] {'dense' if dense else '--no-dense'} run {rep + 1}: {r['fps']} fps, "
                      f"load {r.get('loadavg_before')}", flush=True)
            c["nodense"] = runs[False][0]
            c["fps_dense"] = [r["fps"] for r in runs[True]]
            c["fps_nodense"] = [r["fps"] for r in runs[False]]
            c["fps_drop"] = 1.0 - float(np.mean(c["fps_dense"])) / float(np.mean(c["fps_nodense"]))
            print(f"[{name}] fps dense {c['fps_dense']} vs --no-dense {c['fps_nodense']}: "
                  f"drop {100 * c['fps_drop']:.1f} %", flush=True)
            cpu = {k: [r.get("process_cpu_s") for r in runs[k]] for k in (True, False)}
            ds = c["dense"].get("dense_stats") or {}
            print(f"[{name}] CPU s of the whole run (all processes): dense {cpu[True]}, --no-dense {cpu[False]}; "
                  f"dense worker CPU s by finish() {ds.get('process_cpu_s_at_finish')}, total {ds.get('process_cpu_s')}",
                  flush=True)
        m = mesh_eval(ref_mesh, Path(c["dense"]["dir"]), align)
        c["mesh"] = m
        print(f"[{name}] mesh ({align}, scale {m['scale']:.4f}, ATE {m['ate_rmse']:.4f} m): accuracy "
              f"{m['accuracy']:.3f} completeness {m['completeness']:.3f} median {m['accuracy_median']:.4f} m", flush=True)
        if not a.no_diagnose:
            c["diagnosis"] = diagnose(ref_mesh, seq, Path(c["dense"]["dir"]), np.array(m["transform"]), model)
        report["cases"][name] = c
        (a.out / "bench_mesh.json").write_text(json.dumps(report, indent=2))
    print("\ngoals:")
    for name, c in report["cases"].items():
        acc = c["mesh"]["accuracy"]
        print(f"  {name}: {100 * acc:.1f} % of vertices within 3 cm (goal >= 90 %): {'OK' if acc >= GOAL_ACC else 'MISS'}")
        if "fps_drop" in c:
            print(f"  {name}: fps {c['fps_dense']} dense vs {c['fps_nodense']} --no-dense, drop of the means "
                  f"{100 * c['fps_drop']:.1f} % (goal <= 15 %): {'OK' if c['fps_drop'] <= GOAL_FPS_DROP else 'MISS'}")
    print(f"wrote {a.out / 'bench_mesh.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
