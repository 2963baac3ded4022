"""`pseudo-rgbd eval`: trajectory, depth and mesh evaluation.

  eval kitti  KITTI odometry metrics (kitti-odom-eval): t_err %, r_err deg/100 m, ATE, RPE
  eval ate    evo-style APE (and RPE with --rpe) between a reference and an estimate
  eval mesh   dense mesh vs a reference mesh (accuracy / completeness within --dist), aligned by the trajectories
  eval reprojection  how well trajectories explain the images (epipolar error; reprojection through sensor depth)
  eval depth  depth metrics of an exported model against a sequence's sensor depth (pseudo_rgbd.eval.depth_model)
  eval consistency  scale consistency of a depth model over a sequence (same module)
Each sub-subcommand is registered by a small `_register_*` function (cli.parsers.add_command); the docstring of
its `_run_*` function is the description atop its --help.

  pseudo-rgbd eval depth --model models/NAME --data PATH [--frames A:B:C] [--max-depth 10] [--min-depth 0.1]
                         [--no-median] [--crop none|garg|eigen|nyu] [--mask-dir DIR [--outside]] [--json FILE]
Each frame with ground-truth depth is predicted, median-scaled per image (unless --no-median) and scored; metrics
are averaged over images (keys: pseudo_rgbd.eval.depth_model).  With --mask-dir (one PNG per source frame, nonzero
= in the region, e.g. the masks/ of `pseudo-rgbd synth --moving N`) the metrics cover the region's pixels only
(--outside: the rest), while the median scale still comes from the whole image.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..errors import TrajectoryError
from .parsers import add_command


def register(subparsers) -> None:
    p = add_command(subparsers, "eval", lambda args: _no_subcommand(p),
                    "evaluate trajectories (KITTI odometry, ATE/RPE), depth and dense meshes",
                    "Evaluate estimated trajectories against ground truth.")
    sub = p.add_subparsers(dest="eval_command", metavar="WHAT")
    _register_kitti(sub)
    _register_ate(sub)
    _register_mesh(sub)
    _register_reprojection(sub)
    _register_depth(sub)
    _register_consistency(sub)


def _no_subcommand(p: argparse.ArgumentParser) -> int:
    p.print_help()
    return 2


# ----------------------------------------------------------------------------------------------
# eval kitti


def _register_kitti(sub) -> None:
    from ..eval.kitti_odometry import ALIGNMENTS

    p = add_command(sub, "kitti", _run_kitti, "KITTI odometry metrics, as kitti-odom-eval")
    p.add_argument("--gt-dir", required=True, type=Path, help="folder of ground-truth poses SS.txt")
    p.add_argument("--est-dir", required=True, type=Path, help="folder of estimated poses SS.txt")
    p.add_argument("--seqs", nargs="+", default=None, metavar="SS",
                   help="sequences to evaluate (default: every SS.txt of --est-dir that has ground truth)")
    p.add_argument("--align", choices=ALIGNMENTS, default="7dof",
                   help="alignment of the estimate before evaluation (default 7dof)")
    p.add_argument("--json", type=Path, default=None, help="write {'sequences': {SS: metrics}} to this file")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR", help="write DIR/sequence_SS.png top views (x-z)")


def _fmt(v: float, nd: int = 4) -> str:
    return "nan" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _run_kitti(args) -> int:
    """KITTI odometry devkit metrics (segments 100..800 m) plus ATE and RPE, with kitti-odom-eval's conventions.
    Files are DIR/SS.txt in KITTI format (plain, or indexed 'frame + 12 numbers')."""
    from ..eval.kitti_odometry import evaluate_kitti_dirs

    results = evaluate_kitti_dirs(args.gt_dir, args.est_dir, args.seqs, args.align)
    header = f"{'seq':>4} {'t_err(%)':>9} {'r_err(deg/100m)':>16} {'ATE(m)':>9} {'RPE(m)':>8} {'RPE(deg)':>9} {'scale':>9} {'segs':>5}"
    print(f"KITTI odometry evaluation ({args.align} alignment)")
    print(header)
    print("-" * len(header))
    for name, r in results.items():
        print(f"{name:>4} {_fmt(r.t_err, 3):>9} {_fmt(r.r_err, 3):>16} {_fmt(r.ate, 3):>9} {_fmt(r.rpe_trans, 4):>8} "
              f"{_fmt(r.rpe_rot, 4):>9} {_fmt(r.scale, 4):>9} {len(r.segments):>5}")
        if r.num_frames < r.gt_frames:
            print(f"     warning: sequence {name}: the estimate has {r.num_frames} of the {r.gt_frames} ground-truth "
                  "frames; the metrics cover those frames only")
        if len(r.segments) == 0:
            print(f"     warning: sequence {name} has no complete 100-800 m segment; t_err/r_err reported as 0 "
                  "(null in --json)")
    if args.json:
        _write_json(args.json, {"align": args.align,
                                "sequences": {k: r.to_dict() for k, r in results.items()}})
        print(f"wrote {args.json}")
    if args.plot:
        from ..eval.plot import plot_trajectories

        for name, r in results.items():
            out = plot_trajectories(Path(args.plot) / f"sequence_{name}.png", r.gt.positions, r.est.positions,
                                    title=f"KITTI {name} ({args.align}): t_err {r.t_err:.2f}%, ATE {r.ate:.2f} m",
                                    plane="xz")
            print(f"wrote {out}")
    return 0


# ----------------------------------------------------------------------------------------------
# eval ate


def _add_ref_est(p, ref_help: str, est_help: str) -> None:
    """--ref and --est, the reference and the estimate that `eval ate` and `eval mesh` compare."""
    p.add_argument("--ref", required=True, type=Path, help=ref_help)
    p.add_argument("--est", required=True, type=Path, help=est_help)


def _register_ate(sub) -> None:
    from ..eval.ate import ALIGNMENTS

    p = add_command(sub, "ate", _run_ate, "absolute trajectory error (evo APE), optionally RPE")
    _add_ref_est(p, "reference (ground-truth) trajectory file", "estimated trajectory file")
    p.add_argument("--format", choices=("tum", "kitti", "euroc"), default=None,
                   help="file format (euroc: reference is an EuRoC CSV, estimate TUM); default: detected")
    p.add_argument("--align", choices=ALIGNMENTS, default="se3",
                   help="se3 (evo -a), sim3 (evo -as), scale (evo -s) or none (default se3)")
    p.add_argument("--max-diff", type=float, default=0.01, help="max. timestamp difference for association, s (0.01)")
    p.add_argument("--offset", type=float, default=0.0, help="time offset added to the estimate's stamps, s")
    p.add_argument("--rpe", action="store_true", help="also compute the RPE over consecutive associated poses")
    p.add_argument("--json", type=Path, default=None, help="write the statistics to this JSON file")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG", help="write a top view of reference vs aligned estimate")
    p.add_argument("--plot-plane", choices=("auto", "xy", "xz", "yz"), default="auto",
                   help="plot plane, first axis right (default auto: the two largest extents of the reference)")


def _run_ate(args) -> int:
    """APE/ATE of an estimate against a reference, as evo computes it: nearest-timestamp association within
    --max-diff, Umeyama alignment, translation error statistics."""
    from ..eval.ate import STAT_KEYS, ate, rpe, summary
    from ..io.trajectory import detect_format, read_trajectory

    if args.format == "euroc":
        ref, est = read_trajectory(args.ref, "euroc"), read_trajectory(args.est, "tum")
    elif args.format is None and (kinds := (detect_format(args.ref), detect_format(args.est)))[0] != kinds[1]:
        raise TrajectoryError(f"--ref {args.ref} is in {kinds[0].upper()} format and --est {args.est} in "
                              f"{kinds[1].upper()}: a KITTI-format file has no timestamps (its poses count 0, 1, "
                              "2, ...), so the two cannot be associated by time; give both in the same format "
                              "(a run writes trajectory.tum and trajectory.kitti; KITTI: also eval kitti)")
    else:
        ref, est = read_trajectory(args.ref, args.format), read_trajectory(args.est, args.format)
    if args.max_diff < 0:
        raise TrajectoryError(f"--max-diff {args.max_diff}: expected a non-negative number of seconds")
    if args.plot:
        from ..eval.plot import check_image_path

        check_image_path(args.plot)
    res = ate(ref, est, align=args.align, max_diff=args.max_diff, offset=args.offset)
    out = summary(res)
    print(f"APE w.r.t. translation part (m), {args.align} alignment, {res['pairs']} pairs "
          f"(of {len(ref)} reference / {len(est)} estimated poses), scale {res['scale']:.6g}")
    for k in STAT_KEYS:
        print(f"  {k:>7} {res[k]:.6f}")
    if args.rpe:
        r = rpe(ref, est, align=args.align, max_diff=args.max_diff, offset=args.offset)
        out["rpe"] = {"trans": r["trans"], "rot": r["rot"], "pairs": r["pairs"]}
        print(f"RPE over consecutive poses ({r['pairs']} pairs): translation (m) / rotation (deg)")
        for k in STAT_KEYS:
            print(f"  {k:>7} {r['trans'][k]:.6f} / {r['rot'][k]:.6f}")
    if args.json:
        _write_json(args.json, out)
        print(f"wrote {args.json}")
    if args.plot:
        from ..eval.plot import plot_trajectories

        p = plot_trajectories(args.plot, res["ref"].positions, res["est_aligned"].positions,
                              title=f"ATE ({args.align}) RMSE {res['rmse']:.4f} m", plane=args.plot_plane,
                              labels=("Reference", "Estimate"))
        print(f"wrote {p}")
    return 0


# ----------------------------------------------------------------------------------------------
# eval mesh


def _register_mesh(sub) -> None:
    from ..eval.ate import ALIGNMENTS

    p = add_command(sub, "mesh", _run_mesh, "dense mesh vs a reference mesh (accuracy, completeness)")
    _add_ref_est(p, "reference mesh (e.g. tools/reference_mesh.py's mesh.ply)", "estimated mesh (a run's mesh.ply)")
    p.add_argument("--ref-traj", type=Path, default=None, help="reference trajectory (e.g. the run's groundtruth.tum)")
    p.add_argument("--est-traj", type=Path, default=None, help="estimated trajectory (the run's trajectory.tum)")
    p.add_argument("--align", choices=ALIGNMENTS, default="se3",
                   help="trajectory alignment applied to the mesh: se3 (metric depth), sim3 (network depth in "
                        "model units), scale or none (default se3; ignored without trajectories)")
    p.add_argument("--dist", type=float, default=0.03, help="distance threshold in metres (default 0.03)")
    p.add_argument("--max-diff", type=float, default=0.01, help="max. timestamp difference for association, s (0.01)")
    p.add_argument("--samples", type=int, default=100_000, help="points sampled on the reference for completeness")
    p.add_argument("--json", type=Path, default=None, help="write the metrics to this JSON file")


def _run_mesh(args) -> int:
    """Compare an estimated mesh (e.g. a run's mesh.ply) with a reference mesh. With --ref-traj and --est-traj the
    estimated mesh is first moved into the reference frame by the trajectory alignment (timestamp association,
    Umeyama on positions, as `eval ate`). Accuracy: fraction of estimated vertices within --dist of the reference
    surface; completeness: fraction of points sampled on the reference surface within --dist of the estimated
    surface."""
    from ..eval.mesh import evaluate_mesh, load_mesh
    from ..io.trajectory import read_trajectory

    if (args.ref_traj is None) != (args.est_traj is None):
        raise TrajectoryError("--ref-traj and --est-traj: give both (to align the mesh by the trajectories) or neither")
    if args.samples < 1:
        raise TrajectoryError(f"--samples {args.samples}: expected a positive number of points")
    ref, est = load_mesh(args.ref, "--ref"), load_mesh(args.est, "--est")
    ref_t = est_t = None
    if args.ref_traj is not None:
        ref_t, est_t = read_trajectory(args.ref_traj), read_trajectory(args.est_traj)
    ev = evaluate_mesh(ref, est, ref_t, est_t, align=args.align, dist=args.dist, max_diff=args.max_diff,
                       n_samples=args.samples)
    c = ev.comparison
    if ev.pairs is not None:
        print(f"alignment {ev.align} from {ev.pairs} trajectory pairs: scale {ev.scale:.6g}, "
              f"ATE rmse {ev.ate_rmse:.4f} m, median {ev.ate_median:.4f} m, max {ev.ate_max:.4f} m")
    else:
        print("no trajectories: meshes compared in their own frames")
    print(f"estimated vertices {c.n_est_vertices}, reference samples {c.n_ref_samples}, dist {c.dist} m")
    print(f"  accuracy      {c.accuracy:.4f}  (vertices within dist; mean {c.accuracy_mean:.4f} m, "
          f"median {c.accuracy_median:.4f} m)")
    print(f"  completeness  {c.completeness:.4f}  (reference within dist; mean {c.completeness_mean:.4f} m, "
          f"median {c.completeness_median:.4f} m)")
    if args.json:
        _write_json(args.json, {"ref": str(args.ref), "est": str(args.est), **ev.as_dict()})
        print(f"wrote {args.json}")
    return 0


# ----------------------------------------------------------------------------------------------
# eval reprojection


def _register_reprojection(sub) -> None:
    p = add_command(sub, "reprojection", _run_reprojection,
                    "how well trajectories explain the images (epipolar and depth reprojection errors of ORB matches)")
    p.add_argument("input", help="sequence (7-Scenes, TUM, KITTI, video, synthetic folder); depth optional")
    p.add_argument("--traj", type=Path, action="append", default=[], metavar="FILE",
                   help="trajectory to check (TUM/KITTI/EuRoC; repeatable)")
    p.add_argument("--gt", action="store_true", help="also check the sequence's own ground-truth poses")
    p.add_argument("--calib", type=Path, default=None,
                   help="calibration overriding the sequence's (its depth_* keys register the depth camera)")
    p.add_argument("--frames", default=None, help="START:STOP:STEP selection of the sequence")
    p.add_argument("--gap", type=int, default=10, help="frames between the two images of a pair (10)")
    p.add_argument("--step", type=int, default=15, help="frames between pair starts (15)")
    p.add_argument("--features", type=int, default=1500, help="ORB features per image (1500)")
    p.add_argument("--max-diff", type=float, default=0.01, help="max. timestamp difference for association, s")
    p.add_argument("--json", type=Path, default=None,
                   help="write {name: {'epipolar': statistics, 'reprojection': statistics}} to this JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _run_reprojection(args) -> int:
    """Match ORB features between frames k and k+GAP of a sequence and report, for each trajectory's relative
    poses, (1) the epipolar (Sampson) error of the matches (px): it needs no depth and takes trajectories of any
    scale, e.g. pseudo-RGBD or monocular runs; (2) when the sequence has depth, the reprojection error (px) of the
    matches lifted by that depth: this one needs metric trajectories (sensor-depth runs, ground truth). No ground
    truth is needed: it checks a reference trajectory and an estimate on the same matches."""
    import numpy as np

    from ..eval.reprojection import (epipolar_errors, error_summary, match_pairs, poses_for_pairs,
                                     reprojection_errors)
    from ..io.sequences import open_sequence
    from ..io.trajectory import read_trajectory

    if not args.traj and not args.gt:
        raise TrajectoryError("eval reprojection: give at least one --traj FILE or --gt")
    seq = open_sequence(args.input, frames=args.frames, calib=args.calib)
    if seq.camera is None:
        raise TrajectoryError(f"sequence {args.input}: no calibration (give --calib)")
    trajs = {}
    if args.gt:
        gt = seq.gt_poses()
        if gt is None:
            raise TrajectoryError(f"sequence {args.input}: --gt given but the sequence has no ground-truth poses")
        trajs["ground truth"] = {i: T for i, T in zip(seq.indices, gt) if np.isfinite(T).all()}
    loaded = {str(f): read_trajectory(f) for f in args.traj}
    pairs = match_pairs(seq, gap=args.gap, step=args.step, n_features=args.features, progress=not args.no_progress,
                        require_depth=False)
    trajs.update({name: poses_for_pairs(pairs, t, args.max_diff) for name, t in loaded.items()})
    c = seq.camera
    n_depth = sum(int(np.isfinite(p.depth_i).sum()) for p in pairs)
    print(f"{len(pairs)} pairs (gap {args.gap}), {sum(len(p.uv_i) for p in pairs)} matches, {n_depth} with depth; "
          f"camera fx {c.fx:g} fy {c.fy:g} cx {c.cx:g} cy {c.cy:g}"
          + ("" if n_depth else "; no match has depth (the sequence has none): epipolar error only"))
    out = {}
    for name, poses in trajs.items():
        out[name] = {"epipolar": error_summary(epipolar_errors(pairs, c.fx, c.fy, c.cx, c.cy, poses))}
        reproj = reprojection_errors(pairs, c.fx, c.fy, c.cx, c.cy, poses) if n_depth else np.zeros(0)
        if len(reproj):
            out[name]["reprojection"] = error_summary(reproj)
        elif n_depth:
            print(f"  {name}: no match with depth has a pose at both frames: no reprojection error")
        for kind, s in out[name].items():
            print(f"  {name}, {kind}: median {s['median_px']:.2f} px, p75 {s['p75_px']:.2f}, p90 {s['p90_px']:.2f}, "
                  f"mean below 30 px {s['mean_inlier_px']:.2f} ({100 * s['inlier_fraction']:.1f} % of {s['n']})")
    if args.json:
        _write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0


# ----------------------------------------------------------------------------------------------
# eval depth, eval consistency


def _add_model_command(sub, name: str, func, help: str, data_help: str) -> argparse.ArgumentParser:
    """A depth-model evaluation (add_command) with its --model, --data and --frames; returns its parser."""
    p = add_command(sub, name, func, help)
    p.add_argument("--model", required=True, type=Path, help="model folder (models/NAME)")
    p.add_argument("--data", required=True, help=data_help)
    p.add_argument("--frames", default=None, metavar="A:B:C", help="frames START:STOP:STEP (default all)")
    return p


def _register_depth(sub) -> None:
    from ..eval.depth_model import CROP_CHOICES

    p = _add_model_command(sub, "depth", _run_depth, "depth metrics (AbsRel, RMSE, delta<1.25^k) of a model "
                           "against sensor depth", "sequence with depth (7-Scenes, TUM RGB-D, ...)")
    p.add_argument("--max-depth", type=float, default=10.0, help="ignore GT beyond and cap predictions at, m (10)")
    p.add_argument("--min-depth", type=float, default=0.1, help="ignore GT below and clip predictions at, m (0.1)")
    p.add_argument("--no-median", action="store_true", help="no per-image median scaling (metric models)")
    p.add_argument("--crop", choices=CROP_CHOICES, default="none", help="evaluation crop (none)")
    p.add_argument("--mask-dir", type=Path, default=None,
                   help="folder of per-frame PNG masks (k-th file = source frame k, nonzero = region): score only "
                   "the region's pixels, e.g. the masks/ of `synth --moving N`; the median scale uses the whole image")
    p.add_argument("--outside", action="store_true", help="with --mask-dir: score the pixels outside the masks")
    p.add_argument("--calib", type=Path, default=None,
                   help="calibration file overriding the sequence's; its depth_* keys register an unregistered "
                   "depth camera to the colour images (e.g. configs/calib/7scenes-color.yaml)")
    p.add_argument("--json", type=Path, default=None, help="write the metrics to this JSON file")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (2)")


def _run_depth(args) -> int:
    """Predict depth for each frame of --data with --model and compare it with the sequence's ground-truth depth
    (Eigen metrics; per-image median scaling unless --no-median)."""
    from ..eval.depth_model import evaluate_depth_model

    res = evaluate_depth_model(args.model, args.data, args.frames, args.max_depth, args.min_depth, args.crop,
                               args.json, median_scaling=not args.no_median, num_threads=args.threads,
                               mask_dir=args.mask_dir, outside=args.outside, calib=args.calib)
    where = "" if res["region"] is None else f", {res['region']} the masks"
    print(f"depth metrics over {res['n_images']} images ({'median-scaled' if res['median_scaling'] else 'raw'}, "
          f"{res['min_depth']}-{res['max_depth']} m, crop {res['crop']}{where})")
    keys = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3")
    print("  " + " ".join(f"{k:>9}" for k in keys))
    print("  " + " ".join(f"{res[k]:9.4f}" for k in keys))
    if args.json:
        print(f"wrote {args.json}")
    return 0


def _register_consistency(sub) -> None:
    p = _add_model_command(sub, "consistency", _run_consistency,
                           "scale consistency of a depth model over a sequence with depth + poses",
                           "sequence with depth and poses (7-Scenes, TUM RGB-D, ...)")
    p.add_argument("--threshold", type=float, default=0.05, help="inlier distance, m (0.05)")
    p.add_argument("--max-depth", type=float, default=10.0, help="cap of GT and predictions, m (10)")
    p.add_argument("--subsample", type=int, default=4, help="pixel step of the back-projection (4)")
    p.add_argument("--json", type=Path, default=None, help="write the result to this JSON file")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (2)")


def _run_consistency(args) -> int:
    """One global scale for all predictions; reports scale_cv (std/mean of per-image median ratios) and the Open3D
    registration fitness / inlier RMSE of consecutive frames moved with the ground-truth poses (higher fitness,
    lower RMSE and scale_cv = more consistent)."""
    from ..eval.depth_model import evaluate_consistency

    r = evaluate_consistency(args.model, args.data, args.frames, args.threshold, args.max_depth, args.subsample,
                             num_threads=args.threads, json=args.json)
    print(f"consistency over {r['n_images']} images, {r['pairs']} pairs (global scale {r['global_scale']:.4f}): "
          f"scale_cv {r['scale_cv']:.4f}  fitness {r['fitness']:.4f}  inlier_rmse {r['inlier_rmse']:.4f} m")
    return 0


def _json_safe(x):
    """NaN/inf -> None so that the file is strict JSON."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _write_json(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n")
